"""The sampled discrete law converges to its continuous-time limit (solve_ivp)."""
import numpy as np
import pytest

from ppaftc.discrete.continuous import simulate_continuous
from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.plant import PlantConfig
from ppaftc.discrete.reference import ReferenceConfig
from ppaftc.discrete.simulate import simulate

DURATION = 6.0


@pytest.fixture(scope="module")
def continuous_run():
    return simulate_continuous(ControllerConfig(), PlantConfig(), ReferenceConfig(), (0.5, 0.1),
                               DURATION, sample_hz=1000.0)


@pytest.mark.slow
def test_continuous_limit_tracks_inside_the_funnel(continuous_run):
    r = continuous_run
    assert r.success, r.message
    assert np.max(np.abs(r.mu * r.error)) < 1.0
    assert np.max(np.abs(r.error[r.t >= 5.0])) < 5e-3
    cfg = ControllerConfig()
    est = r.estimates
    assert np.all(np.abs(est[:, 2:4]) < cfg.theta_bound)          # projection never needed
    assert np.all((est[:, 4] >= 0) & (est[:, 4] < cfg.D1_max))
    assert np.all((est[:, 5] > cfg.xi_min) & (est[:, 5] < cfg.xi_max))


@pytest.mark.slow
def test_sampled_law_converges_to_the_continuous_limit(continuous_run):
    r = continuous_run
    gaps = {}
    for fs in (1000.0, 10000.0):
        tr = simulate(ControllerConfig(fs_hz=fs), PlantConfig(), ReferenceConfig(), (0.5, 0.1),
                      DURATION)
        y = tr.y[:: int(fs / 1000)][: len(r.y)]
        gaps[fs] = np.abs(y - r.y)
    # measured: 1.6e-2 / 8.0e-4 overall, 7.2e-4 / 6.8e-5 after 0.5 s
    assert gaps[1000.0].max() < 3e-2 and gaps[10000.0].max() < 2e-3
    assert gaps[10000.0][r.t >= 0.5].max() < 2e-4
    assert gaps[10000.0].max() < gaps[1000.0].max() / 5  # at least first order in h


def test_literal_law_in_continuous_time_cannot_start():
    """mu'/mu ~ 1/t makes the literal law's command ~1e17 at t = 1e-6 s: the solver gives up."""
    r = simulate_continuous(ControllerConfig(law="literal"), PlantConfig(), ReferenceConfig(),
                            (0.5, 0.1), 1.0)
    assert not r.success or np.max(np.abs(r.mu * r.error)) >= 1.0
