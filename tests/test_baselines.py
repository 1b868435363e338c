"""The case-2 baselines: tracking without faults, MPC input constraint, validation."""
import math

import numpy as np
import pytest

from ppaftc.discrete.baselines import BASELINES, baseline_arithmetic, mpc
from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.plant import FaultConfig, PlantConfig, plant_step
from ppaftc.discrete.reference import ReferenceConfig, reference
from ppaftc.discrete.simulate import simulate

NO_FAULT = PlantConfig(fault=FaultConfig(onset_s=1e9))   # B = 1, Jb = 0 throughout
# With the tuned gains every baseline holds |e| to a few 1e-3 rad in case 2
# *with* faults; 0.02 rad (less than half the funnel's final width 0.04) after
# the 2 s start-up is loose enough for all four without faults, and tight enough
# that a wrong sign, a broken estimator or an unstable gain (|e| ~ 1) fails.
TRACKING_BOUND = 0.02


@pytest.mark.parametrize("name", list(BASELINES))
def test_each_baseline_tracks_a_sine_without_faults(name):
    ctrl = ControllerConfig(fs_hz=1000.0)
    tr = simulate(ctrl, NO_FAULT, ReferenceConfig(), (0.5, 0.1), 4.0,
                  arithmetic=baseline_arithmetic(name))
    assert tr.diverged_at_s is None
    late = tr.t >= 2.0
    assert np.max(np.abs(tr.error[late])) < TRACKING_BOUND
    assert np.all(np.abs(tr.v) <= BASELINES[name][0]().v_max)


def test_mpc_respects_its_input_constraint_at_every_step():
    """The QP's own first move (before the safety clip) stays in the box, and
    the box is active, so the check is not vacuous."""
    cfg = mpc.MPCConfig(v_max=5.0)
    plant = PlantConfig()
    h = 1e-3
    st = mpc.init(cfg, 1000.0)
    x1, x2 = 0.5, 0.1
    moves, active = [], 0
    for k in range(1500):
        t = k * h
        v, st = mpc.step(cfg, st, x1, reference(ReferenceConfig(), t))
        moves.append(st.v_qp)
        active += st.saturated
        assert abs(v) <= cfg.v_max
        x1, x2 = plant_step(plant, t, x1, x2, v, h, 10)
    moves = np.abs(np.array(moves))
    assert moves.max() <= cfg.v_max * (1 + 1e-4) + 1e-6   # OSQP's tolerance eps = 1e-7
    assert active > 50                                       # the constraint mattered
    assert st.qp_failures == 0


def test_mpc_falls_back_to_the_clipped_unconstrained_optimum_when_osqp_fails():
    """One OSQP iteration never converges: every step must still give a finite
    command inside the box, and count the failure."""
    cfg = mpc.MPCConfig(v_max=5.0, max_iter=1)
    st = mpc.init(cfg, 1000.0)
    for k in range(20):
        v, st = mpc.step(cfg, st, 0.5, reference(ReferenceConfig(), k * 1e-3))
        assert math.isfinite(v) and abs(v) <= cfg.v_max
    assert st.qp_failures == 20


def test_mpc_unconstrained_would_exceed_the_box():
    """Sanity of the previous test: the same start with a wide box asks for more than 5 V."""
    cfg = mpc.MPCConfig(v_max=1e4)
    st = mpc.init(cfg, 1000.0)
    v, st = mpc.step(cfg, st, 0.5, reference(ReferenceConfig(), 0.0))
    assert abs(v) > 5.0


@pytest.mark.parametrize("name, field, value, fragment", [
    ("pid", "kp", -1.0, "pid.kp must be positive"),
    ("pid", "ki", -1.0, "pid.ki must be >= 0"),
    ("smc", "boundary_layer", 0.0, "smc.boundary_layer must be positive"),
    ("mpc", "horizon", 0, "mpc.horizon must be an integer >= 1"),
    ("mpc", "v_max", math.inf, "mpc.v_max must be finite"),
    ("nussbaum", "sigma", -0.1, "nussbaum.sigma must be >= 0"),
])
def test_bad_parameters_are_rejected_with_a_clear_message(name, field, value, fragment):
    with pytest.raises(ParameterError, match=fragment.replace(".", r"\.")):
        BASELINES[name][0](**{field: value})


def test_unknown_baseline_is_a_parameter_error():
    with pytest.raises(ParameterError, match="baseline must be one of"):
        baseline_arithmetic("lqr")


@pytest.mark.parametrize("name", ["nussbaum", "pid", "smc"])
def test_batch_step_of_a_baseline_agrees_with_its_scalar_step(name):
    """The baselines written over ops: N loops at once (vectorized.simulate) give the
    metrics of each loop run alone through the scalar step, behind a drive."""
    from ppaftc.discrete.drive import DriveConfig
    from ppaftc.discrete.sweep import (draw_scenarios, max_relative_deviation, run_one_by_one,
                                       run_vectorized, sweep_controller)
    drive = DriveConfig(voltage_limit=24.0, encoder_cpr=4096, delay_samples=1)
    scenarios = draw_scenarios(3, 5, drive=drive)
    arithmetic = baseline_arithmetic(name)
    batch = run_vectorized(scenarios, sweep_controller(1000.0, drive), 0.5,
                           arithmetic=arithmetic).metrics
    alone = run_one_by_one(scenarios, 1000.0, 0.5, arithmetic)
    assert [max_relative_deviation(a, b) for a, b in zip(batch, alone)] == pytest.approx(
        [0.0] * 3, abs=1e-9)
