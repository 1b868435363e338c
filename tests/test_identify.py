"""ppaftc identify: the model is the plant behind the drive, the fit recovers known
motors (records of the project's own plant process), the identified scenario
reproduces the record, and a record that cannot identify anything exits 2."""
import json
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import Phase, assume, given, settings, strategies as st

from ppaftc.discrete.cli import main
from ppaftc.discrete.drive import DriveConfig
from ppaftc.discrete.excitation import Excitation, excitation_for, simulated_record
from ppaftc.discrete.identify import (PHYSICAL, IdentificationError, Record, _simulate,
                                      _simulate_sensitivity, applied_input, check_record,
                                      healthy_fault, identified_plant, identify, scenario_of,
                                      simulate_angle, true_parameters)
from ppaftc.discrete.loop import PlantProcess, default_substeps
from ppaftc.discrete.plant import DeadZoneConfig, MotorConfig, PlantConfig
from ppaftc.discrete.scenario import load_scenario

from clitools import assert_refused_in_one_line, assert_rendered_png
from tools import needs

DRIVE = DriveConfig(voltage_limit=24.0, encoder_cpr=4096, delay_samples=1)


def plant_of(a, d, c, b_left, b_right, bias, inertia=1.0, slope=1.0) -> PlantConfig:
    """The plant whose identifiable combinations are (a, d, c, b_left, b_right, bias)."""
    return PlantConfig(
        motor=MotorConfig(torque_constant=a * inertia / slope, inertia=inertia,
                          viscous_friction=d * inertia, coulomb_friction=c * inertia),
        dead_zone=DeadZoneConfig(slope=slope, b_left=b_left, b_right=b_right),
        fault=healthy_fault(bias * slope))


def record_of(plant, drive=DRIVE, duration_s=6.0, noise=1e-3, seed=0) -> Record:
    return simulated_record(plant, drive, excitation_for(plant, drive, seed=seed), duration_s,
                            1000.0, noise, seed=seed)


MOTOR = plant_of(2.0, 0.5, 1.2, 3.0, -2.0, 0.1)


@pytest.fixture(scope="module")
def record():
    return record_of(MOTOR)


@pytest.fixture(scope="module")
def fit(record):
    return identify(record, DRIVE)


# ------------------------------------------------------------------ the model


def test_the_model_is_the_plant_process_behind_the_drive():
    """With an exact sensor, the fit's simulation of the commanded v (clamped, one sample
    late) is the angle the project's PlantProcess recorded, to rounding."""
    drive = DriveConfig(voltage_limit=2.5, delay_samples=1)
    plant = plant_of(3.0, 1.0, 2.0, 1.5, -0.8, 0.2)
    rec = simulated_record(plant, drive, Excitation(kp=30.0, kd=1.0, omega_rad_s=4.0), 3.0)
    assert np.max(np.abs(rec.v)) >= 2.5 and np.ptp(rec.y) > 0.1   # it moves, the limit clamps
    theta = [*true_parameters(plant).values(), 0.0, 0.0]
    simulated = simulate_angle(theta, applied_input(rec.v, drive), 1000.0, 700.0)
    np.testing.assert_allclose(simulated, rec.y, rtol=0, atol=1e-12)


def test_only_the_combinations_are_identifiable():
    """Two plants with the same k psi/J, D/J, f_c/J, break points and Jb/psi but other J and
    psi give the same record: J and psi cannot come from angle and voltage."""
    drive = DriveConfig(voltage_limit=24.0)
    one = record_of(plant_of(2.0, 0.5, 1.2, 3.0, -2.0, 0.1), drive, 2.0, 0.0)
    other = record_of(plant_of(2.0, 0.5, 1.2, 3.0, -2.0, 0.1, inertia=3.7, slope=0.6),
                      drive, 2.0, 0.0)
    np.testing.assert_allclose(one.y, other.y, rtol=0, atol=1e-9)


