"""Reference trajectories: every kind's derivatives, the S-curve's limits, the CSV
spline, sequences, the [reference] schema and its one-line errors."""
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ppaftc.discrete.cli import main
from ppaftc.discrete.errors import ParameterError, ScenarioError
from ppaftc.discrete.reference import (CsvReference, MoveReference, ReferenceConfig, Segment,
                                       SequenceReference, SinesReference, load_csv_reference,
                                       move_duration, peak_derivatives, reference,
                                       reference_from_table)
from ppaftc.discrete.reference.move import _trajectory
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import load_scenario, parse_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "ppaftc_discrete" / "scenarios"
MOVE = MoveReference(target=1.0, max_velocity=2.0, max_acceleration=10.0, max_jerk=100.0,
                     start=-0.5, start_s=0.2)
GRID = np.arange(0.0, 2.0 * math.pi + 0.025, 0.05)  # h = 0.05 over one period of sin t
SINE_SAMPLES = CsvReference(tuple(GRID), tuple(np.sin(GRID)))
SEQUENCE = SequenceReference((
    Segment(MOVE, 1.5),
    Segment(ReferenceConfig(amplitude=0.2, omega_rad_s=3.0, phase_rad=0.4), 2.0),
    Segment(SinesReference((ReferenceConfig(0.1, 2.0), ReferenceConfig(0.05, 7.0, 1.0)), 0.3), 1.0),
    Segment(MoveReference(target=0.0, max_velocity=1.0, max_acceleration=4.0, max_jerk=40.0)),
))
SEQUENCE_JOINS = (1.5, 3.5, 4.5)


def test_the_sine_is_bit_identical_to_the_paper_formula():
    for a, w, phi in ((1.0, 1.0, 0.0), (-0.7, 3.3, 1.1), (2.5, 0.0, -0.4)):
        cfg = ReferenceConfig(amplitude=a, omega_rad_s=w, phase_rad=phi)
        for t in np.linspace(0.0, 20.0, 57):
            s, c = math.sin(w * t + phi), math.cos(w * t + phi)
            assert reference(cfg, float(t)) == (a * s, a * w * c, -a * w * w * s)


def test_scenario_default_reference_is_the_papers_sine():
    assert parse_scenario({}).runs[0].reference == ReferenceConfig()
    assert reference_from_table({}, Path()) == ReferenceConfig()


# Central differences with step d: the error in y_d' is at most d^2 J / 6 and in
# y_d'' at most d J / 2 where J bounds |y_d'''| (y_d'' is J-Lipschitz), plus the
# rounding of the two evaluations over 2d: each rounds at a few eps times its
# argument (w t for a sine: below 10 (1 + t)), so 1e-14 (1 + t) / d bounds it.
# JERK is that J for each config.
JERK = {"sine": 1.0 * 27.0, "sines": 0.3 * 27.0 + 0.2 * 125.0, "move": 100.0,
        "csv": 1.5, "sequence": 100.0}
CONFIGS = {"sine": ReferenceConfig(1.0, 3.0, 0.2),
           "sines": SinesReference((ReferenceConfig(0.3, 3.0), ReferenceConfig(0.2, 5.0, 1.0)), 0.5),
           "move": MOVE, "csv": SINE_SAMPLES, "sequence": SEQUENCE}
# Where the derivatives may jump: a CSV's ends (the holds), a sequence's joins.
JUMPS = {"csv": (GRID[0], GRID[-1]), "sequence": SEQUENCE_JOINS}


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_derivatives_match_finite_differences(kind):
    cfg, jerk, d = CONFIGS[kind], JERK[kind], 1e-6
    times = np.linspace(0.0, 6.5, 1301)[1:]
    times = [t for t in times if all(abs(t - j) > 2 * d for j in JUMPS.get(kind, ()))]
    for t in times:
        y, dy, ddy = reference(cfg, t)
        (y0, dy0, _), (y1, dy1, _) = reference(cfg, t - d), reference(cfg, t + d)
        rounding = 1e-14 * (1 + t) / d
        assert abs((y1 - y0) / (2 * d) - dy) <= d * d * jerk / 6 + rounding, (kind, t)
        assert abs((dy1 - dy0) / (2 * d) - ddy) <= d * jerk / 2 + rounding, (kind, t)


