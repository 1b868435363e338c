"""The DC-motor plant of the paper's section 4, with its actuator chain.

    J y'' = k u - D y' - F_f + Delta(t),  F_f = f_c * tanh(f_s * y')

    x1' = x2
    x2' = (k/J) u - (D/J) x2 - (1/J) F_f + Delta(t)/J

The controller's command v passes through the dead zone H, then the gain and
bias faults:  u = B(t) * H(v) + Jb(t).  (Jb is the bias fault, not the inertia.)

Everything here is a pure function of explicit configuration objects; the
random part of the disturbance (white noise) is drawn by the caller and passed
in, so that a simulation is reproducible from its seed.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ParameterError
from .ops import ARRAY, SCALAR, Ops
from .validation import require_finite, require_int, require_pair


def _finite(obj, names: tuple[str, ...], prefix: str) -> None:
    for name in names:
        require_finite(getattr(obj, name), f"{prefix}.{name}")


@dataclass(frozen=True)
class MotorConfig:
    torque_constant: float = 0.3       # k
    inertia: float = 1.0               # J
    viscous_friction: float = 2.0      # D
    coulomb_friction: float = 1.0      # f_c, size of the smooth Coulomb term
    coulomb_slope: float = 700.0       # f_s in tanh(f_s * x2)

    def __post_init__(self) -> None:
        _finite(self, ("torque_constant", "inertia", "viscous_friction",
                       "coulomb_friction", "coulomb_slope"), "motor")
        if self.inertia <= 0:
            raise ParameterError("motor.inertia must be positive")
        if self.torque_constant <= 0:
            raise ParameterError("motor.torque_constant must be positive (known control direction)")
        if self.viscous_friction < 0 or self.coulomb_friction < 0 or self.coulomb_slope < 0:
            raise ParameterError("motor friction coefficients must be >= 0")


@dataclass(frozen=True)
class DeadZoneConfig:
    slope: float = 1.2        # psi
    b_left: float = 0.2       # upper break point b_l (the paper's notation)
    b_right: float = -0.2     # lower break point b_r

    def __post_init__(self) -> None:
        _finite(self, ("slope", "b_left", "b_right"), "dead_zone")
        if self.slope <= 0:
            raise ParameterError("dead_zone.slope (psi) must be positive")
        if self.b_right > self.b_left:
            raise ParameterError("dead_zone.b_right must be <= dead_zone.b_left")


@dataclass(frozen=True)
class FaultConfig:
    """B(t) = gain_offset + gain_amplitude sin(gain_omega t) and
    Jb(t) = bias_offset + bias_amplitude sin(bias_omega t) + sum of bias steps,
    both active from ``onset_s`` on (B = 1, Jb = 0 before)."""

    onset_s: float = 0.0
    gain_offset: float = 0.8
    gain_amplitude: float = 0.1
    gain_omega: float = 0.5
    bias_offset: float = 0.15
    bias_amplitude: float = 0.5
    bias_omega: float = 1.5
    # (time_s, height) pairs: Jb gains `height` from `time_s` on (unit steps H(t - time_s)).
    bias_steps: tuple[tuple[float, float], ...] = ()

    @property
    def bias_step_time(self) -> tuple[float, ...]:
        return tuple(float(when) for when, _ in self.bias_steps)

    @property
    def bias_step_height(self) -> tuple[float, ...]:
        return tuple(float(height) for _, height in self.bias_steps)

    def __post_init__(self) -> None:
        _finite(self, ("onset_s", "gain_offset", "gain_amplitude", "gain_omega",
                       "bias_offset", "bias_amplitude", "bias_omega"), "fault")
        if self.gain_offset - abs(self.gain_amplitude) <= 0:
            raise ParameterError(
                "fault: the gain B(t) must stay positive (gain_offset > |gain_amplitude|)")
        for i, step in enumerate(self.bias_steps):
            require_pair(step, f"fault.bias_steps[{i}] (time_s, height)")


@dataclass(frozen=True)
class DisturbanceConfig:
    """Delta(t): rectangular pulses, a cosine and zero-order-held white noise."""

    pulse_amplitude: float = 0.0
    pulse_period_s: float = 2.0
    pulse_width_s: float = 0.1
    pulse_start_s: float = 0.0
    cos_amplitude: float = 0.0
    cos_omega: float = 1.0
    noise_std: float = 0.0       # held constant over each control period
    seed: int = 0

    def __post_init__(self) -> None:
        _finite(self, ("pulse_amplitude", "pulse_period_s", "pulse_width_s",
                       "pulse_start_s", "cos_amplitude", "cos_omega", "noise_std"),
                "disturbance")
        if self.pulse_period_s <= 0 or not (0 <= self.pulse_width_s <= self.pulse_period_s):
            raise ParameterError("disturbance: need pulse_period_s > 0 and 0 <= pulse_width_s <= period")
        if self.noise_std < 0:
            raise ParameterError("disturbance.noise_std must be >= 0")
        require_int(self.seed, "disturbance.seed", minimum=0)


@dataclass(frozen=True)
class PlantConfig:
    motor: MotorConfig = field(default_factory=MotorConfig)
    dead_zone: DeadZoneConfig = field(default_factory=DeadZoneConfig)
    fault: FaultConfig = field(default_factory=FaultConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)


def nominal_input_gain(motor: MotorConfig = MotorConfig(),
                       dead_zone: DeadZoneConfig = DeadZoneConfig()) -> float:
    """b_nom = (k/J) psi: the input gain of the healthy actuator (0.36 for the paper's motor),
    the nominal model of the observer and of the model-based baselines."""
    return motor.torque_constant / motor.inertia * dead_zone.slope


def actuator_gain_lower_bound(motor: MotorConfig, gain_min: float, slope_min: float) -> float:
    """a0 = inf (k/J) B psi: the weakest input gain of a fault envelope.

    The controller's observer assumes the input gain ``input_gain_nominal``;
    the loop keeps its funnel when that does not exceed the weakest actual
    gain by much (docs/discrete-law.md section 6), so a0 is the value to use
    for an envelope with weak actuators.
    """
    if not (0 < gain_min and 0 < slope_min):
        raise ParameterError("gain_min and slope_min must be positive")
    return motor.torque_constant / motor.inertia * gain_min * slope_min


# ------------------------------------------------------------------ dynamics
#
# Written once over ``ops`` (ops.py): one plant with Python floats, or N plants
# at once with numpy arrays of shape (N,) (the sweep).  The parameters are the
# flattened fields of PlantConfig (``PlantParams``); t is shared by all plants,
# a float or a column of stage times.


@dataclass(frozen=True)
class PlantParams:
    """The fields of one PlantConfig (floats) or of N of them (arrays of shape (N,)).

    Bias steps are padded to the longest list with (time = inf, height = 0),
    which never fire."""

    torque_constant: Any
    inertia: Any
    viscous_friction: Any
    coulomb_friction: Any
    coulomb_slope: Any
    slope: Any
    b_left: Any
    b_right: Any
    onset_s: Any
    gain_offset: Any
    gain_amplitude: Any
    gain_omega: Any
    bias_offset: Any
    bias_amplitude: Any
    bias_omega: Any
    bias_step_time: tuple       # K entries, each a float or an (N,) array
    bias_step_height: tuple
    pulse_amplitude: Any
    pulse_period_s: Any
    pulse_width_s: Any
    pulse_start_s: Any
    cos_amplitude: Any
    cos_omega: Any

    @property
    def n(self) -> int:
        return len(self.inertia)


_PARTS = {"motor": ("torque_constant", "inertia", "viscous_friction", "coulomb_friction",
                    "coulomb_slope"),
          "dead_zone": ("slope", "b_left", "b_right"),
          "fault": ("onset_s", "gain_offset", "gain_amplitude", "gain_omega",
                    "bias_offset", "bias_amplitude", "bias_omega"),
          "disturbance": ("pulse_amplitude", "pulse_period_s", "pulse_width_s",
                          "pulse_start_s", "cos_amplitude", "cos_omega")}


@functools.lru_cache(maxsize=256)
def plant_params(cfg: PlantConfig) -> PlantParams:
    """The parameters of one plant, as floats."""
    kwargs = {name: float(getattr(getattr(cfg, part), name))
              for part, names in _PARTS.items() for name in names}
    return PlantParams(**kwargs, bias_step_time=cfg.fault.bias_step_time,
                       bias_step_height=cfg.fault.bias_step_height)


def plant_params_of(plants: list[PlantConfig]) -> PlantParams:
    """The parameters of N plants, as arrays of shape (N,)."""
    kwargs = {name: np.array([float(getattr(getattr(p, part), name)) for p in plants])
              for part, names in _PARTS.items() for name in names}
    k = max(len(p.fault.bias_steps) for p in plants)
    time = np.full((k, len(plants)), math.inf)
    height = np.zeros((k, len(plants)))
    for i, p in enumerate(plants):
        for j, (when, size) in enumerate(p.fault.bias_steps):
            time[j, i], height[j, i] = when, size
    return PlantParams(**kwargs, bias_step_time=tuple(time), bias_step_height=tuple(height))


def _params(cfg) -> PlantParams:
    return cfg if isinstance(cfg, PlantParams) else plant_params(cfg)


# dead_zone, gain_fault, bias_fault and disturbance read only the fields they need,
# so each also takes its own part of a PlantConfig (DeadZoneConfig, FaultConfig, ...).

def dead_zone(p, v, ops: Ops = SCALAR):
    """H(v): zero between the break points, slope psi outside them."""
    return ops.where(v >= p.b_left, p.slope * (v - p.b_left),
                     ops.where(v <= p.b_right, p.slope * (v - p.b_right), 0.0))


def gain_fault(p, t, ops: Ops = SCALAR):
    """B(t): 1 before the fault's onset."""
    return ops.where(t < p.onset_s, 1.0,
                     p.gain_offset + p.gain_amplitude * ops.sin(p.gain_omega * t))


def bias_fault(p, t, ops: Ops = SCALAR):
    """Jb(t): 0 before the fault's onset."""
    bias = p.bias_offset + p.bias_amplitude * ops.sin(p.bias_omega * t)
    for step_time, height in zip(p.bias_step_time, p.bias_step_height):
        bias = bias + ops.where(t >= step_time, height, 0.0)
    return ops.where(t < p.onset_s, 0.0, bias)


def pulses(p, t, ops: Ops = SCALAR):
    """The rectangular-pulse part of Delta(t)."""
    in_pulse = ops.mod(t - p.pulse_start_s, p.pulse_period_s) < p.pulse_width_s
    on = (p.pulse_amplitude != 0.0) & (t >= p.pulse_start_s) & in_pulse
    return ops.where(on, p.pulse_amplitude, 0.0)


def disturbance(p, t, noise, ops: Ops = SCALAR):
    """Delta(t) in torque units; ``noise`` is the held white-noise sample."""
    # adding 0 * cos(...) = +-0.0 leaves Delta unchanged, so no test of cos_amplitude is needed
    return noise + pulses(p, t, ops) + p.cos_amplitude * ops.cos(p.cos_omega * t)


def actuator(cfg, t, v, ops: Ops = SCALAR):
    """u = B(t) H(v) + Jb(t): what actually drives the motor for a command v."""
    p = _params(cfg)
    return gain_fault(p, t, ops) * dead_zone(p, v, ops) + bias_fault(p, t, ops)


def acceleration(p, x2, drive, dist, ops: Ops = SCALAR):
    """x2' = (k u - D x2 - f_c tanh(f_s x2) + Delta) / J, given the drive k u and Delta:
    the one statement of the motor's dynamics (every integrator calls it)."""
    friction = p.coulomb_friction * ops.tanh(p.coulomb_slope * x2)
    return (drive - p.viscous_friction * x2 - friction + dist) / p.inertia


def plant_derivative(cfg, t, x1, x2, v, noise, ops: Ops = SCALAR):
    """(x1', x2') for a held command v."""
    p = _params(cfg)
    drive = p.torque_constant * actuator(p, t, v, ops)
    return x2, acceleration(p, x2, drive, disturbance(p, t, noise, ops), ops)


# --------------------------------------------------- one control period, RK4

def stage_times(t, period: float, substeps: int):
    """The RK4 stage times of the periods starting at t (a float or a numpy array), as
    the sub-steps form them: for sub-step i, t + i h, then + h/2 and + h.  Shape: t's
    shape plus one axis of 3 * substeps (start, middle, end of each sub-step)."""
    h = period / substeps
    starts = [t + i * h for i in range(substeps)]
    times = []
    for ti in starts:
        times += [ti, ti + 0.5 * h, ti + h]
    return np.stack(np.broadcast_arrays(*times), axis=-1)


@dataclass(frozen=True)
class TimeTerms:
    """What the plant's input and disturbance are at given times, apart from the command
    and the per-period noise: B(t), Jb(t), the pulses and the cosine of Delta(t)."""

    gain: Any
    bias: Any
    pulse: Any
    cosine: Any

    def row(self, i: int, as_list: bool) -> "TimeTerms":
        """The terms of period i (lists of floats for one plant, arrays for N)."""
        parts = (self.gain[i], self.bias[i], self.pulse[i], self.cosine[i])
        return TimeTerms(*(x.tolist() for x in parts) if as_list else parts)


def time_terms(p, t) -> TimeTerms:
    """TimeTerms at the times t (a numpy array; broadcast against array parameters)."""
    return TimeTerms(gain_fault(p, t, ARRAY), bias_fault(p, t, ARRAY), pulses(p, t, ARRAY),
                     p.cos_amplitude * np.cos(p.cos_omega * t))


def rk4_period(p: PlantParams, x1, x2, h_v, terms: TimeTerms, h: float, noise,
               ops: Ops = SCALAR):
    """Advance over one control period: RK4 sub-steps of length h with the dead-zone output
    h_v held.  ``terms`` are the TimeTerms of the period's stage times (``stage_times``)."""
    # k u and Delta at each stage time: the same float operations, in the same order,
    # as actuator() and disturbance() at that time (for N plants in one broadcast)
    if isinstance(terms.gain, np.ndarray):
        drive = p.torque_constant * (terms.gain * h_v + terms.bias)
        dist = noise + terms.pulse + terms.cosine
    else:
        drive = [p.torque_constant * (g * h_v + b) for g, b in zip(terms.gain, terms.bias)]
        dist = [noise + pu + co for pu, co in zip(terms.pulse, terms.cosine)]
    for j in range(0, len(drive), 3):
        k1 = acceleration(p, x2, drive[j], dist[j], ops)
        x2b = x2 + 0.5 * h * k1
        k2 = acceleration(p, x2b, drive[j + 1], dist[j + 1], ops)
        x2c = x2 + 0.5 * h * k2
        k3 = acceleration(p, x2c, drive[j + 1], dist[j + 1], ops)
        x2d = x2 + h * k3
        k4 = acceleration(p, x2d, drive[j + 2], dist[j + 2], ops)
        x1 = x1 + h * (x2 + 2.0 * x2b + 2.0 * x2c + x2d) / 6.0
        x2 = x2 + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
    return x1, x2


def plant_step(cfg, t: float, x1, x2, v, period: float, substeps: int, noise=0.0,
               ops: Ops = SCALAR):
    """Advance the plant over one control period with v held (zero-order hold).

    Classic RK4 on ``substeps`` equal sub-intervals.  The friction term
    tanh(700 x2) has a local time constant of about 1.4 ms, so the sub-step
    should stay near 1e-4 s or below; see docs/simulation.md for the measured
    accuracy.  (A closed loop uses ``loop.PlantProcess``, which forms the
    time-only terms of many periods at once; this is the one-period form.)
    """
    p = _params(cfg)
    times = stage_times(np.array([t]) if ops is SCALAR else np.array([[t]]), period, substeps)
    if ops is not SCALAR:
        times = times[..., None]             # (1, 3 substeps, 1) against (N,) parameters
    terms = time_terms(p, times).row(0, as_list=ops is SCALAR)
    return rk4_period(p, x1, x2, dead_zone(p, v, ops), terms, period / substeps, noise, ops)
