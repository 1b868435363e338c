"""Grey-box identification of the motor of ``plant.py`` from a recorded run (t, v, y).

The model is the plant as it stands, behind the declared drive (``drive.py``): the
commanded v is clamped to the voltage limit, reaches the motor ``delay_samples``
later, passes the dead zone and drives

    x1' = x2,   x2' = a (H1(u) + beta) - d x2 - c tanh(f_s x2)

with H1 the dead zone of unit slope (break points b_left, b_right, in volts).  From
angle and voltage alone only these combinations are identifiable:

    a = k psi / J    input gain, (rad/s^2)/V
    d = D / J        damping, 1/s
    c = f_c / J      Coulomb friction, rad/s^2
    b_left, b_right  dead-zone break points, V
    beta = Jb / psi  constant bias, V (in volts at the dead zone's output)

J, k and psi are not separately identifiable: ``identified_plant`` fixes J and psi
(default 1) and scales k, D, f_c, Jb from them.  f_s (the Coulomb term's slope) is
fixed, not fitted.  The plant has no armature lag (its input is a voltage-to-torque
gain), so none is estimated.  Two nuisance parameters are fitted too: the initial
angle and speed.

Method: a linear first guess (least squares of the filtered acceleration on the
filtered regressors, ``first_guess``), then an output-error fit of the simulated
angle to the measured one over the whole record (``scipy.optimize.least_squares``
with bounds).  The simulation is the plant's own RK4 with the same sub-steps.  The
encoder is part of the model through its mean: a counter's floor reading lies
between 0 and 1 count below the angle, so the fit compares the unquantised
simulated angle with the reading plus half a count, and counts the remaining
+-q/2 as measurement noise (variance q^2/12).  The intervals come from the
Jacobian: the sandwich (J^T J)^-1 S (J^T J)^-1 with S the Newey-West estimate over
0.1 s of lags (``interval_covariance``), which is s^2 (J^T J)^-1 for white residuals
and wider for correlated ones.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .drive import DriveConfig, applied_voltage
from .errors import InputFileError
from .loop import default_substeps
from .ops import ARRAY
from .plant import DeadZoneConfig, FaultConfig, MotorConfig, PlantConfig
from .validation import read_regular_file

try:       # numba compiles the simulation loop; without it the same loop runs (slowly) in Python
    from numba import njit
except ImportError:       # pragma: no cover - numba is a dependency; kept for a bare install
    def njit(*_args, **_kwargs):
        return lambda f: f

# the fitted parameters, in the order of the parameter vector
PARAMETERS = ("input_gain", "damping", "coulomb", "b_left", "b_right", "bias", "x1_0", "x2_0")
UNITS = {"input_gain": "(rad/s^2)/V", "damping": "1/s", "coulomb": "rad/s^2", "b_left": "V",
         "b_right": "V", "bias": "V", "x1_0": "rad", "x2_0": "rad/s"}
# what each identifiable parameter is in the plant's fields
MEANING = {"input_gain": "k psi / J", "damping": "D / J", "coulomb": "f_c / J",
           "b_left": "b_left", "b_right": "b_right", "bias": "Jb / psi",
           "x1_0": "initial angle", "x2_0": "initial speed"}
PHYSICAL = PARAMETERS[:6]
DEFAULT_COULOMB_SLOPE = MotorConfig().coulomb_slope
MIN_SAMPLES = 500
MIN_DURATION_S = 1.0
MAX_CSV_BYTES = 256 << 20
MAX_SAMPLES = 2_000_000
MAX_FIT_EVALUATIONS = 60          # least_squares iterations (each one simulation per parameter)
# RK4 on x2' = -c f_s tanh(f_s x2) is stable for c f_s h < 2.78: the plant's own integrator
# cannot represent a stiffer friction, so the fit does not look there
RK4_STIFFNESS_LIMIT = 2.5
# |x| beyond which a simulated record is counted as diverged (a parameter vector far off)
_DIVERGED = 1e6
Z95 = 1.959963984540054


class IdentificationError(InputFileError):
    """A record that cannot identify the motor (too short, no motion, no excitation, ...)."""


@dataclass(frozen=True)
class Record:
    """A recorded run: the command v (V) computed at t_k and the angle y (rad) read at t_k."""

    v: np.ndarray
    y: np.ndarray
    fs_hz: float
    source: str = "<record>"

    @property
    def n(self) -> int:
        return len(self.y)

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.n) / self.fs_hz


@dataclass(frozen=True)
class Estimate:
    name: str
    value: float
    stderr: float
    low: float        # 95 % interval
    high: float

    def as_dict(self) -> dict:
        return {"value": self.value, "stderr": self.stderr, "ci95": [self.low, self.high],
                "unit": UNITS[self.name], "is": MEANING[self.name]}


@dataclass(frozen=True)
class Fit:
    """The result of ``identify``."""

    estimates: dict[str, Estimate]
    first_guess: dict[str, float]
    simulated: np.ndarray         # simulated angle (the model's reading: + the half count removed)
    residuals: np.ndarray         # measured reading + q/2 - simulated angle, rad
    nrmse: float                  # ||residual|| / ||y - mean(y)||
    residual_std: float
    autocorrelation: dict[int, float]    # of the residuals at a few lags
    evaluations: int
    drive: DriveConfig
    fs_hz: float
    coulomb_slope: float
    warnings: tuple[str, ...] = field(default=())

    def value(self, name: str) -> float:
        return self.estimates[name].value


# ----------------------------------------------------------------- the model


@njit(cache=True)
def _simulate(theta, u, h, substeps, coulomb_slope, out):      # pragma: no cover (compiled)
    """x1 at each sample for the applied voltages u (held over each period): the
    plant's RK4 (plant.rk4_period) with B = 1 and a constant bias."""
    a, d, c, b_left, b_right, bias, x1, x2 = (theta[0], theta[1], theta[2], theta[3],
                                               theta[4], theta[5], theta[6], theta[7])
    hs = h / substeps
    n = u.shape[0]
    for k in range(n):
        out[k] = x1
        v = u[k]
        if v >= b_left:
            hv = v - b_left
        elif v <= b_right:
            hv = v - b_right
        else:
            hv = 0.0
        drive = a * (hv + bias)
        for _ in range(substeps):
            k1 = drive - d * x2 - c * math.tanh(coulomb_slope * x2)
            x2b = x2 + 0.5 * hs * k1
            k2 = drive - d * x2b - c * math.tanh(coulomb_slope * x2b)
            x2c = x2 + 0.5 * hs * k2
            k3 = drive - d * x2c - c * math.tanh(coulomb_slope * x2c)
            x2d = x2 + hs * k3
            k4 = drive - d * x2d - c * math.tanh(coulomb_slope * x2d)
            x1 = x1 + hs * (x2 + 2.0 * x2b + 2.0 * x2c + x2d) / 6.0
            x2 = x2 + hs * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        if not (abs(x1) < _DIVERGED and abs(x2) < _DIVERGED):
            for j in range(k + 1, n):       # finite, large: least_squares needs numbers
                out[j] = _DIVERGED
            return
    return


