"""Two-process HIL over the python-can-remote hub on 127.0.0.1: lockstep is
bit-exact, frame loss, a killed and a restarted controller, Ctrl-C, outside
loggers.  Skipped when python-can-remote is not installed."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cantools
import can
import numpy as np
import pytest

from ppaftc.hil import protocol as P
from ppaftc.hil.bus import hub_channel, start_hub, stop_process
from ppaftc.hil.nodes import load_emulator_result
from ppaftc.discrete.arithmetic import FLOAT
from ppaftc.discrete.scenario import load_case
from ppaftc.discrete.simulate import simulate
from clitools import assert_rendered_png, wait_for_line
from tools import NAMESPACE_SETUP, needs

pytestmark = [pytest.mark.hil, pytest.mark.slow,
              needs("hub")]
PROTO = P.load_protocol()
CLI = [sys.executable, "-m", "ppaftc.discrete.cli", "hil"]
ONE_RUN = """name = "one"
title = "case 1, first initial condition"
duration_s = 20.0
[[run]]
label = "x0 = (0.5, 0.1)"
x0 = [0.5, 0.1]
"""


@pytest.fixture(scope="module")
def hub():
    proc, port = start_hub()
    yield ["-i", "remote", "-c", hub_channel(port)]
    stop_process(proc)


@pytest.fixture(scope="module")
def key(tmp_path_factory):
    """A key file for the nodes started by hand."""
    path = tmp_path_factory.mktemp("key") / "hil.key"
    assert hil("keygen", str(path)).returncode == 0
    return ["--key-file", str(path)]


@pytest.fixture
def one_run(tmp_path):
    path = tmp_path / "one.toml"
    path.write_text(ONE_RUN)
    return str(path)


def hil(*argv, timeout=120):
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=timeout)


def log_frames(path):
    db = cantools.database.load_file(str(P.default_dbc_path()))
    with can.LogReader(str(path)) as reader:
        msgs = list(reader)
    # an authenticated frame is the DBC payload (8 bytes) plus the SecOC trailer
    return [(m.timestamp, db.get_message_by_frame_id(m.arbitration_id).name,
             db.decode_message(m.arbitration_id, bytes(m.data[:8]), decode_choices=False))
            for m in msgs]


def lockstep_record(bus, key, tmp_path, run: int, duration_s: float, controller_args=()):
    """The emulator's record of a lockstep run of case 1 with nodes started by hand
    (the controller with ``controller_args``, e.g. --arith)."""
    trace_file = tmp_path / f"emu{run}.npz"
    ctrl = subprocess.Popen([*CLI, "controller", "--case", "1", "--run", str(run), *bus, *key,
                             *controller_args])
    try:        # 20 s of plant time: minutes on a loaded 2-core machine
        emu = hil("emulator", "--case", "1", "--run", str(run), *bus, *key,
                  "--duration", str(duration_s), "--trace", str(trace_file), timeout=900)
        assert emu.returncode == 0, emu.stderr
        assert ctrl.wait(10) == 0
    finally:
        stop_process(ctrl)      # never left on the module's hub for the next tests
    return load_emulator_result(trace_file)


def assert_reproduces_simulate(result, run: int, duration_s: float, arithmetic=FLOAT) -> None:
    """The same y and v at every step as ``simulate`` with the bus's quantisation."""
    spec = load_case(1).runs[run - 1]
    trace = simulate(spec.controller(1000.0), spec.plant, spec.reference, spec.x0, duration_s,
                     arithmetic=arithmetic, sensor_quantiser=PROTO.position,
                     command_quantiser=PROTO.voltage)
    assert len(result.y) == len(trace.y) == round(duration_s * 1000) + 1
    assert np.array_equal(result.y, trace.y), f"run {run}: y differs"
    assert np.array_equal(result.v, trace.v), f"run {run}: v differs"
    assert result.counts.watchdog_trips == 0


