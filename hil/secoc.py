"""SecOC-style authentication of a frame: a truncated AES-128-CMAC over the
CAN ID, the payload and a freshness value (docs/protocol.md, "Authenticated
frames").

Secured frame (CAN FD, 16 bytes): bytes 0-7 the payload of the DBC, bytes
8-10 the 24 low bits of the freshness value, bytes 11-14 the first 32 bits of
the CMAC, byte 15 the layout version.  The full freshness value is a 64-bit
count of microseconds since the Unix epoch, strictly increasing per sender
(``max(last + 1, now)``): it survives restarts and runs without a stored
counter, and the receiver rebuilds it from the 24 bits on the wire and its own
clock (the value nearest to "now").

Keys: 16 random bytes; ``write_key_file`` and ``read_key_file`` keep them in a
file of mode 0600, never on a command line.
"""
from __future__ import annotations

import os
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from ppaftc.discrete.errors import InputFileError, ParameterError
from ppaftc.discrete.validation import read_regular_file

KEY_BYTES = 16
PDU_BYTES = 8                 # the DBC payload
SECURED_BYTES = 16            # a valid CAN FD length (classic 8 + the trailer, rounded up)
FV_WIRE_BITS = 24
MAC_BYTES = 4
LAYOUT_VERSION = 1
# Acceptance window of the rebuilt freshness against the receiver's clock: a
# frame older than MAX_AGE (a replay, or a frame stuck that long, or a sender
# whose clock is behind) or further ahead than MAX_AHEAD (a sender whose clock
# is ahead) is refused.  The receiver rebuilds the freshness as the value
# nearest its clock, within +-2^23 us = 8.39 s, so each side of the window
# must stay inside that (``FreshnessWindow``; docs/protocol.md, "Clocks").
MAX_AGE_US = 8_000_000
MAX_AHEAD_US = 300_000
_FV_MOD = 1 << FV_WIRE_BITS
WINDOW_LIMIT_US = _FV_MOD // 2 - 1


@dataclass(frozen=True)
class FreshnessWindow:
    """How old (``max_age_us``) and how far ahead of the receiver's clock
    (``max_ahead_us``) a frame's freshness may be."""

    max_age_us: int = MAX_AGE_US
    max_ahead_us: int = MAX_AHEAD_US

    def __post_init__(self) -> None:
        for name, value in (("age", self.max_age_us), ("ahead", self.max_ahead_us)):
            if not 0 < value <= WINDOW_LIMIT_US:
                raise ParameterError(
                    f"the freshness window's {name} must be above 0 and at most "
                    f"{WINDOW_LIMIT_US / 1e6:.3f} s (half the 24-bit wire freshness), got "
                    f"{value / 1e6:g} s")

    @classmethod
    def of_seconds(cls, age_s: float, ahead_s: float) -> "FreshnessWindow":
        return cls(round(age_s * 1e6), round(ahead_s * 1e6))

    def contains(self, fv: int, now: int) -> bool:
        return now - self.max_age_us <= fv <= now + self.max_ahead_us

    def describe(self) -> str:
        return f"[now - {self.max_age_us / 1e6:g} s, now + {self.max_ahead_us / 1e6:g} s]"


def now_us() -> int:
    return time.time_ns() // 1000


@dataclass(frozen=True)
class SessionKey:
    """An AES-128 key; its repr never shows the bytes."""

    secret: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if len(self.secret) != KEY_BYTES:
            raise ParameterError(f"a key has {KEY_BYTES} bytes, got {len(self.secret)}")

    @classmethod
    def fresh(cls) -> "SessionKey":
        return cls(os.urandom(KEY_BYTES))


