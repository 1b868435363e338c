"""The funnel property of tests/test_closed_loop_properties.py, on the fixed-point model.

Same parameter box and strategy; fewer examples (a third of the profile's),
because the Python integer model is about three times slower than float64.
"""
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppaftc.firmware.ckernel import FIXED
from ppaftc.discrete.metrics import run_metrics
from ppaftc.discrete.reference import ReferenceConfig
from ppaftc.discrete.simulate import simulate
from test_closed_loop_properties import envelope_controller, plants, unit
from profiles import examples


@pytest.mark.slow
@settings(max_examples=examples(1 / 3))
@given(x1=unit, x2=unit, plant=plants(), fs=st.sampled_from([1000.0, 10000.0]))
def test_fixed_point_closed_loop_stays_inside_the_funnel(x1, x2, plant, fs):
    ctrl = envelope_controller(fs)
    trace = simulate(ctrl, plant, ReferenceConfig(), (x1, x2), duration_s=6.0, arithmetic=FIXED)
    m = run_metrics(trace, ctrl.funnel.epsilon, 6.0)
    assert m["inside_funnel"], (m["max_funnel_ratio"], x1, x2, plant)
