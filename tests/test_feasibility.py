"""ppaftc feasibility and design: the three verdicts against the closed loop they promise.

``verified`` must imply that ``simulate`` (the scalar loop) of every sampled fault keeps
the prescribed funnel; ``impossible`` that the closed loop leaves it with the plant of
the envelope whose necessary condition fails.  Horizons are
short (1 s at 1 kHz) to keep each example to a few simulations.
"""
import dataclasses
import json
import math
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from ppaftc.discrete import feasibility
from ppaftc.discrete.cli import main
from ppaftc.discrete.design import design_scenario_text
from ppaftc.discrete.drive import DriveConfig, controller_fields, DRIVE_FACTS
from ppaftc.discrete.feasibility import (check_run, envelope_samples, necessary_check,
                                         necessary_voltage, sample_grid, verify)
from ppaftc.discrete.funnel import FunnelConfig
from ppaftc.discrete.plant import (DeadZoneConfig, DisturbanceConfig, FaultConfig, MotorConfig,
                                   PlantConfig)
from ppaftc.discrete.reference import MoveReference, ReferenceConfig, SinesReference
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import RunSpec, Scenario, load_case, parse_scenario
from profiles import examples

FS = 1000.0


def scalar_ratios(spec: RunSpec, plants: list[PlantConfig], duration: float) -> list[float]:
    """max mu|e| of ``simulate`` (the scalar loop, behind the run's drive) per plant; inf
    for a run that diverged (as ``inside_funnel``: kept iff below 1)."""
    runs = tuple(dataclasses.replace(spec, plant=p, label=str(i)) for i, p in enumerate(plants))
    results = run_scenario(Scenario("t", "", duration, runs, "t"), FS)
    return [math.inf if r.metrics["diverged_at_s"] is not None or r.metrics["max_funnel_ratio"]
            is None else r.metrics["max_funnel_ratio"] for r in results]

# --------------------------------------------------------------- envelope


def test_envelope_samples_are_the_vertices_and_the_stated_interior_points():
    fault = FaultConfig(onset_s=1.5, gain_offset=0.8, gain_amplitude=0.1, bias_offset=0.2,
                        bias_amplitude=0.3, bias_steps=((2.0, 1.0), (3.0, -2.5)))
    dist = DisturbanceConfig(pulse_amplitude=1.0, pulse_period_s=2.0, cos_amplitude=0.05)
    plant = PlantConfig(dead_zone=DeadZoneConfig(1.2, 0.3, -0.1), fault=fault, disturbance=dist)
    spec = dataclasses.replace(load_case(1).runs[0], plant=plant)
    samples = envelope_samples(spec, interior=5, seed=3)
    assert samples[0] == ("as written", plant)
    vertices = samples[1:-5]
    assert len(vertices) == 2 * 2 * 3            # gain x bias sign x disturbance phase
    gains = sorted({round(p.fault.gain_offset, 9) for _, p in vertices})
    biases = sorted({round(p.fault.bias_offset, 9) for _, p in vertices})
    # gain 0.7..0.9 and 1 before the late onset; bias levels 0.2, 1.2, -1.3 +- 0.3, 0 before
    assert gains == [0.7, 1.0] and biases == [-1.6, 1.5]
    assert all(p.fault.onset_s == 1.5 and p.fault.gain_amplitude == 0 for _, p in vertices)
    assert all((p.dead_zone.b_left, p.dead_zone.b_right) == (0.3, -0.3) for _, p in vertices)
    assert {p.disturbance.pulse_amplitude for _, p in vertices} == {1.0, -1.0}
    assert {p.disturbance.pulse_start_s for _, p in vertices} == {0.0, 1.0}
    assert envelope_samples(spec, 5, 3) == samples            # reproducible
    assert len(envelope_samples(spec, 0, 3)) == 1 + 12


# ----------------------------------------------------- necessary condition


def test_the_necessary_condition_needs_more_voltage_the_farther_the_start():
    spec = load_case(1).runs[1]                  # x0 = (-0.5, -0.1), sin t
    grid = sample_grid(spec, 3.0, FS)
    assert necessary_check(spec, None, grid)["holds"]
    need = necessary_voltage(spec, grid)
    assert need is not None
    assert necessary_check(spec, 1.01 * need, grid)["holds"]
    low = necessary_check(spec, 0.99 * need, grid)
    assert not low["holds"] and low["condition"] == "start"
    near = dataclasses.replace(spec, x0=(0.0, 1.0))   # on the reference: far less needed
    assert necessary_voltage(near, grid) < 0.2 * need


