"""The launcher under signals and failures, as a user or CI sees it: SIGTERM
keeps the log and the results, a crashed child is exit 3, the channel is
printed while the run goes on, nodes with different configurations refuse to
run, --no-auth says so.  Skipped without python-can-remote."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from ppaftc.hil.bus import hub_channel, start_hub, stop_process
from clitools import wait_for_line
from tools import needs

pytestmark = [pytest.mark.hil, pytest.mark.slow,   # HIL processes
              needs("hub")]
CLI = [sys.executable, "-m", "ppaftc.discrete.cli", "hil"]
ONE_RUN = 'name = "one"\nduration_s = 20.0\n[[run]]\nlabel = "a"\nx0 = [0.5, 0.1]\n'


@pytest.fixture
def one_run(tmp_path):
    path = tmp_path / "one.toml"
    path.write_text(ONE_RUN)
    return str(path)


def launch(tmp_path, one_run, *extra):
    return subprocess.Popen([*CLI, "run", "--scenario", one_run, "--mode", "realtime",
                             "--log", str(tmp_path / "run.asc"), "--out", str(tmp_path),
                             "--no-progress", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_plant_time(log: Path, seconds: float, timeout=90.0):
    """Until the log holds sensor frames for ``seconds`` of plant time (1 kHz)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and log.stat().st_size > seconds * 1000 * 2 * 190:   # ASC FD lines
            return
        time.sleep(0.2)
    raise AssertionError("the run did not get going")


def children(pid: int) -> dict[int, str]:
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out[int(stat.parent.name)] = (stat.parent / "cmdline").read_text()
        except (OSError, ValueError):
            continue
    return out


def test_sigterm_keeps_a_complete_log_and_interrupted_results(tmp_path, one_run):
    proc = launch(tmp_path, one_run)
    line = wait_for_line(proc.stderr, "hil run: bus ")        # printed as soon as the bus is up
    assert "ws://127.0.0.1:" in line and proc.poll() is None
    wait_for_plant_time(tmp_path / "run.asc", 2.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    with can.LogReader(str(tmp_path / "run.asc")) as reader:
        frames = list(reader)                           # reads to the end without error
    assert len(frames) > 3000
    report = json.loads((tmp_path / "hil-one.json").read_text())
    assert report["interrupted"] is True and report["signal"] == "SIGTERM"
    assert report["runs"] and report["runs"][0]["bus"]["periods"] > 1000
    assert "Traceback" not in err


def test_a_crashed_emulator_is_a_runtime_failure(tmp_path, one_run):
    proc = launch(tmp_path, one_run)
    wait_for_plant_time(tmp_path / "run.asc", 0.5)
    emulator = [pid for pid, cmd in children(proc.pid).items() if "emulator" in cmd]
    assert len(emulator) == 1
    import os
    os.kill(emulator[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 3, err
    assert "killed by SIGKILL" in err and "Traceback" not in err


def test_no_auth_is_reported(tmp_path, one_run):
    r = subprocess.run([*CLI, "run", "--scenario", one_run, "--duration", "0.3", "--no-auth",
                        "--json", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["authenticated"] is False and "no MAC" in report["frame_layout"]
    with can.LogReader(str(tmp_path / "hil-one.asc")) as reader:
        assert not any(m.is_fd for m in reader)


def test_nodes_with_different_configurations_refuse_to_run(tmp_path):
    hub, port = start_hub()
    try:
        key = tmp_path / "k"
        assert subprocess.run([*CLI, "keygen", str(key)]).returncode == 0
        bus = ["-i", "remote", "-c", hub_channel(port), "--key-file", str(key)]
        ctrl = subprocess.Popen([*CLI, "controller", "--case", "1", "--fs", "2000", *bus],
                                stderr=subprocess.PIPE, text=True)
        emu = subprocess.run([*CLI, "emulator", "--case", "1", *bus, "--start-timeout", "30"],
                             capture_output=True, text=True, timeout=120)
        _, ctrl_err = ctrl.communicate(timeout=60)
    finally:
        stop_process(hub)
    assert emu.returncode == 2 and ctrl.returncode == 2
    for err in (emu.stderr, ctrl_err):
        lines = [ln for ln in err.splitlines() if "configuration hash" in ln]
        assert len(lines) == 1 and "Traceback" not in err
