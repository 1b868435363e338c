"""The controller node: one controller step per sensor frame, one command back.

Sensor frame k (sequence number k mod 2^16) gives y_k; the node computes
v_k = step(y_k, y_d(k/fs)) and sends the Command frame with the same sequence
number.  It keeps track of what it sees:

* a sensor frame sent again for the period it already answered (the emulator
  retries in lockstep) gets the same command again, without a new step;
* older sequence numbers are stale and ignored; a jump forward counts the
  missing frames as lost, and the next command carries the lost flag;
* no sensor frame for ``watchdog_periods`` periods: its status says Stale.

Both are reported in the CtrlStatus heartbeat (every ``status_period_s``),
which goes out with the node's configuration hash (CtrlConfig).  The node
answers no sensor frame before it has seen the emulator's hash (EmuConfig)
equal to its own, and ends with ``ConfigMismatch`` when it differs.  A sensor
frame more than ``max_seq_jump`` periods ahead of both the last step and the
emulator's heartbeat is refused ("sequence"), and the run ends only after two
Done/Stopped heartbeats: no single frame moves the step or ends the run.
After a restart the node starts from ``init`` again at the emulator's current
step (it learns the step from the sequence number and the EmuStatus frame).
The node makes its initial state before its first heartbeat, so that an
arithmetic that compiles a kernel or starts an emulated processor (processor
in the loop) does so before the run, and fails before it starts.  A
``RuntimeFailure`` of the arithmetic during the run (e.g. its emulated
processor died) ends the node with the failure in its counts; the emulator's
watchdog then drives zero.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from ppaftc.discrete.arithmetic import Arithmetic, Telemetry
from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.errors import RuntimeFailure
from ppaftc.discrete.reference import ReferenceConfig, reference

from . import protocol as P
from .bus import bus_errors
from .e2e import CounterState, next_counter
from .protocol import Link, Protocol, as_link

ENDS_AFTER = 2      # Done/Stopped heartbeats before the node ends (the emulator sends 3)
CATCH_UP = 64       # waiting frames read before a step, at most


@dataclass(frozen=True)
class ControllerNodeConfig:
    watchdog_periods: int = 20
    telemetry_every: int = 10        # periods between two telemetry bursts
    status_period_s: float = 0.1     # wall time between two CtrlStatus frames
    idle_timeout_s: float = 0.0      # > 0: end after this long without any frame
    config_hash: int = 0             # of the run configuration; the emulator's must match
    max_seq_jump: int = 250          # periods (P.MAX_SEQ_JUMP_S at 1 kHz)


@dataclass
class ControllerCounts:
    steps: int = 0
    sent: int = 0
    received: int = 0
    rejected: dict = field(default_factory=lambda: dict.fromkeys(P.REJECT_REASONS, 0))
    lost: int = 0                    # sensor frames never seen (sequence gaps)
    counter_lost: int = 0            # frames missing, from alive-counter gaps
    stale: int = 0                   # sensor frames older than the last one answered
    skipped: int = 0                 # older sensor frames passed over for a newer one
    repeats: int = 0                 # sensor frames sent again: answered from the cache
    resyncs: int = 0                 # counter resynchronisations (e.g. emulator restart)
    before_config: int = 0           # sensor frames before the emulator's hash was seen
    foreign_ids: int = 0             # frames of IDs not in the DBC (also in rejected)
    step_time_s: float = 0.0
    # [k, omega] of every step whose enforced funnel was widened (omega > 0, rad): the
    # launcher judges a voltage-limited run against this funnel (sparse: transients only)
    funnel_widening: list = field(default_factory=list)
    # what the arithmetic measured on its target (Arithmetic.figures; empty: nothing)
    target: dict = field(default_factory=dict)
    failure: str | None = None       # the RuntimeFailure that ended the node, if one did

    @property
    def step_us(self) -> float:
        return 1e6 * self.step_time_s / self.steps if self.steps else 0.0


@dataclass(frozen=True)
class NodeLaw:
    """What the node steps: ``init()`` makes the state (before the first heartbeat),
    ``step(state, k, y_k)`` returns v_k and the next state, ``telemetry(state)`` is
    what the telemetry frames carry.  The controller (``controller_law``) is one; the
    identification experiment (``hil identify``) another."""

    init: Callable[[], Any]
    step: Callable[[Any, int, float], tuple[float, Any]]
    telemetry: Callable[[Any], Telemetry]
    period_s: float
    encoder_count_rad: float = 0.0       # > 0: the sensor frames carry encoder counts
    figures: Callable[[Any], dict] | None = None


def controller_law(ctrl: ControllerConfig, ref: ReferenceConfig,
                   arithmetic: Arithmetic) -> NodeLaw:
    """The controller in ``arithmetic``, tracking ``ref`` at step k's time."""
    return NodeLaw(init=lambda: arithmetic.init(ctrl),
                   step=lambda st, k, y: arithmetic.step(ctrl, st, y,
                                                         reference(ref, k * ctrl.period_s)),
                   telemetry=arithmetic.telemetry, period_s=ctrl.period_s,
                   encoder_count_rad=ctrl.encoder_count_rad, figures=arithmetic.figures)


