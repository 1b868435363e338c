"""A third client on the bus (python-can's in-process ``virtual`` bus): forged,
replayed and out-of-range frames change nothing; a configuration mismatch
stops both nodes; the delay fault never blocks the sender."""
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
from ppaftc.hil.secoc import Authenticator, SessionKey
from ppaftc.discrete.arithmetic import FLOAT
from ppaftc.discrete.scenario import load_case
from ppaftc.discrete.simulate import simulate

PROTO = P.load_protocol()
FS = 1000.0
SPEC = load_case(1).runs[0]
DURATION = 0.6


@pytest.fixture
def channel(request):
    return f"attack-{request.node.name}-{time.monotonic_ns()}"


def reference(duration=DURATION):
    return simulate(SPEC.controller(FS), SPEC.plant, SPEC.reference, SPEC.x0, duration,
                    sensor_quantiser=PROTO.position, command_quantiser=PROTO.voltage)


def session(channel, key=None, attacker=None, emu_wrap=lambda b: b, emu_hash=0, ctrl_hash=0):
    """One lockstep run of case 1 with the nodes as threads; ``attacker(bus, stop)``
    runs on a third client meanwhile.  Returns (emulator result, controller counts)."""
    link = (lambda: P.Link(PROTO, Authenticator(key))) if key else (lambda: P.Link(PROTO))
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    out, stop = {}, threading.Event()

    def controller():
        try:
            out["counts"] = run_controller(ControllerNodeConfig(config_hash=ctrl_hash),
                                           SPEC.controller(FS), SPEC.reference, FLOAT,
                                           buses[1], link())
        except P.ConfigMismatch as exc:
            out["ctrl_error"] = exc
    threads = [threading.Thread(target=controller, daemon=True)]
    if attacker:
        threads.append(threading.Thread(target=attacker, args=(buses[2], stop), daemon=True))
    for t in threads:
        t.start()
    try:
        result = run_emulator(EmulatorConfig(fs_hz=FS, duration_s=DURATION, config_hash=emu_hash,
                                             start_timeout_s=5.0),
                              SPEC, emu_wrap(buses[0]), link())
    finally:
        stop.set()
        for t in threads:
            t.join(5.0)
        for b in buses:
            b.shutdown()
    return result, out


def assert_unaffected(result):
    ref = reference()
    assert np.array_equal(result.y, ref.y) and np.array_equal(result.v, ref.v)
    assert result.counts.watchdog_trips == 0


def forger(bus, stop):
    """Frames of every ID of the DBC, random trailers: what a client without the key can send."""
    rng = np.random.default_rng(1)
    ids = sorted(PROTO.known_ids)
    sent = 0
    while not stop.is_set():
        frame_id = ids[sent % len(ids)]
        bus.send(can.Message(arbitration_id=frame_id, is_extended_id=False, is_fd=True,
                             data=rng.integers(0, 256, 16, dtype=np.uint8).tobytes()))
        sent += 1
        if sent % 50 == 0:
            time.sleep(0.001)


def test_forged_frames_of_every_id_are_refused_and_change_nothing(channel):
    key = SessionKey.fresh()
    result, out = session(channel, key, attacker=forger)
    assert_unaffected(result)
    emu, ctrl = result.counts.rejected, out["counts"].rejected
    assert emu["mac"] + emu["freshness"] > 100 and ctrl["mac"] + ctrl["freshness"] > 100
    assert all(emu[k] == 0 and ctrl[k] == 0 for k in ("crc", "counter", "range", "dlc"))


def test_replayed_frames_are_refused_and_change_nothing(channel):
    """An eavesdropper sends every frame it hears again, at once and after a while."""
    def replayer(bus, stop):
        heard = []
        while not stop.is_set():
            msg = bus.recv(0.01)
            if msg is not None:
                heard.append(msg)
                bus.send(msg)                        # at once
                if len(heard) > 200:
                    bus.send(heard[-200])            # and an older one
    key = SessionKey.fresh()
    result, out = session(channel, key, attacker=replayer)
    assert_unaffected(result)
    assert result.counts.rejected["freshness"] > 100
    assert out["counts"].rejected["freshness"] > 100
    assert result.counts.rejected["mac"] == 0


