"""The outside tools that some tests need, in one place.

A test declares what it needs with ``@needs("clang")`` (or ``pytestmark =
needs(...)``).  Where a tool is missing the test is skipped, with the install
hint, on a developer's machine; where ``CI=true`` or ``PPAFTC_TOOLS_REQUIRED=1``
it fails, so that a green CI never hides a missing install step
(``scripts/ci-system-deps.sh`` installs them all).  ``PPAFTC_TOOLS_REQUIRED=0``
turns that off.  ``python tests/tools.py`` prints the one line that
``scripts/test.sh`` shows at the start: which tools are missing here.

vcan0 is not a tool but a host facility: its switch is ``PPAFTC_VCAN_REQUIRED``
(set by ``scripts/test-vcan.sh``, conftest.py).
"""
from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys

import pytest

def _program(name: str, package: str):
    return lambda: None if shutil.which(name) else f"{name} (apt-get install {package})"


def _host_cc() -> str | None:
    from ppaftc.firmware.ckernel import host_compiler
    return None if host_compiler() else "a C compiler (apt-get install gcc)"


def _arm() -> str | None:
    from ppaftc.firmware import qemu
    return qemu.missing_tools()


def _ubsan(compiler: str):
    """-fsanitize=undefined links with this compiler (gcc's libubsan, clang's runtime)."""
    def check() -> str | None:
        cc = shutil.which(compiler)
        probe = cc and subprocess.run([cc, "-fsanitize=undefined", "-x", "c", "-o", "/dev/null", "-"],
                                      input="int main(void) { return 0; }\n",
                                      capture_output=True, text=True)
        if probe and probe.returncode == 0:
            return None
        runtime = "libubsan1" if compiler == "gcc" else "libclang-rt-14-dev"
        return f"{compiler} with -fsanitize=undefined (apt-get install {compiler} {runtime})"
    return check


def _hub() -> str | None:
    from ppaftc.hil.bus import hub_available
    return None if hub_available() else "python-can-remote (pip install python-can-remote)"


def _distributed() -> str | None:
    import importlib.util
    gone = [m for m in ("distributed", "pyarrow") if importlib.util.find_spec(m) is None]
    return f"{', '.join(gone)} (pip install 'ppaftc[distributed]')" if gone else None


NAMESPACE_SETUP = ("ip link set lo up && ip link set lo multicast on && "
                   "ip route add 224.0.0.0/4 dev lo")


def _netns() -> str | None:
    why = "root, unshare and ip (apt-get install iproute2) for a private network namespace"
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("ip"):
        return why
    ok = subprocess.run(["unshare", "-n", "sh", "-c", NAMESPACE_SETUP],
                        capture_output=True).returncode == 0
    return None if ok else why


CHECKS = {
    "cc": _host_cc,
    "gcc": _program("gcc", "gcc"),
    "clang": _program("clang", "clang"),
    "cppcheck": _program("cppcheck", "cppcheck"),
    "arm-gcc": _program("arm-none-eabi-gcc", "gcc-arm-none-eabi"),
    "arm-qemu": _arm,          # the Cortex-M harness: compiler, binutils, newlib, QEMU
    "ubsan-gcc": _ubsan("gcc"),
    "ubsan-clang": _ubsan("clang"),
    "hub": _hub,
    "distributed": _distributed,   # the extra of the chunked campaigns: dask, pyarrow
    "netns": _netns,
}


@functools.cache
def missing(name: str) -> str | None:
    """What is missing for tool ``name`` (with how to install it), None if it is here."""
    return CHECKS[name]()


def required() -> bool:
    flag = os.environ.get("PPAFTC_TOOLS_REQUIRED")
    if flag is not None:
        return flag == "1"
    return os.environ.get("CI", "").lower() == "true"


def needs(*names: str) -> pytest.MarkDecorator:
    """The mark of a test that needs these tools (conftest.py skips or fails it)."""
    unknown = set(names) - set(CHECKS)
    if unknown:
        raise ValueError(f"unknown tool(s) {sorted(unknown)}; known: {sorted(CHECKS)}")
    return pytest.mark.needs_tools(*names)


def require(*names: str, module_level: bool = False) -> None:
    """Skip the running test (or, with ``module_level``, the module being imported) when
    one of these tools is missing; in CI fail it instead."""
    gone = [why for why in map(missing, names) if why]
    if not gone:
        return
    message = "missing " + "; ".join(gone)
    if required():
        pytest.fail(message + " (CI requires every tool: scripts/ci-system-deps.sh)",
                    pytrace=False)
    pytest.skip(message, allow_module_level=module_level)


def check_item(item) -> None:
    """The ``needs_tools`` marks of a test, at its setup (conftest.py)."""
    for mark in item.iter_markers("needs_tools"):
        require(*mark.args)


def summary() -> str:
    gone = [f"{name}: {why}" for name in CHECKS if (why := missing(name))]
    if not gone:
        return "tools: every tool the tests use is here"
    action = "fail (CI)" if required() else "are skipped"
    return f"tools missing, their tests {action}: " + "; ".join(gone)


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    print(summary())
