"""The run plot draws the funnel the run enforced, and its captions say what is true."""
import numpy as np
import pytest

from ppaftc.discrete.baselines.tune import tuned_config
from ppaftc.discrete.compare import build_comparison_figure, compare_controllers
from ppaftc.discrete.drive import DriveConfig
from ppaftc.discrete.plotting import COMMAND_AXIS_FROM_S, build_runs_figure, funnel_bound
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import load_case

DRIVE = {"voltage_limit": 24.0, "encoder_cpr": 4096, "delay_samples": 1}


def _lines(ax, name):
    return [line for line in ax.get_lines() if name in str(line.get_label())]


def _caption(ax):
    return " ".join(t.get_text() for t in ax.texts)


@pytest.fixture(scope="module")
def ideal_runs():
    return run_scenario(load_case(1), 1000.0, duration_s=0.6)


@pytest.fixture(scope="module")
def drive_runs():
    return run_scenario(load_case(1), 1000.0, duration_s=0.6, drive_overrides=DRIVE)


def test_a_voltage_limited_run_shows_its_effective_funnel_outside_the_prescribed_one(drive_runs):
    fig = build_runs_figure(drive_runs)
    error_ax = fig.axes[1]
    for r in drive_runs:
        assert not np.array_equal(r.trace.enforced_mu, r.trace.mu)   # it widened at start-up
        (eff,) = _lines(error_ax, f"effective funnel ({r.spec.label})")
        (pre,) = _lines(error_ax, f"prescribed funnel ({r.spec.label})")
        assert np.array_equal(eff.get_ydata(), funnel_bound(r.trace.enforced_mu, 0.6))
        assert np.all(eff.get_ydata() >= pre.get_ydata())
        assert np.any(eff.get_ydata() > pre.get_ydata())


def test_an_ideal_run_has_only_the_prescribed_funnel(ideal_runs):
    error_ax = build_runs_figure(ideal_runs).axes[1]
    assert _lines(error_ax, "effective funnel") == []
    assert len(_lines(error_ax, "prescribed funnel")) == len(ideal_runs)


def test_the_command_caption_gives_the_start_up_peak_it_cuts_off(ideal_runs):
    command_ax = build_runs_figure(ideal_runs).axes[2]
    peak = max(float(np.max(np.abs(r.trace.v))) for r in ideal_runs)
    late = max(float(np.max(np.abs(r.trace.v[r.trace.t >= COMMAND_AXIS_FROM_S])))
               for r in ideal_runs)
    assert peak > 2 * late                                   # the paper's start-up spike
    assert f"reaches {peak:.3g} V" in _caption(command_ax)
    assert command_ax.get_ylim()[1] == pytest.approx(1.1 * late)


def test_a_bounded_command_is_shown_whole_without_a_caption(drive_runs):
    command_ax = build_runs_figure(drive_runs).axes[2]
    assert _caption(command_ax) == ""
    assert command_ax.get_ylim()[1] >= max(float(np.max(np.abs(r.trace.v))) for r in drive_runs)


def test_the_comparison_draws_every_controller_and_the_ppaftc_effective_funnel():
    def untuned(name, fs_hz, drive, progress):     # the ideal drive's gains: no grid search
        return tuned_config(name, fs_hz, DriveConfig(), progress)
    rows = compare_controllers(load_case(2), 1000.0, case=2, duration_s=0.3,
                               drive_overrides=DRIVE, tune=untuned)
    fig = build_comparison_figure(rows)
    labels = [str(line.get_label()) for line in fig.axes[1].get_lines()]
    for row in rows:
        assert row.controller in labels
    assert "ppaftc: effective funnel" in labels
