"""The robustness sweep: vectorised == scalar, replayable worst cases, CLI errors."""
import json
import math

import numpy as np
import pytest
from clitools import assert_refused_in_one_line, assert_rendered_png

from ppaftc.discrete import vectorized
from ppaftc.discrete.cli import main
from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.drive import DriveConfig, controller_fields
from ppaftc.discrete.metrics import run_metrics
from ppaftc.discrete.plant import MotorConfig, PlantConfig
from ppaftc.discrete.reference import ReferenceConfig
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import load_scenario
from ppaftc.discrete.simulate import simulate
from ppaftc.discrete.sweep import (draw_scenario, draw_scenarios, run_one_by_one, run_vectorized,
                                   sweep, sweep_controller)

# numpy's SIMD tanh differs from libm's math.tanh by an ulp at some arguments.
# Over the first 0.5 s that leaves y equal to 1e-12 rad; later the loop can
# amplify such ulps for a while (steep friction tanh(700 x2) near x2 = 0, the
# high-gain law), measured up to ~4e-9 rad in some scenarios before they decay
# again.  A wrong term in either copy of the law gives > 1e-4 within a few samples.
Y_TOL_START = 1e-12
Y_TOL = 1e-7
# Metrics agree to 1e-6 relative (the same ulp story, plus sample-by-sample sums
# in the vectorised loop against numpy's pairwise sums of the stored trace).
REL = 1e-6
EXACT = ("inside_funnel", "inside_effective_funnel", "promised_funnel", "inside_promised_funnel",
         "saturated_samples", "diverged_at_s", "completed_s", "duration_s")
CLOSE = ("max_funnel_ratio", "max_effective_funnel_ratio", "funnel_recovered_s",
         "prescribed_violation_s", "settling_time_s", "steady_max_abs_error", "iae",
         "peak_command", "rms_command", "steady_peak_command", "steady_rms_command",
         "steady_saturated_fraction")
# the physical drive of the README's demonstration, with a coarse PWM on top
DRIVE = DriveConfig(voltage_limit=24.0, encoder_cpr=4096, delay_samples=1, pwm_bits=10)


def assert_same_metrics(a: dict, b: dict, rel: float = REL) -> None:
    # every metric of simulate is one of the sweep too (step_us is a timing;
    # label, x0 and drive are what simulate --json adds to each run)
    extra = {"step_us", "label", "x0", "drive"}
    assert set(a) - extra == set(b) - extra
    assert set(a) - extra == set(EXACT) | set(CLOSE)
    for key in EXACT:
        assert a[key] == b[key], key
    for key in CLOSE:
        if a[key] is None or b[key] is None:
            assert a[key] is b[key], key
        else:
            assert a[key] == pytest.approx(b[key], rel=rel, abs=1e-12), key


@pytest.mark.slow
def test_vectorised_equals_scalar_simulate_for_random_scenarios():
    ctrl = ControllerConfig(fs_hz=1000.0)
    scenarios = draw_scenarios(4, seed=11)
    # a fifth plant with a far larger input gain than the law assumes, so the
    # loop diverges and the freeze-at-divergence path is compared as well
    wild = PlantConfig(motor=MotorConfig(torque_constant=60.0, inertia=0.05))
    plants = [s.plant for s in scenarios] + [wild]
    x0 = np.array([s.x0 for s in scenarios] + [(0.5, 0.1)])
    duration = 6.0
    # noise_block=7 puts many block boundaries of the noise draw inside the run
    res = vectorized.simulate(ctrl, plants, ReferenceConfig(),
                              x0, duration, record_y=True, noise_block=7)
    diverged = 0
    for i, plant in enumerate(plants):
        tr = simulate(ctrl, plant, ReferenceConfig(), tuple(x0[i]), duration)
        steps = len(tr.y)
        gap = np.abs(tr.y - res.y[:steps, i])
        assert np.max(gap[:500]) <= Y_TOL_START
        assert np.max(gap) <= Y_TOL
        assert np.all(np.isnan(res.y[steps:, i]))
        assert_same_metrics(run_metrics(tr, ctrl.funnel.epsilon, duration), res.metrics[i])
        diverged += tr.diverged_at_s is not None
    assert diverged == 1, "the wild plant was meant to diverge"
    assert any(s.plant.disturbance.noise_std > 0 for s in scenarios)