@njit(cache=True)
def _simulate_sensitivity(theta, u, h, substeps, coulomb_slope, out, jac):  # pragma: no cover
    """``_simulate`` and d x1 / d theta at each sample (``jac``, n x 8): the same RK4 on the
    state and its forward sensitivities, so that jac is the exact derivative of the
    simulated record (of the discrete RK4 map, not of the ODE)."""
    a, d, c, b_left, b_right, bias, x1, x2 = (theta[0], theta[1], theta[2], theta[3],
                                               theta[4], theta[5], theta[6], theta[7])
    hs = h / substeps
    n = u.shape[0]
    s1 = np.zeros(8)
    s2 = np.zeros(8)
    s1[6] = 1.0
    s2[7] = 1.0
    g = np.zeros(8)           # d f / d theta apart from the state-dependent d and c terms
    ks = np.zeros((4, 8))
    ss = np.zeros((4, 8))
    ss[0, 7] = 1.0
    xs = np.zeros(4)
    kx = np.zeros(4)
    for k in range(n):
        out[k] = x1
        for j in range(8):
            jac[k, j] = s1[j]
        v = u[k]
        g[:] = 0.0
        if v >= b_left:
            hv = v - b_left
            g[3] = -a
        elif v <= b_right:
            hv = v - b_right
            g[4] = -a
        else:
            hv = 0.0
        g[0] = hv + bias
        g[5] = a
        drive = a * (hv + bias)
        for _ in range(substeps):
            # the four RK4 stages: speed xs[i], its slope kx[i], sensitivities ss[i], ks[i]
            x2_stage = x2
            for stage in range(4):
                th = math.tanh(coulomb_slope * x2_stage)
                kx[stage] = drive - d * x2_stage - c * th
                fx = -d - c * coulomb_slope * (1.0 - th * th)
                xs[stage] = x2_stage
                for j in range(8):
                    ks[stage, j] = g[j] + fx * ss[stage, j]
                ks[stage, 1] -= x2_stage
                ks[stage, 2] -= th
                if stage < 3:
                    step = 0.5 * hs if stage < 2 else hs
                    x2_stage = x2 + step * kx[stage]
                    for j in range(8):
                        ss[stage + 1, j] = s2[j] + step * ks[stage, j]
            x1 = x1 + hs * (xs[0] + 2.0 * xs[1] + 2.0 * xs[2] + xs[3]) / 6.0
            x2 = x2 + hs * (kx[0] + 2.0 * kx[1] + 2.0 * kx[2] + kx[3]) / 6.0
            for j in range(8):
                s1[j] += hs * (ss[0, j] + 2.0 * ss[1, j] + 2.0 * ss[2, j] + ss[3, j]) / 6.0
                s2[j] += hs * (ks[0, j] + 2.0 * ks[1, j] + 2.0 * ks[2, j] + ks[3, j]) / 6.0
                ss[0, j] = s2[j]
        if not (abs(x1) < _DIVERGED and abs(x2) < _DIVERGED):
            for i in range(k + 1, n):
                out[i] = _DIVERGED
                for j in range(8):
                    jac[i, j] = 0.0
            return
    return