def test_two_process_lockstep_reproduces_simulate_bit_exactly(hub, key, tmp_path):
    """Case 1, both runs, the whole 20 s: the same y and v at every step."""
    for run in (1, 2):
        assert_reproduces_simulate(lockstep_record(hub, key, tmp_path, run, 20.0), run, 20.0)


def test_physical_drive_run_is_judged_on_the_funnel_the_controller_enforced(hub, tmp_path):
    """The demo's drive (24 V, 4096 counts, one-sample delay) in lockstep: the prescribed
    funnel is left at start-up while the bridge saturates, the enforced one never, and the
    launcher's metrics are those of ``simulate`` with the same drive and quantisation.
    The sensor frames carry the counter's count, exactly: floor(x1 / count) of the
    emulator's angle at every step."""
    from ppaftc.discrete.drive import measured_angle
    from ppaftc.discrete.metrics import run_metrics
    drive_flags = ["--voltage-limit", "24", "--encoder-cpr", "4096", "--delay-samples", "1"]
    r = hil("run", "--case", "1", "--duration", "1.5", "--json", "--out", str(tmp_path / "out"),
            *drive_flags, *hub, timeout=600)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert not report["inside_funnel"] and report["inside_promised_funnel"]
    for spec, run in zip(load_case(1).runs, report["runs"]):
        spec = spec.with_drive({"voltage_limit": 24.0, "encoder_cpr": 4096, "delay_samples": 1})
        q = spec.drive.count_rad
        trace = simulate(spec.controller(1000.0), spec.plant,
                         spec.reference, spec.x0, 1.5, sensor_quantiser=P.sensor_quantiser(PROTO, q),
                         command_quantiser=PROTO.voltage, drive=spec.drive)
        want = run_metrics(trace, spec.funnel.epsilon, 1.5, voltage_limited=True)
        counts = {}
        for _, name, signals in log_frames(run["bus"]["log"]["path"]):
            if name == "Sensor":
                assert signals["Sensor_Kind"] == P.SENSOR_COUNT and "Sensor_Position" not in signals
                counts[signals["Sensor_Seq"]] = signals["Sensor_Count"]
        assert len(counts) == len(trace.y)
        assert [counts[k] * q for k in range(len(trace.y))] == \
            [measured_angle(spec.drive, x1) for x1 in trace.y], spec.label
        for key in ("inside_effective_funnel", "max_effective_funnel_ratio",
                    "funnel_recovered_s", "peak_command", "max_funnel_ratio"):
            assert run[key] == want[key], (spec.label, key, run[key], want[key])
        assert run["peak_command"] == 24.0 and run["max_effective_funnel_ratio"] < 1.0


def test_launcher_with_5_percent_frame_loss_reports_it(hub, tmp_path):
    out = tmp_path / "out"
    r = hil("run", "--case", "1", "--mode", "realtime", "--duration", "3", "--drop", "5",
            "--json", "--out", str(out), *hub)
    assert r.returncode in (0, 1), r.stderr
    report = json.loads(r.stdout)
    assert r.returncode == (0 if report["inside_funnel"] else 1)
    bus = report["bus"]
    lost = bus["lost"]["sensor_frames"] + bus["lost"]["commands"]
    assert lost > 0 and bus["deadline_misses"] > 0
    assert {"p50", "p99", "max"} <= set(bus["latency_us"])
    for key in ("inside_funnel", "max_funnel_ratio", "settling_time_s", "peak_command", "runs"):
        assert key in report
    assert_rendered_png(out / "hil-case1.png")
    assert (out / "hil-case1.json").exists()


