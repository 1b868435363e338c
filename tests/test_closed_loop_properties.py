"""Property: the closed loop stays inside the funnel over the issue's parameter box.

Random initial conditions in [-1, 1]^2, gain fault B in [0.5, 1], bias
amplitude <= 1, dead-zone widths in [0, 0.5], psi in [0.8, 1.5], at 1 and 10 kHz.
Each example runs 6 s (past Ts = 4 s, where the funnel is tightest).

The controller is configured for this envelope by the documented rule
(docs/discrete-law.md section 6): its observer's nominal input gain is the
envelope's weakest gain a0 = (k/J) B_min psi_min = 0.12.  With the default
0.36 (the healthy actuator) the weakest corners leave the funnel; the last
test pins that down.
"""
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.metrics import run_metrics
from ppaftc.discrete.plant import (DeadZoneConfig, FaultConfig, MotorConfig, PlantConfig,
                                   actuator_gain_lower_bound)
from ppaftc.discrete.reference import ReferenceConfig
from ppaftc.discrete.simulate import simulate

unit = st.floats(min_value=-1.0, max_value=1.0)
GAIN_MIN, SLOPE_MIN = 0.5, 0.8


def envelope_controller(fs_hz: float) -> ControllerConfig:
    """The controller configured for the box: b_nom = a0 of the envelope."""
    return ControllerConfig(fs_hz=fs_hz, input_gain_nominal=actuator_gain_lower_bound(
        MotorConfig(), GAIN_MIN, SLOPE_MIN))


@st.composite
def plants(draw):
    b_mean = draw(st.floats(min_value=GAIN_MIN, max_value=1.0))
    b_amp = draw(st.floats(min_value=0.0, max_value=min(b_mean - 0.5, 1.0 - b_mean)))
    bias_amp = draw(st.floats(min_value=0.0, max_value=1.0))
    bias_offset = draw(st.floats(min_value=-1.0 + bias_amp, max_value=1.0 - bias_amp))
    width_l = draw(st.floats(min_value=0.0, max_value=0.5))
    width_r = draw(st.floats(min_value=0.0, max_value=0.5))
    psi = draw(st.floats(min_value=SLOPE_MIN, max_value=1.5))
    return PlantConfig(
        dead_zone=DeadZoneConfig(slope=psi, b_left=width_l, b_right=-width_r),
        fault=FaultConfig(gain_offset=b_mean, gain_amplitude=b_amp,
                          bias_offset=bias_offset, bias_amplitude=bias_amp))


@pytest.mark.slow
@given(x1=unit, x2=unit, plant=plants(), fs=st.sampled_from([1000.0, 10000.0]))
def test_closed_loop_stays_inside_the_funnel(x1, x2, plant, fs):
    ctrl = envelope_controller(fs)
    trace = simulate(ctrl, plant, ReferenceConfig(), (x1, x2), duration_s=6.0)
    m = run_metrics(trace, ctrl.funnel.epsilon, 6.0)
    assert m["inside_funnel"], (m["max_funnel_ratio"], x1, x2, plant)


WEAKEST_CORNER = PlantConfig(
    dead_zone=DeadZoneConfig(slope=SLOPE_MIN, b_left=0.5, b_right=-0.5),
    fault=FaultConfig(gain_offset=GAIN_MIN, gain_amplitude=0.0, bias_offset=1.0, bias_amplitude=0.0))


def test_the_default_nominal_gain_is_too_strong_for_the_weakest_corner():
    """docs/discrete-law.md section 6: b_nom = 0.36 leaves the funnel (1.53) where a0 = 0.12 keeps it."""
    for ctrl, inside in ((ControllerConfig(fs_hz=1000.0), False), (envelope_controller(1000.0), True)):
        trace = simulate(ctrl, WEAKEST_CORNER, ReferenceConfig(), (-1.0, 1.0), duration_s=2.0)
        assert run_metrics(trace, ctrl.funnel.epsilon, 2.0)["inside_funnel"] is inside
