"""The plant side of every closed loop: one process, with a seam where the transport goes.

``PlantProcess`` is the motor of a run and its drive, sample by sample:
``measure()`` is what the sensor (an encoder counter, with a drive) reads at
t_k, ``actuate(v)`` is what the H-bridge applies for a command v over the
period (voltage limit, PWM, computation delay), ``advance(v)`` holds that over
[t_k, t_k + h) and integrates (RK4 sub-steps); a run that diverges stops there.  It serves one
plant (floats) or N plants at once (numpy arrays, the sweep), and it is the
same for every transport of y and v: in process (``simulate``), or over the
CAN bus (the HIL emulator), where the link quantises y and v.

The time-only terms of the plant (fault gain and bias, pulses, cosine) are
formed for a block of periods in one numpy broadcast; the per-period noise and
the command enter in ``plant.rk4_period``.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from .drive import (DriveConfig, applied_voltage, delay_init, delay_push, measured_angle,
                    physical_drive)
from .errors import ParameterError
from .ops import ARRAY, SCALAR
from .plant import PlantConfig, dead_zone, plant_params, plant_params_of, rk4_period, \
    stage_times, time_terms

# A run is called diverged once |y| or |x2| passes this; the physics is meaningless by then.
DIVERGENCE_LIMIT = 1e3
# Refuse runs whose recording or integration would not fit a workstation (hours, many GB).
MAX_SAMPLES = 20_000_000
MAX_PLANT_SUBSTEPS = 500_000_000


def default_substeps(fs_hz: float, max_substep_s: float = 1e-4) -> int:
    """Enough RK4 sub-steps to keep each below ``max_substep_s``."""
    return max(1, math.ceil((1.0 / fs_hz) / max_substep_s - 1e-9))


def sample_count(duration_s: float, fs_hz: float) -> int:
    """Samples of a run: t = 0, h, ..., duration_s."""
    return int(round(duration_s * fs_hz)) + 1


def check_run_size(duration_s: float, fs_hz: float, substeps: int) -> None:
    """Refuse a run too large to record or integrate, with a one-line reason."""
    n = sample_count(duration_s, fs_hz) if math.isfinite(duration_s) else 0
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ParameterError(f"duration must be a positive number of seconds, got {duration_s}")
    if n > MAX_SAMPLES or n * substeps > MAX_PLANT_SUBSTEPS:
        raise ParameterError(
            f"{duration_s:g} s at {fs_hz:g} Hz is {n:,} samples of {substeps} plant "
            f"sub-steps each; the limit is {MAX_SAMPLES:,} samples and "
            f"{MAX_PLANT_SUBSTEPS:,} sub-steps: shorten the run or change the rate")


def draw_noise(plant: PlantConfig, sensor_noise_std: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The per-period disturbance noise and sensor noise of a run, from the seeded
    generator, in this order (a run is reproducible from its seed)."""
    rng = np.random.default_rng(plant.disturbance.seed)
    noise = rng.normal(0.0, plant.disturbance.noise_std, n) if plant.disturbance.noise_std > 0 else np.zeros(n)
    sensor = rng.normal(0.0, sensor_noise_std, n) if sensor_noise_std > 0 else np.zeros(n)
    return noise, sensor


def diverged(v, x1, x2) -> Any:
    """True (elementwise for arrays) where the command or the state left the physics."""
    if isinstance(x1, np.ndarray):
        return ~(np.isfinite(v) & (np.abs(x1) < DIVERGENCE_LIMIT) & (np.abs(x2) < DIVERGENCE_LIMIT))
    return not (math.isfinite(v) and abs(x1) < DIVERGENCE_LIMIT and abs(x2) < DIVERGENCE_LIMIT)


class PlantProcess:
    """One plant (``PlantConfig``) or N plants (a list of them) over a run of n samples.

    ``noise(k)`` is the held disturbance noise of period k (a float, or an (N,)
    array); ``sensor(k)`` the sensor noise added to y at sample k.  ``drive`` (None:
    the paper's ideal drive) is shared by all N plants.
    """

    # periods whose time-only terms are formed at once: enough to amortise numpy's
    # per-call cost, few enough to stay in cache for N plants
    BLOCK_ELEMENTS = 1 << 16

    def __init__(self, plant: PlantConfig | list[PlantConfig], x0, fs_hz: float, n: int,
                 substeps: int, noise: Callable[[int], Any], sensor: Callable[[int], Any],
                 drive: DriveConfig | None = None):
        self.many = isinstance(plant, list)
        self.ops = ARRAY if self.many else SCALAR
        self.params = plant_params_of(plant) if self.many else plant_params(plant)
        self.h = 1.0 / fs_hz
        self.n, self.substeps = n, substeps
        self.noise, self.sensor = noise, sensor
        if self.many:
            self.x1 = np.array(x0[:, 0], dtype=float)
            self.x2 = np.array(x0[:, 1], dtype=float)
        else:
            self.x1, self.x2 = float(x0[0]), float(x0[1])
        self.k = 0
        self.drive = drive = physical_drive(drive)
        # commands computed but not yet applied, oldest first; the motor sees 0 V
        # until the first computed command arrives
        self.in_flight = delay_init(drive) if drive is not None else ()
        if self.many:
            self.in_flight = tuple(np.full(len(plant), v) for v in self.in_flight)
        per_period = 3 * substeps * (len(plant) if self.many else 1)
        self.block = max(1, min(512, self.BLOCK_ELEMENTS // per_period))
        self._block_start, self._terms = 0, None

    def measure(self):
        """y at the current sample, as the sensor reads it (before the link's quantisation):
        the angle plus sensor noise, or, with an encoder, floor(angle / count) counts."""
        y = self.x1 + self.sensor(self.k)
        return y if self.drive is None else measured_angle(self.drive, y, self.ops)

    def actuate(self, v):
        """The voltage the bridge applies over this period for the command v computed now:
        clamped, PWM-rounded, and ``delay_samples`` periods late."""
        if self.drive is None:
            return v
        applied, self.in_flight = delay_push(self.in_flight,
                                             applied_voltage(self.drive, v, self.ops))
        return applied

    def _terms_of(self, k: int):
        if self._terms is None or not self._block_start <= k < self._block_start + self.block:
            self._block_start = k
            ks = np.arange(k, min(k + self.block, self.n))
            times = stage_times(ks * self.h, self.h, self.substeps)
            self._terms = time_terms(self.params, times[..., None] if self.many else times)
        return self._terms.row(k - self._block_start, as_list=not self.many)

    def advance(self, v, keep=None) -> None:
        """Hold v over the current period and integrate to the next sample.  ``keep``
        (arrays only): where False, the state stays as it is (a plant stopped earlier)."""
        if self.k < self.n - 1:
            p, ops = self.params, self.ops
            x1, x2 = rk4_period(p, self.x1, self.x2, dead_zone(p, v, ops),
                                self._terms_of(self.k), self.h / self.substeps,
                                self.noise(self.k), ops)
            if keep is not None:
                x1, x2 = np.where(keep, x1, self.x1), np.where(keep, x2, self.x2)
            self.x1, self.x2 = x1, x2
        self.k += 1
