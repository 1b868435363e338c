"""``ppaftc compare``: five controllers, ranked as docs/case2-comparison.md states;
``python -m benchmarks`` rows."""
import json
import math

import pytest
from clitools import assert_refused_in_one_line, assert_rendered_png

from ppaftc.discrete.cli import main

METRIC_KEYS = {"inside_funnel", "max_funnel_ratio", "settling_time_s", "steady_max_abs_error",
               "iae", "peak_command", "rms_command", "fs_hz", "case", "law", "step_us", "runs"}
NUMBERS = ("max_funnel_ratio", "settling_time_s", "steady_max_abs_error", "iae", "peak_command",
           "rms_command", "step_us")


@pytest.mark.slow
def test_compare_case2_ranks_the_controllers_as_the_docs_state(capsys):
    """docs/case2-comparison.md, "Result": every controller inside the funnel; PPAFTC
    settles first with the lowest IAE and the lowest max mu|e|, at a start-up command far
    past the baselines' 100 V; SMC has the lowest steady error."""
    code = main(["compare", "--case", "2", "--json", "--no-progress"])
    rows = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [r["controller"] for r in rows] == ["ppaftc", "nussbaum", "pid", "mpc", "smc"]
    for r in rows:
        assert METRIC_KEYS <= set(r), r["controller"]
        for key in NUMBERS:
            assert isinstance(r[key], float) and math.isfinite(r[key]), (r["controller"], key)
        assert r["case"] == 2 and r["fs_hz"] == 1000.0 and not r["diverged"]
        assert r["inside_funnel"], r["controller"]
    by = {r["controller"]: r for r in rows}
    baselines = [by[name] for name in ("nussbaum", "pid", "mpc", "smc")]
    assert min(rows, key=lambda r: r["iae"])["controller"] == "ppaftc"
    assert min(rows, key=lambda r: r["settling_time_s"])["controller"] == "ppaftc"
    assert by["ppaftc"]["settling_time_s"] * 2.5 < min(b["settling_time_s"] for b in baselines)
    assert min(rows, key=lambda r: r["steady_max_abs_error"])["controller"] == "smc"
    assert all(b["peak_command"] <= 100.0 + 1e-9 for b in baselines)
    assert by["ppaftc"]["peak_command"] > 1e4
    # "its largest mu|e| is 0.14; every baseline reaches about 0.64"
    assert by["ppaftc"]["max_funnel_ratio"] < 0.15
    assert all(0.64 <= b["max_funnel_ratio"] <= 0.65 for b in baselines)


def test_compare_table_and_plot(capsys, tmp_path):
    plot = tmp_path / "cmp.png"
    code = main(["compare", "--case", "2", "--duration", "0.5", "--plot", str(plot)])
    out = capsys.readouterr().out
    assert code == 0
    for name in ("ppaftc", "nussbaum", "pid", "mpc", "smc", "settle s", "IAE", "inside"):
        assert name in out
    assert_rendered_png(plot)


def test_from_case_1s_other_start_every_baseline_leaves_the_funnel(capsys, tmp_path):
    """docs/case2-comparison.md, "From the other start of case 1": from x0 = (0.5, 0.1)
    every controller stays inside; from (-0.5, -0.1) PPAFTC stays inside (max mu|e|
    0.269) and every baseline leaves it during start-up: PID, MPC and SMC at 1.23, the
    Nussbaum controller by more.  Half a second holds the start-up; the worst run of
    each controller is plotted."""
    plot = tmp_path / "cmp.png"
    code = main(["compare", "--case", "1", "--duration", "0.5", "--json", "--no-progress",
                 "--plot", str(plot)])
    rows = {r["controller"]: r for r in json.loads(capsys.readouterr().out)}
    assert code == 0 and list(rows) == ["ppaftc", "nussbaum", "pid", "mpc", "smc"]
    for r in rows.values():
        first, other = r["runs"]
        assert first["x0"] == [0.5, 0.1] and other["x0"] == [-0.5, -0.1]
        assert first["inside_funnel"], r["controller"]
        assert other["inside_funnel"] is (r["controller"] == "ppaftc"), r["controller"]
    assert rows["ppaftc"]["runs"][1]["max_funnel_ratio"] == pytest.approx(0.269, abs=5e-4)
    for name in ("pid", "mpc", "smc"):
        assert rows[name]["runs"][1]["max_funnel_ratio"] == pytest.approx(1.23, abs=5e-3), name
    assert rows["nussbaum"]["runs"][1]["max_funnel_ratio"] > 1.23
    assert_rendered_png(plot)


@pytest.mark.parametrize("argv, fragment", [
    (["compare", "--case", "9"], "there is no case 9"),
    (["compare"], "required"),
    (["compare", "--case", "2", "--fs", "-1"], "positive number"),
    (["compare", "--scenario", "/nonexistent.toml"], "not found"),
])
def test_bad_compare_input_gives_one_line_and_exit_2(capsys, argv, fragment):
    assert_refused_in_one_line(capsys, argv, fragment)



