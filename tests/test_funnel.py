"""Definition 1 of the paper for both funnel forms, and their derivatives."""
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.funnel import FunnelConfig, funnel, funnel_log_rate

eps_s = st.floats(min_value=1e-3, max_value=0.99)
ts_s = st.floats(min_value=0.05, max_value=50.0)
polynomial = st.builds(FunnelConfig, form=st.just("polynomial"), epsilon=eps_s,
                       settling_time_s=ts_s, p=st.integers(min_value=2, max_value=8))
rational = st.builds(FunnelConfig, form=st.just("rational"), epsilon=eps_s,
                     settling_time_s=ts_s, rho=st.floats(min_value=0.01, max_value=0.99))
any_funnel = st.one_of(polynomial, rational)


@given(any_funnel, st.floats(min_value=0.0, max_value=1.0))
def test_definition_1(cfg, frac):
    """mu(0) = 0, mu > 0 for t > 0, bounded by mu_max, mu >= 1/eps from Ts on."""
    assert funnel(cfg, 0.0)[0] == 0.0
    t = frac * 3 * cfg.settling_time_s
    mu, dmu, _ = funnel(cfg, t)
    if t > 0:
        assert mu > 0
    assert mu <= cfg.mu_max * (1 + 1e-12)
    assert 0 <= dmu < math.inf
    if t >= cfg.settling_time_s:
        assert mu >= (1.0 / cfg.epsilon) * (1 - 1e-12)


@given(any_funnel)
def test_derivative_is_bounded(cfg):
    """mu' is largest at t = 0 and finite there (mu is in W^{1,inf})."""
    d0 = funnel(cfg, 0.0)[1]
    assert math.isfinite(d0)
    for k in range(1, 50):
        assert funnel(cfg, k * cfg.settling_time_s / 10)[1] <= d0 * (1 + 1e-12)


@given(any_funnel, st.floats(min_value=0.01, max_value=0.99))
def test_derivatives_match_finite_differences(cfg, frac):
    t = frac * cfg.settling_time_s
    h = 1e-6 * cfg.settling_time_s
    mu_p, d_p, _ = funnel(cfg, t + h)
    mu_m, d_m, _ = funnel(cfg, t - h)
    mu, dmu, ddmu = funnel(cfg, t)
    assert dmu == pytest.approx((mu_p - mu_m) / (2 * h), rel=1e-4, abs=1e-6 / cfg.epsilon)
    assert ddmu == pytest.approx((d_p - d_m) / (2 * h), rel=1e-3, abs=1e-3 * abs(d0 := funnel(cfg, 0)[1]) / cfg.settling_time_s)


def test_paper_default_values():
    cfg = FunnelConfig()  # rational, rho 0.2, eps 0.05, Ts 4
    assert funnel(cfg, 4.0)[0] == pytest.approx(20.0)
    assert cfg.mu_max == pytest.approx(25.0)
    assert funnel_log_rate(cfg, 1.0) == pytest.approx(0.5)  # 1 / (t (t + 1))
    assert funnel_log_rate(cfg, 0.0) == math.inf


@pytest.mark.parametrize("kwargs, message", [
    ({"epsilon": 0.0}, "epsilon"), ({"epsilon": 1.5}, "epsilon"),
    ({"settling_time_s": -1.0}, "settling_time_s"), ({"form": "cubic"}, "form"),
    ({"form": "polynomial", "p": 1}, "p must be"), ({"form": "polynomial", "p": 2.5}, "p must be"),
    ({"rho": 0.0}, "rho"), ({"rho": 1.0}, "rho"), ({"epsilon": float("nan")}, "epsilon"),
])
def test_invalid_parameters_are_rejected(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        FunnelConfig(**kwargs)


@given(st.one_of(st.floats(max_value=0.0), st.floats(min_value=1.0), st.just(float("nan"))))
def test_any_invalid_epsilon_is_rejected(eps):
    with pytest.raises(ParameterError):
        FunnelConfig(epsilon=eps)
