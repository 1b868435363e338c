"""Excitation experiments for identification: what the motor is driven with while
it is recorded (docs/identification.md, "The experiment").

An experiment is a small law over explicit state, the same on every side: ``init
(fs_hz, voltage_limit)`` makes its state, ``step(state, k, y_k)`` returns the
command v_k and the next state.  ``simulated_record`` runs one in process against a
plant behind a drive; ``ppaftc hil identify`` runs the same law in the controller
node, against the emulator or a real drive over the bus.

* ``VoltageExcitation``: for a motor that is not known (the probe of ``hil
  identify``).  A test signal of the user's amplitude (PRBS, chirp or multisine)
  plus a weak proportional loop around the starting angle: v = A s(t) - kp (y -
  y_0).  Open loop, any zero-mean voltage still lets the angle drift without bound
  (the motor integrates its speed, and friction and a bias make the mean speed
  nonzero); the P loop holds the angle within about the user's range at the
  signal's low frequencies, and gives the inputs a spread of values around the
  dead zone's break points.
* ``Excitation``: for a motor that is known, at least roughly: a weak PD loop
  around a multisine angle reference, sized from the plant (``excitation_for``):
  the second, designed experiment of ``hil identify`` (sized from the probe's
  fit), and the synthetic records of the benchmarks and tests.
* ``RangeGuard`` holds either within an angle range of its start on a drive: it
  brakes an overshoot and ends the experiment at 0 V past twice the range.

Both record the commanded v, which the fit uses as its input: the loop's feedback
is in the data, not in the model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .drive import DriveConfig
from .errors import ParameterError
from .identify import Record, true_parameters
from .loop import PlantProcess, default_substeps, sample_count
from .plant import PlantConfig

SIGNALS = ("prbs", "chirp", "multisine")
SPEED_WINDOW = 5               # samples of the speed estimate (a difference: an encoder's
                               # count over 5 ms at 1 kHz is still a usable speed)
BRAKE_FRACTION = 1.0           # of the limit that brakes an overshoot
ABORT_RANGES = 2.0             # past this many ranges the experiment ends (0 V)
PRBS_BITS = 15                 # a maximal-length sequence of 2^15 - 1 clock periods
PRBS_CLOCK_PER_BAND = 2.5      # its spectrum is flat to -3 dB up to about 0.4 of its clock
CHIRP_DECADES = 2.0            # a log sweep from bandwidth / 100 up to the bandwidth
MULTISINE_LINES = 12           # log-spaced, Schroeder phases, from bandwidth / 50


def _prbs(n: int, fs_hz: float, bandwidth_hz: float, seed: int) -> np.ndarray:
    """+-1 from a 15-bit Fibonacci LFSR (taps 15, 14), one bit per clock period."""
    # a well-mixed start: a register of one set bit begins with a long run of zeros
    register = int(np.random.default_rng(seed).integers(1, 2 ** PRBS_BITS))
    clock_samples = max(1, round(fs_hz / (PRBS_CLOCK_PER_BAND * bandwidth_hz)))
    bits = np.empty(-(-n // clock_samples))
    for i in range(len(bits)):
        new = ((register >> 14) ^ (register >> 13)) & 1
        register = ((register << 1) | new) & (2 ** PRBS_BITS - 1)
        bits[i] = 1.0 if new else -1.0
    return np.repeat(bits, clock_samples)[:n]


def _chirp(t: np.ndarray, bandwidth_hz: float, duration_s: float) -> np.ndarray:
    f1 = bandwidth_hz
    f0 = f1 / 10 ** CHIRP_DECADES
    rate = math.log(f1 / f0) / duration_s
    return np.sin(2 * np.pi * f0 * np.expm1(rate * t) / rate)


def _multisine(t: np.ndarray, bandwidth_hz: float) -> np.ndarray:
    lines = MULTISINE_LINES
    freqs = np.logspace(math.log10(bandwidth_hz / 50), math.log10(bandwidth_hz), lines)
    phases = -np.pi * np.arange(lines) * (np.arange(lines) + 1) / lines     # Schroeder
    s = np.sum(np.sin(2 * np.pi * np.multiply.outer(t, freqs) + phases), axis=-1)
    return s / max(np.max(np.abs(s)), 1e-12)


def excitation_signal(signal: str, n: int, fs_hz: float, bandwidth_hz: float,
                seed: int = 1) -> np.ndarray:
    """n samples of the named signal at fs_hz, peak 1 (``SIGNALS``)."""
    t = np.arange(n) / fs_hz
    if signal == "prbs":
        return _prbs(n, fs_hz, bandwidth_hz, seed)
    if signal == "chirp":
        return _chirp(t, bandwidth_hz, max(n / fs_hz, 1.0 / fs_hz))
    if signal == "multisine":
        return _multisine(t, bandwidth_hz)
    raise ParameterError(f"unknown excitation signal {signal!r}; one of {', '.join(SIGNALS)}")


def _clamped(v: float, limit: float | None) -> float:
    return v if limit is None else min(max(v, -limit), limit)


class VoltageExcitationState(NamedTuple):
    samples: np.ndarray            # the test signal, peak 1; 0 past its end
    limit: float | None
    off: bool = False              # the angle left the range: the signal is off


@dataclass(frozen=True)
class VoltageExcitation:
    """v = A s(t) - kp y, y the angle from the start, clamped to the drive's limit; the
    signal is off from when y leaves the range until it is back within half of it
    (the P loop alone brings it back).  Run it inside a ``RangeGuard``."""

    amplitude_v: float
    duration_s: float
    angle_range_rad: float = 1.0
    signal: str = "prbs"
    bandwidth_hz: float = 10.0
    seed: int = 1
    kp_v_per_rad: float | None = None     # None: 2 A / range (a held signal moves half the range)

    def __post_init__(self):
        for name in ("amplitude_v", "duration_s", "angle_range_rad", "bandwidth_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(f"excitation {name} must be positive and finite, got {value}")
        if self.signal not in SIGNALS:
            raise ParameterError(f"unknown excitation signal {self.signal!r}; one of "
                                 f"{', '.join(SIGNALS)}")
        if self.kp_v_per_rad is not None and not (math.isfinite(self.kp_v_per_rad)
                                                  and self.kp_v_per_rad >= 0):
            raise ParameterError(f"excitation kp must be >= 0 and finite, got {self.kp_v_per_rad}")

    @property
    def kp(self) -> float:
        if self.kp_v_per_rad is not None:
            return self.kp_v_per_rad
        return 2.0 * self.amplitude_v / self.angle_range_rad

    def check_drive(self, fs_hz: float, voltage_limit: float | None) -> None:
        """The signal must fit under the limit and have a band below Nyquist."""
        if voltage_limit is not None and self.amplitude_v > voltage_limit:
            raise ParameterError(f"excitation amplitude {self.amplitude_v:g} V is above the "
                                 f"drive's limit of {voltage_limit:g} V")
        if self.bandwidth_hz > 0.25 * fs_hz:
            raise ParameterError(f"excitation bandwidth {self.bandwidth_hz:g} Hz must be at most "
                                 f"a quarter of the rate ({0.25 * fs_hz:g} Hz)")

    def init(self, fs_hz: float, voltage_limit: float | None) -> VoltageExcitationState:
        self.check_drive(fs_hz, voltage_limit)
        samples = excitation_signal(self.signal, sample_count(self.duration_s, fs_hz), fs_hz,
                                    self.bandwidth_hz, self.seed)
        return VoltageExcitationState(samples, voltage_limit)

    def step(self, st: VoltageExcitationState, k: int, y: float):
        off = st.off
        if abs(y) > self.angle_range_rad:
            off = True
        elif off and abs(y) < 0.5 * self.angle_range_rad:
            off = False
        s = 0.0 if off or not 0 <= k < len(st.samples) else float(st.samples[k])
        return _clamped(self.amplitude_v * s - self.kp * y, st.limit), st._replace(off=off)

    def describe(self) -> dict:
        return {"signal": self.signal, "amplitude_v": self.amplitude_v,
                "bandwidth_hz": self.bandwidth_hz, "duration_s": self.duration_s,
                "angle_range_rad": self.angle_range_rad, "kp_v_per_rad": self.kp,
                "seed": self.seed}


class RangeGuardState(NamedTuple):
    inner: Any                     # the guarded experiment's state
    fs_hz: float
    brake_v: float
    y0: float | None = None        # the starting angle (the first reading)
    history: tuple = ()            # the last SPEED_WINDOW readings, oldest first
    aborted_at: int | None = None  # the step the angle left ABORT_RANGES ranges
    stopped: bool = False          # after the abort: the motor no longer moves outward
    braking_steps: int = 0
    deviation: float = 0.0         # y - y0 of the last step, rad
    braking: bool = False          # the last command was a brake


@dataclass(frozen=True)
class RangeGuard:
    """``inner`` run on the angle from its start, held within ``angle_range_rad`` of it.

    Outside the range and still moving outward, the command brakes with all the drive
    has (a weak loop alone overshoots on a lightly damped motor); inside, or moving
    back, it is ``inner``'s.  The range holds to within the stopping distance from the
    speed at which the motor leaves it.  Past ``ABORT_RANGES`` ranges the experiment
    ends: brake while the motor moves outward, then 0 V to the end of the run (the
    emulator's safe state)."""

    inner: Any
    angle_range_rad: float

    def init(self, fs_hz: float, voltage_limit: float | None) -> RangeGuardState:
        if voltage_limit is None:
            raise ParameterError("an identification experiment needs the drive's voltage limit "
                                 "(its brake); give --voltage-limit")
        return RangeGuardState(self.inner.init(fs_hz, voltage_limit), fs_hz,
                               BRAKE_FRACTION * voltage_limit)

    def step(self, st: RangeGuardState, k: int, y: float):
        y0 = y if st.y0 is None else st.y0
        deviation = y - y0
        speed = (y - st.history[0]) * st.fs_hz / len(st.history) if st.history else 0.0
        outward = deviation * speed > 0
        aborted_at = st.aborted_at
        if aborted_at is None and abs(deviation) > ABORT_RANGES * self.angle_range_rad:
            aborted_at = k
        stopped = st.stopped or (aborted_at is not None and not outward)
        v, inner = self.inner.step(st.inner, k, deviation)
        braking = outward and (abs(deviation) > self.angle_range_rad or aborted_at is not None)
        if braking and not stopped:
            v = -math.copysign(st.brake_v, speed)
        elif stopped:
            v, braking = 0.0, False
        return v, st._replace(inner=inner, y0=y0, deviation=deviation, aborted_at=aborted_at,
                              stopped=stopped, braking=braking and not stopped,
                              history=(st.history + (y,))[-SPEED_WINDOW:],
                              braking_steps=st.braking_steps + (braking and not stopped))


class ExcitationState(NamedTuple):
    fs_hz: float
    limit: float | None
    omegas: np.ndarray             # the reference's frequencies, rad/s
    phases: np.ndarray
    history: tuple = ()            # the last speed_window readings, oldest first


@dataclass(frozen=True)
class Excitation:
    """A weak PD loop around a multisine angle reference: v = kp (r - y) - kd y'_est.

    The loop keeps the angle within about ``angle_rad`` of its start while the motor
    moves both ways at several speeds (the dead zone and Coulomb friction need both).
    y'_est is the difference over ``speed_window`` samples (an encoder's flicker
    through kd stays small)."""

    kp: float                      # V/rad
    kd: float                      # V s/rad
    angle_rad: float = 1.0         # sum of the reference's amplitudes
    omega_rad_s: float = 5.0       # the reference's highest frequency
    sines: int = 6                 # frequencies omega / 2^i ... omega (log-spaced)
    seed: int = 0                  # phases of the sines
    speed_window: int = 5

    def sines_of(self) -> tuple[np.ndarray, np.ndarray]:
        """The reference's frequencies (rad/s) and phases."""
        rng = np.random.default_rng(self.seed)
        return (self.omega_rad_s * np.logspace(-1.3, 0.0, self.sines),
                rng.uniform(0, 2 * np.pi, self.sines))

    def reference(self, t: np.ndarray) -> np.ndarray:
        omegas, phases = self.sines_of()
        return (self.angle_rad / self.sines) * np.sum(
            np.sin(np.multiply.outer(t, omegas) + phases), axis=-1)

    def init(self, fs_hz: float, voltage_limit: float | None) -> ExcitationState:
        return ExcitationState(fs_hz, voltage_limit, *self.sines_of())

    def step(self, st: ExcitationState, k: int, y: float):
        back = st.history[0] if st.history else y
        r = (self.angle_rad / self.sines) * float(np.sum(np.sin(st.omegas * (k / st.fs_hz)
                                                                + st.phases)))
        v = self.kp * (r - y) - self.kd * (y - back) * st.fs_hz / self.speed_window
        return _clamped(v, st.limit), st._replace(
            history=(st.history + (y,))[-self.speed_window:])

    def describe(self) -> dict:
        return {"kp_v_per_rad": self.kp, "kd_v_s_per_rad": self.kd,
                "angle_rad": self.angle_rad, "omega_rad_s": self.omega_rad_s,
                "sines": self.sines, "seed": self.seed}


EXPERIMENTS = {"voltage": VoltageExcitation, "pd": Excitation}


def guarded_experiment(kind: str, fields: dict, angle_range_rad: float) -> RangeGuard:
    """The experiment ``EXPERIMENTS[kind](**fields)`` inside its range guard: the form
    in which a run configuration carries it to the HIL controller node."""
    if kind not in EXPERIMENTS:
        raise ParameterError(f"unknown experiment {kind!r}; one of {', '.join(EXPERIMENTS)}")
    return RangeGuard(EXPERIMENTS[kind](**fields), angle_range_rad)


def excitation_for(plant: PlantConfig, drive: DriveConfig, angle_rad: float = 1.0,
                   seed: int = 0) -> Excitation:
    """An ``Excitation`` sized for a known plant (synthetic records, benchmarks): the
    reference's top frequency omega0 asks 30 % of the limit's acceleration over the angle
    range, the PD loop closes at 2 omega0 with damping 0.7."""
    p = true_parameters(plant)
    input_gain, damping = p["input_gain"], p["damping"]
    limit = drive.voltage_limit if drive.voltage_limit is not None else 24.0
    omega0 = math.sqrt(0.3 * input_gain * limit / angle_rad)
    wn = 2.0 * omega0
    return Excitation(kp=wn * wn / input_gain, kd=max(1.4 * wn - damping, 0.0) / input_gain,
                      angle_rad=angle_rad, omega_rad_s=omega0, seed=seed)


def simulated_record(plant: PlantConfig, drive: DriveConfig, experiment,
                     duration_s: float = 20.0, fs_hz: float = 1000.0,
                     sensor_noise_std: float = 0.0, seed: int = 0,
                     x0: tuple[float, float] = (0.0, 0.0)):
    """The record of ``experiment`` run in process against ``plant`` behind ``drive``
    (``loop.PlantProcess``, the plant side of every run): v as commanded, y as the
    sensor reads it."""
    n = sample_count(duration_s, fs_hz)
    sensor = np.random.default_rng(seed).normal(0.0, sensor_noise_std, n).tolist() \
        if sensor_noise_std > 0 else [0.0] * n
    zeros = [0.0] * n
    proc = PlantProcess(plant, x0, fs_hz, n, default_substeps(fs_hz), zeros.__getitem__,
                        sensor.__getitem__, drive)
    state = experiment.init(fs_hz, drive.voltage_limit)
    v_out, y_out = np.empty(n), np.empty(n)
    for k in range(n):
        y = proc.measure()
        v, state = experiment.step(state, k, y)
        y_out[k], v_out[k] = y, v
        proc.advance(proc.actuate(v))
    return Record(v=v_out, y=y_out, fs_hz=fs_hz, source="simulated")