@pytest.mark.slow
def test_bench_quick_json_has_every_figure(capsys):
    from benchmarks.cli import main as bench_main
    code = bench_main(["--quick", "--json", "--no-progress"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["machine"]
    rows = {r["figure"]: r for r in report["rows"]}
    assert rows["PPAFTC float controller step"]["value"] > 0
    ratio = next(r for name, r in rows.items()
                 if name.startswith("speed-up of the vectorised sweep over solve_ivp"))
    assert ratio["unit"] == "x" and math.isfinite(ratio["value"]) and ratio["value"] > 0
    assert any("fixed-point" in name for name in rows)


def test_compare_under_a_drive_runs_every_controller_through_it():
    """Each baseline's own limit is the voltage limit and its config comes from the tuning
    for that drive; every controller's command stays within the limit (the bridge and PPAFTC
    by construction, the baselines by their v_max)."""
    from ppaftc.discrete.baselines.tune import baseline_config
    from ppaftc.discrete.compare import compare_controllers
    from ppaftc.discrete.drive import DriveConfig
    from ppaftc.discrete.scenario import load_case
    asked = []

    def tune(name, fs_hz, drive, progress):     # the defaults at this drive, not a grid
        asked.append((name, drive))
        return baseline_config(name, drive), [{"params": {}, "cost": 0.0}]

    overrides = {"voltage_limit": 24.0, "encoder_cpr": 4096, "delay_samples": 1}
    rows = compare_controllers(load_case(2), 1000.0, case=2, duration_s=0.4, tune=tune,
                               drive_overrides=overrides)
    assert asked == [(name, DriveConfig(**overrides)) for name in ("nussbaum", "pid", "mpc", "smc")]
    for row in rows:
        r = row.report
        assert r["peak_command"] <= 24.0, row.controller
        assert r["runs"][0]["drive"]["voltage_limit"] == 24.0
        assert ("tuning" in r) is (row.controller != "ppaftc")
        if row.controller != "ppaftc":
            assert r["tuning"]["v_max"] == 24.0
    # under the limit every controller saturates at start-up (case 2 needs more than 24 V)
    assert all(row.report["saturated_samples"] > 0 for row in rows)


def test_retuning_for_a_drive_picks_the_cheapest_grid_point_under_that_drive():
    from dataclasses import replace

    from ppaftc.discrete.baselines import baseline_arithmetic
    from ppaftc.discrete.baselines.smc import SMCConfig
    from ppaftc.discrete.baselines.tune import GRIDS, cost, drive_fields, tuned_config
    from ppaftc.discrete.drive import DriveConfig
    from ppaftc.discrete.runner import run_scenario
    from ppaftc.discrete.scenario import load_case
    drive = DriveConfig(voltage_limit=24.0)
    cfg, ranked = tuned_config("smc", 1000.0, drive, duration_s=0.5)
    assert len(ranked) == math.prod(len(v) for v in GRIDS["smc"].values())
    assert [r["cost"] for r in ranked] == sorted(r["cost"] for r in ranked)
    assert cfg == replace(SMCConfig(), v_max=24.0, **ranked[0]["params"])
    # the cost was measured through the drive: running the winner again gives it exactly
    again = run_scenario(load_case(2), 1000.0, duration_s=0.5, drive_overrides=drive_fields(drive),
                         arithmetic=baseline_arithmetic("smc", cfg))[0].metrics
    assert cost(again) == ranked[0]["cost"]
    assert again["peak_command"] <= 24.0
    # the ideal drive keeps the tuned defaults of docs/baselines.md, with no grid run
    assert tuned_config("smc", 1000.0, DriveConfig()) == (SMCConfig(), [])


@pytest.mark.slow
def test_compare_at_24_v_ranks_the_controllers_as_the_docs_state(capsys):
    """docs/case2-comparison.md, "Under the same physical drive", +-24 V (1 kHz, 20 s):
    every baseline re-tuned on its grid for the drive; PPAFTC second of five on IAE
    (MPC 0.0929 < PPAFTC 0.0999 < SMC 0.1030 < PID 0.1046 < Nussbaum 0.1086); max mu|e|
    a tie at the rail (0.98160936) that SMC alone exceeds, leaving the funnel;
    PPAFTC's effective funnel kept with mu_eff|e| <= 0.90."""
    code = main(["compare", "--case", "2", "--voltage-limit", "24", "--json", "--no-progress"])
    rows = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [r["controller"] for r in rows] == ["ppaftc", "nussbaum", "pid", "mpc", "smc"]
    by = {r["controller"]: r for r in rows}
    for r in rows:
        assert r["peak_command"] <= 24.0 and not r["diverged"]
        if r["controller"] != "ppaftc":
            assert r["tuning"]["v_max"] == 24.0 and r["tuning"]["grid_points"] > 20
    ranked = sorted(rows, key=lambda r: r["iae"])
    assert [r["controller"] for r in ranked] == ["mpc", "ppaftc", "smc", "pid", "nussbaum"]
    assert by["ppaftc"]["iae"] == pytest.approx(0.0999, abs=5e-5)
    assert by["mpc"]["iae"] == pytest.approx(0.0929, abs=5e-5)
    assert [r["inside_funnel"] for r in rows] == [True, True, True, True, False]
    for name in ("ppaftc", "nussbaum", "pid"):
        assert by[name]["max_funnel_ratio"] == pytest.approx(0.98160936, abs=1e-8), name
    assert by["smc"]["max_funnel_ratio"] > 1.0
    assert by["ppaftc"]["inside_effective_funnel"]
    assert by["ppaftc"]["max_effective_funnel_ratio"] <= 0.90 + 5e-4


@pytest.mark.parametrize("argv, fragment", [
    (["compare", "--case", "2", "--voltage-limit", "0"], "--voltage-limit"),
    (["compare", "--case", "2", "--pwm-bits", "8"], "drive.pwm_bits needs drive.voltage_limit"),
    (["compare", "--case", "2", "--encoder-cpr", "-4"], "--encoder-cpr"),
])
def test_bad_compare_drive_gives_one_line_and_exit_2(capsys, argv, fragment):
    assert_refused_in_one_line(capsys, argv, fragment)
