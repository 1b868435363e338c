"""The HIL protocol: DBC, ID scheme, E2E (CRC-8 0x1D, alive counter), and the
rejection of every kind of malformed frame (hypothesis)."""
import math

import can
import cantools
import pytest
from hypothesis import assume, given, settings, strategies as st

from ppaftc.hil import protocol as P
from ppaftc.hil.e2e import CounterState, CounterStatus, check_counter, crc8, e2e_crc, next_counter
from ppaftc.discrete.simulate import quantise
from profiles import examples

PROTO = P.load_protocol()


def test_crc8_is_sae_j1850():
    # the published check value of CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF)
    assert crc8(b"123456789") ^ 0xFF == 0x4B


def test_data_id_is_part_of_the_crc():
    payload = bytes(range(1, 8))
    assert e2e_crc(P.SENSOR_ID, payload) != e2e_crc(P.COMMAND_ID, payload)


def test_ids_follow_the_odrive_scheme_and_frames_are_classic():
    db = cantools.database.load_file(str(P.default_dbc_path()))
    assert {m.frame_id for m in db.messages} == {
        P.EMU_STATUS_ID, P.SENSOR_ID, P.EMU_CONFIG_ID, P.CTRL_STATUS_ID, P.COMMAND_ID,
        P.CTRL_CONFIG_ID, *P.TELEM_IDS}
    for m in db.messages:
        assert m.length == 8 and not m.is_extended_frame
        assert m.frame_id >> 5 in (P.NODE_EMULATOR, P.NODE_CONTROLLER)
        assert all(s.byte_order == "little_endian" for s in m.signals)
    assert P.frame_id(2, 3) == 0x43


def test_scalings_are_the_firmware_formats_and_cover_the_transient():
    assert PROTO.position.resolution == 2.0 ** -24          # Q7.24, firmware y
    assert PROTO.voltage.resolution == 2.0 ** -12           # Q19.12, firmware v
    # peak |v| of the cases: 3.3e4 V at 1 kHz, 1.4e5 V at 10 kHz (docs/fixed-point.md)
    assert quantise(PROTO.voltage, 1.4e5) == pytest.approx(1.4e5, abs=PROTO.voltage.resolution)
    assert quantise(PROTO.voltage, 1e9) == PROTO.voltage.raw_max * PROTO.voltage.resolution


def test_counter_sequence():
    s = CounterState()
    c = check_counter(s, 3)
    assert c.status is CounterStatus.INITIAL
    assert check_counter(c.state, 3).status is CounterStatus.REPEATED
    ok = check_counter(c.state, 4)
    assert ok.status is CounterStatus.OK and ok.lost == 0
    gap = check_counter(c.state, 6)
    assert gap.accepted and gap.lost == 2
    assert check_counter(c.state, 15).status is CounterStatus.INVALID
    jump = check_counter(c.state, 12)
    assert jump.status is CounterStatus.WRONG_SEQUENCE
    assert check_counter(jump.state, 13).accepted       # resynchronised
    assert next_counter(14) == 0 and check_counter(CounterState(14), 0).accepted


def sensor(seq=5, counter=1, flags=0, y=0.25):
    return P.encode(PROTO, "Sensor", {"Sensor_Seq": seq, "Sensor_Counter": counter,
                                      "Sensor_Flags": flags, "Sensor_Position": y})


def command(seq=5, counter=1, flags=0, v=-12.5):
    return P.encode(PROTO, "Command", {"Command_Seq": seq, "Command_Counter": counter,
                                       "Command_Flags": flags, "Command_Voltage": v})


def test_round_trip_is_exact_on_the_grid():
    y = quantise(PROTO.position, math.pi / 7)
    frame = P.decode(PROTO, sensor(y=y))
    assert frame.signals["Sensor_Position"] == y
    v = quantise(PROTO.voltage, -33432.123456)
    assert P.decode(PROTO, command(v=v)).signals["Command_Voltage"] == v


COUNT_RAD = 2 * math.pi / 4096


@given(st.integers(-(1 << 20), 1 << 20), st.booleans())
def test_an_encoder_count_crosses_the_bus_exactly(count, safe):
    """With an encoder the frame carries the count (Sensor_Kind 1), not its angle on the
    Q7.24 grid: the receiver gets count * q exactly, and the flags are the same bits."""
    y = count * COUNT_RAD                        # what drive.measured_angle returns
    flags = P.SENSOR_SAFE_STATE if safe else 0
    msg = P.encode(PROTO, "Sensor", {"Sensor_Seq": 9, "Sensor_Flags": flags,
                                     **P.sensor_signals(y, COUNT_RAD)})
    frame = P.decode(PROTO, msg)
    assert frame.signals["Sensor_Kind"] == P.SENSOR_COUNT
    assert frame.signals["Sensor_Count"] == count and frame.signals["Sensor_Flags"] == flags
    assert P.sensor_reading(frame, COUNT_RAD) == y
    assert P.sensor_quantiser(PROTO, COUNT_RAD) is None


