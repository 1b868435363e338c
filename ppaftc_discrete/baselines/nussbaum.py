"""Adaptive backstepping with a Nussbaum gain (unknown control gain).

The control gain b of y'' = b v + f is treated as unknown in size and sign;
a Nussbaum function N(zeta) = zeta^2 cos(zeta) takes its place:

    z1 = y - y_d,            alpha1 = y_d' - c1 z1
    z2 = ydot_hat - alpha1,  alpha1' = y_d'' - c1 (ydot_hat - y_d')
    abar = c2 z2 + z1 - alpha1' + a_nom ydot_hat
    v = N(zeta) abar,        zeta' = gamma z2 abar - sigma (zeta - zeta0)

zeta0 = pi starts N on its negative branch (N(pi) = -pi^2), the right sign for
b > 0, so the gain search does not begin by pushing the wrong way.  The
leakage sigma keeps zeta bounded when friction and faults keep z2 from
reaching zero (without it zeta drifts until N changes sign).  ydot_hat is the
filtered difference of y (``VelocityFilter``); |v| <= v_max.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ParameterError
from ..ops import SCALAR, Ops
from ._common import VelocityFilter, baseline_telemetry, saturate, validate_positive


def nussbaum_gain(zeta: float, ops: Ops = SCALAR) -> float:
    return zeta * zeta * ops.cos(zeta)


@dataclass(frozen=True)
class NussbaumConfig:
    c1: float = 20.0
    c2: float = 160.0
    gamma: float = 1e-3
    sigma: float = 0.1           # 1/s, leakage of zeta towards zeta0
    zeta0: float = math.pi
    a_nom: float = 2.0           # D/J, the only model knowledge it uses
    tau_d: float = 0.002         # s, low pass of the speed estimate
    v_max: float = 100.0         # V

    def __post_init__(self) -> None:
        validate_positive(self, "nussbaum", ("c1", "c2", "gamma", "tau_d", "v_max"))
        if self.sigma < 0:
            raise ParameterError(f"nussbaum.sigma must be >= 0, got {self.sigma}")


@dataclass(frozen=True, slots=True)
class NussbaumState:
    h: float
    zeta: float
    speed: VelocityFilter = VelocityFilter()
    e: float = 0.0
    z2: float = 0.0
    saturated: bool = False


def init(cfg: NussbaumConfig, fs_hz: float) -> NussbaumState:
    return NussbaumState(h=1.0 / fs_hz, zeta=cfg.zeta0)


def step(cfg: NussbaumConfig, st: NussbaumState, y: float, ref: tuple[float, float, float],
         ops: Ops = SCALAR):
    yd, dyd, ddyd = ref
    speed = st.speed.update(y, st.h, cfg.tau_d, ops)
    z1 = y - yd
    alpha1 = dyd - cfg.c1 * z1
    z2 = speed.ydot - alpha1
    dalpha1 = ddyd - cfg.c1 * (speed.ydot - dyd)
    abar = cfg.c2 * z2 + z1 - dalpha1 + cfg.a_nom * speed.ydot
    v_raw = nussbaum_gain(st.zeta, ops) * abar
    v = saturate(v_raw, cfg.v_max, ops)
    zeta = st.zeta + st.h * (cfg.gamma * z2 * abar - cfg.sigma * (st.zeta - cfg.zeta0))
    return v, NussbaumState(st.h, zeta, speed, z1, z2, v != v_raw)


def telemetry(st: NussbaumState):
    return baseline_telemetry(st.speed.y_prev, st.speed.ydot, st.e, st.saturated, z2=st.z2)