def applied_input(v: np.ndarray, drive: DriveConfig) -> np.ndarray:
    """What the motor gets over each period for the commands v: clamped (and PWM-rounded)
    by the bridge, ``delay_samples`` periods late, 0 V before the first command arrives
    (as ``loop.PlantProcess.actuate``)."""
    u = np.asarray(applied_voltage(drive, np.asarray(v, dtype=float), ARRAY), dtype=float)
    d = drive.delay_samples
    return np.concatenate([np.zeros(min(d, len(u))), u[:len(u) - d]]) if d else u


def simulate_angle(theta, u: np.ndarray, fs_hz: float, coulomb_slope: float,
                   substeps: int | None = None) -> np.ndarray:
    """The model's angle x1 at every sample for parameters ``theta`` (``PARAMETERS``)."""
    out = np.empty(len(u))
    _simulate(np.asarray(theta, dtype=float), np.ascontiguousarray(u, dtype=float),
              1.0 / fs_hz, substeps or default_substeps(fs_hz), float(coulomb_slope), out)
    return out


# ------------------------------------------------------------- checking the record


def check_record(record: Record, drive: DriveConfig) -> None:
    """Refuse, in one line that says why, a record from which nothing can be identified."""
    where = record.source
    if record.n == 0:
        raise IdentificationError(f"{where}: the record is empty")
    if len(record.v) != record.n:
        raise IdentificationError(f"{where}: v and y have different lengths")
    if not (np.all(np.isfinite(record.v)) and np.all(np.isfinite(record.y))):
        raise IdentificationError(f"{where}: v or y holds NaN or infinite values")
    if record.n > MAX_SAMPLES:
        raise IdentificationError(f"{where}: {record.n:,} samples; the limit is {MAX_SAMPLES:,}")
    duration = record.n / record.fs_hz
    if record.n < MIN_SAMPLES or duration < MIN_DURATION_S:
        raise IdentificationError(
            f"{where}: too short ({record.n} samples, {duration:.3g} s); the fit needs at least "
            f"{MIN_SAMPLES} samples and {MIN_DURATION_S:g} s")
    q = drive.count_rad
    if np.ptp(record.y) < max(3 * q, 1e-3):
        raise IdentificationError(f"{where}: the motor never moved (y spans "
                                  f"{np.ptp(record.y):.3g} rad)")
    if np.ptp(record.v) < 1e-6:
        raise IdentificationError(f"{where}: no excitation: v is constant ({record.v[0]:g} V)")
    if drive.voltage_limit is not None:
        saturated = np.mean(np.abs(record.v) >= drive.voltage_limit)
        if saturated > 0.95:
            raise IdentificationError(f"{where}: saturated throughout ({100 * saturated:.0f} % "
                                      f"of the samples at the {drive.voltage_limit:g} V limit)")
    u = applied_input(record.v, drive)
    for sign, name in ((1, "positive"), (-1, "negative")):
        if np.mean(sign * u > 0) < 0.02:
            raise IdentificationError(
                f"{where}: no excitation in both directions: v is {name} in under 2 % of the "
                f"samples (the dead zone and friction need both)")
    moves = np.diff(record.y)
    if np.mean(moves > 0) < 0.01 or np.mean(moves < 0) < 0.01:
        raise IdentificationError(f"{where}: the motor moved in one direction only; the fit "
                                  "needs motion in both")