def test_a_reference_too_fast_for_the_drive_is_reported_over_time():
    spec = dataclasses.replace(load_case(1).runs[0], x0=(0.0, 2.0),
                               reference=ReferenceConfig(amplitude=0.5, omega_rad_s=4.0))
    rep = necessary_check(spec, 5.0, sample_grid(spec, 6.0, FS))
    assert not rep["holds"] and rep["condition"] == "reference"
    intervals = rep["infeasible_intervals"]
    assert intervals and all(0 <= a < b <= 6.0 for a, b in intervals)
    assert necessary_check(spec, 500.0, sample_grid(spec, 6.0, FS))["infeasible_intervals"] == []


def test_impossible_means_the_closed_loop_leaves_the_prescribed_funnel():
    spec = load_case(1).runs[1].with_drive({"voltage_limit": 24.0})
    row = check_run(spec, FS, 1.0, interior=0, search_sims=0)
    assert row["verdict"] == "impossible" and row["feasible"] is False
    failing = dict(envelope_samples(spec, 0))[row["necessary"]["sample"]]
    assert scalar_ratios(spec, [failing], 1.0)[0] >= 1.0


# ---------------------------------------------------------------- the LP test


def test_the_lp_dynamics_are_the_loops_rk4_for_a_held_command():
    """Friction off, the LP's per-period responses reproduce plant_step (RK4) for any
    held command sequence: the discretisation is exact up to round-off."""
    from ppaftc.discrete.feasibility_lp import _decay, period_responses
    from ppaftc.discrete.loop import default_substeps
    from ppaftc.discrete.plant import dead_zone, plant_params, plant_step
    fault = FaultConfig(onset_s=0.2, gain_offset=0.7, gain_amplitude=0.2, gain_omega=9.0,
                        bias_offset=0.3, bias_amplitude=0.4, bias_omega=7.0,
                        bias_steps=((0.3305, -0.8),))
    plant = PlantConfig(MotorConfig(coulomb_friction=0.0), DeadZoneConfig(1.1, 0.3, -0.2),
                        fault, DisturbanceConfig(pulse_amplitude=0.5, pulse_period_s=0.1,
                                                 pulse_width_s=0.0333, cos_amplitude=0.2))
    n, h = 400, 1.0 / FS
    unit, known, c = period_responses(plant, FS, n)
    commands = 10.0 * np.sin(np.arange(n) * 0.05) + 3.0
    F, E = _decay(c, np.array([h]))
    lp_x = np.array([0.1, -0.4])
    x1, x2 = 0.1, -0.4
    for k in range(n):
        w = dead_zone(plant_params(plant), float(commands[k]))
        lp_x = np.array([lp_x[0] + F[0] * lp_x[1], E[0] * lp_x[1]]) + w * unit[k] + known[k]
        x1, x2 = plant_step(plant, k * h, x1, x2, float(commands[k]), h, default_substeps(FS))
        assert lp_x == pytest.approx([x1, x2], abs=1e-12)


def _fast_sine_spec():
    """Case 1's first run on a 0.5 sin 4t reference, started on it."""
    return dataclasses.replace(load_case(1).runs[0], x0=(0.0, 2.0),
                               reference=ReferenceConfig(amplitude=0.5, omega_rad_s=4.0))


def test_the_lp_finds_impossible_where_the_closed_form_passes():
    """Just above the closed form's necessary voltage the closed form holds, but no input
    keeps a vertex in the funnel (certified bound > 1): the run is impossible by the LP,
    the scalar loop with that vertex leaves the funnel, and the necessary voltage is the
    LP's edge for that vertex, above the limit."""
    spec, duration = _fast_sine_spec(), 1.5
    grid = sample_grid(spec, duration, FS)
    volts = 1.05 * necessary_voltage(spec, grid)
    assert necessary_check(spec, volts, grid)["holds"]
    driven = spec.with_drive({"voltage_limit": volts})
    row = check_run(driven, FS, duration, interior=0, search_sims=0)
    lp = row["lp"]
    assert row["verdict"] == "impossible" and row["necessary"]["test"] == "lp"
    assert lp["lower_bound"] > 1.0 + feasibility.LP_TOLERANCE
    assert row["necessary"]["demand_ratio"] == lp["lower_bound"]
    assert lp["lower_bound"] == pytest.approx(lp["ratio"], rel=1e-6)
    vertex = dict(envelope_samples(spec, 0))[lp["sample"]]
    assert scalar_ratios(driven, [vertex], duration)[0] >= lp["lower_bound"] / (
        1.0 + feasibility.LP_TOLERANCE)
    need = row["min_voltage_limit"]["necessary"]
    at = lambda v: feasibility._lp_fails(feasibility._lp_plant(spec, vertex, v, FS, duration,
                                                                None))
    assert need > volts and not at(need) and at(need / 1.002)


