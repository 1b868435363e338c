"""The PPAFTC controller as an init/step pair over explicit config and state.

    cfg   = ControllerConfig(fs_hz=1000.0)         # immutable, validated
    state = controller_init(cfg)                   # explicit state, no globals
    v, state = controller_step(cfg, state, y, ref) # once per sample, ref = (yd, yd', yd'')

The structure follows the paper for n = 2 with the motor regressors
phi1 = 0 and phi2 = [x2_hat, tanh(f_s x2_hat)] (so rho_hat1 of eq. (32) stays 0
and is omitted).  Two laws share this code:

* ``law="literal"``: equations (13), (24), (31)-(33), (50), (52), (55) with
  forward-Euler updates.  It diverges when sampled (docs/discrete-law.md).
* ``law="discrete"``: the same equations with five changes
  (docs/discrete-law.md section 3).  Three depend on the sample period h and
  vanish as h -> 0:

  1. the tanh width of the D1 term grows so that its slope in e stays below
     ``kappa_outer / h``;
  2. the smoothing width eta of (52) grows so that the secant gain |v / z2|
     never exceeds ``kappa_inner / (h * b_nom)``: one sample never
     over-corrects z2;
  3. Delta1 (the known part of alpha1') is a one-sample difference of alpha1
     with y held, so it includes every bound exactly.

  Two do not depend on h and define the continuous-time limit (mode
  "continuous", integrated by ``continuous.py``): the start-up cancellation
  mu'/mu is capped at ``startup_rate_max``, and each adaptive law's rate is
  limited to ``adapt_rate_max``.

The observer is driven by the controller's own command through a nominal gain
``input_gain_nominal`` (the actuator output u cannot be measured).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from .errors import ParameterError
from .drive import clamp_voltage
from .funnel import FunnelConfig, funnel, funnel_log_rate
from .ops import SCALAR, Ops
from .plant import nominal_input_gain
from .validation import require_finite, require_pair

LAWS = ("discrete", "literal")
MODES = ("literal", "discrete", "continuous")
THETA_LAWS = ("corrected", "paper")
WIDENING_Z_CAP_MIN = 0.01


@dataclass(frozen=True)
class ControllerConfig:
    """Every constant the controller uses.  Defaults: the paper's section 4,
    plus our documented choices for the values it leaves out (docs/parameters.md)."""

    fs_hz: float = 1000.0
    law: str = "discrete"
    funnel: FunnelConfig = field(default_factory=FunnelConfig)
    # backstepping gains
    c1: float = 25.5
    c2: float = 10.0
    # observer (13) and its adaptive law (24); Q = diag(q11, q22)
    L1: float = 15.84
    L2: float = 80.57
    gamma0: float = 50.0
    sigma0: float = 0.05
    # "paper": (24) as printed, 2 gamma0 F P e10.  P12 = -q22/2 < 0 for every Q,
    # so (24) moves theta_hat against the output-error gradient; "corrected"
    # flips that sign (docs/discrete-law.md, section "Observer adaptation").
    theta_law: str = "corrected"
    q11: float = 1.0
    q22: float = 1.0
    regressor_friction_slope: float = 700.0
    input_gain_nominal: float = nominal_input_gain()
    # step 1 disturbance bound estimate (33)
    gamma12: float = 1.0
    sigma12: float = 0.1
    # last step (52), (55)
    gamma2: float = 0.007
    sigma2: float = 0.001
    gamma3: float = 0.007
    sigma3: float = 0.001
    eta: float = 0.5
    m: float = 0.5
    # initial values
    x_hat0: tuple[float, float] = (0.5, 0.5)
    theta_hat0: tuple[float, float] = (0.5, 0.5)
    D1_hat0: float = 0.0
    xi_hat0: float = 1.0
    Xi_hat0: float = 1.0
    # projection bounds that keep every estimate bounded
    theta_bound: float = 10.0
    D1_max: float = 10.0
    xi_min: float = 0.01
    xi_max: float = 100.0
    Xi_max: float = 10.0
    # |z1| is clamped to 1 - barrier_guard before chi = 1/(1 - z1^2)
    barrier_guard: float = 1e-3
    # sample-aware bounds of the discrete law (fractions of one sample)
    kappa_inner: float = 0.5
    kappa_outer: float = 0.3
    startup_rate_max: float = 25.0
    # rate limits of the adaptive laws (per second), so that one sample with a
    # large z2*beta cannot throw an estimate across its whole range
    adapt_rate_max: float = 50.0
    # --- the drive (docs/drive.md); the defaults are the paper's ideal drive ---
    # symmetric voltage limit of the H-bridge; None = unlimited (the paper).  The
    # command never leaves +-voltage_limit, and the observer integrates it clamped.
    voltage_limit: float | None = None
    # PWM step of the bridge in V (0: continuous); the observer integrates the rounded command
    pwm_lsb: float = 0.0
    # one encoder count in rad (0: exact sensor); the counter reads floor(y / count),
    # so the law adds half a count to centre the reading
    encoder_count_rad: float = 0.0
    # samples between computing a command and its reaching the motor; the
    # observer integrates the command actually applied over each period
    delay_samples: int = 0
    # sensor-aware bounds in physical units (None: no bound beyond the per-sample ones):
    # the inner secant gain |v / z2| in V per rad/s, and the slope of the D1 term in 1/s
    inner_gain_max: float | None = None
    outer_slope_max: float | None = None
    # the reading is known only to within +-error_deadband (half a count once
    # centred): step 1 reacts to e - clamp(e, -db, db), so a reading flickering
    # between two counts moves no command; innovation_deadband likewise on y - x1_hat
    error_deadband: float = 0.0
    innovation_deadband: float = 0.0
    encoder_interpolation: bool = False
    # input-constrained funnel: after a saturated sample the enforced funnel
    # 1/mu_eff = 1/mu + omega widens just enough to hold mu_eff|e| <= widening_z_cap;
    # unsaturated, omega decays as omega' = -widening_decay*omega - widening_return_rate
    # and reaches 0 (the prescribed funnel) in finite time
    widening_z_cap: float = 0.9
    widening_decay: float = 2.0
    widening_return_rate: float = 0.01
    # freeze every adaptive estimate (D1, xi, Xi, theta) on saturated samples
    anti_windup: bool = True
    # integral action of step 1 (docs/drive.md section 3.6): alpha1 follows y_d' - c,
    # c' = error_integral_gain e with |c| <= error_integral_limit (rad/s).  The bounded
    # gains of an encoder leave a tracking error that only a low-frequency gain removes.
    # c moves only while |e| < error_integral_zone * funnel.epsilon (within that part of
    # the final funnel: not during the start-up), the enforced funnel is the prescribed
    # one and the command is not saturated (no windup).  0: the paper's law.
    error_integral_gain: float = 0.0
    error_integral_zone: float = 0.5
    error_integral_limit: float = 1.0
    # braking curve of step 1 (docs/drive.md section 3.7): while the enforced funnel is
    # widened (omega > 0), |alpha1 - y_d'| <= sqrt(2 a_b |e|) (1 + braking_release/omega)
    # with a_b = braking_fraction * input_gain_nominal * voltage_limit, the acceleration
    # the nominal actuator has at the limit: step 1 asks for no speed of the error that
    # the drive could not take back in time.  The factor fades the curve out as the
    # funnel returns (rad), so that alpha1 does not jump when omega reaches 0.
    # None: off (the paper's law).
    braking_fraction: float | None = None
    braking_release: float = 0.005
    # flicker headroom (docs/drive.md section 3.8): the inner gain bound becomes
    # inner_gain_max * clip(flicker_headroom * (V - |v_smooth|) / V, flicker_headroom_floor, 1),
    # v_smooth a first-order low-pass (time constant flicker_headroom_tau, s) of the
    # applied command: near the rail, a one-count flicker must fit in what is left.
    # None: off.  Needs voltage_limit and inner_gain_max.
    flicker_headroom: float | None = None
    flicker_headroom_floor: float = 0.25
    flicker_headroom_tau: float = 0.02
    # slew-rate limit of the command (docs/drive.md section 3.8): it crosses from 0 to
    # voltage_limit in command_slew_time time constants of the faster of the inner loop
    # (input_gain_nominal inner_gain_max) and a third of the outer slope, around the
    # previous applied command, before the bridge (None: off).  Relative to the loops:
    # a limit slower than their response makes them limit-cycle (command_slew_rate: V/s).
    command_slew_time: float | None = None
    # derived: element (2,1) of the observer's Lyapunov matrix P, the only one (24)
    # uses, with its sign flipped when theta_law == "corrected"
    p21: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        validate_controller_config(self)
        p21 = float(self.lyapunov_P[1, 0])
        object.__setattr__(self, "p21", abs(p21) if self.theta_law == "corrected" else p21)

    @property
    def braking_accel(self) -> float | None:
        """a_b of the braking curve, rad/s^2 (None: no braking curve)."""
        if self.braking_fraction is None:
            return None
        return self.braking_fraction * self.input_gain_nominal * self.voltage_limit

    @property
    def command_slew_rate(self) -> float | None:
        """The slew limit in V/s (None: off): voltage_limit / command_slew_time times the
        faster of the inner loop's rate b_nom G_max and a third of the outer slope S_max."""
        if self.command_slew_time is None:
            return None
        rate = self.input_gain_nominal * self.inner_gain_max
        if self.outer_slope_max is not None:
            rate = max(rate, self.outer_slope_max / SLEW_OUTER_SHARE)
        return self.voltage_limit * rate / self.command_slew_time

    @property
    def period_s(self) -> float:
        return 1.0 / self.fs_hz

    @property
    def lyapunov_P(self) -> np.ndarray:
        """P of A'P + PA = -Q for the observer error matrix A (eq. 16)."""
        return observer_lyapunov(self.L1, self.L2, self.q11, self.q22)


