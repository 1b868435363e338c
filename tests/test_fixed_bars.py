"""The core's bars in fixed point: 1 kHz through the CLI, 10 kHz on the compiled kernel.

``ppaftc simulate --arith fixed`` runs the compiled C kernel, the one integer
implementation (tests/test_fixed_cases.py checks the remaining bars on full runs).
"""
import json

import pytest

from ppaftc.discrete.cli import main
from tools import needs

pytestmark = [pytest.mark.slow,
              needs("cc")]


def test_cli_arith_fixed_case1_meets_the_bars(capsys):
    code = main(["simulate", "--json", "--no-progress", "--arith", "fixed", "--case", "1",
                 "--fs", "1000"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["arith"] == "fixed"
    for run in report["runs"]:
        assert run["inside_funnel"] and run["settling_time_s"] <= 0.8, run
        assert run["steady_max_abs_error"] <= 5e-3, run
        assert run["saturated_samples"] == 0


def report_10khz(case_runs, case):
    return case_runs(case, 10000.0, "fixed").report


def test_case1_at_10khz(case_runs):
    for run in report_10khz(case_runs, 1)["runs"]:
        assert run["inside_funnel"] and run["settling_time_s"] <= 0.8, run
        assert run["steady_max_abs_error"] <= 5e-3, run


def test_case3_at_10khz(case_runs):
    report = report_10khz(case_runs, 3)
    disturbed = next(r for r in report["runs"] if r["label"] == "composite disturbance")
    assert report["inside_funnel"]
    assert disturbed["steady_max_abs_error"] <= 5e-3


@pytest.mark.parametrize("case", [4, 5, 7])
def test_cases_4_5_7_at_10khz(case_runs, case):
    report = report_10khz(case_runs, case)
    assert report["inside_funnel"], report["runs"]
