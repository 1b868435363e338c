"""The discrete PPAFTC loop over many scenarios at once, on numpy arrays.

The robustness sweep runs thousands of closed loops that share the controller
configuration, the funnel, the reference and the time grid, and differ in
their plant, actuator chain, faults, disturbances and initial state.  Nothing
of the law or of the plant is restated here: the controller is the
arithmetic's batch step (the float law over numpy arrays, or the compiled
fixed-point kernel over an array of states) and the plant is
``loop.PlantProcess`` over a list of plants, with the same drive.  What this
file adds is the loop, the freezing of a loop that diverges, and the feeding of
``metrics.accumulate`` (the one implementation of the metrics, which
``metrics.run_metrics`` applies to a stored trace) with blocks of samples
instead of a stored trace.

The float loop over arrays is not bit-identical with the scalar one: numpy's
vectorised tanh/sin/cos may differ from libm's by an ulp, and the closed loop
carries those ulps along; ``tests/test_sweep.py`` bounds the gap in y.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .arithmetic import FLOAT, Arithmetic
from .controller import ControllerConfig, effective_funnel
from .drive import DriveConfig
from .errors import ParameterError
from .funnel import funnel
from .loop import PlantProcess, default_substeps, diverged, sample_count
from .metrics import MetricSums, SampleBlock, accumulate, finish
from .plant import PlantConfig
from .reference import ReferenceConfig, reference


# ------------------------------------------------------------------ loop


@dataclass(frozen=True)
class VectorResult:
    metrics: list[dict]          # one ``run_metrics``-shaped dict per scenario
    y: np.ndarray | None         # (samples, N) when recorded, else None
    wall_s: float
    steps: int                   # control samples per scenario


class _NoiseBlocks:
    """The white-noise samples of ``simulate`` (one seeded generator per scenario), drawn
    in blocks: ``noise(k)`` is the (N,) row of period k (k increasing)."""

    def __init__(self, plants: list[PlantConfig], block: int):
        self.gens = [np.random.default_rng(p.disturbance.seed) if p.disturbance.noise_std > 0
                     else None for p in plants]
        self.std = [p.disturbance.noise_std for p in plants]
        self.block, self.start, self.rows = block, 0, np.zeros((0, len(plants)))

    def __call__(self, k: int) -> np.ndarray:
        if k - self.start >= len(self.rows):
            self.start = k
            self.rows = np.zeros((self.block, len(self.gens)))
            for i, g in enumerate(self.gens):
                if g is not None:
                    self.rows[:, i] = g.normal(0.0, self.std[i], self.block)
        return self.rows[k - self.start]


def simulate(ctrl: ControllerConfig, plants: list[PlantConfig], ref: ReferenceConfig,
             x0: np.ndarray, duration_s: float, substeps: int | None = None,
             record_y: bool = False, progress=None, noise_block: int = 1000,
             arithmetic: Arithmetic = FLOAT, drive: DriveConfig | None = None,
             metrics_block: int = 256) -> VectorResult:
    """N closed loops of ``simulate.simulate`` at once; x0 has shape (N, 2).

    ``drive`` (None: ideal) is the physical drive of every loop, as in
    ``simulate.simulate``; the controller learns of it only through ``ctrl``
    (``drive.controller_fields``).  Sensor noise is not modelled here (the sweep
    does not draw it).  A scenario that diverges is frozen at that sample, as
    the scalar loop stops there.  The metrics are ``metrics.accumulate`` over
    blocks of ``metrics_block`` samples, so no trace is stored.
    """
    if ctrl.voltage_limit is not None and arithmetic.batch_widening is None:
        # its effective funnel would read as the prescribed one (sweep.runs_vectorized)
        raise ParameterError(f"the {arithmetic.name} batch step does not report its funnel "
                             "widening: run a voltage-limited loop one by one")
    c0 = time.perf_counter()
    h = ctrl.period_s
    n = sample_count(duration_s, ctrl.fs_hz)
    substeps = substeps or default_substeps(ctrl.fs_hz)
    count = len(plants)
    proc = PlantProcess(list(plants), x0, ctrl.fs_hz, n, substeps,
                        _NoiseBlocks(plants, noise_block), lambda k: 0.0, drive)
    st = arithmetic.batch_init(ctrl, count)
    sums = MetricSums.empty(count, ctrl.funnel.epsilon)
    rows = _BlockRows(metrics_block, count)
    alive = np.ones(count, dtype=bool)
    diverged_at = np.full(count, math.nan)
    ys = np.full((n, count), math.nan) if record_y else None
    report_every = max(1, n // 200)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(n):
            t = k * h
            x1 = proc.x1
            r = reference(ref, t)
            v, saturated, st = arithmetic.batch_step(ctrl, st, proc.measure(), r)
            v = proc.actuate(v)          # what the plant gets, as simulate records it
            mu = funnel(ctrl.funnel, t)[0]
            widening = 0.0 if arithmetic.batch_widening is None else arithmetic.batch_widening(st)
            mu_eff = effective_funnel(mu, 0.0, widening, 0.0)[0]
            if rows.add(t, x1 - r[0], mu, mu_eff, v, saturated, alive):
                sums = accumulate(sums, rows.take())
            if ys is not None:
                ys[k] = np.where(alive, x1, math.nan)
            newly = alive & diverged(v, x1, proc.x2)
            diverged_at[newly] = t
            alive &= ~newly
            proc.advance(v, keep=alive)
            if progress is not None and k % report_every == 0:
                progress(k / n)
    if rows.filled:
        sums = accumulate(sums, rows.take())
    if progress is not None:
        progress(1.0)
    wall = time.perf_counter() - c0
    step_us = 1e6 * wall / n / count
    metrics = finish(sums, h, duration_s,
                     [None if math.isnan(d) else float(d) for d in diverged_at],
                     [step_us] * count, voltage_limited=ctrl.voltage_limit is not None)
    return VectorResult(metrics, ys, wall, n)


class _BlockRows:
    """The last few samples of N loops, until ``metrics.accumulate`` takes them as a block."""

    def __init__(self, size: int, count: int):
        self.t = np.zeros(size)
        self.mu = np.zeros(size)
        self.cols = {name: np.zeros((size, count), dtype)
                     for name, dtype in (("error", float), ("enforced_mu", float), ("v", float),
                                         ("saturated", bool), ("alive", bool))}
        self.filled = 0

    def add(self, t, error, mu, enforced_mu, v, saturated, alive) -> bool:
        """Store one sample; True when the block is full."""
        i = self.filled
        self.t[i], self.mu[i] = t, mu
        for name, value in (("error", error), ("enforced_mu", enforced_mu), ("v", v),
                            ("saturated", saturated), ("alive", alive)):
            self.cols[name][i] = value
        self.filled += 1
        return self.filled == len(self.t)

    def take(self) -> SampleBlock:
        m, self.filled = self.filled, 0
        c = {name: col[:m].copy() for name, col in self.cols.items()}
        return SampleBlock(self.t[:m].copy(), c["error"], self.mu[:m].copy(), c["enforced_mu"],
                           c["v"], c["saturated"], c["alive"])
