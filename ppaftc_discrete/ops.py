"""The arithmetic the float law is written over: scalars (math) or numpy arrays.

``controller.evaluate_law`` and ``controller.controller_step`` are written once
against this small interface.  ``SCALAR`` runs one closed loop at Python-float
speed (the sampled loop, the HIL node, the solve_ivp reference); ``ARRAY`` runs
thousands of scenarios at once on numpy arrays (the robustness sweep).  Both
give the same floats up to the last ulp of numpy's vectorised tanh/sqrt.

Only the operations the law needs are here; every one is elementwise and has
the same meaning for a float and an array (``where`` evaluates both branches,
so a branch must be safe to evaluate where it is not selected).
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass(frozen=True)
class Ops:
    name: str
    tanh: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    cosh: Callable[[Any], Any]
    abs: Callable[[Any], Any]
    where: Callable[[Any, Any, Any], Any]
    maximum: Callable[[Any, Any], Any]
    clip: Callable[[Any, Any, Any], Any]
    copysign: Callable[[Any, Any], Any]
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    mod: Callable[[Any, Any], Any]
    minimum: Callable[[Any, Any], Any]
    round: Callable[[Any], Any]
    isfinite: Callable[[Any], Any]
    floor: Callable[[Any], Any]
    # the arithmetic of the terms that depend on time only, which every loop shares
    # (the funnel of t): None means these ops themselves
    time_ops: "Ops | None" = None

    @property
    def time(self) -> "Ops":
        return self if self.time_ops is None else self.time_ops


def _where(cond, a, b):
    return a if cond else b


def _clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


SCALAR = Ops("scalar", math.tanh, math.sqrt, math.cosh, abs, _where, max, _clip, math.copysign,
             math.sin, math.cos, operator.mod, min, round, math.isfinite, math.floor)
ARRAY = Ops("array", np.tanh, np.sqrt, np.cosh, np.abs, np.where, np.maximum, np.clip,
            np.copysign, np.sin, np.cos, np.mod, np.minimum, np.round, np.isfinite,
            np.floor, time_ops=SCALAR)
