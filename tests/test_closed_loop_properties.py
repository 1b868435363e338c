"""Property: the closed loop stays inside the funnel over the issue's parameter box.

Random initial conditions in [-1, 1]^2, gain fault B in [0.5, 1], bias
amplitude <= 1, dead-zone widths in [0, 0.5], psi in [0.8, 1.5], at 1 and 10 kHz.
Each example runs 6 s (past Ts = 4 s, where the funnel is tightest).
"""
from hypothesis import given
from hypothesis import strategies as st

from ppaftc_discrete.controller import ControllerConfig
from ppaftc_discrete.metrics import run_metrics
from ppaftc_discrete.plant import DeadZoneConfig, FaultConfig, PlantConfig
from ppaftc_discrete.reference import ReferenceConfig
from ppaftc_discrete.simulate import simulate

unit = st.floats(min_value=-1.0, max_value=1.0)


@st.composite
def plants(draw):
    b_mean = draw(st.floats(min_value=0.5, max_value=1.0))
    b_amp = draw(st.floats(min_value=0.0, max_value=min(b_mean - 0.5, 1.0 - b_mean)))
    bias_amp = draw(st.floats(min_value=0.0, max_value=1.0))
    bias_offset = draw(st.floats(min_value=-1.0 + bias_amp, max_value=1.0 - bias_amp))
    width_l = draw(st.floats(min_value=0.0, max_value=0.5))
    width_r = draw(st.floats(min_value=0.0, max_value=0.5))
    psi = draw(st.floats(min_value=0.8, max_value=1.5))
    return PlantConfig(
        dead_zone=DeadZoneConfig(slope=psi, b_left=width_l, b_right=-width_r),
        fault=FaultConfig(gain_offset=b_mean, gain_amplitude=b_amp,
                          bias_offset=bias_offset, bias_amplitude=bias_amp))


@given(x1=unit, x2=unit, plant=plants(), fs=st.sampled_from([1000.0, 10000.0]))
def test_closed_loop_stays_inside_the_funnel(x1, x2, plant, fs):
    ctrl = ControllerConfig(fs_hz=fs)
    trace = simulate(ctrl, plant, ReferenceConfig(), (x1, x2), duration_s=6.0)
    m = run_metrics(trace, ctrl.funnel.epsilon, 6.0)
    assert m["inside_funnel"], (m["max_funnel_ratio"], x1, x2, plant)