# --------------------------------------------------------------------- the fit


def _reading_offset(drive: DriveConfig) -> float:
    """The mean of angle - reading: half a count for a floor counter, 0 for an exact sensor."""
    return 0.5 * drive.count_rad


def _window(fs_hz: float, window_s: float) -> int:
    return max(7, int(round(window_s * fs_hz)) | 1)


def _filtered(x: np.ndarray, fs_hz: float, deriv: int = 0, window_s: float = 0.03) -> np.ndarray:
    """A cubic Savitzky-Golay filter of ``window_s`` (derivative ``deriv``): the same
    smoothing on the output and on the regressors keeps the first guess's equation
    consistent.  (Samples within a window of either end are left out of the fit.)"""
    from scipy.signal import oaconvolve, savgol_coeffs
    window = _window(fs_hz, window_s)
    coeffs = savgol_coeffs(window, 3, deriv=deriv, delta=1.0 / fs_hz, use="conv")
    return oaconvolve(np.asarray(x, dtype=float), coeffs, mode="same")


def bounds(drive: DriveConfig, fs_hz: float, coulomb_slope: float, record: Record):
    """(lower, upper) of the parameter vector: positive gain, non-negative friction, break
    points and bias within the limit (or the record's range of v)."""
    vmax = (drive.voltage_limit if drive.voltage_limit is not None
            else float(np.max(np.abs(record.v))))
    hs = 1.0 / (fs_hz * default_substeps(fs_hz))
    c_max = RK4_STIFFNESS_LIMIT / (coulomb_slope * hs) if coulomb_slope > 0 else np.inf
    span = float(np.ptp(record.y)) + 1.0
    lower = np.array([1e-9, 0.0, 0.0, -vmax, -vmax, -vmax, record.y[0] - span, -np.inf])
    upper = np.array([np.inf, np.inf, c_max, vmax, vmax, vmax, record.y[0] + span, np.inf])
    return lower, upper