def observer_lyapunov(L1: float, L2: float, q11: float, q22: float) -> np.ndarray:
    a = np.array([[-L1, 1.0], [-L2, 0.0]])
    return solve_continuous_lyapunov(a.T, -np.diag([q11, q22]))


# the slew limit follows the outer loop too: its slope S_max over this (docs/drive.md 3.8)
SLEW_OUTER_SHARE = 3.0

_POSITIVE = ("fs_hz", "c2", "L1", "L2", "gamma0", "sigma0", "q11", "q22",
             "regressor_friction_slope", "input_gain_nominal", "gamma12", "sigma12",
             "gamma2", "sigma2", "gamma3", "sigma3", "eta", "m", "theta_bound",
             "D1_max", "xi_min", "xi_max", "Xi_max", "startup_rate_max", "adapt_rate_max")


def _require_positive(cfg: ControllerConfig, name: str, alternative: str = "") -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not (value > 0 and math.isfinite(value)):
        raise ParameterError(f"controller.{name} must be a positive number{alternative}, "
                             f"got {value!r}")


def validate_controller_config(cfg: ControllerConfig) -> None:
    """Reject parameters outside the paper's conditions or our numeric limits."""
    for f in fields(cfg):
        if not f.init:
            continue
        value = getattr(cfg, f.name)
        if isinstance(f.default, float) or (f.name == "voltage_limit" and value is not None):
            require_finite(value, f"controller.{f.name}")
    if cfg.theta_law not in THETA_LAWS:
        raise ParameterError(f"controller.theta_law must be one of {THETA_LAWS}, got {cfg.theta_law!r}")
    if cfg.law not in LAWS:
        raise ParameterError(f"controller.law must be one of {LAWS}, got {cfg.law!r}")
    if not isinstance(cfg.funnel, FunnelConfig):
        raise ParameterError("controller.funnel must be a FunnelConfig")
    for name in _POSITIVE:
        if not getattr(cfg, name) > 0:
            raise ParameterError(f"controller.{name} must be positive, got {getattr(cfg, name)}")
    if not math.isfinite(cfg.period_s):
        raise ParameterError(f"controller.fs_hz = {cfg.fs_hz:g} is too small: 1/fs overflows")
    if not cfg.c1 > 0.5:
        raise ParameterError(
            f"controller.c1 must exceed 1/2 (stability condition c1 - 1/2 > 0), got {cfg.c1}")
    for name in ("kappa_inner", "kappa_outer"):
        if not 0.0 < getattr(cfg, name) <= 1.0:
            raise ParameterError(f"controller.{name} must lie in (0, 1], got {getattr(cfg, name)}")
    if not 0.0 < cfg.barrier_guard < 0.5:
        raise ParameterError(f"controller.barrier_guard must lie in (0, 0.5), got {cfg.barrier_guard}")
    if cfg.xi_min >= cfg.xi_max:
        raise ParameterError("controller.xi_min must be below controller.xi_max")
    for name in ("voltage_limit", "inner_gain_max", "outer_slope_max"):
        value = getattr(cfg, name)
        if value is not None and not (value > 0 and math.isfinite(value)):
            raise ParameterError(f"controller.{name} must be positive or None, got {value}")
    for name in ("pwm_lsb", "encoder_count_rad", "widening_return_rate", "widening_decay",
                 "error_deadband", "innovation_deadband", "error_integral_gain"):
        if not getattr(cfg, name) >= 0:
            raise ParameterError(f"controller.{name} must be >= 0, got {getattr(cfg, name)}")
    if cfg.pwm_lsb > 0 and cfg.voltage_limit is None:
        raise ParameterError("controller.pwm_lsb needs controller.voltage_limit")
    if not 0.0 < cfg.error_integral_zone <= 1.0:
        raise ParameterError(f"controller.error_integral_zone must lie in (0, 1], "
                             f"got {cfg.error_integral_zone}")
    _require_positive(cfg, "error_integral_limit")
    if cfg.braking_fraction is not None:
        _require_positive(cfg, "braking_fraction", " or None")
        _require_positive(cfg, "braking_release")
        if cfg.voltage_limit is None or cfg.law != "discrete":
            raise ParameterError("controller.braking_fraction needs controller.voltage_limit "
                                 "and the discrete law")
    if cfg.flicker_headroom is not None:
        _require_positive(cfg, "flicker_headroom", " or None")
        _require_positive(cfg, "flicker_headroom_tau")
        if not 0.0 < cfg.flicker_headroom_floor <= 1.0:
            raise ParameterError(f"controller.flicker_headroom_floor must lie in (0, 1], "
                                 f"got {cfg.flicker_headroom_floor}")
        if cfg.voltage_limit is None or cfg.inner_gain_max is None or cfg.law != "discrete":
            raise ParameterError("controller.flicker_headroom needs controller.voltage_limit, "
                                 "controller.inner_gain_max and the discrete law")
    if cfg.command_slew_time is not None:
        _require_positive(cfg, "command_slew_time", " or None")
        if cfg.voltage_limit is None or cfg.inner_gain_max is None or cfg.law != "discrete":
            raise ParameterError("controller.command_slew_time needs controller.voltage_limit, "
                                 "controller.inner_gain_max and the discrete law")
    if cfg.error_integral_gain > 0 and cfg.law != "discrete":
        raise ParameterError("controller.error_integral_gain needs the discrete law")
    # (a cap near 0 would make the widening's 1 / (z_cap mu) overflow)
    if not WIDENING_Z_CAP_MIN <= cfg.widening_z_cap < 1.0 - cfg.barrier_guard:
        raise ParameterError(f"controller.widening_z_cap must lie in [{WIDENING_Z_CAP_MIN:g}, "
                             f"1 - barrier_guard), "
                             f"got {cfg.widening_z_cap}")
    if isinstance(cfg.delay_samples, bool) or not isinstance(cfg.delay_samples, int) \
            or cfg.delay_samples < 0:
        raise ParameterError(f"controller.delay_samples must be a whole number >= 0, "
                             f"got {cfg.delay_samples!r}")
    for name in ("x_hat0", "theta_hat0"):
        require_pair(getattr(cfg, name), f"controller.{name}")
    if any(abs(t) > cfg.theta_bound for t in cfg.theta_hat0):
        raise ParameterError("controller.theta_hat0 lies outside +-theta_bound")
    if not 0.0 <= cfg.D1_hat0 <= cfg.D1_max:
        raise ParameterError("controller.D1_hat0 must lie in [0, D1_max]")
    if not cfg.xi_min <= cfg.xi_hat0 <= cfg.xi_max:
        raise ParameterError("controller.xi_hat0 must lie in [xi_min, xi_max]")
    if not 0.0 <= cfg.Xi_hat0 <= cfg.Xi_max:
        raise ParameterError("controller.Xi_hat0 must lie in [0, Xi_max]")


