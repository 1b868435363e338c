"""The emulator and the controller node in one process over python-can's
``virtual`` bus (reliable): lockstep exactness, faults, watchdog, counters."""
import threading
import time

import can
import numpy as np
import pytest

from ppaftc.hil import protocol as P
from ppaftc.hil.controller_node import ControllerNodeConfig, run_controller
from ppaftc.hil.e2e import e2e_crc
from ppaftc.hil.emulator import EmulatorConfig, run_emulator
from ppaftc.hil.faults import BusFaults, FaultyBus
from ppaftc.discrete.arithmetic import FLOAT
from ppaftc.discrete.scenario import load_case
from ppaftc.discrete.simulate import simulate

pytestmark = pytest.mark.hil

PROTO = P.load_protocol()
FS = 1000.0


@pytest.fixture
def buses(request):
    channel = f"hil-test-{request.node.name}-{time.monotonic_ns()}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    yield emu_bus, ctrl_bus
    emu_bus.shutdown()
    ctrl_bus.shutdown()


def run_pair(emu_bus, ctrl_bus, spec, cfg, ctrl_wrap=lambda b: b, emu_wrap=lambda b: b):
    ctrl = spec.controller(FS)
    out = {}
    node = threading.Thread(target=lambda: out.update(counts=run_controller(
        ControllerNodeConfig(), ctrl, spec.reference, FLOAT, ctrl_wrap(ctrl_bus), PROTO)),
        daemon=True)
    node.start()
    result = run_emulator(cfg, spec, emu_wrap(emu_bus), PROTO)
    node.join(5.0)
    assert not node.is_alive(), "the controller node did not end with the run"
    return result, out["counts"]


def reference_trace(spec, duration):
    return simulate(spec.controller(FS), spec.plant, spec.reference, spec.x0, duration,
                    sensor_noise_std=spec.sensor_noise_std, sensor_quantiser=PROTO.position,
                    command_quantiser=PROTO.voltage)


def test_simulate_without_quantisers_is_unchanged():
    spec = load_case(1).runs[0]
    a = simulate(spec.controller(FS), spec.plant, spec.reference, spec.x0, 0.5)
    b = simulate(spec.controller(FS), spec.plant, spec.reference, spec.x0, 0.5,
                 sensor_quantiser=None, command_quantiser=None)
    assert np.array_equal(a.y, b.y) and np.array_equal(a.v, b.v)
    q = reference_trace(spec, 0.5)
    assert not np.array_equal(a.v, q.v)          # the quantisers do act
    assert np.max(np.abs(a.y - q.y)) < 1e-4


def test_lockstep_matches_simulate_bit_exactly(buses):
    spec = load_case(1).runs[1]
    result, counts = run_pair(*buses, spec, EmulatorConfig(fs_hz=FS, duration_s=2.0))
    trace = reference_trace(spec, 2.0)
    assert np.array_equal(result.y, trace.y)
    assert np.array_equal(result.v, trace.v)
    assert counts.steps == len(trace.t) and counts.lost == 0
    assert sum(result.counts.rejected.values()) == 0


def test_lockstep_with_lost_and_duplicated_frames_stays_exact(buses):
    """Lockstep retries a sensor frame that got no answer: loss costs time only."""
    spec = load_case(1).runs[0]
    faults = BusFaults(drop=0.05, duplicate=0.05, seed=3)
    result, counts = run_pair(*buses, spec, EmulatorConfig(fs_hz=FS, duration_s=1.0, retry_s=0.002),
                              ctrl_wrap=lambda b: FaultyBus(b, faults, 2),
                              emu_wrap=lambda b: FaultyBus(b, faults, 1))
    trace = reference_trace(spec, 1.0)
    assert np.array_equal(result.y, trace.y)
    assert result.counts.retries > 0 and counts.repeats > 0
    assert result.counts.rejected["counter"] > 0          # the duplicated commands
    assert result.counts.watchdog_trips == 0


class SlowReader:
    """A controller's bus on which every frame read costs ``cost_s``: a node
    that takes longer per frame than the emulator's retry interval (as in an
    emulated guest on a loaded host)."""

    def __init__(self, bus, cost_s: float):
        self.bus, self.cost_s = bus, cost_s

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is not None:
            time.sleep(self.cost_s)
        return msg