def test_the_jacobian_is_the_derivative_of_the_simulation():
    rng = np.random.default_rng(1)
    u = np.clip(np.cumsum(rng.normal(0.0, 0.5, 2000)), -10, 10)
    theta = np.array([5.0, 2.0, 3.0, 1.0, -2.0, 0.3, 0.1, 0.2])
    out, jac = np.empty(len(u)), np.empty((len(u), 8))
    _simulate_sensitivity(theta, u, 1e-3, 10, 700.0, out, jac)
    plain = np.empty(len(u))
    _simulate(theta, u, 1e-3, 10, 700.0, plain)
    assert np.array_equal(out, plain)
    for j in range(8):
        step = np.zeros(8)
        step[j] = 1e-6 * max(1.0, abs(theta[j]))
        up, down = np.empty(len(u)), np.empty(len(u))
        _simulate(theta + step, u, 1e-3, 10, 700.0, up)
        _simulate(theta - step, u, 1e-3, 10, 700.0, down)
        central = (up - down) / (2 * step[j])
        assert np.max(np.abs(central - jac[:, j])) <= 1e-5 * np.max(np.abs(central))


# -------------------------------------------------------------- known truth

# Stated tolerances of a 20 s record (6 s for the fixed motor) behind a voltage limit,
# 1024-65536 counts, delay 0/1, 1 mrad noise (the benchmark's goals, 2 % and 10 % / 0.05 V,
# are for 20 s at 4096 counts):
GAIN_TOL = 0.03          # k psi/J and D/J: relative (D/J: or 0.03 1/s)
FRICTION_TOL = 0.15      # f_c/J, break points: relative, or FRICTION_VOLTS (f_c/J: times k/J)
FRICTION_VOLTS = 0.1
BIAS_VOLTS = 0.1
# a break point inside the friction's band |u| < f_c/(k psi) shows only while the motor
# coasts through it (stuck, a narrower dead zone changes nothing), and the bias only
# through the coasting inside the dead zone, where friction dwarfs it: they may be off
# by this fraction of the band (the bias by half of it)
BAND_FRACTION = 0.2
MIN_WIDTH_VOLTS = 0.5
MIN_COUNTS = 300       # "a few hundred" (docs/identification.md); at 151 counts behind
                       # 1024 a heavily damped motor's b_left came back 1.0 V off


def assert_within_tolerance(fit, plant):
    truth = true_parameters(plant)
    a = truth["input_gain"]
    band = BAND_FRACTION * truth["coulomb"] / a
    checks = {"input_gain": GAIN_TOL * a, "damping": max(GAIN_TOL * truth["damping"], 0.03),
              "coulomb": max(FRICTION_TOL * truth["coulomb"], FRICTION_VOLTS * a),
              "b_left": max(FRICTION_TOL * abs(truth["b_left"]), FRICTION_VOLTS, band),
              "b_right": max(FRICTION_TOL * abs(truth["b_right"]), FRICTION_VOLTS, band),
              "bias": max(BIAS_VOLTS, 0.5 * band)}
    errors = {n: fit.value(n) - truth[n] for n in PHYSICAL}
    if truth["b_left"] - truth["b_right"] < MIN_WIDTH_VOLTS:
        # no inside to the dead zone: H1(u) + bias is then u - (b - bias) wherever the motor
        # moves, so only the break points less the bias are identifiable
        errors = {n: e - errors["bias"] if n.startswith("b_") else e
                  for n, e in errors.items() if n != "bias"}
    failed = {n: (round(e, 4), round(checks[n], 4)) for n, e in errors.items()
              if not abs(e) <= checks[n]}
    assert not failed, failed


def test_a_known_motor_comes_back(fit):
    assert_within_tolerance(fit, MOTOR)
    assert fit.nrmse < 0.02
    assert abs(fit.autocorrelation[1]) < 0.1      # residuals near white: the model is right


@pytest.mark.slow
@settings(phases=[Phase.explicit, Phase.reuse, Phase.generate])   # no shrinking: a fit a step
@given(a=st.floats(0.3, 30.0), d=st.floats(0.2, 20.0), friction=st.floats(0.02, 0.15),
       b_left=st.floats(0.0, 0.3), b_right=st.floats(0.0, 0.3), bias=st.floats(-0.01, 0.01),
       cpr=st.sampled_from([1024, 4096, 16384, 65536]), delay=st.sampled_from([0, 1]),
       seed=st.integers(0, 1000))
def test_random_motors_come_back(a, d, friction, b_left, b_right, bias, cpr, delay, seed):
    limit = 24.0
    plant = plant_of(a, d, min(friction * a * limit, 20.0), b_left * limit, -b_right * limit,
                     bias * limit)
    drive = DriveConfig(voltage_limit=limit, encoder_cpr=cpr, delay_samples=delay)
    record = record_of(plant, drive, 20.0, seed=seed)
    # the stated tolerances need motion: a record spanning under a few hundred counts (a
    # sluggish motor behind a coarse encoder) fits its quantisation (docs/identification.md)
    assume(np.ptp(record.y) >= MIN_COUNTS * drive.count_rad)
    assert_within_tolerance(identify(record, drive), plant)