@dataclass(slots=True)
class ControllerState:
    """Everything the controller remembers between samples.

    Each estimate is a float for one loop, or an array of shape (N,) for N loops
    that share the configuration and the reference (the sweep); ``k`` and
    ``prev_yd`` are shared and stay Python numbers either way (``prev_dyd`` too,
    unless the integral action makes it per loop)."""

    k: int                      # sample counter; t = k / fs
    x1_hat: Any
    x2_hat: Any
    theta1_hat: Any
    theta2_hat: Any
    D1_hat: Any
    xi_hat: Any
    Xi_hat: Any
    # the previous sample's inputs to alpha1, for Delta1 of the discrete law
    prev_D1_hat: Any
    prev_yd: float
    prev_dyd: Any               # y_d' - c as alpha1 used it
    # diagnostics of the last step (telemetry, not used by the law)
    z1: Any = 0.0
    z2: Any = 0.0
    beta: Any = 0.0
    v_unlimited: Any = 0.0
    saturated: Any = False      # |v| exceeded the voltage limit at the last step
    # input-constrained funnel: the widening omega (rad) the last step enforced
    omega: Any = 0.0
    # commands computed but not yet applied (delay_samples of them, oldest first)
    v_line: tuple = ()
    # integral action: the correction c of the reference velocity (rad/s)
    velocity_correction: Any = 0.0
    # flicker headroom: low-pass of the applied command; slew limit: the last applied command
    v_smooth: Any = 0.0
    v_prev: Any = 0.0