def test_the_lp_is_feasible_with_a_generous_voltage_and_tightens_as_it_drops():
    spec, duration = _fast_sine_spec(), 1.5
    ratios = []
    for volts in (60.0, 30.0, 22.0):
        lp = feasibility.lp_check(spec, volts, FS, duration)
        assert lp["holds"] and lp["plants_solved"] == len(envelope_samples(spec, 0))
        assert lp["lower_bound"] <= lp["ratio"] + 1e-9
        ratios.append(lp["ratio"])
    assert ratios[0] <= ratios[1] <= ratios[2] < 1.0 and ratios[2] > 0.0


def test_merged_blocks_relax_the_lp_only_a_little(monkeypatch):
    """Fewer, longer blocks (the polygon of each block's zonotope, the funnel at block
    ends only) can only lower the LP's optimum, and here by less than 1 %."""
    from ppaftc.discrete import feasibility_lp
    spec, duration = _fast_sine_spec(), 1.5
    monkeypatch.setattr(feasibility_lp, "LP_MAX_BLOCKS", 1500)
    full = feasibility.lp_check(spec, 22.0, FS, duration)
    monkeypatch.setattr(feasibility_lp, "LP_MAX_BLOCKS", 30)
    merged = feasibility.lp_check(spec, 22.0, FS, duration)
    assert (full["periods_per_block"], merged["periods_per_block"]) == (1, 50)
    assert merged["sample"] == full["sample"]
    assert 0.99 * full["ratio"] <= merged["ratio"] <= full["ratio"] + 1e-9


# ------------------------------------------------------------ verification


def _vertices_skipped(spec, interior=feasibility.DEFAULT_INTERIOR, seed=0):
    """The mutant: the run as written and the interior points, no vertex."""
    return [s for s in envelope_samples(spec, interior, seed)
            if s[0] == "as written" or s[0].startswith("interior")]


def test_a_verification_without_the_vertices_calls_a_vertex_failure_verified(monkeypatch):
    """Case 7's rational funnel at 24 V: as written the loop keeps it, but the weakest
    gain held against the negative bias leaves it.  The real check says unknown; the
    mutant that skips the vertices says verified, and the scalar loop of that vertex
    shows it wrong."""
    spec = load_case(7).runs[1].with_drive({"voltage_limit": 24.0})
    real = verify(spec, FS, 1.0, interior=0)
    assert not real["kept"] and real["worst_sample"].startswith("weakest gain")
    vertex = dict(envelope_samples(spec, 0))[real["worst_sample"]]
    assert scalar_ratios(spec, [vertex], 1.0)[0] >= 1.0
    monkeypatch.setattr(feasibility, "envelope_samples", _vertices_skipped)
    assert verify(spec, FS, 1.0, interior=0)["kept"]


MOTORS = st.builds(lambda kj, dj, j: MotorConfig(torque_constant=kj * j, inertia=j,
                                                 viscous_friction=dj * j),
                   st.floats(0.1, 10.0), st.floats(0.2, 20.0), st.floats(0.5, 2.0))
FAULTS = st.builds(lambda onset, g, ga, b, ba: FaultConfig(onset_s=onset, gain_offset=g,
                                                           gain_amplitude=ga * g, bias_offset=b,
                                                           bias_amplitude=ba),
                   st.sampled_from([0.0, 0.5, 1.2]), st.floats(0.4, 1.0), st.floats(0.0, 0.5),
                   st.floats(-0.5, 0.5), st.floats(0.0, 0.5))
DEAD_ZONES = st.builds(lambda b, r: DeadZoneConfig(1.0, b, -b * r), st.floats(0.0, 1.0),
                       st.floats(0.5, 1.5))
REFERENCES = st.one_of(
    st.builds(ReferenceConfig, st.floats(0.1, 1.0), st.floats(0.3, 30.0)),
    st.builds(lambda a, w: SinesReference((ReferenceConfig(a, 1.0), ReferenceConfig(a / 3, w))),
              st.floats(0.1, 0.8), st.floats(2.0, 10.0)),
    st.builds(lambda x: MoveReference(target=x, max_velocity=2.0, max_acceleration=5.0,
                                      max_jerk=50.0), st.floats(-1.0, 1.0)))
