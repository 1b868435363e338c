"""Bus-fault injection: a python-can bus over another one that drops, delays,
duplicates or corrupts the frames its owner sends (docs/hil.md)."""
from __future__ import annotations

import random
import threading
import time
from collections import deque
from dataclasses import dataclass

import can

from ppaftc.discrete.errors import ParameterError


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
    """A copy with one byte XORed with a nonzero mask (docs/protocol.md says
    which checks catch it in which frames)."""
    data = bytearray(msg.data)
    if data:
        data[rng.randrange(len(data))] ^= rng.randrange(1, 256)
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_fd=msg.is_fd, data=data, dlc=msg.dlc)


class _DelayLine:
    """Sends frames ``delay_s`` after they were handed over, from a thread of
    its own: the sender never waits.  One delay for all, so order is kept."""

    def __init__(self, bus: can.BusABC, delay_s: float):
        self.bus, self.delay_s = bus, delay_s
        self.queue: deque = deque()
        self.ready = threading.Condition()
        self.closing = False
        self.errors = 0                 # frames the bus refused (e.g. it went away)
        self.thread = threading.Thread(target=self._run, name="delay-line", daemon=True)
        self.thread.start()

    def put(self, msg: can.Message) -> None:
        with self.ready:
            self.queue.append((time.monotonic() + self.delay_s, msg))
            self.ready.notify()

    def _run(self) -> None:
        while True:
            with self.ready:
                while not self.queue and not self.closing:
                    self.ready.wait()
                if not self.queue:
                    return
                due, msg = self.queue[0]
                wait = due - time.monotonic()
                if wait > 0:
                    self.ready.wait(wait)
                    continue
                self.queue.popleft()
            try:
                self.bus.send(msg)
            except (can.CanError, OSError):
                self.errors += 1

    def close(self) -> None:
        """Deliver what is still queued (at most ``delay_s`` more), then stop."""
        with self.ready:
            self.closing = True
            self.ready.notify()
        self.thread.join(self.delay_s + 1.0)


class FaultyBus(can.BusABC):
    """A python-can bus that drops, delays, duplicates or corrupts the frames
    sent through it, then hands them to the wrapped bus; receiving is the
    wrapped bus's."""

    def __init__(self, bus: can.BusABC, faults: BusFaults, seed_offset: int = 0, **kwargs):
        self.bus = bus
        self.faults = faults
        self.rng = random.Random(faults.seed * 1000 + seed_offset)
        self.counts = {"dropped": 0, "duplicated": 0, "corrupted": 0}
        self._delay = _DelayLine(bus, faults.delay_s) if faults.delay_s else None
        super().__init__(channel=bus.channel_info, **kwargs)
        self.channel_info = f"{bus.channel_info} (with bus faults)"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        f = self.faults
        if f.drop and self.rng.random() < f.drop:
            self.counts["dropped"] += 1
            return
        if f.corrupt and self.rng.random() < f.corrupt:
            msg = corrupt_frame(msg, self.rng)
            self.counts["corrupted"] += 1
        copies = 1
        if f.duplicate and self.rng.random() < f.duplicate:
            copies = 2
            self.counts["duplicated"] += 1
        for _ in range(copies):
            if self._delay is not None:
                self._delay.put(msg)
            else:
                self.bus.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        return self.bus.recv(timeout), False

    @property
    def protocol(self) -> can.CanProtocol:
        return self.bus.protocol

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        if self._delay is not None:
            self._delay.close()
        super().shutdown()
        self.bus.shutdown()