def write_key_file(path: Path, key: SessionKey, overwrite: bool = False) -> None:
    """The key as hex text in a file created with mode 0600 (never wider)."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise ParameterError(f"{path} exists; pass --force to replace it") from None
    except OSError as exc:
        raise ParameterError(f"cannot write the key file {path}: {exc.strerror}") from None
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)      # O_TRUNC keeps an existing file's mode
        f.write(key.secret.hex() + "\n")


def read_key_file(path: Path) -> SessionKey:
    """A key written by ``write_key_file``; refused if others may read it."""
    try:    # a small regular file only (never a FIFO or a device)
        data = read_regular_file(path, "key file", max_bytes=4 * KEY_BYTES)
    except InputFileError as exc:
        raise ParameterError(str(exc)) from None
    mode = os.stat(path).st_mode
    if mode & 0o077:
        raise ParameterError(f"the key file {path} is readable by others "
                             f"(mode {stat.S_IMODE(mode):o}); chmod 600 it")
    text = data.decode("ascii", errors="replace").strip()
    try:
        secret = bytes.fromhex(text)
    except ValueError:
        secret = b""
    if len(secret) != KEY_BYTES:
        raise ParameterError(f"the key file {path} does not hold {KEY_BYTES} bytes in hex")
    return SessionKey(secret)


def _mac_input(frame_id: int, pdu: bytes, fv: int) -> bytes:
    return (frame_id.to_bytes(2, "little") + pdu + fv.to_bytes(8, "little")
            + bytes((LAYOUT_VERSION,)))


def rebuild_freshness(wire: int, now: int) -> int:
    """The full freshness value with these low bits that is nearest to ``now``."""
    return now + ((wire - now + _FV_MOD // 2) % _FV_MOD) - _FV_MOD // 2


class Authenticator:
    """Signs what one node sends and checks what it receives under one key.

    State: the sender's last freshness value, and per CAN ID the last one
    accepted (a frame must be newer than that: replays are refused)."""

    def __init__(self, key: SessionKey, clock=now_us, window: FreshnessWindow | None = None):
        self._cmac = CMAC(algorithms.AES(key.secret))
        self._clock = clock
        self.window = window or FreshnessWindow()
        self._sent_fv = 0
        self._accepted: dict[int, int] = {}

    def _tag(self, frame_id: int, pdu: bytes, fv: int) -> bytes:
        c = self._cmac.copy()
        c.update(_mac_input(frame_id, pdu, fv))
        return c.finalize()[:MAC_BYTES]

    def sign(self, frame_id: int, pdu: bytes) -> bytes:
        fv = max(self._sent_fv + 1, self._clock())
        self._sent_fv = fv
        trailer = (fv % _FV_MOD).to_bytes(3, "little") + self._tag(frame_id, pdu, fv)
        return bytes(pdu) + trailer + bytes((LAYOUT_VERSION,))

    def verify(self, msg: can.Message) -> bytes | str:
        """The payload of an authentic, fresh frame, or why it is refused:
        ``mac`` (no or a wrong MAC) or ``freshness`` (replayed, too old, too new)."""
        data = bytes(msg.data)
        if not is_secured(msg, data) or data[15] != LAYOUT_VERSION:
            return "mac"
        frame_id, pdu = msg.arbitration_id, data[:PDU_BYTES]
        now = self._clock()
        fv = rebuild_freshness(int.from_bytes(data[8:11], "little"), now)
        if not self.window.contains(fv, now) or fv <= self._accepted.get(frame_id, 0):
            return "freshness"
        if self._tag(frame_id, pdu, fv) != data[11:15]:
            return "mac"
        self._accepted[frame_id] = fv
        return pdu


def is_secured(msg: can.Message, data: bytes) -> bool:
    """A frame of the secured length: a 16-byte CAN FD data frame with a base ID."""
    return (msg.is_fd and len(data) == SECURED_BYTES and not msg.is_remote_frame
            and not msg.is_extended_id and not msg.is_error_frame)


# Verdicts of a recorded frame (``RecordingVerifier``), in report order.
VERDICTS = ("ok", "bad_mac", "stale", "not_authenticated")


class RecordingVerifier:
    """Checks the frames of a recording (``hil decode --key-file``) under the
    session key, as a receiver on the bus would have checked them then.

    The receiver's clock is the recording's timestamp of each frame (absolute
    time; the hub stamps a frame when it relays it, SocketCAN when it arrives),
    from which the full freshness value is rebuilt.  Verdicts:

    * ``ok``: the MAC matches and the freshness was acceptable then: inside the
      window around the frame's time, and newer than the last ``ok`` frame of
      its ID;
    * ``bad_mac``: a secured frame whose MAC does not match (a forgery, a
      corrupted frame, another session's key, or a frame replayed more than
      2^23 us = 8.4 s after it was first sent, whose freshness can no longer
      be rebuilt);
    * ``stale``: the MAC matches but the freshness would have been refused: a
      replay (not newer than the last on its ID) or outside the window;
    * ``not_authenticated``: no secured trailer (a classic frame, another length).
    """

    def __init__(self, key: SessionKey, window: FreshnessWindow | None = None):
        self._signer = Authenticator(key, window=window)
        self._last: dict[int, int] = {}

    def check(self, msg: can.Message) -> str:
        data = bytes(msg.data)
        if not is_secured(msg, data):
            return "not_authenticated"
        if data[15] != LAYOUT_VERSION:
            return "bad_mac"
        frame_id, at = msg.arbitration_id, round(msg.timestamp * 1e6)
        fv = rebuild_freshness(int.from_bytes(data[8:11], "little"), at)
        if self._signer._tag(frame_id, data[:PDU_BYTES], fv) != data[11:15]:
            return "bad_mac"
        if not self._signer.window.contains(fv, at) or fv <= self._last.get(frame_id, 0):
            return "stale"
        self._last[frame_id] = fv
        return "ok"