def _dead_zone_unit(u: np.ndarray, b_left: float, b_right: float) -> np.ndarray:
    """H1(u): the dead zone of unit slope (plant.dead_zone with psi = 1)."""
    return np.where(u >= b_left, u - b_left, np.where(u <= b_right, u - b_right, 0.0))


GUESS_GRID = 11          # break points tried per side, twice (coarse, then fine)


# filter lengths of the first guess: short keeps fast motors' stick-slip, long lifts slow
# motors' acceleration above the encoder's quantisation; the fit starts from the best
GUESS_WINDOWS_S = (0.03, 0.1, 0.3)


def first_guess(record: Record, drive: DriveConfig, coulomb_slope: float,
                window_s: float = 0.03) -> np.ndarray:
    """A linear least-squares guess of ``PARAMETERS`` (separable least squares): for break
    points on a grid, the filtered acceleration of the moving samples regressed on the
    filtered H1(u), the speed and its sign; the break points of the smallest residual."""
    y = record.y + _reading_offset(drive)
    u = applied_input(record.v, drive)
    fs = record.fs_hz
    speed, accel = _filtered(y, fs, 1, window_s), _filtered(y, fs, 2, window_s)
    # the acceleration over period k comes from u_k: the regressors half a period later
    u_mid = 0.5 * (u + np.concatenate([u[:1], u[:-1]]))
    # stuck samples carry friction that balances the input, not f_c: leave them out
    span = _window(fs, window_s) / fs
    threshold = max(5.0 / max(coulomb_slope, 1e-9), 3.0 * drive.count_rad / span, 1e-3)
    edge = len(y) // 50 + _window(fs, window_s) + 10
    keep = np.abs(speed) > threshold
    keep[:edge] = keep[-edge:] = False
    if keep.sum() < 20:
        keep[edge:-edge] = True
    fixed = np.stack([speed, np.sign(speed)], axis=1)[keep]
    target = accel[keep]
    vmax = float(np.max(np.abs(u))) or 1.0

    def solve(b_left, b_right):
        A = np.column_stack([_filtered(_dead_zone_unit(u_mid, b_left, b_right), fs, 0,
                                       window_s)[keep], fixed])
        coef, *_ = np.linalg.lstsq(A, target, rcond=None)
        return float(np.sum((A @ coef - target) ** 2)), coef

    lo_l, hi_l, lo_r, hi_r = -0.1 * vmax, 0.6 * vmax, -0.6 * vmax, 0.1 * vmax
    best = None
    for _ in range(2):
        for b_left in np.linspace(lo_l, hi_l, GUESS_GRID):
            for b_right in np.linspace(lo_r, hi_r, GUESS_GRID):
                if b_right <= b_left:
                    cost, coef = solve(b_left, b_right)
                    if best is None or cost < best[0]:
                        best = (cost, coef, b_left, b_right)
        step_l, step_r = (hi_l - lo_l) / (GUESS_GRID - 1), (hi_r - lo_r) / (GUESS_GRID - 1)
        lo_l, hi_l = best[2] - step_l, best[2] + step_l
        lo_r, hi_r = best[3] - step_r, best[3] + step_r
    _, coef, b_left, b_right = best
    a = float(coef[0]) if coef[0] > 0 else 1e-3
    # (the bias is left at 0: with the moving samples alone it trades against the break
    # points and the friction; the output-error fit separates them through the stuck ones)
    guess = np.array([a, max(-coef[1], 0.0), max(-coef[2], 0.0), b_left, b_right, 0.0,
                      y[0], speed[0]])
    lower, upper = bounds(drive, fs, coulomb_slope, record)
    inner = np.where(np.isfinite(upper - lower), 1e-6 * (upper - lower), 1e-9)
    return np.clip(guess, lower + inner, upper - inner)


