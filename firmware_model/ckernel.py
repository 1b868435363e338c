"""Build the exported C kernel with the host compiler and drive it through ctypes.

Used by the tests (bit-exactness against the Python model and the golden
vectors) and by the benchmark; a port does not need it.
"""
from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

from ppaftc_discrete.arithmetic import Arithmetic
from ppaftc_discrete.controller import ControllerConfig

from .coefficients import F
from .export import write_controller_files
from .model import STATE_FIELDS, fixed_telemetry, quantise_inputs

CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2")
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror")


class CState(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int32) for name in STATE_FIELDS]


class CInput(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int32) for name in ("y", "yd", "dyd", "ddyd")]


class COutput(ctypes.Structure):
    _fields_ = [("v", ctypes.c_int32)]


def host_compiler() -> str | None:
    return shutil.which("gcc") or shutil.which("cc")


def build_shared(cfg: ControllerConfig, workdir: Path) -> Path:
    """Export the kernel for ``cfg`` into workdir and compile it to a shared library."""
    cc = host_compiler()
    if cc is None:
        raise RuntimeError("no C compiler (gcc or cc) on PATH")
    write_controller_files(workdir, cfg)
    lib = workdir / "libppaftc.so"
    subprocess.run([cc, *CFLAGS, "-fPIC", "-shared", "-o", str(lib),
                    str(workdir / "ppaftc_kernel.c")], check=True, capture_output=True, text=True)
    return lib


class CKernel:
    """The compiled kernel: ``reset()`` then ``step(y, yd, dyd, ddyd) -> v`` on integers."""

    def __init__(self, lib_path: Path) -> None:
        self._lib = ctypes.CDLL(str(lib_path))
        self._lib.ppaftc_init.argtypes = [ctypes.POINTER(CState)]
        self._lib.ppaftc_step.argtypes = [ctypes.POINTER(CState), ctypes.POINTER(CInput),
                                          ctypes.POINTER(COutput)]
        self.state = CState()
        self._in = CInput()
        self._out = COutput()
        self.reset()

    def reset(self) -> None:
        self._lib.ppaftc_init(ctypes.byref(self.state))

    def step(self, y: int, yd: int, dyd: int, ddyd: int) -> int:
        self._in.y, self._in.yd, self._in.dyd, self._in.ddyd = y, yd, dyd, ddyd
        self._lib.ppaftc_step(ctypes.byref(self.state), ctypes.byref(self._in),
                              ctypes.byref(self._out))
        return self._out.v

    def state_ints(self) -> dict[str, int]:
        return {name: getattr(self.state, name) for name in STATE_FIELDS}


def c_arithmetic(workdir: Path) -> Arithmetic:
    """An Arithmetic that runs the compiled kernel (one build per distinct config).

    The kernel's state lives in C and is advanced in place, which the
    sampled-data loop allows (it reads the telemetry right after each step)."""
    kernels: dict[ControllerConfig, CKernel] = {}

    def init(cfg: ControllerConfig) -> CKernel:
        if cfg not in kernels:
            kernels[cfg] = CKernel(build_shared(cfg, workdir / f"kernel{len(kernels)}"))
        kernel = kernels[cfg]
        kernel.reset()
        return kernel

    def step(_cfg, kernel: CKernel, y: float, ref) -> tuple[float, CKernel]:
        return kernel.step(*quantise_inputs(y, ref)) / float(1 << F["beta"]), kernel

    return Arithmetic("fixed-c", init, step, lambda kernel: fixed_telemetry(kernel.state))
