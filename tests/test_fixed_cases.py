"""The fixed-point model over full runs of the seven cases at 1 kHz.

One module fixture runs every case through ``run_scenario`` (the loop behind
``ppaftc simulate``) with the fixed-point arithmetic (the compiled kernel, one
step per call), recording every step's integers, and once more in float64.
From these runs:

* the batch entry point (``ppaftc_step_many``, the vectorised sweep's path)
  replays every run of every case at once and reproduces every output and
  state bit for bit;
* the core's bars hold in fixed point (cases 1, 3, 4, 5, 7);
* fixed and float outputs y differ by at most the error budget of
  docs/fixed-point.md;
* no signal saturates.
"""
import pytest

import numpy as np

from ppaftc.firmware.ckernel import INPUT_DTYPE, kernel_for
from ppaftc.firmware.layout import STATE_FIELDS, names

FS = 1000.0
CASES = range(1, 8)
# docs/fixed-point.md, "Error budget": max |y_fixed - y_float| over every run of a case, 1 kHz
ERROR_BUDGET_1KHZ = {1: 1e-6, 2: 1e-6, 3: 5e-6, 4: 5e-6, 5: 1e-6, 6: 5e-6, 7: 1e-6}
SAT_INDEX = 6 + names(STATE_FIELDS).index("sat_events")


pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cases(case_runs):
    return {case: {"scenario": case_runs(case, FS, "fixed").scenario,
                   "fixed": case_runs(case, FS, "fixed").results,
                   "float": case_runs(case, FS).results,
                   "rows": case_runs(case, FS, "fixed").rows,
                   "report": case_runs(case, FS, "fixed").report} for case in CASES}


@pytest.mark.parametrize("case", CASES)
def test_batch_kernel_is_bit_exact_with_single_steps_over_full_runs(cases, case):
    data = cases[case]
    for spec, rows in zip(data["scenario"].runs, data["rows"]):
        assert len(rows) == int(data["scenario"].duration_s * FS) + 1
    # every run of the case as one batch (runs of a case may differ in controller
    # config; group them by config, as the sweep does)
    by_cfg = {}
    for spec, rows in zip(data["scenario"].runs, data["rows"]):
        by_cfg.setdefault(spec.controller(FS), []).append(np.array(rows, dtype=np.int64))
    for cfg, runs in by_cfg.items():
        kernel = kernel_for(cfg)
        rows = np.stack(runs, axis=1)                   # (steps, runs, columns)
        inputs = np.zeros(rows.shape[:2], dtype=INPUT_DTYPE)
        for j, name in enumerate(INPUT_DTYPE.names):
            inputs[name] = rows[:, :, 1 + j]
        states = kernel.init_many(len(runs))
        for k in range(len(rows)):
            out, states = kernel.step_many(states, inputs[k])
            assert np.array_equal(out["v"], rows[k, :, 5]), (case, k)
            got = states.view(np.int32).reshape(len(runs), -1)
            assert np.array_equal(got, rows[k, :, 6:]), (case, k)


def test_bars_of_the_core_hold_in_fixed_point(cases):
    case1 = cases[1]["report"]
    for run in case1["runs"]:
        assert run["inside_funnel"] and run["settling_time_s"] <= 0.8, run
        assert run["steady_max_abs_error"] <= 5e-3, run
    disturbed = next(r for r in cases[3]["report"]["runs"]
                     if r["label"] == "composite disturbance")
    assert disturbed["inside_funnel"] and disturbed["steady_max_abs_error"] <= 5e-3
    for case in (3, 4, 5, 7):
        assert cases[case]["report"]["inside_funnel"], cases[case]["report"]["runs"]


@pytest.mark.parametrize("case", CASES)
def test_error_budget_against_float(cases, case):
    data = cases[case]
    worst = max(float(abs(fx.trace.y - fl.trace.y).max())
                for fx, fl in zip(data["fixed"], data["float"]))
    assert worst <= ERROR_BUDGET_1KHZ[case], worst


@pytest.mark.parametrize("case", CASES)
def test_no_saturation_in_the_papers_cases(cases, case):
    for rows in cases[case]["rows"]:
        assert rows[-1][SAT_INDEX] == 0