def test_frames_of_another_session_fail_the_mac(channel):
    """A recording of an earlier run (another session key) replayed onto this one."""
    old = P.Link(PROTO, Authenticator(SessionKey.fresh()))
    recorded = [old.encode("Command", {"Command_Seq": k, "Command_Counter": k % 15,
                                       "Command_Voltage": 200.0}) for k in range(600)]
    recorded += [old.encode("EmuStatus", {"EmuStatus_State": P.EMU_DONE, "EmuStatus_Step": 1})]

    def player(bus, stop):
        for msg in recorded * 3:
            if stop.is_set():
                return
            bus.send(msg)
            time.sleep(0.0005)
    result, out = session(channel, SessionKey.fresh(), attacker=player)
    assert_unaffected(result)
    assert result.counts.rejected["mac"] > 0 or out["counts"].rejected["mac"] > 0


class InjectOnce:
    """The emulator's bus, plus one extra frame (made from a real sensor frame)
    after sensor frame ``at``."""

    def __init__(self, bus, at, make):
        self.bus, self.at, self.make, self.done = bus, at, make, False

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)
        if (not self.done and msg.arbitration_id == P.SENSOR_ID
                and int.from_bytes(msg.data[2:4], "little") == self.at):
            self.done = True
            self.bus.send(self.make(msg))

    def recv(self, timeout=None):
        return self.bus.recv(timeout)


def forged_sensor_far_ahead(msg):
    """Without authentication an attacker can compute the CRC and guess the counter."""
    raw = bytearray(msg.data)
    seq = (int.from_bytes(raw[2:4], "little") + 30000) % P.SEQ_MODULO
    raw[1] = (raw[1] & 0xF0) | ((raw[1] + 1) & 0x0F) % 15
    raw[2:4] = seq.to_bytes(2, "little")
    raw[0] = e2e_crc(P.SENSOR_ID, raw[1:])
    return can.Message(arbitration_id=P.SENSOR_ID, is_extended_id=False, data=raw)


def forged_done(msg):
    return P.encode(PROTO, "EmuStatus", {"EmuStatus_State": P.EMU_DONE, "EmuStatus_Step": 300})


@pytest.mark.parametrize("make", [forged_sensor_far_ahead, forged_done])
def test_one_forged_frame_without_authentication_changes_nothing(channel, make):
    """Even with --no-auth: a sequence jump is bounded, and one Done does not end the run."""
    result, out = session(channel, emu_wrap=lambda b: InjectOnce(b, 300, make))
    assert_unaffected(result)
    counts = out["counts"]
    if make is forged_sensor_far_ahead:
        assert counts.rejected["sequence"] + counts.rejected["counter"] >= 1
    assert counts.steps >= len(result.t)


def test_a_configuration_mismatch_stops_both_nodes(channel):
    with pytest.raises(P.ConfigMismatch, match="configuration hash"):
        session(channel, SessionKey.fresh(), emu_hash=1, ctrl_hash=2)


def test_delay_fault_does_not_block_the_sender_and_keeps_order(channel):
    """A sender that slept the delay would find its frames on the bus already."""
    tx = FaultyBus(can.Bus(interface="virtual", channel=channel), BusFaults(delay_s=0.9))
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        for i in range(20):
            tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=[i]))
        early = rx.recv(0.0)
        got = [rx.recv(3.0) for _ in range(20)]
    finally:
        tx.shutdown()
        rx.shutdown()
    assert early is None
    assert [m.data[0] for m in got] == list(range(20))
    assert isinstance(tx, can.BusABC)