@pytest.mark.slow
def test_the_intervals_cover_the_truth_over_a_batch():
    """Coverage is a property of many fits, not of one: over 10 random motors, at least
    60 % of the (motor, parameter) 95 % intervals hold the truth (the benchmark measures
    the coverage itself: docs/benchmarks.md; the nominal 95 % is not reached)."""
    from benchmarks.identify import random_plant
    covered = []
    for seed in range(10):
        plant = random_plant(np.random.default_rng(seed), 24.0)
        fit = identify(record_of(plant, DRIVE, 20.0, seed=seed), DRIVE)
        truth = true_parameters(plant)
        covered += [fit.estimates[n].low <= truth[n] <= fit.estimates[n].high for n in PHYSICAL]
    assert np.mean(covered) >= 0.6, np.mean(covered)


def test_the_identified_scenario_reproduces_the_record(fit, record, tmp_path):
    """The written scenario, read back and its plant driven by the recorded commands behind
    its drive, gives the recorded y within 3 residual std (about 4 mrad here) RMS."""
    path = tmp_path / "motor.toml"
    path.write_text(scenario_of(fit, "motor", inertia=2.5, slope=1.3, source="test"))
    spec = load_scenario(path).runs[0]
    assert spec.drive == DRIVE
    assert spec.controller_overrides == {"input_gain_nominal": fit.value("input_gain")}
    n = record.n
    zero = [0.0] * n
    proc = PlantProcess(spec.plant, (fit.value("x1_0"), fit.value("x2_0")), 1000.0, n,
                        default_substeps(1000.0), zero.__getitem__, zero.__getitem__,
                        spec.drive)
    replay = np.empty(n)
    for k in range(n):
        replay[k] = proc.measure()
        proc.advance(proc.actuate(float(record.v[k])))
    rms = float(np.sqrt(np.mean((replay - record.y) ** 2)))
    assert rms <= 3 * fit.residual_std, (rms, fit.residual_std)
    assert true_parameters(spec.plant) == pytest.approx(
        {n: fit.value(n) for n in PHYSICAL}, rel=1e-12, abs=1e-15)
    assert identified_plant(fit, 2.5, 1.3).motor.inertia == 2.5


# ------------------------------------------------------------------- the CLI


def write_csv(path, t, v, y):
    np.savetxt(path, np.column_stack([t, v, y]), delimiter=",", header="t,v,y", comments="")
    return path