def test_move_has_the_textbook_duration_and_holds_its_ends():
    # 3 rad at v = 2, a = 5, j = 50 reaches every limit: T = D/v + v/a + a/j.
    cfg = MoveReference(target=3.0, max_velocity=2.0, max_acceleration=5.0, max_jerk=50.0)
    assert move_duration(cfg) == pytest.approx(3.0 / 2.0 + 2.0 / 5.0 + 5.0 / 50.0, rel=1e-12)
    assert reference(MOVE, 0.1) == (-0.5, 0.0, 0.0)  # before start_s
    assert reference(MOVE, 0.2 + move_duration(MOVE)) == (1.0, 0.0, 0.0)
    assert reference(MOVE, 50.0) == (1.0, 0.0, 0.0)


def test_move_trajectory_is_computed_once_per_config():
    cfg = MoveReference(target=0.3, max_velocity=1.0, max_acceleration=3.0, max_jerk=30.0)
    before = _trajectory.cache_info().misses
    for k in range(500):
        reference(cfg, k * 1e-3)
    assert _trajectory.cache_info().misses == before + 1


@given(v=st.floats(0.1, 10.0), a=st.floats(0.1, 50.0), j=st.floats(1.0, 1000.0),
       start=st.floats(-3.0, 3.0), distance=st.floats(-5.0, 5.0), start_s=st.floats(0.0, 1.0))
def test_s_curve_respects_its_limits_and_reaches_the_target(v, a, j, start, distance, start_s):
    cfg = MoveReference(target=start + distance, max_velocity=v, max_acceleration=a, max_jerk=j,
                        start=start, start_s=start_s)
    end = start_s + move_duration(cfg)
    t = np.linspace(0.0, end + 0.1, 4001)
    r = np.array([reference(cfg, float(x)) for x in t])
    lo, hi = min(start, cfg.target), max(start, cfg.target)
    assert np.all(r[:, 0] >= lo - 1e-9) and np.all(r[:, 0] <= hi + 1e-9)  # no overshoot
    assert np.max(np.abs(r[:, 1])) <= v * (1 + 1e-9)
    assert np.max(np.abs(r[:, 2])) <= a * (1 + 1e-9)
    assert np.max(np.abs(np.diff(r[:, 2]) / np.diff(t))) <= j * (1 + 1e-6)  # jerk
    assert reference(cfg, end + 1e-9) == (cfg.target, 0.0, 0.0)  # arrived and holds
    assert abs(reference(cfg, end - 1e-9)[0] - cfg.target) <= 1e-8 * (1 + abs(distance))


def test_csv_spline_reproduces_a_sine_within_the_spline_error_bound():
    # Cubic spline interpolation of f with |f''''| <= 1 at spacing h errs by at most
    # 5/384 h^4 in f, h^3/24 in f', 3/8 h^2 in f'' (Hall and Meyer, 1976).
    h = 0.05
    t = np.linspace(GRID[0], GRID[-1], 20001)
    r = np.array([reference(SINE_SAMPLES, float(x)) for x in t])
    assert np.max(np.abs(r[:, 0] - np.sin(t))) <= 5 / 384 * h**4
    assert np.max(np.abs(r[:, 1] - np.cos(t))) <= h**3 / 24
    assert np.max(np.abs(r[:, 2] + np.sin(t))) <= 3 / 8 * h**2


def test_csv_holds_its_end_values_outside_the_samples():
    assert reference(SINE_SAMPLES, -1.0) == (0.0, 0.0, 0.0)
    assert reference(SINE_SAMPLES, 100.0) == (math.sin(GRID[-1]), 0.0, 0.0)


