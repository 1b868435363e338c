"""Discrete PID with a filtered derivative and back-calculation anti-windup.

With r = y_d - y (the tracking error, sign as the command acts):

    v_raw = Kp r + q + Kd (y_d' - ydot_hat)
    v     = sat(v_raw, v_max)
    q    <- q + h (Ki r + (v - v_raw) / Tt)       (back-calculation, Tt = tracking time)

ydot_hat is the filtered difference of y (``VelocityFilter``, time constant
tau_d); the derivative acts on the measurement, with the known y_d' added, so a
reference step does not kick the command.  Defaults: ``docs/baselines.md``
(tuned by ``python -m ppaftc.discrete.baselines.tune``).
"""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import ParameterError
from ..ops import SCALAR, Ops
from ._common import VelocityFilter, baseline_telemetry, saturate, validate_positive


@dataclass(frozen=True)
class PIDConfig:
    kp: float = 4000.0
    ki: float = 40000.0
    kd: float = 200.0
    tau_d: float = 0.002          # s, low pass of the speed estimate
    tracking_time: float = 0.01   # s, anti-windup back-calculation Tt
    v_max: float = 100.0          # V, symmetric command limit

    def __post_init__(self) -> None:
        validate_positive(self, "pid", ("kp", "tau_d", "tracking_time", "v_max"))
        for name in ("ki", "kd"):
            if getattr(self, name) < 0:
                raise ParameterError(f"pid.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True, slots=True)
class PIDState:
    h: float
    q: float = 0.0
    speed: VelocityFilter = VelocityFilter()
    e: float = 0.0
    saturated: bool = False


def init(cfg: PIDConfig, fs_hz: float) -> PIDState:
    return PIDState(h=1.0 / fs_hz)


def step(cfg: PIDConfig, st: PIDState, y: float, ref: tuple[float, float, float],
         ops: Ops = SCALAR):
    yd, dyd, _ = ref
    speed = st.speed.update(y, st.h, cfg.tau_d, ops)
    r = yd - y
    v_raw = cfg.kp * r + st.q + cfg.kd * (dyd - speed.ydot)
    v = saturate(v_raw, cfg.v_max, ops)
    q = st.q + st.h * (cfg.ki * r + (v - v_raw) / cfg.tracking_time)
    return v, PIDState(st.h, q, speed, -r, v != v_raw)


def telemetry(st: PIDState):
    return baseline_telemetry(st.speed.y_prev, st.speed.ydot, st.e, st.saturated)

