"""The HIL on a real SocketCAN vcan0: default bus, lockstep bit-exactness,
receive buffers and socket drops, bus faults and the watchdog, a candump log
that decodes, a canplayer replay that is refused, injected frames that are
rejected and counted.

Marked `vcan`: they run where vcan0 exists, and scripts/test-vcan.sh runs them
in a VM when the kernel has no CAN.  Under emulation Python is about 20x
slower and each process start costs tens of seconds, so there are few
processes and short runs: two lockstep runs (the replay and the E2E
injection happen during them) and one `hil run` session whose recording
serves several tests.  The tests check behaviour and counts, never speed.
"""
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import vcan_required

from ppaftc.hil import protocol as P
from ppaftc.hil.bus import BusSpec, close_bus, open_bus, resolve_bus, set_receive_buffer, socket_drops
from ppaftc.hil.emulator import EmulatorConfig, run_emulator
from ppaftc.hil.faults import corrupt_frame
from ppaftc.hil.logtools import decoded_frames
from ppaftc.hil.nodes import config_hash, node_bus, node_link
from ppaftc.hil.runconfig import RunConfig, write_run_config
from ppaftc.hil.secoc import FV_WIRE_BITS, LAYOUT_VERSION, SessionKey, now_us, write_key_file
from ppaftc.discrete.cli import main as ppaftc_main
from ppaftc.discrete.scenario import case_path, load_case
from ppaftc.discrete.simulate import simulate
from test_hil_bus import clean_config  # noqa: F401  (fixture)
from test_hil_process import CLI, ONE_RUN, PROTO

pytestmark = pytest.mark.vcan
VCAN = BusSpec("socketcan", "vcan0")
# Plant time of each lockstep run (501 periods: bit-exactness over all of
# them, the replay and the injection at period 200) and of the session (the
# kill at 0.5 s, then the watchdog and the safe state).  Short: in the
# emulated guest a lockstep period takes tens of milliseconds.
LOCKSTEP_S = 0.5
SESSION_S = 1.0
FS_HZ = 1000.0
START_TIMEOUT_S = 600.0        # a node's start-up takes tens of seconds in an emulated guest
# In lockstep the watchdog is wall time; an emulated guest on a loaded host
# stalls a node for longer than the default, so it gets seconds here.
LOCKSTEP_WATCHDOG_PERIODS = 5000          # 5 s at 1 kHz
CANDUMP_RCVBUF = 8 << 20       # so that candump itself drops nothing
# The emulator's sensor frame before which a test acts on a lockstep run
# (replay, injection): well into the run, far from its end.
ACT_AT_SENSOR_FRAME = 200
# The replay takes the frames of this many seconds before it: far younger than
# the receivers' window (8 s), so that each is refused as a replay.  (A frame
# about 16.5-16.8 s old, 2^24 us, would come back with its truncated freshness
# rebuilt one wrap ahead, and fail the MAC instead.)
REPLAY_S = 2.0
# A forged authenticated frame carries a freshness value this far ahead of
# the clock: inside the receivers' window (300 ms ahead at most) and newer
# than any genuine frame they accept before it arrives, so that what refuses
# it is the MAC.
FORGED_AHEAD_US = 200_000
# A heartbeat (every 0.1 s) this long after a frame has counted it.
HEARTBEAT_AFTER_S = 1.0


_T0 = time.monotonic()
# Two CPUs for the two nodes (the same one on a single-CPU machine).  Each
# sender stays on its CPU: vcan hands a frame to the input backlog of the CPU
# its sender runs on, so a sender that migrates between two frames can see
# them delivered out of order (seen in the guest: an alive-counter gap and a
# refused frame in an otherwise clean run), which would blur exact counts.
CPU_A, CPU_B = min(os.sched_getaffinity(0)), max(os.sched_getaffinity(0))


def note(text: str) -> None:
    """A progress line with the time since this module was imported (shown with -s)."""
    print(f"test_vcan: {time.monotonic() - _T0:7.1f} s: {text}", file=sys.stderr, flush=True)


