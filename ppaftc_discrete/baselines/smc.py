"""Sliding-mode control with a boundary layer, on the nominal motor model.

With e = y - y_d, e' = ydot_hat - y_d' and the surface s = e' + lam e:

    v = [ y_d'' - lam e' + a_nom ydot_hat - K sat(s / phi) ] / b_nom,   |v| <= v_max

The first three terms are the equivalent control of the nominal model
y'' = b_nom v - a_nom y' (a_nom = D/J = 2, b_nom = k psi / J = 0.36, the same
nominal gain the PPAFTC observer uses); K covers what the model leaves out
(friction, dead zone, faults, disturbances); the boundary layer phi replaces
sign(s) by a saturation so the sampled loop does not chatter.  ydot_hat is the
filtered difference of y (``VelocityFilter``).
"""
from __future__ import annotations

from dataclasses import dataclass

from ..plant import nominal_input_gain
from ..ops import SCALAR, Ops
from ._common import VelocityFilter, baseline_telemetry, saturate, validate_positive


@dataclass(frozen=True)
class SMCConfig:
    lam: float = 20.0            # 1/s, slope of the sliding surface
    switching_gain: float = 80.0  # K, rad/s^2
    boundary_layer: float = 0.1  # phi, rad/s
    a_nom: float = 2.0           # D/J of the nominal model
    b_nom: float = nominal_input_gain()   # k psi / J of the nominal model
    tau_d: float = 0.002         # s, low pass of the speed estimate
    v_max: float = 100.0         # V

    def __post_init__(self) -> None:
        validate_positive(self, "smc", ("lam", "switching_gain", "boundary_layer", "b_nom",
                                        "tau_d", "v_max"))


@dataclass(frozen=True, slots=True)
class SMCState:
    h: float
    speed: VelocityFilter = VelocityFilter()
    e: float = 0.0
    s: float = 0.0
    saturated: bool = False


def init(cfg: SMCConfig, fs_hz: float) -> SMCState:
    return SMCState(h=1.0 / fs_hz)


def step(cfg: SMCConfig, st: SMCState, y: float, ref: tuple[float, float, float],
         ops: Ops = SCALAR):
    yd, dyd, ddyd = ref
    speed = st.speed.update(y, st.h, cfg.tau_d, ops)
    e = y - yd
    de = speed.ydot - dyd
    s = de + cfg.lam * e
    reach = cfg.switching_gain * saturate(s / cfg.boundary_layer, 1.0, ops)
    v_raw = (ddyd - cfg.lam * de + cfg.a_nom * speed.ydot - reach) / cfg.b_nom
    v = saturate(v_raw, cfg.v_max, ops)
    return v, SMCState(st.h, speed, e, s, v != v_raw)


def telemetry(st: SMCState):
    return baseline_telemetry(st.speed.y_prev, st.speed.ydot, st.e, st.saturated, z2=st.s)
