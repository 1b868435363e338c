"""Bus-fault injection: a wrapper around a python-can bus that drops, delays,
duplicates or corrupts the frames its owner sends (docs/hil.md)."""
from __future__ import annotations

import random
import time
from dataclasses import dataclass

import can

from ppaftc_discrete.errors import ParameterError


@dataclass(frozen=True)
class BusFaults:
    drop: float = 0.0          # probability that a frame is not sent
    delay_s: float = 0.0       # every frame waits this long before it is sent
    duplicate: float = 0.0     # probability that a frame is sent twice
    corrupt: float = 0.0       # probability that one byte is XORed with a nonzero mask
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "corrupt"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ParameterError(f"bus fault {name} must be a probability in [0, 1], got {p}")
        if not 0.0 <= self.delay_s < 1.0:
            raise ParameterError(f"bus fault delay must be in [0, 1) s, got {self.delay_s}")

    @property
    def any(self) -> bool:
        return bool(self.drop or self.delay_s or self.duplicate or self.corrupt)


def faults_from_args(args) -> BusFaults:
    """The bus faults of the command line (percentages and milliseconds)."""
    return BusFaults(drop=args.drop / 100, delay_s=args.delay_ms / 1000,
                     duplicate=args.duplicate / 100, corrupt=args.corrupt / 100,
                     seed=args.fault_seed)


def corrupt_frame(msg: can.Message, rng: random.Random) -> can.Message:
    """A copy with one byte XORed with a nonzero mask: a burst of at most 8 bits,
    which CRC-8 always detects."""
    data = bytearray(msg.data)
    if data:
        data[rng.randrange(len(data))] ^= rng.randrange(1, 256)
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       data=data, dlc=msg.dlc)


class FaultyBus:
    """``send`` goes through the faults; everything else is the wrapped bus."""

    def __init__(self, bus, faults: BusFaults, seed_offset: int = 0):
        self.bus = bus
        self.faults = faults
        self.rng = random.Random(faults.seed * 1000 + seed_offset)
        self.counts = {"dropped": 0, "duplicated": 0, "corrupted": 0}

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        f = self.faults
        if f.drop and self.rng.random() < f.drop:
            self.counts["dropped"] += 1
            return
        if f.corrupt and self.rng.random() < f.corrupt:
            msg = corrupt_frame(msg, self.rng)
            self.counts["corrupted"] += 1
        if f.delay_s:
            time.sleep(f.delay_s)
        self.bus.send(msg, timeout)
        if f.duplicate and self.rng.random() < f.duplicate:
            self.bus.send(msg, timeout)
            self.counts["duplicated"] += 1

    def recv(self, timeout: float | None = None):
        return self.bus.recv(timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()
