"""What the emulator and controller processes share: their bus and link from a
run configuration, the files they leave behind for the launcher, and the
Trace view of a run (the emulator's record plus the controller's telemetry)."""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from ppaftc.discrete.funnel import funnel
from ppaftc.discrete.reference import reference
from ppaftc.discrete.scenario import RunSpec
from ppaftc.discrete.simulate import Trace

from ppaftc.discrete.errors import ParameterError

from .emulator import EmulatorCounts, EmulatorResult
from .runconfig import RunConfig

# Trace fields the controller's telemetry frames carry (x1_hat, x2_hat do not travel).
TELEMETRY_FIELDS = ("z1", "z2", "D1_hat", "xi_hat", "Xi_hat", "theta1_hat", "theta2_hat")

_ARRAYS = ("t", "y", "x2", "v", "safe", "command_flags", "latency_s", "sent_wall_s")


def save_emulator_result(result: EmulatorResult, path: Path) -> None:
    """Arrays as .npz, counters and events in the same file (as JSON text)."""
    meta = {"counts": dataclasses.asdict(result.counts), "diverged_at_s": result.diverged_at_s,
            "interrupted": result.interrupted, "wall_s": result.wall_s, "events": result.events}
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, meta=np.array(json.dumps(meta)), **{a: getattr(result, a) for a in _ARRAYS})
    tmp.replace(path)     # never a half-written file


def load_emulator_result(path: Path) -> EmulatorResult:
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
        arrays = {a: data[a] for a in _ARRAYS}
    return EmulatorResult(**arrays, counts=EmulatorCounts(**meta["counts"]),
                          diverged_at_s=meta["diverged_at_s"], interrupted=meta["interrupted"],
                          wall_s=meta["wall_s"], events=meta["events"])


def empty_telemetry(n: int) -> dict[str, np.ndarray]:
    return {name: np.full(n, np.nan) for name in TELEMETRY_FIELDS}


def emulator_trace(result: EmulatorResult, spec: RunSpec, step_us: float,
                   telemetry: dict[str, np.ndarray] | None = None,
                   funnel_widening=(), target: dict | None = None) -> Trace:
    """The emulator's record as a simulation Trace, with the controller's
    internals from its telemetry frames (at the periods it sent them, NaN
    between; x1_hat and x2_hat are not on the bus), so the metrics and plots of
    ``ppaftc simulate`` apply as they are.  ``funnel_widening`` holds the
    controller's (k, omega) pairs of widened steps: with a physical drive the
    trace carries the funnel it enforced, 1/mu_eff = 1/mu + omega.  ``target``: what
    the controller's arithmetic measured on its target (processor in the loop)."""
    n = len(result.t)
    yd = np.array([reference(spec.reference, t)[0] for t in result.t])
    mu = np.array([funnel(spec.funnel, t)[0] for t in result.t])
    nan = np.full(n, np.nan)
    tel = {k: v[:n] for k, v in (telemetry or empty_telemetry(n)).items()}
    saturated = (result.command_flags >= 0) & ((result.command_flags & 1) != 0)
    omega = np.zeros(n)
    for k, w in funnel_widening:
        if 0 <= k < n:
            omega[int(k)] = w
    return Trace(t=result.t, y=result.y, x2=result.x2, yd=yd, mu=mu, v=result.v, x1_hat=nan,
                 x2_hat=nan, z1=tel["z1"], z2=tel["z2"], D1_hat=tel["D1_hat"],
                 xi_hat=tel["xi_hat"], Xi_hat=tel["Xi_hat"],
                 theta_hat=np.column_stack([tel["theta1_hat"], tel["theta2_hat"]]),
                 saturated=saturated, diverged_at_s=result.diverged_at_s, step_us=step_us,
                 mu_eff=None if spec.drive.is_ideal else mu / (1.0 + mu * omega),
                 target=target or None)


def node_link(cfg: RunConfig):
    """The protocol and, unless --no-auth, the authenticator of a node."""
    from .protocol import Link, load_protocol
    from .secoc import Authenticator, read_key_file
    proto = load_protocol(cfg.dbc)
    if cfg.auth and not cfg.key_file:
        raise ParameterError("authenticated frames need a key: --key-file FILE "
                             "(make one with `ppaftc hil keygen FILE`) or --no-auth")
    if not cfg.auth:
        return Link(proto)
    return Link(proto, Authenticator(read_key_file(cfg.key_file), window=cfg.window()))


def node_bus(cfg: RunConfig, seed_offset: int, accept_ids):
    """The node's bus: acceptance filters for the IDs it reads, then the faults."""
    from .bus import open_bus
    from .faults import FaultyBus
    bus = open_bus(cfg.bus, fd=cfg.auth, accept_ids=accept_ids, fs_hz=cfg.fs_hz)
    return FaultyBus(bus, cfg.faults, seed_offset) if cfg.faults.any else bus


def config_hash(cfg: RunConfig, link) -> int:
    return cfg.config_hash(Path(link.proto.path).read_bytes())


def set_realtime_priority(priority: int) -> None:
    """SCHED_FIFO at ``priority`` (1-99) for this process and the threads it starts
    from now on: the scheduler then runs it before ordinary processes, which is
    what a real-time node needs on a busy machine.  Needs root or CAP_SYS_NICE."""
    if not 1 <= priority <= 99:
        raise ParameterError(f"the real-time priority must be 1-99, got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        raise ParameterError(f"cannot set SCHED_FIFO priority {priority} "
                             f"(needs root or CAP_SYS_NICE): {exc}") from None