@pytest.mark.slow   # every scenario also run one by one
def test_vectorised_equals_scalar_simulate_through_a_physical_drive():
    """Voltage limit, PWM, encoder and delay in both loops: every metric of the sweep is
    the metric simulate reports for the same run (one implementation, metrics.accumulate)."""
    ctrl = ControllerConfig(fs_hz=1000.0, **controller_fields(DRIVE))
    scenarios = draw_scenarios(3, seed=4)
    x0 = np.array([s.x0 for s in scenarios])
    duration = 5.5                          # t >= 5 s: the steady-state figures too
    res = vectorized.simulate(ctrl, [s.plant for s in scenarios], ReferenceConfig(), x0,
                              duration, record_y=True, drive=DRIVE)
    for i, s in enumerate(scenarios):
        tr = simulate(ctrl, s.plant, ReferenceConfig(), s.x0, duration, drive=DRIVE)
        scalar = run_metrics(tr, ctrl.funnel.epsilon, duration, voltage_limited=True)
        assert np.max(np.abs(tr.y - res.y[:, i])) <= Y_TOL
        assert_same_metrics(scalar, res.metrics[i])
        assert res.metrics[i]["promised_funnel"] == "effective"
        # the drive acted: the start-up saturated the bridge
        assert res.metrics[i]["peak_command"] <= DRIVE.voltage_limit
        assert res.metrics[i]["saturated_samples"] > 0
    # ... and some scenario left the prescribed funnel (widened: the effective one)
    assert any(m["prescribed_violation_s"] > 0 for m in res.metrics)


def test_vectorised_metrics_do_not_depend_on_the_block_size():
    ctrl = ControllerConfig(fs_hz=1000.0, **controller_fields(DRIVE))
    scenarios = draw_scenarios(2, seed=8)
    args = (ctrl, [s.plant for s in scenarios], ReferenceConfig(),
            np.array([s.x0 for s in scenarios]), 0.6)     # six blocks of 97 and a part
    one = vectorized.simulate(*args, drive=DRIVE, metrics_block=1).metrics
    odd = vectorized.simulate(*args, drive=DRIVE, metrics_block=97).metrics
    for a, b in zip(one, odd):
        assert_same_metrics(a, b, rel=1e-12)


def test_scenario_i_does_not_depend_on_n():
    assert draw_scenarios(6, seed=3)[4] == draw_scenario(3, 4)
    assert draw_scenario(3, 4) != draw_scenario(3, 5)
    assert draw_scenario(3, 4) != draw_scenario(4, 4)


@pytest.mark.slow
def test_replaying_each_worst_case_gives_the_sweep_metrics(tmp_path):
    report, metrics = sweep(8, 1000.0, seed=5, duration_s=6.0, worst=3, out_dir=tmp_path)
    assert report["n"] == 8 and len(report["worst"]) == 3
    assert 0.0 <= report["violation_rate"] <= 1.0
    assert sum(b["count"] for b in report["settling_histogram"]) == sum(
        m["settling_time_s"] is not None for m in metrics)
    ratios = [w["metrics"]["max_funnel_ratio"] for w in report["worst"]]
    vec_ratios = [w["vectorized_metrics"]["max_funnel_ratio"] for w in report["worst"]]
    assert vec_ratios == sorted(vec_ratios, reverse=True)
    assert vec_ratios[0] == max(m["max_funnel_ratio"] for m in metrics)
    assert ratios == pytest.approx(vec_ratios, rel=REL)
    for w in report["worst"]:
        replay = run_scenario(load_scenario(w["file"]), 1000.0)[0].metrics
        replay.pop("step_us"), w["metrics"].pop("step_us")
        assert replay == w["metrics"]                      # exactly: the same scalar loop
        assert_same_metrics(replay, w["vectorized_metrics"])
        assert w["max_rel_deviation"] <= REL


