"""AUTOSAR E2E profile-1 style protection of a frame: CRC-8 and a 4-bit alive counter.

Layout (docs/protocol.md): byte 0 is the CRC, the low nibble of byte 1 the
alive counter 0..14 (15 is never sent).  The CRC is CRC-8/SAE-J1850
(polynomial 0x1D, initial value 0xFF, final XOR 0xFF) over the 16-bit DataID,
low byte then high byte, followed by bytes 1..7.  The DataID is not sent: a
frame copied to another ID fails the check.

Everything here is a pure function; a receiver keeps its own ``CounterState``.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

CRC8_POLY = 0x1D
COUNTER_MODULO = 15      # counters run 0..14
DEFAULT_MAX_DELTA = 5    # accept up to 4 lost frames between two received ones


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _crc8_table(CRC8_POLY)   # immutable


def crc8(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 without the final XOR, continuing from ``crc``."""
    for byte in data:
        crc = _TABLE[crc ^ byte]
    return crc


def e2e_crc(data_id: int, payload: bytes | bytearray) -> int:
    """The CRC byte of a frame: DataID (low, high) then the payload after the CRC byte."""
    return crc8(payload, crc8(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)))) ^ 0xFF


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MODULO


class CounterStatus(Enum):
    INITIAL = "initial"              # first frame seen: accepted
    OK = "ok"                        # the next counter, or a few frames lost: accepted
    REPEATED = "repeated"            # same counter again: rejected
    WRONG_SEQUENCE = "wrong_sequence"  # jumped too far: rejected, the receiver resyncs on it
    INVALID = "invalid"              # 15 or more: rejected


@dataclass(frozen=True)
class CounterState:
    last: int | None = None


@dataclass(frozen=True)
class CounterCheck:
    status: CounterStatus
    lost: int                        # frames missing before this one (OK only)
    state: CounterState

    @property
    def accepted(self) -> bool:
        return self.status in (CounterStatus.INITIAL, CounterStatus.OK)


def check_counter(state: CounterState, counter: int,
                  max_delta: int = DEFAULT_MAX_DELTA) -> CounterCheck:
    """Receiver side of the alive counter.  A sender that restarts is accepted
    again from its second frame: the first one after the jump resyncs."""
    if not 0 <= counter < COUNTER_MODULO:
        return CounterCheck(CounterStatus.INVALID, 0, state)
    if state.last is None:
        return CounterCheck(CounterStatus.INITIAL, 0, CounterState(counter))
    delta = (counter - state.last) % COUNTER_MODULO
    if delta == 0:
        return CounterCheck(CounterStatus.REPEATED, 0, state)
    if delta <= max_delta:
        return CounterCheck(CounterStatus.OK, delta - 1, CounterState(counter))
    return CounterCheck(CounterStatus.WRONG_SEQUENCE, 0, CounterState(counter))
