"""Properties of the drive-aware law over the drive box (limit 12-48 V, 1024-65536 counts,
delay 0-1 sample), on the paper's plant from both initial conditions of case 1, in float64
and in the fixed-point C kernel."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppaftc.firmware.ckernel import FIXED
from ppaftc.discrete.arithmetic import FLOAT
from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.drive import DriveConfig, controller_fields
from ppaftc.discrete.plant import PlantConfig
from ppaftc.discrete.reference import ReferenceConfig
from ppaftc.discrete.simulate import simulate
from tools import needs
from profiles import examples

drives = st.builds(DriveConfig, voltage_limit=st.floats(12.0, 48.0),
                   encoder_cpr=st.integers(1024, 65536), delay_samples=st.integers(0, 1))
starts = st.sampled_from([(0.5, 0.1), (-0.5, -0.1)])


def run(drive, x0, fs_hz, duration_s, arithmetic=FLOAT):
    ctrl = ControllerConfig(fs_hz=fs_hz, **controller_fields(drive))
    return ctrl, simulate(ctrl, PlantConfig(), ReferenceConfig(), x0, duration_s, drive=drive,
                          arithmetic=arithmetic)


def return_time_s(ctrl: ControllerConfig, omega: float) -> float:
    """How long omega' = -decay*omega - rate takes from omega to 0 (Euler is no slower)."""
    lam, r = ctrl.widening_decay, ctrl.widening_return_rate
    return math.log1p(lam * omega / r) / lam if lam > 0 else omega / r


def check(ctrl, drive, tr):
    assert tr.diverged_at_s is None
    assert np.all(np.abs(tr.v) <= drive.voltage_limit)
    eff = np.abs(tr.mu_eff * tr.error)
    assert eff.max() < 1.0, eff.max()
    # once the drive no longer limits the loop for the stated return time, the enforced
    # funnel is the prescribed one.  It limits it on a saturated sample, and, with the
    # braking curve, on a sample where the widening had to grow to hold the error
    # (docs/drive.md 3.7): omega above its own decay from the sample before.
    positive = tr.mu > 0
    omega = np.zeros_like(tr.mu)
    omega[positive] = 1.0 / tr.mu_eff[positive] - 1.0 / tr.mu[positive]
    h, lam, r = ctrl.period_s, ctrl.widening_decay, ctrl.widening_return_rate
    decayed = np.maximum(omega[:-1] - h * (lam * omega[:-1] + r), 0.0)
    grew = np.concatenate([[False], omega[1:] > decayed + 1e-9 * (1.0 + decayed)])
    limited = np.flatnonzero((tr.saturated > 0) | grew)
    if limited.size:
        after = slice(limited[-1] + 1, None)
        back = tr.t[limited[-1]] + 2 * h + return_time_s(ctrl, np.max(omega[after], initial=0.0))
        late = tr.t >= back
        assert np.array_equal(tr.mu_eff[late], tr.mu[late])


@settings(max_examples=examples(0.5))
@given(drive=drives, x0=starts)
def test_bounded_command_and_effective_funnel_at_1khz(drive, x0):
    ctrl, tr = run(drive, x0, 1000.0, 3.0)
    check(ctrl, drive, tr)


@pytest.mark.slow
@settings(max_examples=examples(0.25))
@given(drive=drives, x0=starts)
def test_bounded_command_and_effective_funnel_at_10khz(drive, x0):
    ctrl, tr = run(drive, x0, 10000.0, 1.5)
    check(ctrl, drive, tr)


@pytest.mark.slow   # the C kernel in the closed loop, several drives
@needs("cc")
@settings(max_examples=examples(0.5))
@given(drive=drives, x0=starts)
def test_bounded_command_and_effective_funnel_in_fixed_point_at_1khz(drive, x0):
    ctrl, tr = run(drive, x0, 1000.0, 3.0, FIXED)
    check(ctrl, drive, tr)
