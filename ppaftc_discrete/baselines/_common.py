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
from ..ops import SCALAR, Ops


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


def saturate(v: float, limit: float, ops: Ops = SCALAR) -> float:
    return ops.clip(v, -limit, limit)


@dataclass(frozen=True, slots=True)
class VelocityFilter:
    """y' estimated by a difference of y through a first-order low pass.

    w_k = (y_k - y_{k-1}) / h,  ydot_k = a ydot_{k-1} + (1 - a) w_k,  a = exp(-h / tau).
    The first sample has no predecessor and gives ydot = 0.  Over ``ops.ARRAY`` y_prev
    and ydot are arrays of N loops (all loops start on the same sample).
    """

    y_prev: float = math.nan
    ydot: float = 0.0

    def update(self, y: float, h: float, tau: float, ops: Ops = SCALAR) -> "VelocityFilter":
        a = math.exp(-h / tau)
        # where evaluates both branches: on the first sample the second is NaN, unselected
        return VelocityFilter(y, ops.where(ops.isfinite(self.y_prev),
                                           a * self.ydot + (1.0 - a) * (y - self.y_prev) / h,
                                           0.0))


def baseline_telemetry(x1_hat: float, x2_hat: float, e: float, saturated: bool,
                       z2: float = math.nan):
    """The ``Telemetry`` of a baseline: the fields it has no counterpart for are NaN."""
    from ..arithmetic import Telemetry
    nan = math.nan
    return Telemetry(x1_hat, x2_hat, nan, nan, nan, nan, nan, e, z2, saturated)