def test_killed_controller_makes_the_emulator_drive_zero(hub, tmp_path, one_run):
    log = tmp_path / "kill.asc"
    r = hil("run", "--scenario", one_run, "--duration", "2", "--kill-controller-at", "0.5",
            "--log", str(log), "--json", "--out", str(tmp_path), "--no-plot", *hub)
    report = json.loads(r.stdout)
    assert (tmp_path / "hil-one.json").exists() and not list(tmp_path.glob("*.png"))
    bus = report["runs"][0]["bus"]
    assert bus["watchdog_trips"] == 1 and bus["safe_state_periods"] > 0
    frames = log_frames(log)
    sensor = [(t, s) for t, name, s in frames if name == "Sensor"]
    commands = [(t, s) for t, name, s in frames if name == "Command"]
    seqs = sorted({int(s["Sensor_Seq"]) for _, s in sensor})
    assert seqs == list(range(2001)), "the log has a sensor frame for every period"
    last_cmd_t, last_cmd = commands[-1]
    safe = [(t, s) for t, s in sensor if int(s["Sensor_Flags"]) & P.SENSOR_SAFE_STATE]
    first_safe_t, first_safe = safe[0]
    assert int(first_safe["Sensor_Seq"]) == int(last_cmd["Command_Seq"]) + 2
    # the emulator is in its safe state within the watchdog time (1 s in lockstep),
    # plus the scheduling slack of a loaded 2-core machine
    assert first_safe_t - last_cmd_t <= 1.0 + 0.5
    assert all(int(s["Sensor_Flags"]) & P.SENSOR_SAFE_STATE for t, s in sensor if t > first_safe_t)
    done = [s for _, name, s in frames if name == "EmuStatus" and s["EmuStatus_State"] == P.EMU_DONE]
    assert done, "the log ends with the emulator's Done status"


@pytest.mark.parametrize("arith", ["float", pytest.param("qemu-m4", marks=needs("arm-qemu"))])
def test_restarted_controller_resynchronises(hub, tmp_path, one_run, arith):
    """qemu-m4: the killed node's emulated processor ends with it, the new node starts
    a fresh one from ppaftc_init."""
    log = tmp_path / "restart.asc"
    # restarted after the 1 s lockstep watchdog has tripped, with 18.5 s of plant time
    # (paced at fs in the safe state) left for the new process to start: generous,
    # since a loaded machine can take several seconds to start Python (and QEMU)
    r = hil("run", "--scenario", one_run, "--duration", "20", "--kill-controller-at", "0.5",
            "--restart-controller-after", "1.5", "--log", str(log), "--json",
            "--arith", arith, "--out", str(tmp_path), *hub, timeout=600)
    assert r.returncode in (0, 1), r.stderr
    report = json.loads(r.stdout)
    assert r.returncode == (0 if report["inside_funnel"] else 1)
    events = report["runs"][0]["bus"]["events"]
    assert any("WATCHDOG" in e for e in events)
    assert any("leaving the safe state" in e for e in events)
    commands = [s for _, name, s in log_frames(log) if name == "Command"]
    restarted = [c for c in commands if int(c["Command_Flags"]) & P.COMMAND_RESTARTED]
    # the first and the restarted controller (a retried sensor frame gets the same answer again)
    assert len({int(c["Command_Seq"]) for c in restarted}) == 2
    assert int(commands[-1]["Command_Seq"]) == 20000  # it answered to the end


