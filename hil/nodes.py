"""What the emulator and controller processes share: files they leave behind
for the launcher, and the Trace view of an emulator run."""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from ppaftc_discrete.funnel import funnel
from ppaftc_discrete.reference import reference
from ppaftc_discrete.scenario import RunSpec
from ppaftc_discrete.simulate import Trace

from ppaftc_discrete.errors import ParameterError

from .emulator import EmulatorCounts, EmulatorResult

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


def emulator_trace(result: EmulatorResult, spec: RunSpec, step_us: float) -> Trace:
    """The emulator's record as a simulation Trace (the controller's internals are
    not in it: NaN), so the metrics and plots of ``ppaftc simulate`` apply as they are."""
    n = len(result.t)
    yd = np.array([reference(spec.reference, t)[0] for t in result.t])
    mu = np.array([funnel(spec.funnel, t)[0] for t in result.t])
    nan = np.full(n, np.nan)
    saturated = (result.command_flags >= 0) & ((result.command_flags & 1) != 0)
    return Trace(t=result.t, y=result.y, x2=result.x2, yd=yd, mu=mu, v=result.v, x1_hat=nan,
                 x2_hat=nan, z1=nan, z2=nan, D1_hat=nan, xi_hat=nan, Xi_hat=nan,
                 theta_hat=np.full((n, 2), np.nan), saturated=saturated,
                 diverged_at_s=result.diverged_at_s, step_us=step_us)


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