def test_lockstep_retries_back_off_for_a_controller_slower_than_the_retry_interval(buses):
    """A controller that reads a frame in 1.5 retry intervals.  At a fixed
    retry interval every period would leave it more copies of the sensor frame
    to read than the period before (the run slows down geometrically, as the
    session in the emulated guest did after its first sensor frame); with the
    back-off each period gets a few retries, and the run is exact."""
    spec = load_case(1).runs[0]
    duration = 0.01
    cfg = EmulatorConfig(fs_hz=FS, duration_s=duration, retry_s=0.002)
    result, counts = run_pair(*buses, spec, cfg, ctrl_wrap=lambda b: SlowReader(b, 0.003))
    trace = reference_trace(spec, duration)
    assert len(result.y) == len(trace.y) == 11
    assert np.array_equal(result.y, trace.y) and np.array_equal(result.v, trace.v)
    assert result.counts.watchdog_trips == 0 and counts.lost == 0
    assert result.counts.retries > 0            # the slow reader does make it retry
    # a period of ~2 frame reads (6 ms) gets 1-2 retries (at 2 and 6 ms); a
    # fixed 2 ms interval gave each period 1.5 times the copies of the one before
    assert result.counts.retries <= 3 * len(result.y)
    assert counts.skipped + counts.repeats == result.counts.retries


class LoseConfigUntilSensor:
    """The emulator's bus, losing every EmuConfig frame up to and with the one
    sent just before the first sensor frame (a controller that started
    listening late, then the drop fault).  The first sensor frame sent more
    than ``max_copies`` times raises a bus error: the emulator then ends the
    run instead of waiting for ever."""

    def __init__(self, bus, max_copies: int):
        self.bus, self.max_copies = bus, max_copies
        self.first_sensor_sent, self.configs_lost = 0, 0

    def send(self, msg, timeout=None):
        if msg.arbitration_id == P.EMU_CONFIG_ID and self.first_sensor_sent == 0:
            self.configs_lost += 1
            return
        if (msg.arbitration_id == P.SENSOR_ID
                and P.decode(PROTO, msg).signals["Sensor_Seq"] == 0):
            self.first_sensor_sent += 1
            if self.first_sensor_sent > self.max_copies:
                raise can.CanError("the first sensor frame was never answered")
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)


def test_a_controller_that_missed_the_configuration_hash_gets_it_while_the_emulator_waits(buses):
    """The controller answers no sensor frame before it has seen the
    emulator's configuration hash.  When every EmuConfig frame up to the first
    sensor frame is lost, the emulator sends it again while it waits in
    lockstep (its heartbeat, every 100 ms of wall time); before, the next one
    was due only at period 100, which the run never reached: the controller's
    heartbeats held off the watchdog, and the run waited for ever (seen in the
    emulated guest: a `hil run` with --drop 5 stalled after its first sensor frame)."""
    spec = load_case(1).runs[0]
    emu_bus = LoseConfigUntilSensor(buses[0], max_copies=50)
    result, counts = run_pair(buses[0], buses[1], spec,
                              EmulatorConfig(fs_hz=FS, duration_s=0.05),
                              emu_wrap=lambda b: emu_bus)
    assert emu_bus.configs_lost >= 1 and counts.before_config >= 1
    assert not result.interrupted, result.events
    trace = reference_trace(spec, 0.05)
    assert np.array_equal(result.y, trace.y) and np.array_equal(result.v, trace.v)
    assert result.counts.watchdog_trips == 0