def controller_init(cfg: ControllerConfig, n: int | None = None) -> ControllerState:
    """The initial state of one loop (n None) or of n loops (arrays of shape (n,))."""
    def init(x: float):
        return float(x) if n is None else np.full(n, float(x))
    return ControllerState(
        k=0, x1_hat=init(cfg.x_hat0[0]), x2_hat=init(cfg.x_hat0[1]),
        theta1_hat=init(cfg.theta_hat0[0]), theta2_hat=init(cfg.theta_hat0[1]),
        D1_hat=init(cfg.D1_hat0), xi_hat=init(cfg.xi_hat0), Xi_hat=init(cfg.Xi_hat0),
        prev_D1_hat=init(cfg.D1_hat0), prev_yd=0.0, prev_dyd=0.0,
        saturated=False if n is None else np.zeros(n, dtype=bool),
        omega=init(0.0), v_line=(init(0.0),) * cfg.delay_samples,
        velocity_correction=init(0.0), v_smooth=init(0.0), v_prev=init(0.0))


# --- The law in stages -----------------------------------------------------------------
#
#   sensor_reading -> funnel_stage -> step1_virtual_control -> step2_command_law
#   -> condition_command -> adaptation -> observer
#
# Each stage takes its inputs explicitly and returns a small result (a NamedTuple: a frozen
# dataclass costs a third more Python time per step); evaluate_law is their
# composition and controller_update advances the state from it.  The C kernel has one
# static function per stage of the same name (prefix ppaftc_), a drive's stage that the
# configuration does not use compiled out; the float32 kernel's step has one section per
# function that the composition calls (firmware_model/trace.py tags each operation).

STAGES = ("sensor_reading", "funnel_stage", "step1_virtual_control", "step2_command_law",
          "condition_command", "adaptation", "observer")
COMPOSITION = ("evaluate_law", "controller_update")


class Reading(NamedTuple):
    """What the law makes of the measurement y."""
    y: Any          # the reading the observer is corrected towards (the count's centre)
    y_step1: Any    # the angle step 1 uses (the centre, or x1_hat projected onto the count)


def sensor_reading(cfg: ControllerConfig, y, x1_hat, ops: Ops = SCALAR) -> Reading:
    """A quadrature counter reading y says the angle lies in [y, y + count): the law uses
    its centre.  With encoder_interpolation, step 1 uses instead the observer's x1_hat
    projected onto that interval (never more than one count from the truth)."""
    lo = y
    y = y + 0.5 * cfg.encoder_count_rad
    y_step1 = ops.clip(x1_hat, lo, lo + cfg.encoder_count_rad) if cfg.encoder_interpolation else y
    return Reading(y, y_step1)


# --- stage 1: the funnel, prescribed and enforced (input-constrained widening) ----------

def effective_funnel(mu, rate, omega, closing):
    """(mu_eff, mu_eff'/mu_eff) of the enforced funnel 1/mu_eff = 1/mu + omega.

    ``closing`` = -omega' while omega decays (0 while it holds or grows: a
    widening funnel must not push the error outwards through the cancellation
    term).  With omega = 0 both are exactly (mu, rate)."""
    grow = 1.0 + mu * omega
    return mu / grow, (rate + mu * closing) / grow


def funnel_widening(cfg: ControllerConfig, h: float, mu: float, abs_e, omega_prev,
                    was_saturated, ops: Ops = SCALAR):
    """(omega, closing) of the input-constrained funnel at this sample.

    Unsaturated, omega decays exponentially plus a constant rate, so that it
    reaches 0 (the prescribed funnel) in finite time.  After a saturated
    sample, omega is raised just enough that mu_eff |e| <= widening_z_cap."""
    closing = cfg.widening_decay * omega_prev + cfg.widening_return_rate    # -omega'
    decayed = ops.maximum(omega_prev - h * closing, 0.0)
    zc = cfg.widening_z_cap
    need = ops.maximum(mu * abs_e - zc, 0.0) / (zc * ops.time.maximum(mu, 1e-12))
    omega = ops.where(was_saturated, ops.maximum(decayed, need), decayed)
    return omega, ops.where((omega > 0.0) & (omega <= decayed), closing, 0.0)


class FunnelStage(NamedTuple):
    """The funnel step 1 enforces at this sample, and at the previous one (for Delta1)."""
    mu: Any                     # mu_eff (= the prescribed mu while omega = 0)
    rate: Any                   # mu_eff'/mu_eff as the law uses it (capped at start-up)
    omega: Any                  # widening of the enforced funnel (rad)
    dmu: float                  # mu' and mu'' of the prescribed funnel (the literal Delta1)
    ddmu: float
    rate_capped: bool           # continuous mode: the rate is the start-up cap
    mu_prev: Any = None         # the previous sample's mu_eff and rate on the funnel it
    rate_prev: Any = None       # enforced (discrete law after the first sample; else None)


def funnel_stage(cfg: ControllerConfig, t: float, h: float, e, widening: tuple, *,
                 mode: str, first_sample: bool, ops: Ops = SCALAR) -> FunnelStage:
    """The enforced funnel 1/mu_eff = 1/mu + omega at t for the error e.

    ``widening`` = (omega of the previous sample, whether it saturated).  mu'/mu is
    infinite at t = 0; the literal law reads it at the first sample time.  With the
    braking curve the law may hold the error back while widened, so the widened funnel
    keeps up with the error then too, not only after saturated samples."""
    discrete = mode == "discrete"
    tops = ops.time     # t is shared by every loop
    mu_p, dmu, ddmu = funnel(cfg.funnel, t, tops)
    omega_prev, was_saturated = widening
    widen = was_saturated | (omega_prev > 0.0) if cfg.braking_fraction is not None \
        else was_saturated
    if discrete:
        omega, closing = funnel_widening(cfg, h, mu_p, ops.abs(e), omega_prev, widen, ops)
    else:
        omega, closing = 0.0, 0.0
    mu, rate = effective_funnel(mu_p, funnel_log_rate(cfg.funnel, tops.maximum(t, h), tops),
                                omega, closing)
    rate_capped = False
    if discrete:
        rate = ops.minimum(rate, cfg.startup_rate_max)
    elif mode != "literal" and rate > cfg.startup_rate_max:
        rate, rate_capped = cfg.startup_rate_max, True
    if not discrete or first_sample:
        return FunnelStage(mu, rate, omega, dmu, ddmu, rate_capped)
    # the previous sample's funnel as it enforced it (omega_prev), closing as it is now
    # (-omega' of funnel_widening)
    t_prev = t - h
    closing_prev = cfg.widening_decay * omega_prev + cfg.widening_return_rate
    mu_prev, rate_prev = effective_funnel(
        funnel(cfg.funnel, t_prev, tops)[0], funnel_log_rate(cfg.funnel, t_prev, tops),
        omega_prev, ops.where(omega_prev > 0.0, closing_prev, 0.0))
    rate_prev = ops.minimum(rate_prev, cfg.startup_rate_max)
    return FunnelStage(mu, rate, omega, dmu, ddmu, rate_capped, mu_prev, rate_prev)