def child_pids(parent: int) -> list[str]:
    """PIDs whose parent is ``parent`` (from /proc; no procps needed)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == parent:
            pids.append(stat.parent.name)
    return pids


def test_ctrl_c_ends_both_processes_and_keeps_the_log(hub, tmp_path, one_run):
    log = tmp_path / "sigint.asc"
    launcher = subprocess.Popen([*CLI, "run", "--scenario", one_run, "--mode", "realtime",
                                 "--log", str(log), "--out", str(tmp_path), *hub],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120              # generous: a loaded machine starts slowly
    # an authenticated FD frame takes about 100 bytes of ASC: wait for some 800 of them
    while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 80_000):
        time.sleep(0.2)
    children = child_pids(launcher.pid)
    assert len(children) == 2, "controller and emulator are running"
    launcher.send_signal(signal.SIGINT)
    _, err = launcher.communicate(timeout=60)
    assert launcher.returncode == 130, err
    assert "log is kept" in err
    for pid in children:
        assert not Path(f"/proc/{pid}").exists() or \
            Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
    frames = log_frames(log)
    assert sum(1 for _, name, _ in frames if name == "Sensor") > 100


def wait_until_stable(path, quiet_s=1.5, timeout_s=60.0):
    """Until the file has not grown for ``quiet_s``."""
    size, since = -1, time.monotonic()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        now_size = path.stat().st_size if path.exists() else 0
        if now_size != size:
            size, since = now_size, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return
        time.sleep(0.1)


def test_python_can_logger_records_a_session_from_outside(hub, tmp_path, one_run):
    ext = tmp_path / "outside.asc"
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", *hub, "-f", str(ext)],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                              env={**os.environ, "PYTHONUNBUFFERED": "1"})
    # the run starts once the logger is on the bus (it says so), not after a guessed sleep
    wait_for_line(logger.stdout, "Connected to")
    r = hil("run", "--scenario", one_run, "--duration", "0.5", "--out", str(tmp_path), *hub)
    assert r.returncode == 0, r.stderr
    wait_until_stable(ext)                          # a logger on a busy machine lags behind
    logger.send_signal(signal.SIGINT)
    logger.wait(10)
    frames = log_frames(ext)
    names = {name for _, name, _ in frames}
    assert {"Sensor", "Command", "EmuStatus", "CtrlStatus", "TelemError"} <= names
    # every period answered (a lockstep retry may add a repeated answer)
    assert {int(s["Command_Seq"]) for _, name, s in frames if name == "Command"} == set(range(501))
    decoded = hil("decode", str(ext), "--limit", "50")    # heartbeats and hashes come first
    assert decoded.returncode == 0 and "Sensor" in decoded.stdout
    plotted = hil("plot", str(ext), "--out", str(tmp_path / "log.png"))
    assert plotted.returncode == 0 and (tmp_path / "log.png").stat().st_size > 10_000


@pytest.mark.parametrize("argv, fragment", [
    (["run", "--case", "9"], "there is no case 9"),
    (["run", "--case", "1", "--drop", "150"], "percentage"),
    (["run", "--case", "1", "--log", "x.txt"], ".asc or .blf"),
    (["run", "--case", "1", "--restart-controller-after", "1"], "needs --kill-controller-at"),
    (["run", "--case", "1", "-i", "remote", "-c", "ws://127.0.0.1:9/"], "cannot open the CAN bus"),
    (["decode", "/nonexistent.asc"], "no such file"),
    (["emulator", "--case", "1", "--run", "3"], "has 2 run(s)"),
])
def test_bad_input_exits_2_with_one_line(argv, fragment, tmp_path):
    r = hil(*argv, "--out", str(tmp_path)) if argv[0] == "run" else hil(*argv)
    assert r.returncode == 2, r.stderr
    assert fragment in r.stderr and "Traceback" not in r.stderr


@needs("netns")
def test_udp_multicast_in_a_private_namespace_is_bit_exact(tmp_path, key):
    """udp_multicast may reorder or lose frames; lockstep retries keep it exact."""
    trace = tmp_path / "emu.npz"
    bus = "-i udp_multicast -c 239.74.163.2 " + " ".join(key)
    node = " ".join(CLI)
    script = (f"{NAMESPACE_SETUP} && ({node} controller --case 1 --run 1 {bus} & "
              f"{node} emulator --case 1 --run 1 {bus} --duration 2 --trace {trace}; wait)")
    r = subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert_reproduces_simulate(load_emulator_result(trace), 1, 2.0)


def test_an_output_directory_named_like_the_package_does_not_shadow_it(tmp_path, one_run):
    """`--out ppaftc` from the working directory: the nodes are started without the
    working directory on their path, so the directory ppaftc/ cannot stand in for the
    installed namespace."""
    res = subprocess.run([*CLI, "run", "--scenario", one_run, "--duration", "0.3", "--out",
                          "ppaftc", "--no-plot", "--no-progress"], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "ppaftc" / "hil-one.json").exists()