@pytest.mark.parametrize("drive", [DriveConfig(), DRIVE], ids=["ideal", "physical"])
def test_replay_through_the_command_line(tmp_path, capsys, drive):
    report, _ = sweep(3, 1000.0, seed=2, duration_s=1.0, worst=1, out_dir=tmp_path, drive=drive)
    worst = report["worst"][0]
    assert ("[run.drive]" in open(worst["file"]).read()) is not drive.is_ideal
    code = main(["simulate", "--scenario", worst["file"], "--fs", "1000", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == (0 if worst["metrics"]["inside_promised_funnel"] else 1)
    assert out["runs"][0]["drive"] == report["drive"]
    assert_same_metrics(out["runs"][0], worst["metrics"], rel=0.0)
    assert_same_metrics(worst["metrics"], worst["vectorized_metrics"])


@pytest.mark.slow
def test_one_by_one_path_equals_vectorised():
    """The path --arith fixed takes, run with the float controller."""
    scenarios = draw_scenarios(3, seed=9)
    vec = run_vectorized(scenarios, ControllerConfig(fs_hz=1000.0), 1.5).metrics
    one = run_one_by_one(scenarios, 1000.0, 1.5)
    for a, b in zip(one, vec):
        assert_same_metrics(a, b)


def test_sweep_json_and_exit_code(capsys, tmp_path):
    code = main(["sweep", "--n", "4", "--duration", "0.5", "--seed", "3", "--json",
                 "--out", str(tmp_path), "--worst", "2", "--plot", str(tmp_path / "s.png")])
    report = json.loads(capsys.readouterr().out)
    assert code == (0 if report["violations"] == 0 else 1)
    assert {"violation_rate", "settling_time_s", "worst", "wall_s", "diverged"} <= set(report)
    assert len(list(tmp_path.glob("worst*.toml"))) == 2
    assert_rendered_png(tmp_path / "s.png")
    assert all(math.isfinite(w["metrics"]["iae"]) for w in report["worst"])


@pytest.mark.parametrize("argv, fragment", [
    (["sweep", "--n", "0"], "expected a whole number >= 1"),
    (["sweep"], "required"),
    (["sweep", "--n", "5", "--fs", "0"], "positive number"),
    (["sweep", "--n", "5", "--arith", "double"], "invalid choice"),
    (["sweep", "--n", "5", "--out", __file__], "is not a directory"),
    (["sweep", "--n", "5", "--out", "/proc/ppaftc-no-such-dir"], "--out: cannot write to"),
    (["sweep", "--n", "5", "--pwm-bits", "8"], "drive.pwm_bits needs drive.voltage_limit"),
    (["sweep", "--n", "5", "--voltage-limit", "0"], "--voltage-limit"),
    (["sweep", "--n", "5", "--delay-samples", "101"], "drive.delay_samples"),
    # the kernel's delay line is shorter than the float law's: refused before any work
    (["sweep", "--n", "5", "--arith", "fixed", "--delay-samples", "50"],
     "the fixed-point kernel delays commands by at most"),
])
def test_bad_sweep_input_gives_one_line_and_exit_2(capsys, argv, fragment, tmp_path):
    out = tmp_path / "never"
    assert_refused_in_one_line(capsys, argv + ["--out", str(out)] if "--out" not in argv else argv,
                               fragment)
    assert not out.exists()



def test_fixed_sweep_runs_vectorised_and_its_worst_cases_replay(capsys, tmp_path):
    """--arith fixed runs every scenario at once on the compiled kernel's batch step; the
    worst cases, run again one by one through ``simulate``, give the same metrics."""
    code = main(["sweep", "--n", "6", "--fs", "1000", "--duration", "1", "--arith", "fixed",
                 "--worst", "2", "--out", str(tmp_path), "--json", "--no-progress"])
    report = json.loads(capsys.readouterr().out)
    assert code == (0 if report["violations"] == 0 else 1)
    assert report["arith"] == "fixed" and report["mode"] == "vectorized"
    assert len(report["worst"]) == 2
    for entry in report["worst"]:
        assert entry["max_rel_deviation"] is not None and entry["max_rel_deviation"] < 1e-6


def test_worst_first_under_a_voltage_limit_is_the_longest_outside_the_prescribed_funnel():
    from ppaftc.discrete.sweep import severity

    def run(outside_s, ratio, promised=True, diverged=None):
        return {"diverged_at_s": diverged, "inside_promised_funnel": promised,
                "promised_funnel": "effective", "prescribed_violation_s": outside_s,
                "max_funnel_ratio": ratio, "iae": 0.1}
    runs = [run(0.2, 9.0), run(1.5, 2.0), run(0.0, 0.5, promised=False),
            run(0.1, 1.0, diverged=3.0)]
    order = sorted(range(len(runs)), key=lambda i: severity(runs[i]))
    assert order == [3, 2, 1, 0]


def test_fixed_sweep_through_a_physical_drive_reports_simulates_metrics(capsys, tmp_path):
    """The fixed-point kernel under the drive: every worst case, replayed by
    ``ppaftc simulate --arith fixed``, gives the metrics the sweep reported for it."""
    drive = ["--voltage-limit", "24", "--encoder-cpr", "4096", "--delay-samples", "1"]
    code = main(["sweep", "--n", "3", "--fs", "1000", "--duration", "0.6", "--arith", "fixed",
                 "--worst", "3", "--out", str(tmp_path), "--json", "--no-progress", *drive])
    report = json.loads(capsys.readouterr().out)
    assert code == (0 if report["violations"] == 0 else 1)
    assert report["arith"] == "fixed" and report["drive"]["encoder_cpr"] == 4096
    for entry in report["worst"]:
        main(["simulate", "--scenario", entry["file"], "--fs", "1000", "--arith", "fixed",
              "--json"])
        replay = json.loads(capsys.readouterr().out)["runs"][0]
        assert replay["drive"] == report["drive"]
        assert_same_metrics(replay, entry["metrics"], rel=0.0)
        if report["mode"] == "vectorized":
            assert_same_metrics(entry["metrics"], entry["vectorized_metrics"])