def test_a_sensor_of_the_other_kind_is_not_read():
    angle = P.decode(PROTO, P.encode(PROTO, "Sensor", P.sensor_signals(0.25, 0.0)))
    count = P.decode(PROTO, P.encode(PROTO, "Sensor", P.sensor_signals(0.25, COUNT_RAD)))
    assert P.sensor_reading(angle, 0.0) == 0.25 and P.sensor_reading(count, 0.0) is None
    assert P.sensor_reading(angle, COUNT_RAD) is None
    assert P.sensor_reading(count, COUNT_RAD) == round(0.25 / COUNT_RAD) * COUNT_RAD
    assert P.sensor_quantiser(PROTO, 0.0) is PROTO.position


# --- hypothesis: valid frames are accepted with their values, malformed ones never -----
def on_grid(q):
    """Any value a frame can carry: a raw integer of the signal's range, scaled."""
    return st.integers(q.raw_min, q.raw_max).map(lambda raw: raw * q.resolution)


frames = st.one_of(
    st.builds(lambda seq, c, f, y: ("Sensor", sensor(seq, c, f, y), y),
              st.integers(0, 65535), st.integers(0, 14), st.integers(0, 7),
              on_grid(PROTO.position)),
    st.builds(lambda seq, c, f, v: ("Command", command(seq, c, f, v), v),
              st.integers(0, 65535), st.integers(0, 14), st.integers(0, 15),
              on_grid(PROTO.voltage)))


# each example takes microseconds: many more than the profile's count
MANY = settings(max_examples=examples(25))


@MANY
@given(frames)
def test_valid_frames_are_accepted_exactly(item):
    name, msg, value = item
    got = P.receive(PROTO, CounterState(), msg, msg.arbitration_id)
    assert isinstance(got.frame, P.Frame) and got.frame.name == name
    key = "Sensor_Position" if name == "Sensor" else "Command_Voltage"
    assert got.frame.signals[key] == value


def _with_crc(frame_id, data):
    data = bytearray(data)
    data[0] = e2e_crc(frame_id, data[1:])
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data)


@MANY
@given(frames, st.data())
def test_every_malformed_frame_is_rejected(item, data):
    _, msg, _ = item
    fid, raw = msg.arbitration_id, bytes(msg.data)
    kind = data.draw(st.sampled_from(["crc", "repeated", "dlc", "id", "range", "counter15",
                                      "extended", "remote"]))
    state = CounterState()
    if kind == "crc":              # one corrupted byte: a burst CRC-8 always detects
        i, mask = data.draw(st.integers(0, 7)), data.draw(st.integers(1, 255))
        bad = bytearray(raw)
        bad[i] ^= mask
        bad_msg, expected = can.Message(arbitration_id=fid, is_extended_id=False, data=bad), "crc"
    elif kind == "repeated":
        state = P.receive(PROTO, state, msg, fid).state
        bad_msg, expected = msg, "counter"
    elif kind == "dlc":
        n = data.draw(st.integers(0, 8).filter(lambda n: n != 8))
        bad_msg, expected = can.Message(arbitration_id=fid, is_extended_id=False,
                                        data=raw[:n]), "dlc"
    elif kind == "id":
        known = {m.frame_id for m in PROTO.db.messages}
        other = data.draw(st.integers(0, 0x7FF).filter(lambda i: i not in known))
        bad_msg, expected = (can.Message(arbitration_id=other, is_extended_id=False, data=raw),
                             "foreign_id")
    elif kind == "range":          # a value beyond the DBC range, with a correct CRC
        assume(fid == P.SENSOR_ID)     # v covers the whole raw range of its signal
        limit = PROTO.position
        beyond = data.draw(st.one_of(st.integers(limit.raw_max + 1, 2**31 - 1),
                                     st.integers(-2**31, limit.raw_min - 1)))
        bad = bytearray(raw)
        bad[4:8] = beyond.to_bytes(4, "little", signed=True)
        bad_msg, expected = _with_crc(fid, bad), "range"
    elif kind == "counter15":
        bad = bytearray(raw)
        bad[1] = (bad[1] & 0xF0) | 0x0F
        bad_msg, expected = _with_crc(fid, bad), "counter"
    elif kind == "extended":
        bad_msg, expected = can.Message(arbitration_id=fid, is_extended_id=True, data=raw), "kind"
    else:
        bad_msg, expected = can.Message(arbitration_id=fid, is_extended_id=False,
                                        is_remote_frame=True, dlc=8), "kind"
    got = P.receive(PROTO, state, bad_msg, fid)
    assert got.frame == expected


def test_a_copied_frame_on_another_id_fails_the_crc():
    msg = sensor()
    moved = can.Message(arbitration_id=P.COMMAND_ID, is_extended_id=False, data=msg.data)
    assert P.decode(PROTO, moved) == "crc"


def test_unwrap_seq():
    assert P.unwrap_seq(3, 65534) == 65539
    assert P.unwrap_seq(65535, 65537) == 65535
    assert P.unwrap_seq(10, 0) == 10