# lags of the residual's autocovariance in the interval's covariance (Newey-West, Bartlett
# weights): 0.1 s at 1 kHz, longer than the encoder's slow-motion correlation
COVARIANCE_LAGS_S = 0.1


def interval_covariance(jac: np.ndarray, r: np.ndarray, dof_factor: float = 1.0,
                        lags: int = 100) -> np.ndarray:
    """The covariance of the estimates: the sandwich (J^T J)^-1 S (J^T J)^-1 with S the
    Newey-West estimate of the score's covariance over ``lags`` samples.  For white
    residuals it is s^2 (J^T J)^-1; a correlated residual (quantisation at low speed, a
    small model error) widens it instead of leaving the intervals too narrow."""
    bread = np.linalg.pinv(jac.T @ jac)
    g = jac * r[:, None]
    meat = g.T @ g
    for lag in range(1, min(lags, len(r) - 1) + 1):
        cross = g[:-lag].T @ g[lag:]
        meat += (1.0 - lag / (lags + 1.0)) * (cross + cross.T)
    return dof_factor * bread @ meat @ bread


def _autocorrelation(r: np.ndarray, lags=(1, 2, 5, 10, 50)) -> dict[int, float]:
    r = r - r.mean()
    energy = float(np.dot(r, r)) or 1.0
    return {lag: float(np.dot(r[:-lag], r[lag:]) / energy) for lag in lags if lag < len(r)}


def identify(record: Record, drive: DriveConfig = DriveConfig(),
             coulomb_slope: float = DEFAULT_COULOMB_SLOPE,
             max_evaluations: int = MAX_FIT_EVALUATIONS) -> Fit:
    """Fit ``PARAMETERS`` to the record (checked first: ``check_record``)."""
    from scipy.optimize import least_squares
    check_record(record, drive)
    fs = record.fs_hz
    u = applied_input(record.v, drive)
    target = record.y + _reading_offset(drive)
    substeps = default_substeps(fs)
    lower, upper = bounds(drive, fs, coulomb_slope, record)
    out = np.empty(len(u))
    h = 1.0 / fs

    jac = np.empty((len(u), len(PARAMETERS)))

    def residuals(theta):
        _simulate(theta, u, h, substeps, float(coulomb_slope), out)
        return target - out

    def jacobian(theta):
        _simulate_sensitivity(theta, u, h, substeps, float(coulomb_slope), out, jac)
        return -jac

    guesses = [first_guess(record, drive, coulomb_slope, w) for w in GUESS_WINDOWS_S
               if 4 * _window(fs, w) < record.n]
    theta0 = min(guesses, key=lambda g: float(np.sum(residuals(g) ** 2)))

    result = least_squares(residuals, theta0, jac=jacobian, bounds=(lower, upper),
                           x_scale="jac", method="dogbox", max_nfev=max_evaluations,
                           xtol=1e-10, ftol=1e-10)
    theta = result.x
    r = residuals(theta)
    simulated = out.copy()
    dof = max(len(r) - len(theta), 1)
    s2 = float(np.dot(r, r)) / dof
    cov = interval_covariance(np.asarray(result.jac), r, len(r) / dof,
                              max(1, int(COVARIANCE_LAGS_S * fs)))
    stderr = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    estimates = {name: Estimate(name, float(x), float(se), float(x - Z95 * se),
                                float(x + Z95 * se))
                 for name, x, se in zip(PARAMETERS, theta, stderr)}
    spread = float(np.linalg.norm(target - target.mean())) or 1.0
    warnings = []
    at_bound = [name for name, x, lo, hi in zip(PARAMETERS, theta, lower, upper)
                if name in PHYSICAL and (np.isclose(x, lo) or np.isclose(x, hi))]
    if at_bound:
        warnings.append(f"at a bound (its interval means little): {', '.join(at_bound)}")
    if not result.success:
        warnings.append(f"the fit stopped after {result.nfev} evaluations: {result.message}")
    return Fit(estimates=estimates, first_guess=dict(zip(PARAMETERS, map(float, theta0))),
               simulated=simulated - _reading_offset(drive), residuals=r,
               nrmse=float(np.linalg.norm(r)) / spread, residual_std=math.sqrt(s2),
               autocorrelation=_autocorrelation(r), evaluations=int(result.nfev), drive=drive,
               fs_hz=fs, coulomb_slope=float(coulomb_slope), warnings=tuple(warnings))