# --- stage 2: step 1, the virtual control (braking curve, integral action) -------------

def _deadband(x, width: float, ops: Ops):
    """x - clamp(x, -width, width): zero inside +-width, slope 1 outside (x itself for width 0)."""
    return x - ops.clip(x, -width, width)


def _sech2(x, ops: Ops = SCALAR):
    big = ops.abs(x) > 40.0
    c = ops.cosh(ops.where(big, 0.0, x))
    return ops.where(big, 0.0, 1.0 / (c * c))


def _barrier(cfg: ControllerConfig, e, mu: float, ops: Ops = SCALAR):
    """(e, z1, chi) with |z1| clamped to 1 - barrier_guard, so chi = 1/(1 - z1^2) stays finite
    and positive even when a sample falls outside the funnel."""
    z_lim = 1.0 - cfg.barrier_guard
    z1 = mu * e
    clamped = ops.abs(z1) > z_lim
    z1 = ops.where(clamped, ops.copysign(z_lim, z1), z1)
    # mu = 0 only at t = 0, where z1 = 0 is never clamped (the guard keeps the division safe)
    e = ops.where(clamped, z1 / ops.maximum(mu, 1e-300), e)
    return e, z1, 1.0 / (1.0 - z1 * z1)


def outer_width_gain(cfg: ControllerConfig, h: float) -> float:
    """The tanh width of the D1 term is at least D1 mu^2 times this: its slope in e stays
    at most kappa_outer/h per sample and, if set, outer_slope_max 1/s.  Both bounds are
    D1 mu^2 times a constant, so they fold into one (the fixed kernel's width_gain)."""
    gain = h / cfg.kappa_outer
    if cfg.outer_slope_max is not None:
        gain = max(gain, 1.0 / cfg.outer_slope_max)
    return gain


def _outer_width(cfg: ControllerConfig, h: float, D1, mu, ops: Ops):
    """Width of tanh(s / width) in the D1 term (outer_width_gain)."""
    return ops.maximum(cfg.m, D1 * mu * mu * outer_width_gain(cfg, h))


def _alpha1(cfg: ControllerConfig, e, mu: float, rate: float, D1, width, dyd: float,
            ops: Ops = SCALAR, omega=0.0):
    """Virtual control (31) with phi1 = 0.

    Returns (alpha1, d alpha1/d x1, s = z1 chi mu, tanh(s / width)).  The error
    is clamped so that |z1| <= 1 - barrier_guard before the barrier chi is formed.
    With the braking curve, alpha1 - y_d' is held on it where the funnel is widened
    (``omega`` > 0, a float or an array).
    """
    e, z1, chi = _barrier(cfg, e, mu, ops)
    s = mu * mu * e * chi
    th = ops.tanh(s / width)
    alpha = -cfg.c1 * e * (1.0 - z1 * z1) - rate * e - th * D1 + dyd
    ds_de = mu * mu * (1.0 + z1 * z1) * chi * chi
    # sech^2 = 1 - tanh^2 from the tanh just formed (as the fixed kernel does): one
    # transcendental fewer per step, exact to the last bits of a float64
    dalpha_de = (-cfg.c1 * (1.0 - 3.0 * z1 * z1) - rate
                 - D1 * (1.0 - th * th) * ds_de / width)
    if cfg.braking_fraction is not None:
        # the braking curve: |alpha1 - y_d'| <= v_b = sqrt(2 a_b |e|) fade, the speed from
        # which the error can still be stopped at a_b, faded out as omega -> 0 (v_b ->
        # infinity).  alpha1 - y_d' has the sign of -e (e = 0 gives alpha1 = y_d', never
        # clipped).  Inline: a call costs the step about 1 % of its Python time.
        a_b = cfg.braking_accel
        widened = omega > 0.0
        fade = 1.0 + cfg.braking_release / ops.where(widened, omega, 1.0)
        root = ops.sqrt(2.0 * a_b * ops.abs(e))
        v_b = root * fade
        feedback = alpha - dyd
        clipped = widened & (ops.abs(feedback) > v_b)
        alpha = ops.where(clipped, dyd + ops.clip(feedback, -v_b, v_b), alpha)
        # on the curve d alpha1 / d e = -a_b fade / root, infinite at e = 0: never
        # steeper than the law's own slope, which the inner loop is built for
        slope = -a_b * fade / ops.maximum(root, 1e-300)
        dalpha_de = ops.where(clipped, ops.maximum(slope, dalpha_de), dalpha_de)
    return alpha, dalpha_de, s, th


def _literal_delta1(cfg: ControllerConfig, e: float, mu: float, dmu: float, ddmu: float,
                    D1: float, D1_rate: float, dyd: float, ddyd: float,
                    rate_capped: bool = False) -> float:
    """Known part Delta1 of alpha1' in continuous time, by the chain rule (scalars only:
    the literal and continuous modes run one loop).

    With ``rate_capped`` the cancellation rate is the constant startup_rate_max,
    so the mu and mu' derivatives of mu'/mu drop out.
    """
    if mu <= 0.0:
        return ddyd
    e, z1, chi = _barrier(cfg, e, mu, SCALAR)
    s = mu * mu * e * chi
    sech2 = _sech2(s / cfg.m, SCALAR)
    rate = cfg.startup_rate_max if rate_capped else dmu / mu
    ds_de = mu * mu * (1.0 + z1 * z1) * chi * chi
    ds_dmu = 2.0 * mu * e * chi * chi
    dA_de = -cfg.c1 * (1.0 - 3.0 * z1 * z1) - rate - D1 * sech2 * ds_de / cfg.m
    dA_dmu = 2.0 * cfg.c1 * mu * e ** 3 - D1 * sech2 * ds_dmu / cfg.m
    dA_ddmu = 0.0
    if not rate_capped:
        dA_dmu += dmu * e / (mu * mu)
        dA_ddmu = -e / mu
    dA_dD1 = -math.tanh(s / cfg.m)
    return dA_de * (-dyd) + dA_dmu * dmu + dA_ddmu * ddmu + dA_dD1 * D1_rate + ddyd