def test_clamped_csv_starts_and_ends_at_rest():
    cfg = CsvReference((0.0, 1.0, 2.0, 3.0, 4.0), (0.0, 0.2, 0.8, 1.0, 1.0), boundary="clamped")
    assert reference(cfg, 0.0)[1] == pytest.approx(0.0, abs=1e-12)
    assert reference(cfg, 4.0)[1] == pytest.approx(0.0, abs=1e-12)


def test_sequence_is_continuous_in_position_and_holds_its_end():
    for join in SEQUENCE_JOINS:
        before, after = reference(SEQUENCE, join - 1e-9)[0], reference(SEQUENCE, join)[0]
        assert abs(after - before) <= 1e-8
    # The sine segment starts where the move ended, its phase counted from 1.5 s.
    assert reference(SEQUENCE, 1.5)[0] == pytest.approx(1.0, abs=1e-15)
    assert reference(SEQUENCE, 1.5)[1] == pytest.approx(0.2 * 3.0 * math.cos(0.4))
    assert reference(SEQUENCE, 100.0) == (0.0, 0.0, 0.0)  # the last move ran to 0


segments = st.lists(st.one_of(
    st.tuples(st.just("move"), st.floats(-2.0, 2.0), st.floats(0.5, 5.0), st.floats(1.0, 20.0),
              st.floats(10.0, 500.0)),
    st.tuples(st.just("sine"), st.floats(-1.0, 1.0), st.floats(0.0, 10.0), st.floats(-3.0, 3.0),
              st.floats(0.1, 3.0)),
), min_size=1, max_size=5)


@given(segments)
def test_random_sequences_join_continuously(raw):
    built, t_end = [], 0.0
    for kind, p1, p2, p3, p4 in raw:
        if kind == "move":  # long enough for the move from where the sequence so far ends
            ref = MoveReference(target=p1, max_velocity=p2, max_acceleration=p3, max_jerk=p4)
            here = reference(SequenceReference(tuple(built)), t_end)[0] if built else 0.0
            built.append(Segment(ref, move_duration(replace(ref, start=here)) + 0.1))
        else:
            built.append(Segment(ReferenceConfig(p1, p2, p3), p4))
        t_end += built[-1].duration_s
    cfg = SequenceReference(tuple(built))
    t_join, peak_speed = 0.0, peak_derivatives(cfg)[0]
    for seg in built:
        t_join += seg.duration_s
        jump = reference(cfg, t_join)[0] - reference(cfg, t_join - 1e-9)[0]
        assert abs(jump) <= 1e-9 * peak_speed + 1e-12
    assert reference(cfg, t_join + 1.0)[1:] == (0.0, 0.0)


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_peak_derivatives_bound_the_trajectory(kind):
    cfg = CONFIGS[kind]
    r = np.array([reference(cfg, t) for t in np.linspace(0.0, 8.0, 8001)])
    speed, accel = peak_derivatives(cfg)
    assert np.max(np.abs(r[:, 1])) <= speed * (1 + 1e-9)
    assert np.max(np.abs(r[:, 2])) <= accel * (1 + 1e-9)
    if kind in ("sine", "csv"):  # exact there
        assert np.max(np.abs(r[:, 1])) == pytest.approx(speed, rel=1e-3)


# --------------------------------------------------------------- the schema


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_csv_reference_resolves_against_the_scenario_folder(tmp_path, monkeypatch):
    folder = tmp_path / "scen"
    folder.mkdir()
    write(folder, "path.csv", "t,y\n" + "".join(f"{t},{math.sin(t)}\n" for t in GRID))
    scenario = write(folder, "s.toml", '[defaults.reference]\nkind = "csv"\nfile = "path.csv"\n')
    monkeypatch.chdir(tmp_path)
    ref = load_scenario(scenario).runs[0].reference
    assert ref.times == SINE_SAMPLES.times and ref.values == SINE_SAMPLES.values
    assert reference(ref, 1.0) == reference(SINE_SAMPLES, 1.0)