# -------------------------------------------------------- the identified plant


def identified_plant(fit: Fit, inertia: float = 1.0, slope: float = 1.0) -> PlantConfig:
    """The plant of the fit, its scale fixed by J = ``inertia`` and psi = ``slope``:
    k = a J / psi, D = d J, f_c = c J, and the bias as the healthy fault table's constant
    Jb = beta psi (B = 1 from t = 0).  A fit whose break points crossed gets their mean."""
    a, d, c = fit.value("input_gain"), fit.value("damping"), fit.value("coulomb")
    b_left, b_right = fit.value("b_left"), fit.value("b_right")
    if b_right > b_left:
        b_left = b_right = 0.5 * (b_left + b_right)
    return PlantConfig(
        motor=MotorConfig(torque_constant=a * inertia / slope, inertia=inertia,
                          viscous_friction=d * inertia, coulomb_friction=c * inertia,
                          coulomb_slope=fit.coulomb_slope),
        dead_zone=DeadZoneConfig(slope=slope, b_left=b_left, b_right=b_right),
        fault=healthy_fault(fit.value("bias") * slope))


def healthy_fault(bias: float = 0.0) -> FaultConfig:
    """The fault table of a healthy actuator with a constant bias Jb: B = 1, Jb = bias."""
    return FaultConfig(onset_s=0.0, gain_offset=1.0, gain_amplitude=0.0, bias_offset=bias,
                       bias_amplitude=0.0)


def true_parameters(plant: PlantConfig) -> dict[str, float]:
    """The identifiable combinations of a plant with a healthy, constant-bias fault table
    (the inverse of ``identified_plant``)."""
    m, z = plant.motor, plant.dead_zone
    return {"input_gain": m.torque_constant * z.slope / m.inertia,
            "damping": m.viscous_friction / m.inertia, "coulomb": m.coulomb_friction / m.inertia,
            "b_left": z.b_left, "b_right": z.b_right, "bias": plant.fault.bias_offset / z.slope}


def scenario_of(fit: Fit, name: str, inertia: float = 1.0, slope: float = 1.0,
                duration_s: float = 20.0, source: str = "") -> str:
    """A scenario file of the identified motor behind the fit's drive, one run: the
    controller's nominal input gain b_nom is the identified k psi/J (its observer's
    model of the healthy actuator); the schema's defaults for everything else
    (reference, funnel, the other controller fields)."""
    from .scenario import plant_tables, scenario_text
    plant = identified_plant(fit, inertia, slope)
    tables = plant_tables(plant, fit.drive)
    tables.pop("disturbance")
    run = {"label": f"identified from {source or 'a record'}", **tables,
           "controller": {"input_gain_nominal": fit.value("input_gain")}}
    header = (f"Identified by ppaftc identify from {source or 'a record'} "
              f"(NRMSE {fit.nrmse:.4f}).\n"
              f"J = {inertia:g} and psi = {slope:g} fix the scale; a = k psi/J = "
              f"{fit.value('input_gain'):.6g} (rad/s^2)/V is what the data gave.")
    return scenario_text(name, f"identified motor ({source or 'record'})", duration_s, [run],
                         header)