class Step1(NamedTuple):
    """Step 1's virtual control alpha1 (31), its known rate Delta1 and the D1 law (33)."""
    alpha1: Any
    dalpha_dx1: Any
    s: Any                      # z1 chi mu
    th: Any                     # tanh(s / width)
    width: Any                  # tanh width of the D1 term
    delta1: Any                 # the known part of alpha1'
    D1_rate: Any                # (33), before the rate limit of the adaptation


def step1_virtual_control(cfg: ControllerConfig, fun: FunnelStage, e, y_step1,
                          ref: tuple, D1_hat, prev: tuple | None, h: float, *, mode: str,
                          ops: Ops = SCALAR) -> Step1:
    """alpha1 (31) and D1' (33) on the enforced funnel, and Delta1: for the discrete law a
    one-sample difference of alpha1 with y held (``prev`` = the previous sample's
    (D1_hat, y_d, y_d' - c), None at the first sample), else the chain rule.  ``ref``'s
    y_d' is already shifted by the integral action (integral_reference).  The braking
    curve acts on both alpha1 of the difference (this sample's omega)."""
    discrete = mode == "discrete"
    yd, dyd, ddyd = ref
    width = _outer_width(cfg, h, D1_hat, fun.mu, ops) if discrete else cfg.m
    alpha1, dalpha_dx1, s, th = _alpha1(cfg, _deadband(e, cfg.error_deadband, ops), fun.mu,
                                        fun.rate, D1_hat, width, dyd, ops, fun.omega)
    D1_rate = cfg.gamma12 * s * th - cfg.sigma12 * cfg.gamma12 * D1_hat
    if not discrete:
        delta1 = _literal_delta1(cfg, e, fun.mu, fun.dmu, fun.ddmu, D1_hat, D1_rate, dyd, ddyd,
                                 fun.rate_capped)
    elif prev is None:
        delta1 = ddyd
    else:
        prev_D1, prev_yd, prev_dyd = prev
        width_p = _outer_width(cfg, h, prev_D1, fun.mu_prev, ops)
        alpha_prev = _alpha1(cfg, _deadband(y_step1 - prev_yd, cfg.error_deadband, ops),
                             fun.mu_prev, fun.rate_prev, prev_D1, width_p, prev_dyd, ops,
                             fun.omega)[0]
        delta1 = (alpha1 - alpha_prev) / h
    return Step1(alpha1, dalpha_dx1, s, th, width, delta1, D1_rate)


def integral_reference(cfg: ControllerConfig, ref: tuple, c) -> tuple:
    """The reference step 1 follows: the integral action shifts y_d' by -c."""
    return (ref[0], ref[1] - c, ref[2]) if cfg.error_integral_gain else ref


def error_integral(cfg: ControllerConfig, h: float, c, out: LawOutput, ops: Ops = SCALAR):
    """The next correction c of the integral action: c + h gain e, within +-limit, held
    outside the zone |e| < error_integral_zone * funnel.epsilon (so not while the
    funnel closes in at start-up), while the funnel is widened and on saturated
    samples (then c would only wind up)."""
    if not cfg.error_integral_gain:
        return c
    moving = ops.where(out.saturated, False,
                       (ops.abs(out.e) < cfg.error_integral_zone * cfg.funnel.epsilon)
                       & (out.omega <= 0.0))
    lim = cfg.error_integral_limit
    return ops.where(moving, ops.clip(c + h * cfg.error_integral_gain * out.e, -lim, lim), c)


# --- stage 3: step 2, the command law (52) with the flicker headroom --------------------

def _inner_gain_bound(cfg: ControllerConfig, v_smooth, z1, ops: Ops):
    """inner_gain_max, lowered as the smoothed command nears the rail (flicker_headroom):
    the one-count flicker it lets through must fit in the headroom that is left.  Never
    near the funnel's edge: at |z1| = widening_z_cap the whole bound is back, so that the
    law does not give up the rail where the funnel needs it (an unsaturated sample does
    not widen the funnel)."""
    if cfg.flicker_headroom is None:
        return cfg.inner_gain_max
    lim = cfg.voltage_limit
    share = ops.maximum(cfg.flicker_headroom / lim * (lim - ops.abs(v_smooth)),
                        ops.abs(z1) / cfg.widening_z_cap)
    return cfg.inner_gain_max * ops.clip(share, cfg.flicker_headroom_floor, 1.0)


class Step2(NamedTuple):
    """Step 2: z2, beta (50) and the smooth-sign command (52)."""
    z2: Any
    tz2: Any                    # tanh(z2 / m)
    beta: Any
    eta: Any                    # smoothing width of (52)
    v: Any                      # the command, before its conditioning
    phi_b: Any                  # the friction regressor tanh(f_s x2_hat)
    theta_phi: Any              # theta_hat' phi(x2_hat)


def step2_command_law(cfg: ControllerConfig, x2_hat, theta_hat: tuple, xi_hat, Xi_hat,
                      s1: Step1, z1, v_smooth, h: float, *, discrete: bool,
                      ops: Ops = SCALAR) -> Step2:
    """z2 = x2_hat - alpha1, beta (50) and v (52).  The discrete law widens eta so that the
    secant gain |v / z2| <= gain2 / eta stays below kappa_inner / (h b_nom) and, with a
    sensor-aware bound, below the inner gain bound (lowered near the rail by the headroom
    of the smoothed command v_smooth; z1 = mu_eff e)."""
    theta1_hat, theta2_hat = theta_hat
    phi_a = x2_hat
    phi_b = ops.tanh(cfg.regressor_friction_slope * x2_hat)
    theta_phi = theta1_hat * phi_a + theta2_hat * phi_b
    dalpha_dx1 = s1.dalpha_dx1
    z2 = x2_hat - s1.alpha1
    tz2 = ops.tanh(z2 / cfg.m)
    beta = (cfg.c2 * z2 + s1.s - s1.delta1 + theta_phi - dalpha_dx1 * x2_hat + tz2 * Xi_hat
            + 0.5 * z2 * (cfg.L2 * cfg.L2 + 2.0 * dalpha_dx1 * dalpha_dx1))
    gain2 = xi_hat * xi_hat * beta * beta
    eta = cfg.eta
    if discrete:
        eta = ops.maximum(eta, h * cfg.input_gain_nominal * gain2 / cfg.kappa_inner)
        if cfg.inner_gain_max is not None:  # |v / z2| <= gain2 / eta <= inner gain bound
            eta = ops.maximum(eta, gain2 / _inner_gain_bound(cfg, v_smooth, z1, ops))
    v = -z2 * gain2 / ops.sqrt(gain2 * z2 * z2 + eta * eta)
    return Step2(z2, tz2, beta, eta, v, phi_b, theta_phi)


