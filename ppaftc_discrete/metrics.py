"""Scalar figures of merit of a run, the keys of ``ppaftc simulate --json``.

One implementation for every loop: ``MetricSums`` holds what the metrics need
of N runs, ``accumulate`` folds a block of samples into it (a whole stored
trace at once for ``simulate``, a few hundred samples at a time for the
vectorised sweep, which stores no trace), and ``finish`` turns it into the
metric dicts.  ``run_metrics`` is the one-trace case.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .simulate import Trace

STEADY_FROM_S = 5.0


@dataclass(frozen=True)
class SampleBlock:
    """B consecutive samples of N runs: t (B,); mu (B,) or (B, N); the others (B, N).

    ``alive`` is False for samples after a run diverged (the sweep keeps stepping
    frozen loops; they must not count)."""

    t: np.ndarray
    error: np.ndarray
    mu: np.ndarray            # the prescribed funnel
    enforced_mu: np.ndarray   # the funnel the controller enforced (effective)
    v: np.ndarray             # the command the plant got
    saturated: np.ndarray
    alive: np.ndarray


@dataclass(frozen=True)
class MetricSums:
    """Running maxima, sums and counts of N runs, each an (N,) array.

    A maximum starts at NaN (np.fmax ignores it: a maximum over no sample
    stays NaN, as np.nanmax of nothing); a last time starts at -inf (never)."""

    epsilon: float
    max_ratio: np.ndarray
    ratio_finite: np.ndarray
    max_eff_ratio: np.ndarray
    eff_ratio_finite: np.ndarray
    last_outside_eps_t: np.ndarray   # last t with |e| > epsilon
    last_left_t: np.ndarray          # last t outside the prescribed funnel
    left_count: np.ndarray
    abs_error_sum: np.ndarray
    v_finite_count: np.ndarray
    peak_v: np.ndarray
    v2_sum: np.ndarray
    steady_count: np.ndarray
    steady_max_abs_error: np.ndarray
    steady_peak_v: np.ndarray
    steady_v2_sum: np.ndarray
    steady_saturated: np.ndarray
    saturated: np.ndarray
    last_t: np.ndarray

    @classmethod
    def empty(cls, n: int, epsilon: float) -> "MetricSums":
        nan, never = np.full(n, math.nan), np.full(n, -math.inf)
        zero, count, true = np.zeros(n), np.zeros(n, np.int64), np.ones(n, bool)
        return cls(epsilon, nan, true, nan, true, never, never, count, zero, count, nan, zero,
                   count, nan, nan, zero, count, count, never)


def _last_t(mask: np.ndarray, t: np.ndarray, before: np.ndarray) -> np.ndarray:
    """The latest t (rows) where mask holds, per column; ``before`` where it never does."""
    return np.fmax(before, np.where(mask, t[:, None], -math.inf).max(axis=0, initial=-math.inf))


def _nanmax(x: np.ndarray, mask: np.ndarray, before: np.ndarray) -> np.ndarray:
    """Per column, the largest x where mask holds, ignoring NaN, and ``before``."""
    return np.fmax(before, np.fmax.reduce(np.where(mask, x, math.nan), axis=0,
                                          initial=math.nan))


def accumulate(s: MetricSums, b: SampleBlock) -> MetricSums:
    """``s`` with the samples of ``b`` folded in (samples in time order, blocks too)."""
    alive = b.alive
    mu = b.mu if b.mu.ndim == 2 else b.mu[:, None]
    ratio = np.abs(mu * b.error)
    eff_ratio = np.abs(b.enforced_mu * b.error)
    abs_e = np.abs(b.error)
    v_finite = alive & np.isfinite(b.v)
    steady = alive & (b.t >= STEADY_FROM_S)[:, None]
    left = alive & ~(ratio < 1.0)            # NaN counts as outside
    count = lambda m: np.count_nonzero(m, axis=0)
    return replace(
        s,
        max_ratio=_nanmax(ratio, alive, s.max_ratio),
        ratio_finite=s.ratio_finite & ~(alive & ~np.isfinite(ratio)).any(axis=0),
        max_eff_ratio=_nanmax(eff_ratio, alive, s.max_eff_ratio),
        eff_ratio_finite=s.eff_ratio_finite & ~(alive & ~np.isfinite(eff_ratio)).any(axis=0),
        last_outside_eps_t=_last_t(alive & (abs_e > s.epsilon), b.t, s.last_outside_eps_t),
        last_left_t=_last_t(left, b.t, s.last_left_t),
        left_count=s.left_count + count(left),
        abs_error_sum=(s.abs_error_sum
                       + np.where(alive & np.isfinite(abs_e), abs_e, 0.0).sum(axis=0)),
        v_finite_count=s.v_finite_count + count(v_finite),
        peak_v=_nanmax(np.abs(b.v), v_finite, s.peak_v),
        v2_sum=s.v2_sum + np.where(v_finite, b.v * b.v, 0.0).sum(axis=0),
        steady_count=s.steady_count + count(steady),
        steady_max_abs_error=_nanmax(abs_e, steady, s.steady_max_abs_error),
        steady_peak_v=_nanmax(np.abs(b.v), steady, s.steady_peak_v),
        steady_v2_sum=s.steady_v2_sum + np.where(steady, b.v * b.v, 0.0).sum(axis=0),
        steady_saturated=s.steady_saturated + count(steady & b.saturated),
        saturated=s.saturated + count(alive & b.saturated),
        last_t=_last_t(alive, b.t, s.last_t),
    )


def finish(s: MetricSums, h: float, duration_s: float, diverged_at_s: list[float | None],
           step_us: list[float], voltage_limited: bool = False) -> list[dict]:
    """The metric dict of each of the N runs.  A diverged run counts as outside the funnel.

    ``voltage_limited``: the runs had a voltage limit, so the funnel they promised
    is the effective (input-constrained) one, not the prescribed one."""
    out = []
    for i, diverged_at in enumerate(diverged_at_s):
        completed = diverged_at is None
        steady = completed and s.steady_count[i] > 0
        v_count = int(s.v_finite_count[i])
        inside = bool(completed and s.ratio_finite[i] and s.max_ratio[i] < 1.0)
        inside_eff = bool(completed and s.eff_ratio_finite[i] and s.max_eff_ratio[i] < 1.0)
        left = s.left_count[i] > 0
        out.append({
            "inside_funnel": inside,
            "max_funnel_ratio": _num(s.max_ratio[i]),
            "inside_effective_funnel": inside_eff,
            "max_effective_funnel_ratio": _num(s.max_eff_ratio[i]),
            "promised_funnel": "effective" if voltage_limited else "prescribed",
            "inside_promised_funnel": inside_eff if voltage_limited else inside,
            # from this time on the error stays inside the prescribed funnel
            "funnel_recovered_s": ((float(s.last_left_t[i]) + h if left else 0.0)
                                   if completed else None),
            "prescribed_violation_s": float(s.left_count[i]) * h,
            "settling_time_s": max(float(s.last_outside_eps_t[i]), 0.0) if completed else None,
            "steady_max_abs_error": _num(s.steady_max_abs_error[i]) if steady else None,
            "iae": _num(s.abs_error_sum[i] * h),
            "peak_command": _num(s.peak_v[i]) if v_count else None,
            "rms_command": _num(math.sqrt(s.v2_sum[i] / v_count)) if v_count else None,
            # the start-up transient dominates peak_command; this is the peak from t >= 5 s
            "steady_peak_command": _num(s.steady_peak_v[i]) if steady else None,
            "steady_rms_command": (_num(math.sqrt(s.steady_v2_sum[i] / s.steady_count[i]))
                                   if steady else None),
            "steady_saturated_fraction": (float(s.steady_saturated[i] / s.steady_count[i])
                                          if steady else None),
            "saturated_samples": int(s.saturated[i]),
            "diverged_at_s": diverged_at,
            "completed_s": float(s.last_t[i]) if completed else diverged_at,
            "duration_s": duration_s,
            "step_us": round(step_us[i], 3),
        })
    return out


def run_metrics(trace: Trace, epsilon: float, duration_s: float,
                voltage_limited: bool = False) -> dict:
    """Metrics of one stored trace (see ``finish``)."""
    column = lambda x: np.asarray(x)[:, None]
    block = SampleBlock(trace.t, column(trace.error), trace.mu, column(trace.enforced_mu),
                        column(trace.v), column(trace.saturated),
                        np.ones((len(trace.t), 1), bool))
    h = float(trace.t[1] - trace.t[0]) if len(trace.t) > 1 else 0.0
    sums = accumulate(MetricSums.empty(1, epsilon), block)
    return finish(sums, h, duration_s, [trace.diverged_at_s], [trace.step_us],
                  voltage_limited)[0]


def aggregate(runs: list[dict]) -> dict:
    """The worst of each metric over the runs of a scenario."""
    def worst(key, fn=max):
        vals = [r[key] for r in runs if r.get(key) is not None]
        return fn(vals) if len(vals) == len(runs) else None

    return {
        "inside_funnel": all(r["inside_funnel"] for r in runs),
        "max_funnel_ratio": worst("max_funnel_ratio"),
        "inside_effective_funnel": all(r.get("inside_effective_funnel", r["inside_funnel"])
                                       for r in runs),
        "max_effective_funnel_ratio": worst("max_effective_funnel_ratio"),
        "inside_promised_funnel": all(r.get("inside_promised_funnel", r["inside_funnel"])
                                      for r in runs),
        "funnel_recovered_s": worst("funnel_recovered_s"),
        "prescribed_violation_s": worst("prescribed_violation_s"),
        "steady_rms_command": worst("steady_rms_command"),
        "steady_saturated_fraction": worst("steady_saturated_fraction"),
        "settling_time_s": worst("settling_time_s"),
        "steady_max_abs_error": worst("steady_max_abs_error"),
        "iae": worst("iae"),
        "peak_command": worst("peak_command"),
        "rms_command": worst("rms_command"),
        "steady_peak_command": worst("steady_peak_command"),
        "saturated_samples": sum(r["saturated_samples"] for r in runs),
        "diverged": any(r["diverged_at_s"] is not None for r in runs),
        "step_us": round(sum(r["step_us"] for r in runs) / len(runs), 3),
    }


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None
