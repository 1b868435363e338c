"""The bars of the core, at 1 kHz and 10 kHz: the paper's own claims (convergence by
0.8 s, |e| <= 5e-3 in steady state) plus the funnel invariant mu(t_k)|e(t_k)| < 1 at
every sample.  The case runs come from the session's shared cache (conftest.py); one
test checks the same through the CLI.
"""
import json

import pytest

from ppaftc.discrete.cli import main

pytestmark = pytest.mark.slow


def simulate_json(capsys, *argv):
    code = main(["simulate", "--json", "--no-progress", *argv])
    report = json.loads(capsys.readouterr().out)
    return code, report


def test_case1_through_the_cli_is_the_cached_run(capsys, case_runs):
    code, report = simulate_json(capsys, "--case", "1", "--fs", "1000")
    assert code == 0
    cached = case_runs(1, 1000.0).report
    for key in ("inside_funnel", "max_funnel_ratio", "settling_time_s", "steady_max_abs_error"):
        assert report[key] == cached[key], key


@pytest.mark.parametrize("fs", [1000.0, 10000.0])
def test_case1_meets_the_papers_claims(case_runs, fs):
    report = case_runs(1, fs).report
    for run in report["runs"]:
        assert run["inside_funnel"], run
        assert run["settling_time_s"] <= 0.8, run
        assert run["steady_max_abs_error"] <= 5e-3, run


@pytest.mark.parametrize("fs", [1000.0, 10000.0])
def test_case3_with_disturbances(case_runs, fs):
    report = case_runs(3, fs).report
    disturbed = next(r for r in report["runs"] if r["label"] == "composite disturbance")
    assert disturbed["inside_funnel"]
    assert disturbed["steady_max_abs_error"] <= 5e-3
    assert report["inside_funnel"]


@pytest.mark.parametrize("case", [4, 5, 7])
@pytest.mark.parametrize("fs", [1000.0, 10000.0])
def test_cases_4_5_7_stay_inside_the_funnel(case_runs, case, fs):
    report = case_runs(case, fs).report
    assert all(r["inside_funnel"] for r in report["runs"]), report["runs"]


def test_literal_law_diverges_with_a_clear_report(capsys):
    code, report = simulate_json(capsys, "--case", "1", "--fs", "1000", "--law", "literal")
    assert code == 1
    assert report["law"] == "literal"
    assert not report["inside_funnel"]
    assert report["diverged"]
    assert all(r["diverged_at_s"] is not None and r["diverged_at_s"] < 2.0 for r in report["runs"])


def test_a_24_volt_actuator_leaves_the_prescribed_funnel_but_keeps_the_effective_one(capsys):
    """docs/drive.md: at +-24 V no law keeps the prescribed start-up of case 1; the
    input-constrained funnel widens while saturated, and the run keeps it (exit 0)."""
    code, report = simulate_json(capsys, "--case", "1", "--fs", "1000", "--voltage-limit", "24")
    assert not report["inside_funnel"] and report["inside_effective_funnel"] and code == 0
    assert report["peak_command"] <= 24.0
    assert report["saturated_samples"] > 0
    assert report["funnel_recovered_s"] <= 2.0
