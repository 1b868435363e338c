"""``hil decode --key-file``: the MAC of every recorded frame checked offline
(secoc.RecordingVerifier), counts by verdict; without the key, said to be unchecked."""
from __future__ import annotations

import time

import can
import pytest

from ppaftc.hil import protocol as P
from ppaftc.hil import secoc as S
from ppaftc.discrete.cli import main

KEY = S.SessionKey(bytes(range(16)))
OTHER = S.SessionKey(bytes(range(1, 17)))
PROTO = P.load_protocol()


def _signed(auth, name, values, at_s):
    msg = P.Link(PROTO, auth).encode(name, values)
    msg.timestamp = at_s
    return msg


def _session(at_s: float) -> list[can.Message]:
    """Frames as a recorder sees them: a sensor and command exchange, stamped
    with the time they were sent."""
    emu = S.Authenticator(KEY, clock=lambda: round(at_s * 1e6))
    ctrl = S.Authenticator(KEY, clock=lambda: round(at_s * 1e6))
    frames = []
    for k in range(6):
        frames.append(_signed(emu, "Sensor", {"Sensor_Seq": k, "Sensor_Counter": k,
                                              "Sensor_Position": 0.01 * k}, at_s + 2e-3 * k))
        frames.append(_signed(ctrl, "Command", {"Command_Seq": k, "Command_Counter": k,
                                                "Command_Voltage": 1.5 * k}, at_s + 2e-3 * k + 5e-4))
    return frames


def _tampered(msg: can.Message, index: int) -> can.Message:
    data = bytearray(msg.data)
    data[index] ^= 0x01
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_fd=True,
                       data=data, timestamp=msg.timestamp)


def test_each_verdict():
    now = time.time()
    frames = _session(now)
    v = S.RecordingVerifier(KEY)
    assert [v.check(m) for m in frames] == ["ok"] * len(frames)
    replay = can.Message(arbitration_id=frames[0].arbitration_id, is_extended_id=False,
                         is_fd=True, data=frames[0].data, timestamp=now + 1.0)
    assert v.check(replay) == "stale"                     # MAC right, not newer on its ID
    late = S.RecordingVerifier(KEY)
    moved = can.Message(arbitration_id=frames[0].arbitration_id, is_extended_id=False,
                        is_fd=True, data=frames[0].data, timestamp=now - 1.0)
    assert late.check(moved) == "stale"                   # 1 s ahead of the receiver's clock
    for index in (0, 5, 8, 12, 15):                       # payload, freshness, MAC, version
        assert S.RecordingVerifier(KEY).check(_tampered(frames[2], index)) == "bad_mac", index
    assert S.RecordingVerifier(OTHER).check(frames[0]) == "bad_mac"
    classic = P.encode(PROTO, "Sensor", {"Sensor_Seq": 1})
    classic.timestamp = now
    assert S.RecordingVerifier(KEY).check(classic) == "not_authenticated"


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "session.key"
    S.write_key_file(path, KEY)
    return path


def _write_log(path, frames):
    with can.Logger(str(path)) as writer:
        for msg in frames:
            writer.on_message_received(msg)


