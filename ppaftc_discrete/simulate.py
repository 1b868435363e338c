"""Sampled-data closed loop: controller step -> zero-order hold -> plant RK4.

The controller samples y at t_k = k h, computes v_k, and v_k is held over
[t_k, t_k + h) while the plant is integrated by RK4 on ``substeps`` equal
sub-intervals.  The white-noise part of the disturbance is drawn once per
period from a seeded generator, so a run is reproducible.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .arithmetic import FLOAT, Arithmetic
from .controller import ControllerConfig, effective_funnel
from .drive import DriveConfig
from .funnel import funnel
from .loop import (PlantProcess, check_run_size, default_substeps, diverged, draw_noise,
                   sample_count)
from .plant import PlantConfig
from .reference import ReferenceConfig, reference

@dataclass(frozen=True)
class Signals:
    """What every closed-loop result holds, one row per sample time t."""

    t: np.ndarray
    y: np.ndarray
    x2: np.ndarray
    yd: np.ndarray
    mu: np.ndarray
    v: np.ndarray

    @property
    def error(self) -> np.ndarray:
        return self.y - self.yd


@dataclass(frozen=True)
class Trace(Signals):
    """Recorded signals of one sampled-data run."""

    x1_hat: np.ndarray
    x2_hat: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    D1_hat: np.ndarray
    xi_hat: np.ndarray
    Xi_hat: np.ndarray
    theta_hat: np.ndarray        # shape (n, 2)
    saturated: np.ndarray
    diverged_at_s: float | None  # None when the run finished normally
    step_us: float               # mean wall time of one controller step
    # the funnel the controller enforced (input-constrained: wider while saturated);
    # None = the prescribed one
    mu_eff: np.ndarray | None = None
    # what the arithmetic measured on its target (Arithmetic.figures: processor in the
    # loop, instructions per step inside the emulated core); None: nothing
    target: dict | None = None

    @property
    def enforced_mu(self) -> np.ndarray:
        return self.mu if self.mu_eff is None else self.mu_eff


@dataclass(frozen=True)
class Quantiser:
    """A value carried as a scaled integer: ``raw * resolution`` with raw in
    [raw_min, raw_max].  Used by the simulation and by the CAN protocol alike,
    so that both see exactly the same numbers."""

    resolution: float
    raw_min: int
    raw_max: int


def quantise(q: Quantiser | None, x: float) -> float:
    """x rounded to the nearest step of ``q`` and clamped to its range (None: x).

    Non-finite values pass through unchanged, so divergence is still detected."""
    if q is None or not math.isfinite(x):
        return x
    raw = min(max(round(x / q.resolution), q.raw_min), q.raw_max)
    return raw * q.resolution


# the columns of one recorded sample, in the order the loop writes them
_RECORDED = ("t", "y", "x2", "yd", "mu", "v", "x1_hat", "x2_hat", "z1", "z2", "D1_hat", "xi_hat",
             "Xi_hat", "theta1_hat", "theta2_hat", "saturated", "omega")


def simulate(ctrl: ControllerConfig, plant: PlantConfig, ref: ReferenceConfig,
             x0: tuple[float, float], duration_s: float, substeps: int | None = None,
             sensor_noise_std: float = 0.0, progress=None,
             arithmetic: Arithmetic = FLOAT, sensor_quantiser: Quantiser | None = None,
             command_quantiser: Quantiser | None = None,
             drive: DriveConfig | None = None) -> Trace:
    """Run the closed loop for ``duration_s`` and return its trace.

    ``arithmetic`` picks the controller implementation (float64 or fixed point).
    ``sensor_quantiser`` / ``command_quantiser`` (default None: exact) round y
    before the controller and v before the plant, as a transport of scaled
    integers (the CAN frames of ``hil``) does; the trace records the v the plant got.

    ``drive`` (default None: the ideal drive of the paper) puts a physical drive
    between controller and motor: the encoder counter reads y, the H-bridge clamps
    (and PWM-rounds) v, and the command reaches the motor ``delay_samples`` later.
    The controller learns of the drive only through ``ctrl`` (see
    ``drive.controller_fields``).

    ``progress``, when given, is called with the fraction done (0..1) now and then.
    """
    h = ctrl.period_s
    substeps = substeps or default_substeps(ctrl.fs_hz)
    check_run_size(duration_s, ctrl.fs_hz, substeps)
    n = sample_count(duration_s, ctrl.fs_hz)
    noise, sensor = draw_noise(plant, sensor_noise_std, n)
    rec = np.full((n, len(_RECORDED)), np.nan)
    proc = PlantProcess(plant, x0, ctrl.fs_hz, n, substeps, noise.tolist().__getitem__,
                        sensor.tolist().__getitem__, drive)
    st = arithmetic.init(ctrl)
    tel = arithmetic.telemetry(st)
    diverged_at = None
    ctrl_time = 0.0
    report_every = max(1, n // 100)
    k = 0
    for k in range(n):
        t = k * h
        r = reference(ref, t)
        x1, x2 = proc.x1, proc.x2
        y_meas = quantise(sensor_quantiser, proc.measure())
        c0 = time.perf_counter()
        v, st_next = arithmetic.step(ctrl, st, y_meas, r)
        ctrl_time += time.perf_counter() - c0
        v = proc.actuate(quantise(command_quantiser, v))
        mu = funnel(ctrl.funnel, t)[0]
        tel_next = arithmetic.telemetry(st_next)
        rec[k] = (t, x1, x2, r[0], mu, v, tel.x1_hat, tel.x2_hat, tel_next.z1, tel_next.z2,
                  tel.D1_hat, tel.xi_hat, tel.Xi_hat, tel.theta1_hat, tel.theta2_hat,
                  1.0 if tel_next.saturated else 0.0, tel_next.funnel_widening)
        st, tel = st_next, tel_next
        if diverged(v, x1, x2):
            diverged_at = t
            break
        proc.advance(v)
        if progress is not None and k % report_every == 0:
            progress(k / n)
    col = dict(zip(_RECORDED, rec[: k + 1].T))
    if progress is not None:
        progress(1.0)
    return Trace(t=col["t"], y=col["y"], x2=col["x2"], yd=col["yd"], mu=col["mu"], v=col["v"],
                 x1_hat=col["x1_hat"], x2_hat=col["x2_hat"], z1=col["z1"], z2=col["z2"],
                 D1_hat=col["D1_hat"], xi_hat=col["xi_hat"], Xi_hat=col["Xi_hat"],
                 theta_hat=np.stack([col["theta1_hat"], col["theta2_hat"]], axis=1),
                 saturated=col["saturated"] > 0.5, diverged_at_s=diverged_at,
                 step_us=1e6 * ctrl_time / (k + 1),
                 mu_eff=None if drive is None
                 else effective_funnel(col["mu"], 0.0, col["omega"], 0.0)[0],
                 target=arithmetic.figures(st) if arithmetic.figures is not None else None)