class InjectBadFrames:
    """Sends, after every 50th frame of its owner, one malformed frame (cycling kinds)."""

    KINDS = ("crc", "dlc", "id", "range", "repeated", "counter15")

    def __init__(self, bus):
        self.bus, self.sent, self.last_command = bus, 0, None
        self.injected = dict.fromkeys(self.KINDS, 0)

    def _bad(self, kind, msg):
        raw = bytearray(msg.data)
        if kind == "crc":
            raw[5] ^= 0x5A
        elif kind == "dlc":
            raw = raw[:6]
        elif kind == "id":
            return can.Message(arbitration_id=0x7F0, is_extended_id=False, data=raw)
        elif kind == "range":      # v covers its whole raw range: a status state beyond its own
            return can.Message(arbitration_id=P.CTRL_STATUS_ID, is_extended_id=False,
                               data=bytes([9]) + bytes(7))
        elif kind == "counter15":
            raw[1] |= 0x0F
            raw[0] = e2e_crc(msg.arbitration_id, raw[1:])
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=raw)

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)
        if msg.arbitration_id != P.COMMAND_ID:
            return
        self.sent += 1
        if self.sent % 50 == 0:
            kind = self.KINDS[(self.sent // 50) % len(self.KINDS)]
            self.bus.send(self._bad(kind, msg), timeout)
            self.injected[kind] += 1

    def recv(self, timeout=None):
        return self.bus.recv(timeout)


def test_bad_frames_are_rejected_counted_and_change_nothing(buses):
    spec = load_case(1).runs[0]
    injector = {}

    def wrap(bus):
        injector["i"] = InjectBadFrames(bus)
        return injector["i"]
    result, _ = run_pair(*buses, spec, EmulatorConfig(fs_hz=FS, duration_s=1.5), ctrl_wrap=wrap)
    injected = injector["i"].injected
    assert sum(injected.values()) >= 25
    rejected = result.counts.rejected
    assert rejected["crc"] == injected["crc"]
    assert rejected["dlc"] == injected["dlc"]
    assert rejected["foreign_id"] == injected["id"]
    assert rejected["range"] == injected["range"]
    assert rejected["counter"] == injected["repeated"] + injected["counter15"]
    trace = reference_trace(spec, 1.5)
    assert np.array_equal(result.y, trace.y) and np.array_equal(result.v, trace.v)


class GoesSilent:
    """A controller bus that sends nothing from the command of period ``n`` on
    (a dead controller)."""

    def __init__(self, bus, n):
        self.bus, self.n, self.silent = bus, n, False

    def send(self, msg, timeout=None):
        if msg.arbitration_id == P.COMMAND_ID:
            self.silent = self.silent or int.from_bytes(msg.data[2:4], "little") >= self.n
        if not self.silent:
            self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_watchdog_drives_zero_when_the_controller_stops(buses, mode):
    spec = load_case(1).runs[0]
    cfg = EmulatorConfig(mode=mode, fs_hz=FS, duration_s=0.8, watchdog_periods=20)
    emu_bus, ctrl_bus = buses
    ctrl = spec.controller(FS)
    node_cfg = ControllerNodeConfig(idle_timeout_s=0.5)
    node = threading.Thread(target=lambda: run_controller(
        node_cfg, ctrl, spec.reference, FLOAT, GoesSilent(ctrl_bus, 300), PROTO), daemon=True)
    node.start()
    result = run_emulator(cfg, spec, emu_bus, PROTO)
    node.join(5.0)
    assert not node.is_alive()
    commanded = np.flatnonzero(result.command_flags >= 0)
    last = int(commanded[-1]) if commanded.size else -1
    # commands for periods 0-299 were sent; in real time a late one is a deadline miss (on
    # a loaded machine the controller thread can miss them all), none applies after 299
    assert last == 299 if mode == "lockstep" else last <= 299
    # the safe state that lasts to the end: from the first period after the last command
    unsafe = np.flatnonzero(~result.safe)
    first_zero = int(unsafe[-1]) + 1 if unsafe.size else 0
    assert first_zero > last
    assert np.all(result.safe[first_zero:]) and np.all(result.v[first_zero:] == 0.0)
    if mode == "lockstep":
        assert result.counts.watchdog_trips == 1
        assert first_zero == last + 1
    else:   # N periods without a valid command, counted from the last one; on a loaded
        # machine a controller thread late by N periods trips it earlier too
        assert result.counts.watchdog_trips >= 1
        assert first_zero - last <= cfg.watchdog_periods
    assert any("WATCHDOG" in e for e in result.events)


def test_controller_reports_lost_stale_and_repeated_sensor_frames(buses):
    emu_bus, ctrl_bus = buses
    spec = load_case(1).runs[0]
    out = {}
    node = threading.Thread(target=lambda: out.update(c=run_controller(
        ControllerNodeConfig(), spec.controller(FS), spec.reference, FLOAT, ctrl_bus, PROTO)))
    node.start()
    emu_bus.send(P.encode(PROTO, "EmuConfig", P.config_signals("EmuConfig", 0)))
    counter = 0
    answers = []
    for seq in (0, 1, 4, 2, 4, 5):           # 2 and 3 lost, then 2 late, then 4 again
        emu_bus.send(P.encode(PROTO, "Sensor", {"Sensor_Seq": seq, "Sensor_Counter": counter,
                                                "Sensor_Position": 0.4}))
        counter += 1
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            msg = emu_bus.recv(0.5)
            frame = None if msg is None else P.decode(PROTO, msg)
            if isinstance(frame, P.Frame) and frame.name == "Command":
                answers.append((int(frame.signals["Command_Seq"]),
                                int(frame.signals["Command_Flags"])))
                break
            if seq == 2 and msg is None:
                break                         # a stale frame gets no answer
    for _ in range(2):                        # the node ends on the second Done
        emu_bus.send(P.encode(PROTO, "EmuStatus", {"EmuStatus_State": P.EMU_DONE,
                                                   "EmuStatus_Step": 5}))
    node.join(5.0)
    c = out["c"]
    assert [a[0] for a in answers] == [0, 1, 4, 4, 5]
    assert answers[0][1] & P.COMMAND_RESTARTED and answers[2][1] & P.COMMAND_SENSOR_LOST
    assert (c.lost, c.stale, c.repeats, c.steps) == (2, 1, 1, 4)


def test_controller_refuses_a_sensor_frame_of_the_other_kind(buses):
    """A node with an encoder steps on count frames only: an angle frame (a node
    configured for an exact sensor) is refused as out of range, never read as counts."""
    emu_bus, ctrl_bus = buses
    spec = load_case(1).runs[0].with_drive({"encoder_cpr": 4096})
    ctrl, q = spec.controller(FS), spec.drive.count_rad
    out = {}
    node = threading.Thread(target=lambda: out.update(c=run_controller(
        ControllerNodeConfig(), ctrl, spec.reference, FLOAT, ctrl_bus, PROTO)))
    node.start()
    emu_bus.send(P.encode(PROTO, "EmuConfig", P.config_signals("EmuConfig", 0)))
    answers = []
    for seq, reading in enumerate((P.sensor_signals(0.4, 0.0), P.sensor_signals(0.4, q))):
        emu_bus.send(P.encode(PROTO, "Sensor", {"Sensor_Seq": seq, "Sensor_Counter": seq,
                                                **reading}))
        deadline = time.monotonic() + 1.0      # the refused frame gets no answer
        while time.monotonic() < deadline:
            frame = P.decode(PROTO, emu_bus.recv(0.1) or can.Message(is_error_frame=True))
            if isinstance(frame, P.Frame) and frame.name == "Command":
                answers.append(int(frame.signals["Command_Seq"]))
                break
    for _ in range(2):
        emu_bus.send(P.encode(PROTO, "EmuStatus", {"EmuStatus_State": P.EMU_DONE,
                                                   "EmuStatus_Step": 1}))
    node.join(5.0)
    c = out["c"]
    assert answers == [1] and c.steps == 1 and c.rejected["range"] == 1


def test_fixed_point_controller_over_the_bus_matches_its_simulation(buses):
    """With the integer firmware model as the controller, lockstep is bit-exact too."""
    pytest.importorskip("ppaftc.firmware", reason="the fixed-point firmware model is not installed")
    from ppaftc.discrete.arithmetic import get_arithmetic
    fixed = get_arithmetic("fixed")
    spec = load_case(1).runs[0]
    ctrl = spec.controller(FS)
    emu_bus, ctrl_bus = buses
    node = threading.Thread(target=lambda: run_controller(
        ControllerNodeConfig(), ctrl, spec.reference, fixed, ctrl_bus, PROTO), daemon=True)
    node.start()
    result = run_emulator(EmulatorConfig(fs_hz=FS, duration_s=1.0), spec, emu_bus, PROTO)
    node.join(5.0)
    trace = simulate(ctrl, spec.plant, spec.reference, spec.x0, 1.0, arithmetic=fixed,
                     sensor_quantiser=PROTO.position, command_quantiser=PROTO.voltage)
    assert np.array_equal(result.y, trace.y) and np.array_equal(result.v, trace.v)