def _decode(capsys, *argv):
    code = main(["hil", "decode", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out.splitlines(), err


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_decode_with_the_key_reports_a_tampered_byte_and_a_replay(tmp_path, key_file, capsys,
                                                                  suffix):
    now = time.time()
    frames = _session(now)
    frames[3] = _tampered(frames[3], 6)                   # one byte of a command's payload
    replay = can.Message(arbitration_id=frames[0].arbitration_id, is_extended_id=False,
                         is_fd=True, data=frames[0].data, timestamp=frames[-1].timestamp + 0.01)
    classic = P.encode(PROTO, "Sensor", {"Sensor_Seq": 9})
    classic.timestamp = replay.timestamp + 0.01
    log = tmp_path / f"session{suffix}"
    _write_log(log, [*frames, replay, classic])

    code, lines, err = _decode(capsys, log, "--key-file", key_file)
    assert code == 0
    assert len(lines) == 14
    assert "MAC-BAD" in lines[3] and "MAC-STALE" in lines[12] and "NO-MAC" in lines[13]
    assert sum("MAC-ok" in line for line in lines) == 11
    assert "ok 11, bad MAC 1, stale (replayed) 1, not authenticated 1" in err

    code, lines, err = _decode(capsys, log, "--key-file", key_file, "--unverified", "drop")
    assert code == 0 and len(lines) == 11 and all("MAC-ok" in line for line in lines)
    assert "3 not printed" in err

    code, lines, err = _decode(capsys, log)               # no key: said, and every line marked
    assert code == 0 and len(lines) == 14
    assert "MACs NOT checked" in err and "13 authenticated shown as MAC-unchecked" in err
    assert sum("MAC-unchecked" in line for line in lines) == 13


def test_a_log_of_the_wrong_session_fails_every_mac(tmp_path, capsys):
    other = tmp_path / "other.key"
    S.write_key_file(other, OTHER)
    log = tmp_path / "s.asc"
    _write_log(log, _session(time.time()))
    code, lines, err = _decode(capsys, log, "--key-file", other)
    assert code == 0 and "ok 0, bad MAC 12," in err


def test_a_log_without_absolute_time_cannot_be_checked(tmp_path, key_file, capsys):
    frames = _session(time.time())
    for i, msg in enumerate(frames):
        msg.timestamp = 0.001 * i                          # relative times
    log = tmp_path / "relative.log"
    _write_log(log, frames)
    code = main(["hil", "decode", str(log), "--key-file", str(key_file)])
    err = capsys.readouterr().err
    assert code == 2 and "relative timestamps" in err and len(err.strip().splitlines()) == 1


def test_a_log_of_encoder_counts_is_read_in_counts_or_in_rad(tmp_path):
    """The series of a log whose sensor frames carry counts: counts, or rad with one
    count given (hil plot --encoder-cpr)."""
    from ppaftc.hil.logtools import log_series
    q = 2 * 3.141592653589793 / 4096
    link = P.Link(PROTO)
    frames = []
    for k, count in enumerate((-3, 0, 5, 70000)):
        msg = link.encode("Sensor", {"Sensor_Seq": k, "Sensor_Counter": k,
                                     **P.sensor_signals(count * q, q)})
        msg.timestamp = 1.0 + 1e-3 * k
        frames.append(msg)
    log = tmp_path / "counts.asc"
    _write_log(log, frames)
    counts, angles = log_series(log)["y"], log_series(log, count_rad=q)["y"]
    assert counts.unit == "counts" and counts.values.tolist() == [-3, 0, 5, 70000]
    assert angles.unit == "rad" and angles.values.tolist() == [c * q for c in (-3, 0, 5, 70000)]
    assert counts.k.tolist() == [0, 1, 2, 3]


def test_a_log_that_starts_mid_run_keeps_its_step_numbers(tmp_path):
    """A recording joined mid-run starts anywhere in the 16-bit sequence: its steps
    are the frames' own, and they unwrap across 2^16."""
    from ppaftc.hil.logtools import log_series
    link = P.Link(PROTO)
    first = 40000
    frames = []
    for i in range(30000):                  # 40000 .. 69999: wraps at 65536
        if i % 1000:                        # every thousandth step, enough to read
            continue
        msg = link.encode("Command", {"Command_Seq": (first + i) % 65536,
                                      "Command_Counter": i // 1000 % 16,
                                      "Command_Voltage": 1.0})
        msg.timestamp = 1.0 + 1e-3 * i
        frames.append(msg)
    log = tmp_path / "joined.asc"
    _write_log(log, frames)
    assert log_series(log)["v"].k.tolist() == list(range(first, first + 30000, 1000))