# --- stage 4: command conditioning (slew limit, voltage limit, PWM step) ---------------

class Conditioned(NamedTuple):
    """The command after its conditioning.  ``saturated`` drives the anti-windup now and
    the funnel's widening at the next sample."""
    v: Any                      # after the slew limit, before the bridge
    v_applied: Any              # within +-voltage_limit and on the PWM step
    saturated: Any              # |v| exceeded the voltage limit


def condition_command(cfg: ControllerConfig, v, v_prev, h: float, *, discrete: bool,
                      ops: Ops = SCALAR) -> Conditioned:
    """The slew limit around the previous applied command v_prev, then the H-bridge's
    limit and PWM step (drive.clamp_voltage)."""
    if discrete and cfg.command_slew_time is not None:
        # before the bridge, so that |v| > V still counts as saturated
        step = cfg.command_slew_rate * h
        v = ops.clip(v, v_prev - step, v_prev + step)
    v_applied = clamp_voltage(v, cfg.voltage_limit, cfg.pwm_lsb, ops)
    saturated = (ops.abs(v) > cfg.voltage_limit) if cfg.voltage_limit is not None else (v != v_applied)
    return Conditioned(v, v_applied, saturated)


def smoothed_command(cfg: ControllerConfig, h: float, v_smooth, v_applied):
    """The next low-pass of the applied command for the flicker headroom (held when off)."""
    if cfg.flicker_headroom is None:
        return v_smooth
    a = min(1.0, h / cfg.flicker_headroom_tau)
    return v_smooth + a * (v_applied - v_smooth)


# --- stage 5: adaptation (55), (24), rate-limited, with anti-windup --------------------

class Adaptation(NamedTuple):
    """The rates of the adaptive estimates."""
    theta1_rate: Any
    theta2_rate: Any
    D1_rate: Any
    xi_rate: Any
    Xi_rate: Any


def adaptation(cfg: ControllerConfig, s2: Step2, D1_rate, x2_hat, theta_hat: tuple, xi_hat,
               Xi_hat, innovation, saturated, *, bounded: bool,
               ops: Ops = SCALAR) -> Adaptation:
    """xi' and Xi' (55), theta' (24) driven by the innovation, and step 1's D1' (33); the
    sample-aware laws ("bounded") limit each rate to adapt_rate_max, and to 0 on a
    saturated sample (anti-windup)."""
    theta1_hat, theta2_hat = theta_hat
    xi_rate = cfg.gamma2 * s2.z2 * s2.beta - cfg.gamma2 * cfg.sigma2 * xi_hat
    Xi_rate = cfg.gamma3 * s2.z2 * s2.tz2 - cfg.gamma3 * cfg.sigma3 * Xi_hat
    theta_gain = 2.0 * cfg.gamma0 * cfg.p21 * innovation
    theta1_rate = theta_gain * x2_hat - cfg.sigma0 * theta1_hat
    theta2_rate = theta_gain * s2.phi_b - cfg.sigma0 * theta2_hat
    if bounded:
        # anti-windup: no estimate moves on a saturated sample
        lim = cfg.adapt_rate_max
        if cfg.anti_windup and cfg.voltage_limit is not None:
            lim = ops.where(saturated, 0.0, lim)
        D1_rate = ops.clip(D1_rate, -lim, lim)
        xi_rate = ops.clip(xi_rate, -lim, lim)
        Xi_rate = ops.clip(Xi_rate, -lim, lim)
        theta1_rate = ops.clip(theta1_rate, -lim, lim)
        theta2_rate = ops.clip(theta2_rate, -lim, lim)
    return Adaptation(theta1_rate, theta2_rate, D1_rate, xi_rate, Xi_rate)


# --- stage 6: the observer (13) --------------------------------------------------------

def innovation(cfg: ControllerConfig, y, x1_hat, ops: Ops = SCALAR):
    """The observer's output error y - x1_hat, zero within +-innovation_deadband."""
    return _deadband(y - x1_hat, cfg.innovation_deadband, ops)


def observer(cfg: ControllerConfig, x2_hat, innovation, theta_phi, v_motor) -> tuple:
    """(x1_hat', x2_hat') of (13), driven by the command that reaches the motor through
    the nominal input gain (the actuator's output cannot be measured)."""
    return (x2_hat + cfg.L1 * innovation,
            cfg.input_gain_nominal * v_motor + theta_phi + cfg.L2 * innovation)


# --- the composition -------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class LawOutput:
    """What the law computes at one instant: the command, every state's rate, and the
    named intermediates (compared with their fixed-point twins by the tests)."""

    v: Any                      # command before the optional output limit
    v_applied: Any              # command after it
    rates: tuple                # d/dt of (x1_hat, x2_hat, theta1_hat, theta2_hat, D1_hat, xi_hat, Xi_hat)
    z1: Any                     # mu e (not clamped)
    z2: Any
    beta: Any
    mu: float
    rate: float                 # mu'/mu as the law uses it (capped at start-up)
    width: Any                  # tanh width of the D1 term
    s: Any                      # z1 chi mu
    alpha1: Any
    dalpha_dx1: Any
    delta1: Any
    eta: Any                    # smoothing width of (52)
    saturated: Any = False      # |v| exceeded the voltage limit
    omega: Any = 0.0            # funnel widening enforced at this instant (rad)
    e: Any = 0.0                # the tracking error step 1 used (after the half-count centring)


