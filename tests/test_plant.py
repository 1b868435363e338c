"""The plant: dead zone, faults, disturbances and the accuracy of the RK4 hold."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.plant import (DeadZoneConfig, DisturbanceConfig, FaultConfig, PlantConfig,
                                   actuator, bias_fault, dead_zone, disturbance, gain_fault,
                                   plant_derivative, plant_step)


def test_dead_zone_shape():
    dz = DeadZoneConfig()
    assert dead_zone(dz, 0.0) == 0.0 and dead_zone(dz, 0.19) == 0.0 and dead_zone(dz, -0.19) == 0.0
    assert dead_zone(dz, 1.2) == pytest.approx(1.2 * 1.0)
    assert dead_zone(dz, -1.2) == pytest.approx(-1.2 * 1.0)


def test_faults_follow_the_paper_and_respect_onset():
    f = FaultConfig(onset_s=3.0, bias_steps=((4.0, 2.0), (13.0, -4.0)))
    assert gain_fault(f, 1.0) == 1.0 and bias_fault(f, 1.0) == 0.0
    t = 5.0
    assert gain_fault(f, t) == pytest.approx(0.8 + 0.1 * math.sin(0.5 * t))
    assert bias_fault(f, t) == pytest.approx(0.15 + 0.5 * math.sin(1.5 * t) + 2.0)
    assert bias_fault(f, 14.0) == pytest.approx(0.15 + 0.5 * math.sin(21.0) - 2.0)
    cfg = PlantConfig(fault=f)
    assert actuator(cfg, 5.0, 0.1) == pytest.approx(bias_fault(f, 5.0))


def test_pulse_disturbance():
    d = DisturbanceConfig(pulse_amplitude=2.0, pulse_period_s=2.0, pulse_width_s=0.1)
    assert disturbance(d, 0.05, 0.0) == 2.0
    assert disturbance(d, 0.5, 0.0) == 0.0
    assert disturbance(d, 4.05, 0.0) == 2.0


@pytest.mark.parametrize("kwargs", [{"slope": 0.0}, {"b_left": -1.0, "b_right": 1.0}])
def test_bad_dead_zone(kwargs):
    with pytest.raises(ParameterError):
        DeadZoneConfig(**kwargs)


def test_bad_gain_fault():
    with pytest.raises(ParameterError, match="positive"):
        FaultConfig(gain_offset=0.1, gain_amplitude=0.2)


@pytest.mark.parametrize("fs", [1000.0, pytest.param(10000.0, marks=pytest.mark.slow)])
def test_rk4_hold_matches_a_tight_reference_integration(fs):
    """A quarter second of a held, switching command: RK4 with 0.1 ms sub-steps vs Radau."""
    cfg = PlantConfig()
    h = 1.0 / fs
    sub = max(1, round(h / 1e-4))
    commands = [3.0 * math.sin(7 * k * h) + (1.0 if k % 50 < 25 else -1.0) for k in range(int(0.25 * fs))]
    x = (0.5, 0.1)
    ref = np.array(x)
    for k, v in enumerate(commands):
        t = k * h
        x = plant_step(cfg, t, x[0], x[1], v, h, sub)
        sol = solve_ivp(lambda tt, s: plant_derivative(cfg, tt, s[0], s[1], v, 0.0), (t, t + h),
                        ref, method="Radau", rtol=1e-11, atol=1e-13)
        ref = sol.y[:, -1]
    assert abs(x[0] - ref[0]) < 1e-8
    assert abs(x[1] - ref[1]) < 1e-6
