"""Funnel (prescribed-performance) functions of the paper, section 2.2.

A funnel function mu(t) has mu(0) = 0, is positive and bounded with a bounded
derivative, and reaches 1/epsilon by the settling time Ts.  The invariant the
controller keeps is mu(t) * |e(t)| < 1, so the error bound is 1/mu(t).

Two forms are offered:

* ``"polynomial"`` (form A):  mu = (1/eps) * (1 - ((Ts - t)/Ts)**p) for t < Ts,
  1/eps afterwards, p an integer >= 2.
* ``"rational"`` (form B):    mu = t / (eps * ((1 - rho) t + rho Ts)), rho in (0, 1).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ParameterError
from .ops import SCALAR, Ops
from .validation import require_finite, require_int

FORMS = ("polynomial", "rational")
# Numeric limits: beyond them mu' and mu'' (which divide by eps (rho Ts)**3) leave
# the float range.  A funnel that settles in a microsecond or in eleven days is no
# prescribed performance anyway.
SETTLING_TIME_RANGE_S = (1e-6, 1e6)
MIN_EPSILON = 1e-9
MIN_RHO = 1e-6


@dataclass(frozen=True)
class FunnelConfig:
    """Parameters of one funnel function (validated on construction)."""

    form: str = "rational"
    epsilon: float = 0.05
    settling_time_s: float = 4.0
    p: int = 2
    rho: float = 0.2

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise ParameterError(f"funnel.form must be one of {FORMS}, got {self.form!r}")
        for name in ("epsilon", "settling_time_s", "rho"):
            require_finite(getattr(self, name), f"funnel.{name}")
        require_int(self.p, "funnel.p")
        if not (MIN_EPSILON <= self.epsilon < 1.0):
            raise ParameterError(
                f"funnel.epsilon must lie in [{MIN_EPSILON:g}, 1), got {self.epsilon}")
        ts_min, ts_max = SETTLING_TIME_RANGE_S
        if not ts_min <= self.settling_time_s <= ts_max:
            raise ParameterError(f"funnel.settling_time_s must lie in [{ts_min:g}, {ts_max:g}] s, "
                                 f"got {self.settling_time_s}")
        if self.form == "polynomial":
            if isinstance(self.p, bool) or int(self.p) != self.p or self.p < 2:
                raise ParameterError(f"funnel.p must be an integer >= 2, got {self.p}")
        if self.form == "rational" and not (MIN_RHO <= self.rho < 1.0):
            raise ParameterError(f"funnel.rho must lie in [{MIN_RHO:g}, 1), got {self.rho}")

    @property
    def mu_max(self) -> float:
        """Supremum of mu over t >= 0 (the tightest error bound is 1/mu_max)."""
        if self.form == "polynomial":
            return 1.0 / self.epsilon
        return 1.0 / (self.epsilon * (1.0 - self.rho))


def funnel(cfg: FunnelConfig, t, ops: Ops = SCALAR) -> tuple:
    """Return (mu, mu', mu'') at time t (clamped to t >= 0).

    Written without branches on t, over ``ops`` (SCALAR for a float t), so that
    the float32 kernel generator can trace it (firmware_model/trace.py)."""
    t = ops.maximum(t, 0.0)
    eps, ts = cfg.epsilon, cfg.settling_time_s
    if cfg.form == "polynomial":
        p = int(cfg.p)
        x = ops.minimum(t / ts, 1.0)
        r = 1.0 - x                     # (Ts - t) / Ts, 0 from Ts on
        mu = _one_minus_power(x, r, p) / eps
        dmu = p * r ** (p - 1) / (eps * ts)
        ddmu = ops.where(x < 1.0, -p * (p - 1) * r ** (p - 2) / (eps * ts * ts), 0.0)
        return mu, dmu, ddmu
    rho = cfg.rho
    den = (1.0 - rho) * t + rho * ts
    mu = t / (eps * den)
    dmu = rho * ts / (eps * den * den)
    ddmu = -2.0 * (1.0 - rho) * rho * ts / (eps * den ** 3)
    return mu, dmu, ddmu


# (keeps the unselected branch of funnel_log_rate finite at t <= 0)
_T_TINY = 1e-300


def funnel_log_rate(cfg: FunnelConfig, t, ops: Ops = SCALAR):
    """mu'/mu, the relative rate at which the funnel closes.

    It behaves like 1/t near t = 0 (mu(0) = 0), which is why the paper's
    cancellation term (mu'/mu) e needs care once sampled.  Returns +inf at t <= 0.
    """
    positive = t > 0.0
    t = ops.maximum(t, _T_TINY)
    if cfg.form == "polynomial":
        ts = cfg.settling_time_s
        p = int(cfg.p)
        x = ops.minimum(t / ts, 1.0)
        r = 1.0 - x
        rate = p * r ** (p - 1) / (ts * _one_minus_power(x, r, p))   # 0 from Ts on
    else:
        rho, ts = cfg.rho, cfg.settling_time_s
        rate = rho * ts / (t * ((1.0 - rho) * t + rho * ts))
    return ops.where(positive, rate, math.inf)


def _one_minus_power(x, r, p: int):
    """1 - r**p for r = 1 - x, as x (1 + r + ... + r**(p-1)): no cancellation for
    small x (keeps mu > 0 for t > 0) and no transcendental function."""
    total = 1.0
    for _ in range(p - 1):
        total = total * r + 1.0
    return x * total
