"""Authenticated frames (SecOC-style): MAC, freshness, keys, and the link's checks."""
import os
import stat

import can
import pytest
from hypothesis import given, strategies as st

from ppaftc.hil import protocol as P
from ppaftc.hil import secoc as S
from ppaftc.discrete.errors import ParameterError

PROTO = P.load_protocol()
KEY = S.SessionKey(bytes(range(16)))
NOW = 1_765_000_000_000_000          # a fixed clock (us) for the pure checks


class Clock:
    def __init__(self, t=NOW):
        self.t = t

    def __call__(self):
        return self.t


def pair(key=KEY, clock=None):
    clock = clock or Clock()
    return S.Authenticator(key, clock), S.Authenticator(key, clock), clock


def secured(auth, frame_id=P.SENSOR_ID, pdu=bytes(range(8))):
    return can.Message(arbitration_id=frame_id, is_extended_id=False, is_fd=True,
                       data=auth.sign(frame_id, pdu))


def test_layout_and_round_trip():
    tx, rx, _ = pair()
    msg = secured(tx)
    assert len(msg.data) == S.SECURED_BYTES == 16 and msg.data[15] == S.LAYOUT_VERSION
    assert bytes(msg.data[:8]) == bytes(range(8))
    assert rx.verify(msg) == bytes(range(8))


def test_replay_is_refused_and_the_next_frame_accepted():
    tx, rx, clock = pair()
    first = secured(tx)
    assert rx.verify(first) == bytes(range(8))
    assert rx.verify(first) == "freshness"               # the same frame again
    second = secured(tx)                                 # same clock tick: FV + 1
    assert rx.verify(second) == bytes(range(8))
    assert rx.verify(first) == "freshness"               # an older one


def test_old_and_future_frames_are_refused():
    tx, rx, clock = pair()
    msg = secured(tx)
    clock.t += S.MAX_AGE_US + 1
    assert rx.verify(msg) == "freshness"                 # e.g. replayed to a fresh receiver
    tx2, rx2, clock2 = pair()
    clock2.t += S.MAX_AHEAD_US + 1                       # the sender's clock is ahead
    ahead = secured(tx2)
    clock2.t -= S.MAX_AHEAD_US + 1
    assert rx2.verify(ahead) == "freshness"


def test_a_configured_window_moves_both_edges():
    """A sender whose clock is 1 s ahead (another host): refused by the default
    window, accepted with AHEAD = 2 s; AGE = 0.5 s refuses a 1 s old frame."""
    window = S.FreshnessWindow.of_seconds(0.5, 2.0)
    clock = Clock()
    tx, rx = S.Authenticator(KEY, clock), S.Authenticator(KEY, clock, window)
    default_rx = S.Authenticator(KEY, clock)
    clock.t += 1_000_000
    ahead = secured(tx)
    clock.t -= 1_000_000
    assert default_rx.verify(ahead) == "freshness"
    assert rx.verify(ahead) == bytes(range(8))
    old = secured(tx)                       # FV now ahead + 1: the sender's clock is monotonic
    clock.t += 1_000_000 + 1_000_000        # the receiver's clock passes it by 1 s
    assert S.Authenticator(KEY, clock, window).verify(old) == "freshness"
    assert S.Authenticator(KEY, clock).verify(old) == bytes(range(8))


@pytest.mark.parametrize("age_s, ahead_s", [(0, 1), (1, 0), (-1, 1), (8.39, 1), (1, 8.39)])
def test_a_window_beyond_what_24_bits_can_rebuild_is_refused(age_s, ahead_s):
    with pytest.raises(ParameterError, match="freshness window"):
        S.FreshnessWindow.of_seconds(age_s, ahead_s)


def test_wrong_key_moved_id_or_classic_frame_fail_the_mac():
    tx, _, clock = pair()
    rx_other = S.Authenticator(S.SessionKey(bytes(16)), clock)
    assert rx_other.verify(secured(tx)) == "mac"
    _, rx, _ = pair(clock=clock)
    msg = secured(tx)
    moved = can.Message(arbitration_id=P.COMMAND_ID, is_extended_id=False, is_fd=True,
                        data=msg.data)
    assert rx.verify(moved) == "mac"
    classic = can.Message(arbitration_id=P.SENSOR_ID, is_extended_id=False, data=msg.data[:8])
    assert rx.verify(classic) == "mac"


@given(st.integers(0, 15), st.integers(1, 255))
def test_any_corrupted_byte_is_refused(index, mask):
    tx, rx, _ = pair()
    msg = secured(tx)
    data = bytearray(msg.data)
    data[index] ^= mask
    bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_fd=True,
                      data=data)
    assert rx.verify(bad) in ("mac", "freshness")


@given(st.integers(-S.MAX_AGE_US, S.MAX_AHEAD_US), st.integers(0, 2**62))
def test_the_full_freshness_is_rebuilt_from_24_bits(offset, now):
    fv = now + offset
    assert S.rebuild_freshness(fv % (1 << S.FV_WIRE_BITS), now) == fv


@given(st.sampled_from(sorted(PROTO.known_ids)), st.binary(min_size=16, max_size=16))
def test_forged_frames_of_every_id_are_refused(frame_id, data):
    """Without the key, an attacker guesses: the MAC (or the freshness) refuses it."""
    link = P.Link(PROTO, S.Authenticator(KEY))
    forged = can.Message(arbitration_id=frame_id, is_extended_id=False, is_fd=True, data=data)
    assert link.decode(forged) in ("mac", "freshness")


def test_link_checks_foreign_ids_first_and_decodes_authentic_frames():
    tx = P.Link(PROTO, S.Authenticator(KEY))
    rx = P.Link(PROTO, S.Authenticator(KEY))
    msg = tx.encode("Sensor", {"Sensor_Seq": 7, "Sensor_Counter": 1, "Sensor_Position": 0.25})
    assert msg.is_fd and len(msg.data) == 16
    frame = rx.decode(msg)
    assert isinstance(frame, P.Frame) and frame.signals["Sensor_Seq"] == 7
    assert rx.decode(can.Message(arbitration_id=0x7F0, is_extended_id=False, is_fd=True,
                                 data=bytes(16))) == "foreign_id"
    plain = P.Link(PROTO)                       # --no-auth: classic frames only
    assert plain.decode(msg) == "kind"
    assert isinstance(plain.decode(plain.encode("Sensor", {"Sensor_Position": 0.1})), P.Frame)


def test_key_file_is_0600_and_checked(tmp_path):
    path = tmp_path / "k"
    S.write_key_file(path, KEY)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert S.read_key_file(path) == KEY
    with pytest.raises(ParameterError, match="exists"):
        S.write_key_file(path, KEY)
    os.chmod(path, 0o644)
    with pytest.raises(ParameterError, match="readable by others"):
        S.read_key_file(path)
    S.write_key_file(path, KEY, overwrite=True)          # and the mode is 0600 again
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    path.write_text("not hex\n")
    with pytest.raises(ParameterError, match="does not hold 16 bytes"):
        S.read_key_file(path)
    assert repr(KEY) == "SessionKey()"          # never the bytes