DRIVES = st.builds(DriveConfig, st.floats(12.0, 100.0), st.sampled_from([0, 1024, 65536]),
                   st.integers(0, 1))


STARTS = st.one_of(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.5, 0.5)),      # near
                   st.tuples(st.floats(-1.5, 1.5), st.floats(-2.0, 2.0)))      # far


def test_verified_means_every_sampled_fault_keeps_the_funnel_in_the_scalar_loop():
    spec = load_case(7).runs[0].with_drive({"voltage_limit": 48.0})
    row = check_run(spec, FS, 1.0, interior=1, search_sims=0)
    assert row["verdict"] == "verified" and row["feasible"], row
    assert 0.0 < row["verification"]["margin"] < 1.0
    plants = [p for _, p in envelope_samples(spec, 1)]
    ratios = scalar_ratios(spec, plants, 1.0)
    assert max(ratios) < 1.0
    assert max(ratios) == pytest.approx(row["verification"]["max_funnel_ratio"], rel=1e-3)


VERDICT_INPUTS = dict(motor=MOTORS, fault=FAULTS, dz=DEAD_ZONES, ref=REFERENCES, drive=DRIVES,
                      x0=STARTS, ts=st.floats(0.5, 1.5))


def assert_verdicts_agree_with_the_scalar_loop(motor, fault, dz, ref, drive, x0, ts):
    """verified => simulate of every sampled fault keeps the prescribed funnel;
    impossible => the closed loop with the plant of the envelope it names leaves it."""
    duration = 1.0
    spec = RunSpec("p", x0, PlantConfig(motor, dz, fault), FunnelConfig(settling_time_s=ts),
                   ref, {}, drive=drive)
    row = check_run(spec, FS, duration, interior=1, search_sims=0)
    assert row["verdict"] in feasibility.VERDICTS
    event(row["verdict"])
    if row["verdict"] == "verified":
        plants = [p for _, p in envelope_samples(spec, 1)]
        assert all(r < 1.0 for r in scalar_ratios(spec, plants, duration))
    elif row["verdict"] == "impossible":       # for the plant it names
        failing = dict(envelope_samples(spec, 0))[row["necessary"]["sample"]]
        assert scalar_ratios(spec, [failing], duration)[0] >= 1.0
    lp = row["lp"]
    if lp is not None and lp["lower_bound"] is not None:   # no controller beats the LP
        named = dict(envelope_samples(spec, 0))[lp["sample"]]
        event(f"lp {'holds' if lp['holds'] else 'fails'}")
        assert scalar_ratios(spec, [named], duration)[0] >= lp["lower_bound"] / (
            1.0 + feasibility.LP_TOLERANCE)


# An example costs one to three seconds (the envelope simulated twice, the LP where it
# runs): the fast tier draws a quarter of the profile's count, the slow tier the count.
@settings(max_examples=examples(1 / 4), suppress_health_check=[HealthCheck.too_slow])
@given(**VERDICT_INPUTS)
def test_verdicts_agree_with_the_scalar_loop(**drawn):
    assert_verdicts_agree_with_the_scalar_loop(**drawn)


@pytest.mark.slow
@settings(max_examples=examples(1), suppress_health_check=[HealthCheck.too_slow])
@given(**VERDICT_INPUTS)
def test_verdicts_agree_with_the_scalar_loop_over_more_plants(**drawn):
    assert_verdicts_agree_with_the_scalar_loop(**drawn)


# ------------------------------------------------------------------ design


def test_the_designed_scenario_reads_back_with_its_funnel_drive_and_gains():
    scenario = load_case(1)
    drive = {"voltage_limit": 24.0, "encoder_cpr": 4096}
    funnel = dataclasses.asdict(FunnelConfig(settling_time_s=1.6, epsilon=0.04))
    report = {"arith": "float", "fs_hz": FS, "verdict": "verified",
              "runs": [{"label": r.label, "funnel": funnel, "traded": "Ts 4 -> 1.6 s"}
                       for r in scenario.runs]}
    text = design_scenario_text(scenario, report, drive, 3.0)
    back = parse_scenario(tomllib.loads(text), source="designed")
    assert back.duration_s == 3.0 and len(back.runs) == len(scenario.runs)
    gains = {k: v for k, v in controller_fields(DriveConfig(**drive)).items()
             if k not in DRIVE_FACTS}
    for old, new in zip(scenario.runs, back.runs):
        assert new.funnel == FunnelConfig(**funnel)
        assert new.drive == DriveConfig(**drive)
        assert new.reference == old.reference and new.x0 == old.x0 and new.plant == old.plant
        designed = dataclasses.replace(old.with_drive(drive), funnel=FunnelConfig(**funnel))
        assert new.controller(FS) == designed.controller(FS)
        assert all(getattr(new.controller(FS), k) == v for k, v in gains.items())


