"""Pieces every baseline shares: validation, saturation, the velocity estimate.

Every baseline measures only y (output feedback, like PPAFTC) and saturates its
command to |v| <= v_max.  PID, SMC and the Nussbaum controller estimate the
speed by a filtered difference of y (``VelocityFilter``); the MPC has its own
disturbance-augmented observer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from ..errors import ParameterError


def validate_positive(cfg, prefix: str, names: tuple[str, ...]) -> None:
    """Every float field finite, and each of ``names`` strictly positive."""
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if isinstance(value, (int, float)) and not math.isfinite(value):
            raise ParameterError(f"{prefix}.{f.name} must be finite, got {value}")
    for name in names:
        value = getattr(cfg, name)
        if not value > 0:
            raise ParameterError(f"{prefix}.{name} must be positive, got {value}")


def saturate(v: float, limit: float) -> float:
    return limit if v > limit else -limit if v < -limit else v


@dataclass(frozen=True, slots=True)
class VelocityFilter:
    """y' estimated by a difference of y through a first-order low pass.

    w_k = (y_k - y_{k-1}) / h,  ydot_k = a ydot_{k-1} + (1 - a) w_k,  a = exp(-h / tau).
    The first sample has no predecessor and gives ydot = 0.
    """

    y_prev: float = math.nan
    ydot: float = 0.0

    def update(self, y: float, h: float, tau: float) -> "VelocityFilter":
        if math.isnan(self.y_prev):
            return VelocityFilter(y, 0.0)
        a = math.exp(-h / tau)
        return VelocityFilter(y, a * self.ydot + (1.0 - a) * (y - self.y_prev) / h)


def baseline_telemetry(x1_hat: float, x2_hat: float, e: float, saturated: bool,
                       z2: float = math.nan):
    """The ``Telemetry`` of a baseline: the fields it has no counterpart for are NaN."""
    from ..arithmetic import Telemetry
    nan = math.nan
    return Telemetry(x1_hat, x2_hat, nan, nan, nan, nan, nan, e, z2, saturated)
