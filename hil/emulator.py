"""The plant emulator node: the DC motor of a scenario run, behind the CAN bus.

Every period k it sends the measured position y_k (Sensor frame, sequence k)
and waits for the command v_k (Command frame echoing k), then advances the
plant over one period with v_k held: the same ``loop.PlantProcess`` as
``ppaftc.discrete.simulate.simulate`` (same noise draws, same drive, same RK4).

* lockstep: the next period starts as soon as v_k arrives; a sensor frame
  that got no answer within ``retry_s`` is sent again (same k), so a lost
  frame costs time, not accuracy.  Each further retry of the same period
  waits twice as long (up to ``retry_max_s``): every copy costs the
  controller a frame to read, and retries at a fixed interval shorter than
  its time per frame would pile up faster than it reads them.
* real time: period k ends at t0 + (k+1)/fs on the wall clock; a command that
  is not in by then is a deadline miss and the previous command is held.

Watchdog: with no valid command for ``watchdog_periods`` periods (in lockstep:
``watchdog_s`` of wall time), the emulator drives v = 0, sets the safe-state
flag in every frame, logs it, and paces itself at fs until a controller
answers again.  Bad frames are rejected, counted and otherwise ignored.

Before the first period the emulator waits for the controller's heartbeat and
its configuration hash, and refuses to run when that differs from its own.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ppaftc.discrete.scenario import RunSpec
from ppaftc.discrete.loop import (PlantProcess, check_run_size, default_substeps, diverged,
                                  draw_noise, sample_count)
from ppaftc.discrete.errors import ParameterError

from . import protocol as P
from .bus import bus_errors
from .e2e import CounterState, next_counter
from .protocol import Link, Protocol, as_link

MODES = ("lockstep", "realtime")
LATE_FRAMES = 64      # frames already received that the lockstep watchdog still reads


@dataclass(frozen=True)
class EmulatorConfig:
    mode: str = "lockstep"
    fs_hz: float = 1000.0
    duration_s: float = 20.0
    watchdog_periods: int = 20
    # In lockstep a period has no wall-clock length and the plant does not move
    # while it waits, so waiting longer costs wall time only; the watchdog waits
    # at least this long (0.2 s tripped on a loaded 2-core machine with no fault).
    lockstep_watchdog_min_s: float = 1.0
    retry_s: float = 0.005           # lockstep: the first retry of a sensor frame
    retry_max_s: float = 0.1         # the longest wait between two retries (back-off)
    start_timeout_s: float = 30.0
    # between two EmuStatus frames: plant time, and wall time while waiting
    status_period_s: float = 0.1
    config_hash: int = 0             # of the run configuration; the controller's must match

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ParameterError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.watchdog_periods < 1:
            raise ParameterError("the watchdog needs at least 1 period")
        if not 0 < self.retry_s <= self.retry_max_s:
            raise ParameterError("the retry intervals need 0 < retry_s <= retry_max_s")

    @property
    def watchdog_s(self) -> float:
        periods = self.watchdog_periods / self.fs_hz
        return max(periods, self.lockstep_watchdog_min_s) if self.mode == "lockstep" else periods


@dataclass
class EmulatorCounts:
    sent: int = 0
    received: int = 0
    rejected: dict = field(default_factory=lambda: dict.fromkeys(P.REJECT_REASONS, 0))
    counter_lost: int = 0            # commands missing, from alive-counter gaps
    stale_commands: int = 0          # valid, but for another period
    foreign_ids: int = 0             # frames of IDs not in the DBC (also in rejected)
    retries: int = 0
    deadline_misses: int = 0
    watchdog_trips: int = 0
    socket_drops: int | None = None  # frames the kernel dropped, socket full (SocketCAN only)


@dataclass
class EmulatorResult:
    t: np.ndarray
    y: np.ndarray
    x2: np.ndarray
    v: np.ndarray
    safe: np.ndarray                 # the period ran in the safe state (v = 0)
    command_flags: np.ndarray        # flags of the command applied (-1: none)
    latency_s: np.ndarray            # sensor sent -> command received (NaN: none)
    sent_wall_s: np.ndarray          # when the sensor frame of k was first sent
    counts: EmulatorCounts
    diverged_at_s: float | None
    interrupted: bool
    wall_s: float
    events: list


class _Emulator:
    """The emulator's loop; its state is these attributes, its inputs the bus."""

    def __init__(self, cfg: EmulatorConfig, spec: RunSpec, bus, link: Link, log):
        self.cfg, self.spec, self.bus, self.log = cfg, spec, bus, log
        self.link, self.proto = link, link.proto
        self.h = 1.0 / cfg.fs_hz
        self.n = sample_count(cfg.duration_s, cfg.fs_hz)
        self.counts = EmulatorCounts()
        self.rx = CounterState()
        self.tx_counter = 0
        self.safe = False
        self.k = 0
        self.controller_alive_at = 0.0   # perf_counter of the controller's latest heartbeat
        self.controller_heard: tuple[float, float] | None = None   # (stamp, received) epoch s
        self.events: list = []

    # --- frames -------------------------------------------------------------
    def send(self, msg) -> None:
        self.bus.send(msg)
        self.counts.sent += 1

    def send_sensor(self, y: float, flags: int) -> None:
        self.send(self.link.encode("Sensor", {
            "Sensor_Counter": self.tx_counter, "Sensor_Flags": flags,
            "Sensor_Seq": self.k % P.SEQ_MODULO,
            **P.sensor_signals(y, self.spec.drive.count_rad)}))
        self.tx_counter = next_counter(self.tx_counter)

    def send_status(self, state: int) -> None:
        self.send(self.link.encode("EmuStatus", {
            "EmuStatus_State": state, "EmuStatus_Step": self.k,
            "EmuStatus_Rejected": min(sum(self.counts.rejected.values()), 65535),
            "EmuStatus_WatchdogTrips": min(self.counts.watchdog_trips, 255)}))
        self.send(self.link.encode("EmuConfig", P.config_signals("EmuConfig",
                                                                 self.cfg.config_hash)))

    def reject(self, reason: str) -> None:
        self.counts.rejected[reason] += 1
        self.counts.foreign_ids += reason == "foreign_id"

    def accept(self, msg):
        """(v, flags, receive time) of a valid command for the current period, else None."""
        if msg is None:
            return None
        self.counts.received += 1
        got = P.receive(self.link, self.rx, msg, P.COMMAND_ID)
        self.rx = got.state
        frame = got.frame
        if isinstance(frame, str):
            self.reject(frame)
            return None
        # when the controller's latest frame was stamped (by the hub, or the
        # kernel) and received here: a watchdog event then says which side went quiet
        self.controller_heard = (msg.timestamp, time.time())
        if frame.frame_id == P.CTRL_STATUS_ID:
            self.controller_alive_at = time.perf_counter()
        if frame.frame_id != P.COMMAND_ID:
            return None                     # status, telemetry, our own frames
        self.counts.counter_lost += got.lost
        if int(frame.signals["Command_Seq"]) != self.k % P.SEQ_MODULO:
            self.counts.stale_commands += 1
            return None
        flags = int(frame.signals["Command_Flags"])
        v = math.nan if flags & P.COMMAND_INVALID else frame.signals["Command_Voltage"]
        return v, flags, time.perf_counter()

    def wait_for_controller(self) -> None:
        """Until the controller's heartbeat and its configuration hash are in
        (ours goes out meanwhile, so that it can check too)."""
        deadline = time.monotonic() + self.cfg.start_timeout_s
        heard = False
        next_status = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_status:
                self.send_status(P.EMU_RUNNING)
                next_status = time.monotonic() + self.cfg.status_period_s
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            frame = self.link.decode(msg)
            if isinstance(frame, str):
                self.reject(frame)
            elif frame.frame_id == P.CTRL_STATUS_ID:
                heard = True
            elif frame.frame_id == P.CTRL_CONFIG_ID:
                theirs = P.config_hash_of(frame)
                if theirs != self.cfg.config_hash:
                    self.send_status(P.EMU_STOPPED)   # our hash once more: it may have joined late
                    raise P.ConfigMismatch(self.cfg.config_hash, theirs, "controller")
                if heard:
                    return
        raise TimeoutError(f"no controller on the bus within {self.cfg.start_timeout_s:g} s")

    def wait_paced(self, deadline: float, until_command: bool = True):
        """Receive until the command of this period arrives (or, with
        ``until_command`` False, until the deadline); the command, or None."""
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                return None
            answer = self.accept(self.bus.recv(remaining))
            if answer is not None and until_command:
                return answer

    def wait_lockstep(self, resend):
        """Receive until the command of this period arrives or the watchdog expires.

        The watchdog runs from the start of the wait or from the controller's
        latest heartbeat, whichever is later: a controller that is alive but
        slow (a busy machine, a flood of frames to sift) holds the plant, as
        lockstep means; one that has gone silent trips it.

        While it waits, the emulator's heartbeat goes out every
        ``status_period_s`` of wall time: a controller answers no sensor frame
        before it has seen the configuration hash, and one that missed it (it
        started listening late, and the frame at period 0 was lost) would
        otherwise wait for the next at period 100, and hold the plant for ever."""
        start = time.perf_counter()
        wait = self.cfg.retry_s
        retry_at = start + wait
        status_at = start + self.cfg.status_period_s
        late = 0                          # frames read after the watchdog time
        while True:
            now = time.perf_counter()
            trip_at = max(start, self.controller_alive_at) + self.cfg.watchdog_s
            if now >= status_at and now < trip_at:      # before a retry: the hash first
                self.send_status(P.EMU_RUNNING)
                status_at = now + self.cfg.status_period_s
            if now >= retry_at and now < trip_at:
                resend()
                self.counts.retries += 1
                # back-off: a slow controller gets fewer copies to read, not more
                wait = min(2 * wait, self.cfg.retry_max_s)
                retry_at = now + wait
            msg = self.bus.recv(max(0.0, min(retry_at, status_at, trip_at) - now))
            answer = self.accept(msg)
            if answer is not None:
                return answer
            # Past the watchdog time, what has already arrived is read first (the
            # emulator itself may have been the one stalled), but not forever.
            if time.perf_counter() >= trip_at:
                late += 1
                if msg is None or late > LATE_FRAMES:
                    return None

    def _last_heard(self) -> str:
        if self.controller_heard is None:
            return ""
        stamped, received = self.controller_heard
        now = time.time()
        stamp = (f"stamped {now - stamped:.3f} s ago and " if 0 <= now - stamped < 3600
                 else "")      # a bus whose timestamps are not the wall clock
        return f"; the controller's last frame was {stamp}received {now - received:.3f} s ago"

    def event(self, text: str) -> None:
        self.events.append(text)
        self.log(text)

    # --- the loop ------------------------------------------------------------
    def run(self) -> EmulatorResult:
        cfg, h, n = self.cfg, self.h, self.n
        spec = self.spec
        substeps = default_substeps(cfg.fs_hz)
        check_run_size(cfg.duration_s, cfg.fs_hz, substeps)
        noise, sensor = draw_noise(spec.plant, spec.sensor_noise_std, n)
        y_rec, x2_rec, v_rec = (np.full(n, np.nan) for _ in range(3))
        safe_rec = np.zeros(n, dtype=bool)
        flags_rec = np.full(n, -1, dtype=np.int16)
        latency, sent_wall = np.full(n, np.nan), np.full(n, np.nan)
        status_every = max(1, round(cfg.status_period_s * cfg.fs_hz))
        proc = PlantProcess(spec.plant, spec.x0, cfg.fs_hz, n, substeps,
                            noise.tolist().__getitem__, sensor.tolist().__getitem__,
                            spec.drive)
        diverged_at = None
        interrupted = False
        self.wait_for_controller()
        wall0 = time.perf_counter()
        pace_t0, pace_k0 = wall0, 0       # pacing origin (real time and safe state)
        periods_without = 0
        v_held = 0.0
        k = 0
        try:
            for k in range(n):
                self.k = k
                t = k * h
                x1, x2 = proc.x1, proc.x2
                y = proc.measure()              # the frame carries it (P.sensor_signals)
                flags = (P.SENSOR_SAFE_STATE if self.safe else 0) | (
                    P.SENSOR_LAST_SAMPLE if k == n - 1 else 0)
                if k % status_every == 0:
                    self.send_status(P.EMU_SAFE_STATE if self.safe else P.EMU_RUNNING)
                sent_wall[k] = time.perf_counter()
                self.send_sensor(y, flags)
                paced = cfg.mode == "realtime" or self.safe
                period_end = pace_t0 + (k - pace_k0 + 1) * h
                if paced:
                    got = self.wait_paced(period_end)
                else:
                    got = self.wait_lockstep(lambda: self.send_sensor(y, flags))
                if got is not None:
                    v, cmd_flags, received = got
                    latency[k] = received - sent_wall[k]
                    flags_rec[k] = cmd_flags
                    periods_without = 0
                    if self.safe:
                        self.safe = False
                        self.event(f"t = {t:.3f} s: valid commands again, leaving the safe state")
                    v_held = v
                else:
                    periods_without += 1
                    if cfg.mode == "realtime":
                        self.counts.deadline_misses += 1
                    trip = (cfg.mode == "lockstep" or periods_without >= cfg.watchdog_periods)
                    if trip and not self.safe:
                        self.safe = True
                        self.counts.watchdog_trips += 1
                        pace_t0, pace_k0 = time.perf_counter(), k + 1
                        silence = (f"within {cfg.watchdog_s:g} s" if cfg.mode == "lockstep"
                                   else f"for {periods_without} periods")
                        self.event(f"t = {t:.3f} s: WATCHDOG: no valid command {silence}; "
                                   f"driving v = 0 (safe state){self._last_heard()}")
                    v = 0.0 if self.safe else v_held
                v = proc.actuate(v)             # the drive's bridge and delay
                y_rec[k], x2_rec[k], v_rec[k], safe_rec[k] = x1, x2, v, self.safe
                if diverged(v, x1, x2):
                    diverged_at = t
                    self.event(f"t = {t:.3f} s: plant stopped (diverged or invalid command)")
                    break
                proc.advance(v)
                if paced and got is not None:
                    # the plant is ready early: idle until the period ends, so that
                    # the next sensor frame leaves on the tick
                    self.wait_paced(period_end, until_command=False)
        except KeyboardInterrupt:
            interrupted = True
            self.event(f"interrupted at t = {k * h:.3f} s")
        except bus_errors() as exc:
            interrupted = True
            self.event(f"the bus failed at t = {k * h:.3f} s ({type(exc).__name__}: {exc})")
        final = P.EMU_STOPPED if (diverged_at is not None or interrupted) else P.EMU_DONE
        try:
            for _ in range(3):                # the end of the run, robust to a lost frame
                self.send_status(final)
        except Exception:                     # the bus may already be gone on Ctrl-C
            pass
        last = k + 1 if (diverged_at is not None or not interrupted) else k
        cut = slice(0, last)
        return EmulatorResult(
            t=np.arange(last) * h, y=y_rec[cut], x2=x2_rec[cut], v=v_rec[cut], safe=safe_rec[cut],
            command_flags=flags_rec[cut], latency_s=latency[cut], sent_wall_s=sent_wall[cut] - wall0,
            counts=self.counts, diverged_at_s=diverged_at, interrupted=interrupted,
            wall_s=time.perf_counter() - wall0, events=self.events)


def run_emulator(cfg: EmulatorConfig, spec: RunSpec, bus, link: Link | Protocol,
                 log=lambda text: None) -> EmulatorResult:
    """Emulate one run of a scenario over ``bus``; returns what happened, period by period.
    Raises ``ConfigMismatch`` when the controller runs another configuration."""
    return _Emulator(cfg, spec, bus, as_link(link), log).run()