@contextmanager
def pinned(cpu: int):
    """This process on one CPU while the block runs."""
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def pin_children(parent: int, cpus: tuple[int, ...], timeout_s: float) -> None:
    """The first len(cpus) children of ``parent`` each onto its CPU, as soon as
    they exist (long before they open the bus: their imports take seconds)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with open(f"/proc/{parent}/task/{parent}/children") as f:
            children = sorted(int(pid) for pid in f.read().split())
        if len(children) >= len(cpus):
            for pid, cpu in zip(children, cpus):
                os.sched_setaffinity(pid, {cpu})
            return
        time.sleep(0.01)
    raise AssertionError(f"process {parent} did not start {len(cpus)} children "
                         f"within {timeout_s:g} s")


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        if vcan_required():
            pytest.fail(f"{name} is not installed (can-utils)", pytrace=False)
        pytest.skip(f"needs {name} (can-utils)")
    return path


def no_can_config(tmp_path) -> dict:
    """The environment of a child that must fall back to the default bus."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    return env | {"HOME": str(tmp_path)}


def test_default_bus_is_vcan0(clean_config):  # noqa: F811
    assert resolve_bus() == BusSpec("socketcan", "vcan0")


def burst_into(rx, n: int) -> tuple[int, int]:
    """Send n frames from another socket while ``rx`` reads nothing, then read
    them all: (frames received, frames the kernel dropped at rx)."""
    msg = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))
    try:
        with can.Bus(interface="socketcan", channel="vcan0") as tx:
            for i in range(n):
                msg.data[:4] = i.to_bytes(4, "little")
                tx.send(msg, timeout=1.0)
        got = 0
        while rx.recv(0.5) is not None:
            got += 1
        return got, socket_drops(rx)
    finally:
        close_bus(rx)


def test_sized_receive_buffer_keeps_a_burst_and_socket_drops_count_the_rest():
    """With the buffer open_bus sizes for 1 kHz nothing of a 2,000-frame burst
    is lost; with a small one, every frame is either received or counted as
    dropped by the kernel."""
    sized = open_bus(VCAN, fs_hz=FS_HZ)
    assert sized.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= 4_000_000
    assert burst_into(sized, 2000) == (2000, 0)
    small = open_bus(VCAN)
    assert set_receive_buffer(small.socket, 0) < 250_000        # the kernel's default is kept
    small.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8192)
    received, dropped = burst_into(small, 300)
    assert dropped > 0 and received + dropped == 300
    assert socket_drops(can.Bus(interface="virtual", channel="x")) is None


# --- candump, cansend, canplayer ----------------------------------------------