def evaluate_law(cfg: ControllerConfig, t: float, y, ref: tuple[float, float, float],
                 est: tuple, *, mode: str, h: float,
                 prev: tuple | None = None, ops: Ops = SCALAR,
                 widening: tuple = (0.0, False), v_in_flight=None,
                 last_commands: tuple = (0.0, 0.0)) -> LawOutput:
    """The control law at time t for estimates ``est`` (ordered as in LawOutput.rates):
    the stages above, in order.

    ``mode`` is one of MODES:

    * ``"literal"``: the paper's continuous-time law; the sampled literal step
      integrates it by forward Euler (h only sets where mu'/mu is read at t = 0);
    * ``"discrete"``: the sample-aware law for period h; ``prev`` holds the
      previous sample's (D1_hat, y_d, y_d') for its Delta1, None at the first sample;
    * ``"continuous"``: the limit of "discrete" as h -> 0, i.e. the literal
      law plus the two bounds that do not depend on h (start-up cap of mu'/mu,
      rate limits of the adaptive laws).  The solve_ivp reference integrates it.

    ``y`` and the estimates are floats with ``ops=SCALAR`` or arrays of one
    shape with ``ops=ARRAY`` (the discrete mode only); t and ref are shared.
    ``widening`` = (omega of the previous sample, whether it saturated) drives
    the input-constrained funnel of the discrete law; ``v_in_flight`` is the
    command the motor receives over this period when the drive delays commands
    (None: the command computed now); ``last_commands`` = (v_smooth, v_prev) of
    the state, read by the flicker headroom and the slew limit.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}")
    discrete = mode == "discrete"
    x1_hat, x2_hat, theta1_hat, theta2_hat, D1_hat, xi_hat, Xi_hat = est
    theta_hat = (theta1_hat, theta2_hat)
    v_smooth, v_prev = last_commands
    reading = sensor_reading(cfg, y, x1_hat, ops)
    e = reading.y_step1 - ref[0]
    fun = funnel_stage(cfg, t, h, e, widening, mode=mode, first_sample=prev is None, ops=ops)
    s1 = step1_virtual_control(cfg, fun, e, reading.y_step1, ref, D1_hat, prev, h,
                               mode=mode, ops=ops)
    z1 = fun.mu * e
    s2 = step2_command_law(cfg, x2_hat, theta_hat, xi_hat, Xi_hat, s1, z1, v_smooth, h,
                           discrete=discrete, ops=ops)
    cmd = condition_command(cfg, s2.v, v_prev, h, discrete=discrete, ops=ops)
    innov = innovation(cfg, reading.y, x1_hat, ops)
    ad = adaptation(cfg, s2, s1.D1_rate, x2_hat, theta_hat, xi_hat, Xi_hat, innov,
                    cmd.saturated, bounded=mode != "literal", ops=ops)
    v_motor = cmd.v_applied if v_in_flight is None else v_in_flight
    rates = (*observer(cfg, x2_hat, innov, s2.theta_phi, v_motor),
             ad.theta1_rate, ad.theta2_rate, ad.D1_rate, ad.xi_rate, ad.Xi_rate)
    return LawOutput(v=cmd.v, v_applied=cmd.v_applied, rates=rates, z1=z1, z2=s2.z2,
                     beta=s2.beta, mu=fun.mu, rate=fun.rate, width=s1.width, s=s1.s,
                     alpha1=s1.alpha1, dalpha_dx1=s1.dalpha_dx1, delta1=s1.delta1, eta=s2.eta,
                     saturated=cmd.saturated, omega=fun.omega, e=e)


def controller_update(cfg: ControllerConfig, st: ControllerState, y,
                      ref: tuple[float, float, float],
                      ops: Ops = SCALAR) -> tuple[LawOutput, ControllerState]:
    """One sample: the law's full output at t_k and the next state.

    The estimates advance by forward Euler over one period and are projected
    onto their bounds.  With a delaying drive, the observer integrates the
    command that reaches the motor now (the oldest one in flight).
    """
    h = 1.0 / cfg.fs_hz
    est = (st.x1_hat, st.x2_hat, st.theta1_hat, st.theta2_hat, st.D1_hat, st.xi_hat, st.Xi_hat)
    prev = None if st.k == 0 else (st.prev_D1_hat, st.prev_yd, st.prev_dyd)
    in_flight = st.v_line[0] if st.v_line else None
    c = st.velocity_correction
    law_ref = integral_reference(cfg, ref, c)
    out = evaluate_law(cfg, st.k * h, y, law_ref, est, mode=cfg.law, h=h, prev=prev, ops=ops,
                       widening=(st.omega, st.saturated), v_in_flight=in_flight,
                       last_commands=(st.v_smooth, st.v_prev))
    r = out.rates
    tb = cfg.theta_bound
    nxt = ControllerState(
        k=st.k + 1,
        x1_hat=st.x1_hat + h * r[0],
        x2_hat=st.x2_hat + h * r[1],
        theta1_hat=ops.clip(st.theta1_hat + h * r[2], -tb, tb),
        theta2_hat=ops.clip(st.theta2_hat + h * r[3], -tb, tb),
        D1_hat=ops.clip(st.D1_hat + h * r[4], 0.0, cfg.D1_max),
        xi_hat=ops.clip(st.xi_hat + h * r[5], cfg.xi_min, cfg.xi_max),
        Xi_hat=ops.clip(st.Xi_hat + h * r[6], 0.0, cfg.Xi_max),
        prev_D1_hat=st.D1_hat, prev_yd=ref[0], prev_dyd=law_ref[1],
        z1=out.z1, z2=out.z2, beta=out.beta, v_unlimited=out.v,
        saturated=out.saturated, omega=out.omega,
        v_line=st.v_line[1:] + (out.v_applied,) if st.v_line else (),
        velocity_correction=error_integral(cfg, h, c, out, ops),
        v_smooth=smoothed_command(cfg, h, st.v_smooth, out.v_applied),
        v_prev=out.v_applied if cfg.command_slew_time is not None else st.v_prev)
    return out, nxt


def controller_step(cfg: ControllerConfig, st: ControllerState, y,
                    ref: tuple[float, float, float],
                    ops: Ops = SCALAR) -> tuple[Any, ControllerState]:
    """One sample: measure y, return the held command v and the next state."""
    out, nxt = controller_update(cfg, st, y, ref, ops)
    return out.v_applied, nxt