class _ControllerNode:
    def __init__(self, cfg: ControllerNodeConfig, law: NodeLaw, bus, link: Link, log):
        self.cfg, self.law = cfg, law
        self.bus, self.link, self.log = bus, link, log
        self.config_seen = False
        self.mismatch: P.ConfigMismatch | None = None
        self.ends_seen = 0
        self.counts = ControllerCounts()
        self.rx = CounterState()
        self.tx_counter = 0
        self.state = None                # controller state; None until the first sensor frame
        self.initial_state = None        # made before the first heartbeat (run)
        self.last_k: int | None = None
        self.emulator_step = 0           # from EmuStatus: unwraps the 16-bit sequence number
        self.last_command = None         # (k, v, flags) answered last
        self.saturated = 0
        self.lost_pending = False
        self.last_sensor_wall = time.monotonic()
        self.finished = False

    def send(self, msg) -> None:
        self.bus.send(msg)
        self.counts.sent += 1

    def send_command(self, k: int, v: float, flags: int) -> None:
        if not math.isfinite(v):
            v, flags = 0.0, flags | P.COMMAND_INVALID
        self.send(self.link.encode("Command", {
            "Command_Counter": self.tx_counter, "Command_Flags": flags,
            "Command_Seq": k % P.SEQ_MODULO, "Command_Voltage": v}))
        self.tx_counter = next_counter(self.tx_counter)

    def send_status(self) -> None:
        c = self.counts
        stale = time.monotonic() - self.last_sensor_wall > self.cfg.watchdog_periods * self.law.period_s
        state = P.CTRL_WAITING if self.state is None else (P.CTRL_STALE if stale else P.CTRL_RUNNING)
        self.send(self.link.encode("CtrlStatus", {
            "CtrlStatus_State": state, "CtrlStatus_Lost": min(c.lost, 65535),
            "CtrlStatus_Stale": min(c.stale, 65535),
            "CtrlStatus_Rejected": min(sum(c.rejected.values()), 65535),
            "CtrlStatus_Resyncs": min(c.resyncs, 255)}))
        self.send(self.link.encode("CtrlConfig", P.config_signals("CtrlConfig",
                                                                  self.cfg.config_hash)))

    def send_telemetry(self, k: int) -> None:
        tel = self.law.telemetry(self.state)
        self.send(self.link.encode("TelemError", {
            "TelemError_Seq": k % P.SEQ_MODULO, "TelemError_Z1": tel.z1,
            "TelemError_SatCount": self.saturated}))
        self.send(self.link.encode("TelemTheta", {
            "TelemTheta_Theta1": tel.theta1_hat, "TelemTheta_Theta2": tel.theta2_hat,
            "TelemTheta_D1": tel.D1_hat, "TelemTheta_XiBias": tel.Xi_hat}))
        self.send(self.link.encode("TelemGain", {"TelemGain_Xi": tel.xi_hat,
                                                     "TelemGain_Z2": tel.z2}))

    def on_sensor(self, frame: P.Frame) -> None:
        if not self.config_seen:
            self.counts.before_config += 1       # the emulator will send it again
            return
        y = P.sensor_reading(frame, self.law.encoder_count_rad)
        if y is None:                    # an angle for a counter or a count for an angle sensor
            self.counts.rejected["range"] += 1
            return
        seq = int(frame.signals["Sensor_Seq"])
        k = P.unwrap_seq(seq, self.last_k if self.last_k is not None else self.emulator_step)
        if k > max(self.last_k if self.last_k is not None else 0,
                   self.emulator_step) + self.cfg.max_seq_jump:
            self.counts.rejected["sequence"] += 1
            return
        self.last_sensor_wall = time.monotonic()
        if self.last_command is not None and k == self.last_command[0]:
            self.counts.repeats += 1                 # a retry: same answer, no new step
            _, v, flags = self.last_command
            self.send_command(k, v, flags)
            return
        if self.last_k is not None and k < self.last_k:
            self.counts.stale += 1
            return
        flags = 0
        if self.state is None:
            self.state, self.initial_state = self.initial_state, None
            flags |= P.COMMAND_RESTARTED
            if k > 0:
                self.log(f"starting at step {k} (t = {k * self.law.period_s:.3f} s)")
        elif k > self.last_k + 1:
            self.counts.lost += k - self.last_k - 1
            flags |= P.COMMAND_SENSOR_LOST
        self.last_k = k
        c0 = time.perf_counter()
        v, self.state = self.law.step(self.state, k, y)
        self.counts.step_time_s += time.perf_counter() - c0
        self.counts.steps += 1
        tel = self.law.telemetry(self.state)
        if tel.saturated:
            self.saturated += 1
            flags |= P.COMMAND_SATURATED
        if tel.funnel_widening > 0.0:
            self.counts.funnel_widening.append((k, tel.funnel_widening))
        self.last_command = (k, v, flags)
        self.send_command(k, v, flags)
        if self.counts.steps % self.cfg.telemetry_every == 0:
            self.send_telemetry(k)

    def handle(self, msg) -> P.Frame | None:
        """Count and act on one frame; a valid sensor frame is returned for a step."""
        self.counts.received += 1
        got = P.receive(self.link, self.rx, msg, P.SENSOR_ID)
        self.rx, frame = got.state, got.frame
        self.counts.counter_lost += got.lost
        self.counts.resyncs += got.resync
        if isinstance(frame, str):
            self.counts.rejected[frame] += 1
            self.counts.foreign_ids += frame == "foreign_id"
        elif frame.frame_id == P.SENSOR_ID:
            return frame
        elif frame.frame_id == P.EMU_STATUS_ID:
            self.emulator_step = int(frame.signals["EmuStatus_Step"])
            ended = int(frame.signals["EmuStatus_State"]) in (P.EMU_DONE, P.EMU_STOPPED)
            self.ends_seen = self.ends_seen + 1 if ended else 0
            self.finished = self.ends_seen >= ENDS_AFTER and self.state is not None
        elif frame.frame_id == P.EMU_CONFIG_ID:
            theirs = P.config_hash_of(frame)
            if theirs == self.cfg.config_hash:
                self.config_seen = True
            else:
                self.mismatch = P.ConfigMismatch(self.cfg.config_hash, theirs, "emulator")
        return None

    def run(self) -> ControllerCounts:
        """Serve until the emulator says Done/Stopped, or until interrupted."""
        self.initial_state = self.law.init()
        next_status = 0.0
        last_frame = time.monotonic()
        try:
            while True:
                now = time.monotonic()
                if now >= next_status:
                    self.send_status()
                    next_status = now + self.cfg.status_period_s
                if self.cfg.idle_timeout_s and now - last_frame > self.cfg.idle_timeout_s:
                    self.log(f"no frame for {self.cfg.idle_timeout_s:g} s: ending")
                    break
                msg = self.bus.recv(max(0.0, next_status - time.monotonic()))
                if msg is None:
                    continue
                last_frame = time.monotonic()
                sensor = self.handle(msg)
                if sensor is not None:
                    # Frames already waiting: only the newest sensor frame is worth
                    # a step (the others are history by now), so a late node catches
                    # up.  At most CATCH_UP frames: under a flood the bus never runs dry.
                    for _ in range(CATCH_UP):
                        more = self.bus.recv(0.0)
                        if more is None:
                            break
                        newer = self.handle(more)
                        if newer is not None:
                            self.counts.skipped += 1
                            sensor = newer
                    self.on_sensor(sensor)
                if self.finished or self.mismatch is not None:
                    break
        except KeyboardInterrupt:
            self.log("interrupted")
        except bus_errors() as exc:
            self.log(f"the bus failed ({type(exc).__name__}: {exc}); ending")
        except RuntimeFailure as exc:
            self.counts.failure = str(exc)
            self.log(f"{exc}; ending without a command (the emulator's watchdog drives zero)")
        if self.law.figures is not None and self.state is not None:
            self.counts.target = self.law.figures(self.state)
        try:
            self.send_status()
        except Exception:          # the bus may already be gone on Ctrl-C
            pass
        return self.counts


def run_controller(cfg: ControllerNodeConfig, ctrl: ControllerConfig, ref: ReferenceConfig,
                   arithmetic: Arithmetic, bus, link: Link | Protocol,
                   log=lambda text: None) -> ControllerCounts:
    """Serve the bus with the controller until the run ends; raises
    ``ConfigMismatch`` when the emulator runs another configuration."""
    return run_law(cfg, controller_law(ctrl, ref, arithmetic), bus, link, log)


def run_law(cfg: ControllerNodeConfig, law: NodeLaw, bus, link: Link | Protocol,
            log=lambda text: None) -> ControllerCounts:
    """Serve the bus with ``law`` until the run ends (``run_controller``)."""
    node = _ControllerNode(cfg, law, bus, as_link(link), log)
    counts = node.run()
    if node.mismatch is not None:
        raise node.mismatch
    return counts