class Candump:
    """``candump -L vcan0`` into a file while the block runs (every frame on the bus)."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        self.out = open(self.path, "w")
        self.proc = subprocess.Popen([tool("candump"), "-L", "-r", str(CANDUMP_RCVBUF), "vcan0"],
                                     stdout=self.out)
        time.sleep(0.5)                           # it listens before anything is sent
        return self

    def lines(self) -> list[str]:
        """The complete lines written so far (candump's output is block-buffered)."""
        text = self.path.read_text()
        return text.splitlines()[:-1] if not text.endswith("\n") else text.splitlines()

    def __exit__(self, *exc):
        time.sleep(0.3)                           # the last frames reach candump
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(60)
        self.out.close()


def largest_gap_s(path: Path) -> float:
    """The longest silence of the bus in a candump log (a stalled guest shows here)."""
    with can.LogReader(str(path)) as reader:
        t = np.array([m.timestamp for m in reader])
    return float(np.max(np.diff(t))) if t.size > 1 else 0.0


def dump_frames(path: Path) -> list[tuple[int, bytes]]:
    with can.LogReader(str(path)) as reader:
        return [(m.arbitration_id, bytes(m.data)) for m in reader]


def line_id(line: str) -> int:
    """The CAN ID of a ``candump -L`` line: ``(time) vcan0 ID#DATA`` or ``ID##FLAGSDATA``."""
    return int(line.split()[2].split("#", 1)[0], 16)


def line_time(line: str) -> float:
    """The wall-clock time of a ``candump -L`` line."""
    return float(line.split()[0].strip("()"))


def backlog_drops() -> int:
    """Frames the kernel dropped before any socket (the per-CPU input backlog
    vcan's echo goes through), summed over the CPUs."""
    with open("/proc/net/softnet_stat") as f:
        return sum(int(line.split()[1], 16) for line in f)


def cansend(frame_id: int, data: bytes, fd: bool) -> None:
    """One frame onto vcan0 with can-utils' cansend: ``ID#DATA``, or for CAN FD
    ``ID##<flags>DATA`` (flags 0: no bit-rate switch)."""
    text = f"{frame_id:03X}##0{data.hex()}" if fd else f"{frame_id:03X}#{data.hex()}"
    subprocess.run([tool("cansend"), "vcan0", text], check=True, timeout=60)


def bad_crc_copy(name: str, signals: dict) -> can.Message:
    """A classic frame of the protocol with one byte changed: its CRC no longer matches."""
    return corrupt_frame(P.encode(PROTO, name, signals), random.Random(1))


def forged_fd(name: str, signals: dict) -> tuple[int, bytes]:
    """A secured frame as an attacker without the key would make it: a valid
    payload (DBC, E2E CRC), a fresh freshness value, the layout version, and a
    MAC that is not the key's."""
    msg = P.encode(PROTO, name, signals)
    fv = (now_us() + FORGED_AHEAD_US) % (1 << FV_WIRE_BITS)
    return msg.arbitration_id, (bytes(msg.data) + fv.to_bytes(3, "little") + b"\xde\xad\xbe\xef"
                                + bytes((LAYOUT_VERSION,)))


class ActBeforeSensorFrame:
    """The emulator's bus, which runs ``act()`` once, just before its
    ACT_AT_SENSOR_FRAME-th sensor frame goes out: in lockstep the session
    waits for it, however fast the host, and nothing counts the wait as
    silence.  Keeps what ``act`` raised, for the test to report."""

    def __init__(self, bus, act):
        self.bus, self.act = bus, act
        self.sensor_frames, self.done, self.error = 0, False, None

    def send(self, msg, timeout=None) -> None:
        if msg.arbitration_id == P.SENSOR_ID:
            self.sensor_frames += 1
            if self.sensor_frames == ACT_AT_SENSOR_FRAME:
                try:
                    self.act()
                    self.done = True
                except Exception as exc:         # not the emulator's to handle
                    self.error = exc
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


# --- lockstep: two processes, vcan0 between ----------------------------------------

@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    """Both runs of case 1 in lockstep: a controller process (`hil node controller`)
    and the emulator here, from one run configuration, recorded by candump.

    Run 1 has authenticated CAN FD frames (a key file, as nodes started by
    hand); while it runs, canplayer replays the frames recorded so far.  Run 2
    has `--no-auth` classic frames (E2E only); while it runs, a sensor and a
    command frame with a bad CRC are injected with cansend."""
    tmp = tmp_path_factory.mktemp("lockstep")
    key = tmp / "hil.key"
    write_key_file(key, SessionKey.fresh())
    text = case_path(1).read_text(encoding="utf-8")
    runs = {}

    def replay():
        """canplayer sends the frames of the last REPLAY_S again, at their own pace."""
        since = time.time() - REPLAY_S
        recent = [line for line in candump.lines() if line_time(line) >= since]
        replayed = tmp / "replay.log"
        replayed.write_text("\n".join(recent) + "\n")
        subprocess.run([tool("canplayer"), "-I", str(replayed)], check=True, timeout=120)
        runs[1]["replayed"] = recent

    def inject():
        for msg in injected:
            cansend(msg.arbitration_id, bytes(msg.data), fd=False)

    injected = [bad_crc_copy("Sensor", {"Sensor_Counter": 0, "Sensor_Flags": 0, "Sensor_Seq": 7,
                                        "Sensor_Position": 0.25}),
                bad_crc_copy("Command", {"Command_Counter": 0, "Command_Flags": 0,
                                         "Command_Seq": 7, "Command_Voltage": 1.0})]
    for run, auth, act in ((1, True, replay), (2, False, inject)):
        runs[run] = {"auth": auth}
        cfg = RunConfig(scenario_text=text, scenario_source=str(case_path(1)), run=run,
                        fs_hz=FS_HZ, watchdog_periods=LOCKSTEP_WATCHDOG_PERIODS, bus=VCAN,
                        duration_s=LOCKSTEP_S, auth=auth, key_file=str(key) if auth else None,
                        start_timeout_s=START_TIMEOUT_S, idle_timeout_s=START_TIMEOUT_S)
        config, stats = tmp / f"run{run}.json", tmp / f"ctrl{run}.json"
        write_run_config(config, cfg)
        dump = tmp / f"candump{run}.log"
        backlog = backlog_drops()
        note(f"lockstep run {run}: starting the controller")
        with Candump(dump) as candump, pinned(CPU_A):
            ctrl = subprocess.Popen([*CLI, "node", "controller", "--config", str(config),
                                     "--stats", str(stats)], stdin=subprocess.DEVNULL)
            os.sched_setaffinity(ctrl.pid, {CPU_B})
            link = node_link(cfg)
            emu = EmulatorConfig(fs_hz=cfg.fs_hz, duration_s=cfg.duration(),
                                 watchdog_periods=cfg.watchdog_periods,
                                 start_timeout_s=cfg.start_timeout_s,
                                 config_hash=config_hash(cfg, link))
            bus = ActBeforeSensorFrame(node_bus(cfg, 1, P.EMULATOR_READS), act)
            try:
                result = runs[run]["result"] = run_emulator(emu, cfg.spec(), bus, link)
                note(f"lockstep run {run}: {len(result.t)} periods in {result.wall_s:.1f} s")
                runs[run]["socket_drops"] = socket_drops(bus.bus)
            finally:
                close_bus(bus.bus)
                try:
                    runs[run]["ctrl_rc"] = ctrl.wait(60)
                except subprocess.TimeoutExpired:
                    ctrl.kill()
                    raise
        runs[run] |= {"acted": bus.done, "act_error": bus.error, "dump": dump,
                      "ctrl": json.loads(stats.read_text()),
                      "backlog_drops": backlog_drops() - backlog}
    runs[2]["injected"] = [(m.arbitration_id, bytes(m.data)) for m in injected]
    return runs


@pytest.mark.parametrize("run", (1, 2))
def test_lockstep_case_1_over_vcan0_is_bit_exact(lockstep, run):
    """Run 1 with authenticated FD frames, run 2 with classic E2E frames: the
    same y and v as `ppaftc simulate` at every step of the first 0.5 s (both
    runs 501 periods, LOCKSTEP_S), with the replayed and the injected frames
    refused on the way."""
    r = lockstep[run]
    spec = load_case(1).runs[run - 1]
    result = r["result"]
    assert r["ctrl_rc"] == 0
    trace = simulate(spec.controller(FS_HZ), spec.plant, spec.reference, spec.x0, LOCKSTEP_S,
                     sensor_quantiser=PROTO.position, command_quantiser=PROTO.voltage)
    assert len(result.y) == len(trace.y) == 501
    assert np.array_equal(result.y, trace.y), f"run {run}: y differs"
    assert np.array_equal(result.v, trace.v), f"run {run}: v differs"
    c, ctrl = result.counts, r["ctrl"]
    assert r["socket_drops"] == 0 and ctrl["socket_drops"] == 0 and r["backlog_drops"] == 0
    assert c.watchdog_trips == 0 and c.counter_lost == 0 and ctrl["counter_lost"] == 0, (
        c, ctrl, largest_gap_s(r["dump"]))
    assert ctrl["steps"] == 501 and ctrl["lost"] == 0
    # Every retry of the emulator is either passed over by the controller (the
    # first copy was still queued) or answered again from its cache; such a
    # second answer reaches the emulator after it moved on: a stale command.
    assert c.retries == ctrl["skipped"] + ctrl["repeats"]
    assert c.stale_commands <= ctrl["repeats"]
    frames = dump_frames(r["dump"])
    assert all(is_fd == r["auth"] for is_fd in
               (len(data) == 16 for frame_id, data in frames if frame_id in P.E2E_IDS))


def test_canplayer_replay_is_refused_for_freshness_and_counted(lockstep):
    """Run 1: canplayer sends the frames of the last REPLAY_S of the candump
    log again while the session runs.  Their MACs are right (same key), but each node has
    accepted newer frames of those IDs: every replayed frame a node reads is
    refused for its freshness and counted, and nothing else is refused."""
    r = lockstep[1]
    assert r["act_error"] is None and r["acted"]
    replayed = r["replayed"]
    ids = Counter(line_id(line) for line in replayed)
    to_emulator = sum(n for i, n in ids.items() if i in P.EMULATOR_READS)
    to_controller = sum(n for i, n in ids.items() if i in P.CONTROLLER_READS)
    assert to_emulator > 0 and to_controller > 0
    expected_emu = dict.fromkeys(P.REJECT_REASONS, 0) | {"freshness": to_emulator}
    expected_ctrl = dict.fromkeys(P.REJECT_REASONS, 0) | {"freshness": to_controller}
    assert r["result"].counts.rejected == expected_emu
    assert r["ctrl"]["rejected"] == expected_ctrl
    # canplayer put every one of them on vcan0: the log holds each frame twice
    once = dump_frames(r["dump"].with_name("replay.log"))
    assert len(once) == len(replayed)
    counts = Counter(dump_frames(r["dump"]))
    assert all(counts[frame] == 2 for frame in once)


def test_e2e_frames_injected_with_cansend_are_rejected_and_counted(lockstep):
    """Run 2 (--no-auth): a sensor and a command frame with a bad CRC, injected
    with cansend, are refused for their CRC by the node that reads each, counted
    once, and change nothing (the run stays bit-exact)."""
    r = lockstep[2]
    assert r["act_error"] is None and r["acted"]
    only_crc = dict.fromkeys(P.REJECT_REASONS, 0) | {"crc": 1}
    assert r["result"].counts.rejected == only_crc
    assert r["ctrl"]["rejected"] == only_crc
    frames = list(decoded_frames(r["dump"]))
    refused = [(m.arbitration_id, bytes(m.data), f) for m, f in frames if isinstance(f, str)]
    assert refused == [(i, data, "crc") for i, data in r["injected"]]


# --- one `hil run` session, recorded ------------------------------------------------

def wait_for_frame(bus, frame_id: int, proc: subprocess.Popen, timeout_s: float) -> None:
    """Until a frame of this ID is on the bus, while ``proc`` runs."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        msg = bus.recv(1.0)
        if msg is not None and msg.arbitration_id == frame_id:
            return
    raise AssertionError(f"no frame {frame_id:#x} on vcan0 within {timeout_s:g} s "
                         f"(exit code {proc.returncode})")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """One `hil run` with no bus flags (authenticated FD frames, the default),
    recorded by candump -L: 5 % of the frames dropped and 5 % sent twice, the
    controller killed at 0.5 s, a forged sensor and a forged command frame
    injected with cansend while it runs; --no-plot (the launcher's results
    and plot took the last 30 s of the session in the emulated guest)."""
    tmp = tmp_path_factory.mktemp("session")
    (tmp / "one.toml").write_text(ONE_RUN)
    dump = tmp / "candump.log"
    watch = open_bus(VCAN, fd=True)
    injected = []
    with Candump(dump):
        launcher = subprocess.Popen(
            [*CLI, "run", "--scenario", str(tmp / "one.toml"), "--duration", str(SESSION_S),
             "--kill-controller-at", "0.5", "--drop", "5", "--duplicate", "5", "--json",
             "--out", str(tmp), "--watchdog", str(LOCKSTEP_WATCHDOG_PERIODS),
             "--start-timeout", str(START_TIMEOUT_S), "--no-plot"],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True, env=no_can_config(tmp))
        note("session: hil run started")
        try:
            os.sched_setaffinity(launcher.pid, {CPU_A})
            pin_children(launcher.pid, (CPU_A, CPU_B), START_TIMEOUT_S)
            wait_for_frame(watch, P.SENSOR_ID, launcher, START_TIMEOUT_S)
            note("session: the first sensor frame")
            for name, signals in (("Sensor", {"Sensor_Seq": 7, "Sensor_Position": 0.25}),
                                  ("Command", {"Command_Seq": 7, "Command_Voltage": 1.0})):
                frame = forged_fd(name, signals)
                cansend(*frame, fd=True)
                injected.append(frame)
        finally:
            close_bus(watch)
            try:
                report, _ = launcher.communicate(timeout=START_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                launcher.terminate()           # it stops its nodes, keeps what ran
                launcher.communicate(timeout=60)
                raise AssertionError(f"hil run did not end within {START_TIMEOUT_S:g} s")
            note("session: hil run ended")
    # read and decoded once here (slow under emulation), for the tests to share
    decoded = list(decoded_frames(dump))
    return {"rc": launcher.returncode, "report": json.loads(report), "dump": dump,
            "frames": [(m.arbitration_id, bytes(m.data)) for m, _ in decoded],
            "decoded": decoded, "injected": injected}


def duplicates(frames, since: int | None = None) -> Counter:
    """Frames the duplicate fault sent twice, by CAN ID: each authenticated frame
    has its own freshness value, so the same ID and bytes twice is a copy.
    ``since``: only copies after the first frame with this ID (its sender was
    listening by then)."""
    if since is not None:
        frames = frames[[frame_id for frame_id, _ in frames].index(since):]
    return Counter(frame_id for (frame_id, _), n in Counter(frames).items() for _ in range(n - 1))


def test_session_picks_vcan0_and_the_watchdog_and_faults_count_as_on_the_hub(session):
    assert session["rc"] in (0, 1)
    report = session["report"]
    assert session["rc"] == (0 if report["inside_funnel"] else 1)
    assert report["transport"] == "socketcan on vcan0" and report["authenticated"]
    bus = report["runs"][0]["bus"]
    assert bus["watchdog_trips"] == 1 and bus["safe_state_periods"] > 0
    assert any("WATCHDOG" in e for e in bus["events"])
    assert bus["lost"]["commands"] > 0, "--drop 5 loses commands the emulator notices"
    assert bus["retries"] > 0
    assert bus["socket_drops"]["emulator"] == 0 and bus["socket_drops"]["recorder"] == 0
    # --duplicate 5: each second copy is a replay, refused for its freshness
    # (test_forged_... counts them exactly, with the forged frames)
    copies = duplicates(session["frames"])
    assert sum(copies.values()) > 0
    assert bus["rejected"]["recorder"]["freshness"] >= sum(copies.values())


def test_forged_fd_frames_injected_with_cansend_are_rejected_and_counted(session):
    """A forged command and a forged sensor frame (without the key's MAC) are
    refused by the node that reads each and by the recorder, and counted once
    each, on top of the copies of the duplicate fault.  What refuses them is
    the MAC, or their freshness when cansend took longer than FORGED_AHEAD_US
    to start and genuine frames newer than theirs came first."""
    bus = session["report"]["runs"][0]["bus"]
    emulator, recorder = bus["rejected"]["emulator"], bus["rejected"]["recorder"]
    copies = duplicates(session["frames"])
    to_emulator = sum(n for i, n in duplicates(session["frames"], since=P.EMU_STATUS_ID)
                      .items() if i in P.EMULATOR_READS)
    to_controller = sum(n for i, n in copies.items() if i in P.CONTROLLER_READS)
    assert emulator["mac"] + emulator["freshness"] == sum(emulator.values()) == 1 + to_emulator
    assert recorder["mac"] + recorder["freshness"] == sum(recorder.values()) == 2 + sum(
        copies.values())
    # The controller (killed, so no counters of its own) reports the forged
    # sensor frame in every heartbeat it sends a while after it.
    frames = [(m.timestamp, f.name, f.signals) for m, f in session["decoded"]]
    forged_at = next(t for (t, _, _), frame in zip(frames, session["frames"])
                     if frame == session["injected"][0])
    later = [(name, s) for t, name, s in frames if t > forged_at + HEARTBEAT_AFTER_S]
    heartbeats = [int(s["CtrlStatus_Rejected"]) for name, s in later if name == "CtrlStatus"]
    assert all(1 <= n <= 1 + to_controller for n in heartbeats)
    assert heartbeats or not any(name == "Command" for name, _ in later), \
        "the controller answered after the forged frame but sent no heartbeat"
    dumped = session["frames"]
    assert all(dumped.count(frame) == 1 for frame in session["injected"])


def test_candump_log_of_the_fd_session_decodes_completely(session, capsys):
    """Every frame candump saw is an FD frame that decodes with the project's
    DBC (the payload; the MAC needs the session key, gone with the run), and
    candump saw exactly the frames the launcher's recorder did."""
    frames = session["decoded"]
    assert all(m.is_fd and len(m.data) == 16 for m, _ in frames)
    assert all(not isinstance(f, str) for _, f in frames)
    assert len(frames) == session["report"]["runs"][0]["bus"]["frames"]
    assert ppaftc_main(["hil", "decode", str(session["dump"])]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert len(printed) == len(frames)
    assert not any("REJECTED" in line for line in printed)