@pytest.mark.slow
def test_design_returns_a_funnel_the_scalar_loop_keeps(capsys, tmp_path):
    out = tmp_path / "designed.toml"
    code = main(["design", "--case", "7", "--voltage-limit", "48", "--duration", "2",
                 "--interior", "0", "--search-sims", "2", "--no-progress", "--json",
                 "--out", str(out)])
    rep = json.loads(capsys.readouterr().out)
    assert code == 0 and rep["verdict"] == "verified", rep
    for run in rep["runs"]:       # tighter than the case's Ts 4 s, not below the bound
        assert run["necessary"]["settling_time_s"] <= run["funnel"]["settling_time_s"] < 4.0
    code = main(["simulate", "--scenario", str(out), "--json", "--no-progress"])
    sim = json.loads(capsys.readouterr().out)
    assert all(r["inside_funnel"] for r in sim["runs"]), sim["runs"]


# --------------------------------------------------------------------- CLI


def test_cli_json_and_exit_code_of_an_impossible_case(capsys):
    code = main(["feasibility", "--case", "1", "--voltage-limit", "24", "--duration", "0.5",
                 "--interior", "0", "--search-sims", "0", "--json", "--no-progress"])
    rep = json.loads(capsys.readouterr().out)
    assert code == 1 and rep["verdict"] == "impossible" and rep["feasible"] is False
    assert rep["min_voltage_limit"]["necessary"] > 24.0
    assert [r["verdict"] for r in rep["runs"]][1] == "impossible"
    for run in rep["runs"]:
        assert {"label", "verdict", "feasible", "necessary", "verification",
                "min_voltage_limit", "reference_infeasible_intervals"} <= set(run)
        assert run["feasible"] == (run["verdict"] == "verified")


@pytest.mark.parametrize("argv", [
    ["--case", "1", "--interior", "-1"],
    ["--case", "1", "--search-sims", "99"],
    ["--case", "1", "--arith", "nope"],
    ["--case", "1", "--duration", "0"],
    ["--case", "1", "--pwm-bits", "8"],
    ["--scenario", "/nonexistent.toml"],
    ["--case", "9"],
])
@pytest.mark.parametrize("command", ["feasibility", "design"])
def test_bad_input_is_one_line_and_exit_2(capsys, command, argv):
    with pytest.raises(SystemExit) as exc:
        code = main([command, *argv, "--no-progress"])
        raise SystemExit(code)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err


def test_an_unknown_case_exits_4_and_names_the_condition_closest_to_failing(capsys):
    code = main(["feasibility", "--case", "7", "--voltage-limit", "24", "--duration", "1",
                 "--interior", "0", "--search-sims", "0", "--json", "--no-progress"])
    rep = json.loads(capsys.readouterr().out)
    assert code == 4 and rep["verdict"] == "unknown"
    assert [r["verdict"] for r in rep["runs"]] == ["verified", "unknown"]
    assert rep["runs"][1]["closest_to_failing"].startswith("simulation: 'weakest gain")


@pytest.mark.parametrize("command", ["feasibility", "design"])
def test_help_documents_the_verdicts_exit_codes(capsys, command):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "0 means verified, 1 impossible" in out and "4 unknown" in out


def test_the_verification_runs_in_the_fixed_point_arithmetic_that_ships():
    from ppaftc.discrete.arithmetic import get_arithmetic
    spec = load_case(7).runs[0].with_drive({"voltage_limit": 48.0})
    fixed = verify(spec, FS, 0.5, get_arithmetic("fixed"), interior=1)
    floating = verify(spec, FS, 0.5, interior=1)
    assert fixed["kept"] and fixed["samples"] == floating["samples"]
    assert fixed["max_funnel_ratio"] == pytest.approx(floating["max_funnel_ratio"], rel=0.05)
    assert fixed["max_funnel_ratio"] != floating["max_funnel_ratio"]    # the integer kernel ran
