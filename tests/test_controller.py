"""Unit tests of the controller: validation, purity, the derivative terms, the gain bound."""
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ppaftc.discrete.controller import (ControllerConfig, _literal_delta1, _alpha1,
                                        controller_init, controller_step, evaluate_law)
from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.funnel import FunnelConfig, funnel, funnel_log_rate
from ppaftc.discrete.reference import ReferenceConfig, reference


@pytest.mark.parametrize("kwargs, message", [
    ({"c1": 0.5}, "c1 must exceed 1/2"), ({"c1": 0.1}, "c1"), ({"c2": 0.0}, "c2"),
    ({"L1": -1.0}, "L1"), ({"L2": 0.0}, "L2"), ({"eta": 0.0}, "eta"), ({"m": -0.5}, "m"),
    ({"fs_hz": 0.0}, "fs_hz"), ({"fs_hz": float("inf")}, "fs_hz"), ({"law": "magic"}, "law"),
    ({"gamma2": float("nan")}, "gamma2"), ({"kappa_inner": 1.5}, "kappa_inner"),
    ({"voltage_limit": -3.0}, "voltage_limit"), ({"xi_hat0": 0.0}, "xi_hat0"),
    ({"x_hat0": (1.0,)}, "x_hat0"), ({"theta_law": "other"}, "theta_law"),
    ({"xi_min": 5.0, "xi_max": 1.0}, "xi_min"),
])
def test_invalid_parameters_raise_clear_errors(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        ControllerConfig(**kwargs)


@given(st.floats(max_value=0.5, allow_nan=False), st.floats(max_value=0.0, allow_nan=False))
def test_stability_conditions_are_enforced(c1, c2):
    with pytest.raises(ParameterError):
        ControllerConfig(c1=c1)
    with pytest.raises(ParameterError):
        ControllerConfig(c2=c2)


def test_lyapunov_matrix_solves_the_equation():
    cfg = ControllerConfig()
    a = np.array([[-cfg.L1, 1.0], [-cfg.L2, 0.0]])
    p = cfg.lyapunov_P
    assert np.allclose(a.T @ p + p @ a, -np.eye(2))
    assert np.all(np.linalg.eigvalsh(p) > 0)
    # P12 = -q22/2 for this observer structure, whatever Q: the sign that the
    # "corrected" theta law flips (docs/discrete-law.md).
    assert p[0, 1] == pytest.approx(-cfg.q22 / 2)
    assert cfg.p21 == pytest.approx(0.5)
    assert ControllerConfig(theta_law="paper").p21 == pytest.approx(-0.5)


def test_step_is_pure_and_deterministic():
    cfg = ControllerConfig()
    st0 = controller_init(cfg)
    snapshot = dataclasses.asdict(st0)
    ref = reference(ReferenceConfig(), 0.0)
    v1, s1 = controller_step(cfg, st0, 0.5, ref)
    v2, s2 = controller_step(cfg, st0, 0.5, ref)
    assert dataclasses.asdict(st0) == snapshot  # input state untouched
    assert v1 == v2 and s1 == s2
    assert s1.k == 1


def test_literal_delta1_matches_the_chain_rule_numerically():
    """Delta1 = d alpha1/dt with y held, computed by finite differences."""
    cfg = ControllerConfig(law="literal")
    fcfg, rcfg = cfg.funnel, ReferenceConfig()
    D1, D1_rate = 0.4, 0.7

    def alpha_at(t):
        mu = funnel(fcfg, t)[0]
        yd, dyd, _ = reference(rcfg, t)
        return _alpha1(cfg, y - yd, mu, funnel_log_rate(fcfg, t), D1 + D1_rate * (t - t0),
                       cfg.m, dyd)[0]

    for t0, z1 in ((0.3, 0.5), (1.0, -0.3), (2.5, 0.9), (6.0, 0.05)):
        y = reference(rcfg, t0)[0] + z1 / funnel(fcfg, t0)[0]  # inside the funnel
        h = 1e-6
        numeric = (alpha_at(t0 + h) - alpha_at(t0 - h)) / (2 * h)
        mu, dmu, ddmu = funnel(fcfg, t0)
        yd, dyd, ddyd = reference(rcfg, t0)
        analytic = _literal_delta1(cfg, y - yd, mu, dmu, ddmu, D1, D1_rate, dyd, ddyd)
        assert analytic == pytest.approx(numeric, rel=1e-5, abs=1e-6)


def test_alpha1_derivative_in_x1():
    cfg = ControllerConfig()
    for e, mu, D1 in ((0.01, 20.0, 0.5), (-0.02, 10.0, 1.0), (0.3, 2.0, 0.0)):
        a, da, _, _ = _alpha1(cfg, e, mu, 0.5, D1, cfg.m, 1.0)
        h = 1e-7
        num = (_alpha1(cfg, e + h, mu, 0.5, D1, cfg.m, 1.0)[0]
               - _alpha1(cfg, e - h, mu, 0.5, D1, cfg.m, 1.0)[0]) / (2 * h)
        assert da == pytest.approx(num, rel=1e-5)


finite = st.floats(min_value=-50, max_value=50, allow_nan=False)


@given(fs=st.sampled_from([200.0, 1000.0, 10000.0]), x1h=finite, x2h=finite, y=finite,
       t=st.floats(min_value=0.0, max_value=30.0), xi=st.floats(min_value=0.01, max_value=100),
       D1=st.floats(min_value=0, max_value=10))
def test_discrete_law_never_overcorrects_z2_in_one_sample(fs, x1h, x2h, y, t, xi, D1):
    """|v| <= kappa_inner |z2| / (h b_nom): the sample-aware eta bound of (52)."""
    cfg = ControllerConfig(fs_hz=fs)
    h = 1.0 / fs
    ref = reference(ReferenceConfig(), t)
    out = evaluate_law(cfg, t, y, ref, (x1h, x2h, -1.0, -1.0, D1, xi, 1.0),
                       mode="discrete", h=h, prev=(D1, ref[0], ref[1]))
    bound = cfg.kappa_inner * abs(out.z2) / (h * cfg.input_gain_nominal)
    assert math.isfinite(out.v)
    assert abs(out.v) <= bound * (1 + 1e-9) + 1e-12


def test_voltage_limit_saturates_and_flags():
    cfg = ControllerConfig(voltage_limit=5.0)
    v, st1 = controller_step(cfg, controller_init(cfg), 0.5, reference(ReferenceConfig(), 0.0))
    assert abs(v) == 5.0 and st1.saturated and abs(st1.v_unlimited) > 5.0


def test_estimates_stay_inside_their_projection_bounds():
    cfg = ControllerConfig()
    st_ = controller_init(cfg)
    for k in range(200):  # a wildly wrong measurement sequence
        _, st_ = controller_step(cfg, st_, 40.0 * (-1) ** k, reference(ReferenceConfig(), k / 1000))
        assert -cfg.theta_bound <= st_.theta1_hat <= cfg.theta_bound
        assert 0.0 <= st_.D1_hat <= cfg.D1_max
        assert cfg.xi_min <= st_.xi_hat <= cfg.xi_max
        assert 0.0 <= st_.Xi_hat <= cfg.Xi_max