def fit_report(fit: Fit, record: Record, inertia: float = 1.0, slope: float = 1.0) -> dict:
    """The JSON object of ``ppaftc identify --json``."""
    plant = identified_plant(fit, inertia, slope)
    return {"source": record.source, "samples": record.n, "fs_hz": record.fs_hz,
            "drive": {"voltage_limit": fit.drive.voltage_limit,
                      "encoder_cpr": fit.drive.encoder_cpr,
                      "delay_samples": fit.drive.delay_samples},
            "coulomb_slope": fit.coulomb_slope,
            "estimates": {n: e.as_dict() for n, e in fit.estimates.items()},
            "first_guess": fit.first_guess,
            "nrmse": fit.nrmse, "residual_std_rad": fit.residual_std,
            "residual_autocorrelation": {str(k): v for k, v in fit.autocorrelation.items()},
            "evaluations": fit.evaluations, "warnings": list(fit.warnings),
            "scale": {"inertia": inertia, "dead_zone_slope": slope},
            "motor": {"torque_constant": plant.motor.torque_constant,
                      "inertia": plant.motor.inertia,
                      "viscous_friction": plant.motor.viscous_friction,
                      "coulomb_friction": plant.motor.coulomb_friction,
                      "coulomb_slope": plant.motor.coulomb_slope},
            "dead_zone": {"slope": plant.dead_zone.slope, "b_left": plant.dead_zone.b_left,
                          "b_right": plant.dead_zone.b_right},
            "bias_fault": plant.fault.bias_offset}


# ----------------------------------------------------------------- CSV records


def read_csv_record(path, fs_hz: float | None = None, count_rad: float = 0.0,
                    y_unit: str = "rad") -> Record:
    """A record from a CSV file with a header naming the columns t (s), v (V) and y (rad, or
    counts with ``y_unit='counts'`` and one count of ``count_rad`` rad).  The sample rate
    is the time column's (uniform within 10 %), or ``fs_hz`` where given."""
    text = read_regular_file(path, "CSV record", MAX_CSV_BYTES).decode("utf-8", "replace")
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if not lines:
        raise IdentificationError(f"{path}: the record is empty")
    header = [h.strip().lower() for h in lines[0].split(",")]
    missing = [c for c in ("t", "v", "y") if c not in header]
    if missing:
        raise IdentificationError(f"{path}: the header {lines[0].strip()!r} lacks the "
                                  f"column(s) {', '.join(missing)} (expected t, v, y)")
    cols = [header.index(c) for c in ("t", "v", "y")]
    try:
        rows = np.array([[float(row.split(",")[i]) for i in cols] for row in lines[1:]],
                        dtype=float).reshape(-1, 3)
    except (ValueError, IndexError):
        raise IdentificationError(f"{path}: a row is not three numbers under t, v, y") from None
    if len(rows) == 0:
        raise IdentificationError(f"{path}: the record is empty (a header and no rows)")
    t, v, y = rows.T
    if not np.all(np.isfinite(rows)):
        first = int(np.argmin(np.all(np.isfinite(rows), axis=1))) + 2
        raise IdentificationError(f"{path}: NaN or infinite values in t, v or y "
                                  f"(first in row {first})")
    if y_unit == "counts":
        if count_rad <= 0:
            raise IdentificationError(f"{path}: y in counts needs --encoder-cpr")
        y = y * count_rad
    dt = np.diff(t)
    if len(dt) and not np.all(dt > 0):
        raise IdentificationError(f"{path}: the time column is not increasing (row "
                                  f"{int(np.argmin(dt > 0)) + 3})")
    if fs_hz is None:
        if len(dt) == 0:
            raise IdentificationError(f"{path}: too short (one row)")
        period = float(np.median(dt))
        if np.max(np.abs(dt - period)) > 0.1 * period:
            raise IdentificationError(f"{path}: the samples are not evenly spaced (periods from "
                                      f"{dt.min():.3g} to {dt.max():.3g} s); resample first")
        fs_hz = 1.0 / period
    return Record(v=v, y=y, fs_hz=float(fs_hz), source=str(path))