def test_cli_fits_a_csv_and_writes_a_scenario_the_tools_accept(record, tmp_path, capsys):
    csv = write_csv(tmp_path / "run.csv", record.t, record.v, record.y)
    out = tmp_path / "motor.toml"
    assert main(["identify", str(csv), "--voltage-limit", "24", "--encoder-cpr", "4096",
                 "--delay-samples", "1", "--out", str(out), "--json", "--no-progress"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["estimates"]["input_gain"]["value"] == pytest.approx(2.0, rel=0.03)
    assert set(report["estimates"]) >= set(PHYSICAL)
    # the identified motor behind its drive: the paper's controller keeps the funnel in
    # simulation (max mu|e| 0.57 here) and feasibility verifies it at 24 V (margin 0.43)
    assert main(["simulate", "--scenario", str(out), "--duration", "1", "--json",
                 "--no-progress"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert sim["runs"][0]["drive"]["voltage_limit"] == 24.0 and sim["inside_funnel"]
    assert main(["feasibility", "--scenario", str(out), "--duration", "1", "--interior", "0",
                 "--search-sims", "0", "--json", "--no-progress"]) == 0
    feasible = json.loads(capsys.readouterr().out)
    assert feasible["verdict"] == "verified"
    assert feasible["runs"][0]["necessary"]["holds"]


def write_can_log(path, record, count_rad, foreign=False):
    from ppaftc.hil import protocol as P
    proto = P.load_protocol()
    with can.Logger(str(path)) as log:
        for k in range(record.n):
            if foreign:
                msg = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
                msg.timestamp = k / record.fs_hz
                log(msg)
                continue
            seq = k % P.SEQ_MODULO
            for msg in (P.encode(proto, "Sensor", {"Sensor_Seq": seq,
                                                    **P.sensor_signals(record.y[k], count_rad)}),
                        P.encode(proto, "Command", {"Command_Seq": seq,
                                                     "Command_Voltage": record.v[k]})):
                msg.timestamp = k / record.fs_hz
                log(msg)
    return path


def test_a_can_log_reads_back_as_the_record(record, tmp_path):
    """Command v and Sensor counts of a log, matched by sequence number: the record, v to
    the frame's 2^-12 V."""
    from ppaftc.hil.identify import can_record
    part = Record(v=record.v[:2000], y=record.y[:2000], fs_hz=1000.0)
    log = write_can_log(tmp_path / "run.asc", part, DRIVE.count_rad)
    read, left_out = can_record(log, 1000.0, DRIVE.count_rad)
    assert left_out == 0 and read.n == part.n
    np.testing.assert_allclose(read.y, part.y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(read.v, part.v, rtol=0, atol=2.0 ** -13)


def text_file(path, text):
    path.write_text(text)
    return path


def bad_csv(tmp_path, t=None, v=None, y=None, n=3000):
    t = np.arange(n) / 1000.0 if t is None else t
    rng = np.random.default_rng(0)
    v = np.sin(7 * t) * 5 if v is None else v
    y = np.cumsum(rng.normal(0, 1e-3, len(t))) if y is None else y
    return write_csv(tmp_path / "bad.csv", t, v, y)


@pytest.mark.parametrize("make, fragment", [
    (lambda p: text_file(p / "e.csv", ""), "empty"),
    (lambda p: text_file(p / "h.csv", "t,v,y\n"), "empty"),
    (lambda p: text_file(p / "c.csv", "a,b\n1,2\n"), "lacks the column"),
    (lambda p: bad_csv(p, v=np.r_[np.nan, np.ones(2999)]), "NaN"),
    (lambda p: bad_csv(p, t=np.r_[0.0, 0.002, 0.001, np.arange(3, 3000) / 1000.0]),
     "not increasing"),
    (lambda p: bad_csv(p, n=200), "too short"),
    (lambda p: bad_csv(p, y=np.zeros(3000)), "never moved"),
    (lambda p: bad_csv(p, v=np.full(3000, 2.0)), "no excitation"),
    (lambda p: bad_csv(p, v=np.where(np.arange(3000) % 2, 24.0, -24.0)), "saturated throughout"),
    (lambda p: bad_csv(p, v=np.abs(np.sin(np.arange(3000) / 100.0)) + 0.1), "both directions"),
])
def test_cli_refuses_a_record_that_identifies_nothing(make, fragment, tmp_path, capsys):
    path = make(tmp_path)
    assert_refused_in_one_line(capsys, ["identify", str(path), "--voltage-limit", "24",
                                        "--no-progress"], fragment)


def test_cli_refuses_empty_and_foreign_can_logs(tmp_path, capsys):
    record = Record(v=np.zeros(50), y=np.zeros(50), fs_hz=1000.0)
    empty = tmp_path / "empty.asc"
    with can.Logger(str(empty)):
        pass
    assert_refused_in_one_line(capsys, ["identify", str(empty)], "no CAN frame")
    foreign = write_can_log(tmp_path / "foreign.asc", record, 0.0, foreign=True)
    assert_refused_in_one_line(capsys, ["identify", str(foreign)], "another bus or DBC")
    counts = write_can_log(tmp_path / "counts.asc", record, DRIVE.count_rad)
    assert_refused_in_one_line(capsys, ["identify", str(counts)], "--encoder-cpr")
    assert_refused_in_one_line(capsys, ["identify", str(counts), "--format", "blf"],
                               "must end in .blf")


def test_check_record_names_the_reason():
    t = np.arange(3000) / 1000.0
    with pytest.raises(IdentificationError, match="never moved"):
        check_record(Record(v=np.sin(t), y=np.zeros(3000), fs_hz=1000.0), DRIVE)


# ------------------------------------------------ end to end: the emulator's log


@pytest.mark.hil
@pytest.mark.slow
@needs("hub")
def test_a_log_of_the_emulator_identifies_its_motor(tmp_path, capsys):
    """``ppaftc hil run`` (emulator and PPAFTC controller as two processes over the bus,
    lockstep) on a known motor behind 24 V, 4096 counts and a one-sample delay; its CAN
    log fitted by ``ppaftc identify``: k psi/J and D/J within 1 %, f_c/J and the break
    points within 2 %, the bias within 0.01 V (measured: 0.05 %, 0.13 %, 0.07 %, 0.08 %,
    0.02 %, 0.0007 V; the emulator adds no sensor noise)."""
    import subprocess
    import sys
    from ppaftc.discrete.scenario import plant_tables, scenario_text
    tables = plant_tables(MOTOR, DRIVE)
    tables.pop("disturbance")
    scenario = tmp_path / "motor.toml"
    scenario.write_text(scenario_text("motor", "known motor", 8.0, [
        {"label": "known", "x0": [0.0, 0.0], **tables,
         "controller": {"input_gain_nominal": 2.0}}]))
    run = subprocess.run([sys.executable, "-m", "ppaftc.discrete.cli", "hil", "run",
                          "--scenario", str(scenario), "--out", str(tmp_path), "--no-plot",
                          "--no-progress"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert main(["identify", str(tmp_path / "hil-motor.asc"), "--voltage-limit", "24",
                 "--encoder-cpr", "4096", "--delay-samples", "1", "--json",
                 "--no-progress"]) == 0
    estimates = json.loads(capsys.readouterr().out)["estimates"]
    truth = true_parameters(MOTOR)
    for name, tolerance in (("input_gain", 0.01), ("damping", 0.01), ("coulomb", 0.02),
                            ("b_left", 0.02), ("b_right", 0.02)):
        assert estimates[name]["value"] == pytest.approx(truth[name], rel=tolerance), name
    assert estimates["bias"]["value"] == pytest.approx(truth["bias"], abs=0.01)


@pytest.mark.hil
@pytest.mark.slow
@needs("hub")
def test_hil_identify_records_and_fits_the_emulators_motor(tmp_path):
    """``ppaftc hil identify``: the probe, then the PD experiment sized from its fit, in
    the controller node, against the emulator of a known motor behind 24 V, 4096 counts
    and a one-sample delay, over the bus; the designed record fitted in the same
    command.  k psi/J and D/J within 2 %, f_c/J and the break points within 10 %, the
    bias within 0.05 V (the benchmark's tolerances), the range kept, the written
    scenario read back with the motor's gain."""
    import subprocess
    import sys
    from ppaftc.discrete.scenario import plant_tables, scenario_text
    tables = plant_tables(MOTOR, DRIVE)
    tables.pop("disturbance")
    scenario = tmp_path / "motor.toml"
    scenario.write_text(scenario_text("motor", "known motor", 8.0, [
        {"label": "known", "x0": [0.0, 0.0], **tables}]))
    out = tmp_path / "ident"
    run = subprocess.run([sys.executable, "-m", "ppaftc.discrete.cli", "hil", "identify",
                          "--scenario", str(scenario), "--probe-duration", "6", "--duration",
                          "12", "--angle-range", "3",
                          "--out", str(out), "--json", "--no-progress"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report == json.loads((out / "identify-motor.json").read_text())
    truth = true_parameters(MOTOR)
    for name, tolerance in (("input_gain", 0.02), ("damping", 0.02), ("coulomb", 0.10),
                            ("b_left", 0.10), ("b_right", 0.10)):
        assert report["estimates"][name]["value"] == pytest.approx(truth[name], rel=tolerance)
    assert report["estimates"]["bias"]["value"] == pytest.approx(truth["bias"], abs=0.05)
    probe, designed = report["experiment"]["probe"], report["experiment"]["designed"]
    assert probe["amplitude_v"] == 12.0 and probe["duration_s"] == 6.0
    assert probe["fit"]["input_gain"] == pytest.approx(truth["input_gain"], rel=0.05)
    for stage in (probe, designed):
        assert stage["ended_at_s"] is None and stage["max_deviation_rad"] <= 2 * 3.0
    assert designed["angle_rad"] == 3.0
    assert (out / "identify-motor-probe.asc").is_file() and report["log"] == designed["log"]
    assert report["samples"] == 12001
    assert_rendered_png(out / "identify-motor.png")
    spec = load_scenario(Path(report["scenario"])).runs[0]
    assert spec.drive == DRIVE
    assert true_parameters(spec.plant)["input_gain"] == pytest.approx(truth["input_gain"],
                                                                      rel=0.02)