@pytest.mark.parametrize("content, fragment", [
    ("t,y\n0,0\n1,1\n2,abc\n3,3\n", "line 4: not a number"),
    ("0,0\n1,1\n1,2\n3,3\n", "line 3: t must increase"),
    ("0,0\n2,1\n1,2\n3,3\n", "line 3: t must increase"),
    ("0,0\n1,1\n3,3\n", "3 samples; a cubic spline needs at least 4"),
    ("0,0\n1,nan\n2,2\n3,3\n", "line 2: t and y must be finite"),
    ("0,0,1\n1,1,1\n", "line 1: expected 2 columns"),
    ("t,y\n", "0 samples"),
])
def test_bad_csv_files_give_one_line_errors(tmp_path, content, fragment):
    path = write(tmp_path, "bad.csv", content)
    with pytest.raises(ParameterError, match=fragment) as info:
        load_csv_reference(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_a_missing_csv_file_is_named(tmp_path):
    with pytest.raises(ParameterError, match="reference.file not found: .*nope.csv"):
        reference_from_table({"kind": "csv", "file": "nope.csv"}, tmp_path)


MOVE_FIELDS = {"kind": "move", "target": 1.0, "max_velocity": 2.0, "max_acceleration": 10.0,
               "max_jerk": 100.0}


@pytest.mark.parametrize("table, fragment", [
    ({"kind": "spline"}, r"reference.kind must be one of sine, sines, move, csv, sequence"),
    ({"amplitude": 1.0, "target": 2.0}, "unknown key.*target for kind = 'sine'"),
    ({"omega_rad_s": "fast"}, "reference.omega_rad_s must be a finite number"),
    ({"omega_rad_s": -1.0}, "reference.omega_rad_s must be >= 0"),
    ({**MOVE_FIELDS, "max_jerk": 0.0}, "reference.max_jerk must be > 0"),
    ({"kind": "move", "target": 1.0}, "reference.max_acceleration is required"),
    ({**MOVE_FIELDS, "start_s": -1.0}, "reference.start_s must be >= 0"),
    ({"kind": "sines", "terms": []}, "reference.terms must be a non-empty list"),
    ({"kind": "sines", "terms": [{"amplitude": 1.0}, {"omega_rad_s": math.inf}]},
     r"reference.terms\[2\].omega_rad_s must be a finite number"),
    ({"kind": "sines", "terms": [{"kind": "move"}]}, r"terms\[1\].kind: every term"),
    ({"kind": "csv", "file": "x.csv", "boundary": "periodic"}, "reference.boundary must be one of"),
    ({"kind": "sequence", "segments": [{"amplitude": 1.0}, {"amplitude": 2.0}]},
     r"reference.segments\[1\]: needs duration_s or end_s"),
    ({"kind": "sequence", "segments": [{**MOVE_FIELDS, "duration_s": 0.5}]},
     r"reference.segments\[1\].duration_s: 0.5 s is shorter than its move \(0.8 s\)"),
    ({"kind": "sequence", "segments": [{"duration_s": 1.0}, {**MOVE_FIELDS, "start": 0.0}]},
     r"reference.segments\[2\].start: a move after the first segment starts where"),
    ({**MOVE_FIELDS, "start": "home"}, "reference.start must be a finite number"),
    ({"kind": "sequence", "segments": [{"end_s": 2.0}, {"end_s": 1.0}]},
     r"reference.segments\[2\].end_s must exceed the previous end \(2 s\)"),
    ({"kind": "sequence", "segments": [{"end_s": 2.0, "duration_s": 2.0}]}, "not both"),
    ({"kind": "sequence", "segments": [{"kind": "sequence", "segments": []}]},
     "cannot itself be a sequence"),
    ({"kind": "sequence", "segments": [{"duration_s": 1.0}, {**MOVE_FIELDS, "max_velocity": -2}]},
     r"reference.segments\[2\].max_velocity must be > 0"),
])
def test_bad_reference_tables_name_the_field(table, fragment):
    with pytest.raises(ScenarioError, match=fragment) as info:
        parse_scenario({"defaults": {"reference": table}}, source="s.toml")
    assert str(info.value).startswith("s.toml: run 1: reference") and "\n" not in str(info.value)


def test_end_times_and_move_starts_in_a_sequence():
    ref = reference_from_table({"kind": "sequence", "segments": [
        {"amplitude": 0.5, "omega_rad_s": 1.0, "end_s": 2.0},
        {**MOVE_FIELDS, "target": -1.0, "end_s": 5.0}]}, Path())
    assert [s.duration_s for s in ref.segments] == [2.0, 3.0]
    # The move starts where the sine ended and goes to its target.
    assert reference(ref, 2.0) == (0.5 * math.sin(2.0), 0.0, 0.0)
    assert reference(ref, 5.0)[0] == -1.0


def test_a_run_merges_into_the_defaults_reference_unless_it_changes_kind():
    data = {"defaults": {"reference": MOVE_FIELDS},
            "run": [{"reference": {"target": 2.0}},
                    {"reference": {"kind": "sine", "amplitude": 0.5}}]}
    first, second = (r.reference for r in parse_scenario(data).runs)
    assert first == MoveReference(target=2.0, max_velocity=2.0, max_acceleration=10.0,
                                  max_jerk=100.0)
    assert second == ReferenceConfig(amplitude=0.5)


def test_cli_reports_a_bad_reference_in_one_line(tmp_path, capsys):
    path = write(tmp_path, "s.toml", '[defaults.reference]\nkind = "csv"\nfile = "gone.csv"\n')
    assert main(["simulate", "--scenario", str(path), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "reference.file not found" in err and "\n" not in err


def test_the_move_scenario_stays_inside_the_funnel():
    # 7 s cover the move out, the sine about 1 rad and the move back.
    result = run_scenario(load_scenario(SCENARIOS / "move.toml"), 1000.0, duration_s=7.0)[0]
    assert result.metrics["inside_funnel"] and result.metrics["diverged_at_s"] is None


def test_the_documented_examples_parse():
    text = (Path(__file__).resolve().parent.parent / "docs" / "scenarios.md").read_text("utf-8")
    section = text[text.index("## References"):]
    blocks = [b.split("```")[0] for b in section.split("```toml\n")[1:]]
    kinds = []
    for block in blocks:
        data = tomllib.loads(block)
        if data["defaults"]["reference"].get("kind") == "csv":
            continue  # names a file of the reader's
        kinds.append(type(parse_scenario(data).runs[0].reference))
    assert kinds == [ReferenceConfig, SinesReference, MoveReference, SequenceReference]
    # The sequence example is move.toml's reference.
    assert (parse_scenario(tomllib.loads(blocks[-1])).runs[0].reference
            == load_scenario(SCENARIOS / "move.toml").runs[0].reference)


def test_sequences_differing_only_inside_a_segment_are_planned_apart():
    # Segment hashes leave the reference out; equality must still tell them apart.
    move = MoveReference(target=1.0, max_velocity=1.0, max_acceleration=5.0, max_jerk=50.0)
    a, b = (SequenceReference((Segment(ReferenceConfig(amplitude=amp), 1.0), Segment(move)))
            for amp in (1.0, 2.0))
    assert hash(a) == hash(b) and a != b
    assert reference(a, 0.5)[0] == math.sin(0.5) and reference(b, 0.5)[0] == 2.0 * math.sin(0.5)
    assert reference(a, 1.0)[0] == math.sin(1.0) and reference(b, 1.0)[0] == 2.0 * math.sin(1.0)
