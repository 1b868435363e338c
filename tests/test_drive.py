"""The drive model, its wiring into the loop and the CLI, and the law's drive-aware parts."""
import dataclasses
import json
import math
import tomllib

import numpy as np
import pytest
from clitools import assert_refused_in_one_line

from ppaftc.discrete.arithmetic import get_arithmetic
from ppaftc.discrete.cli import main
from ppaftc.discrete.controller import (ControllerConfig, controller_init, controller_step,
                                        controller_update)
from ppaftc.discrete.drive import (DriveConfig, applied_voltage, controller_fields, delay_init,
                                   delay_push, measured_angle)
from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.plant import PlantConfig
from ppaftc.discrete.reference import ReferenceConfig
from ppaftc.discrete.errors import ScenarioError
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import load_case, parse_scenario
from ppaftc.discrete.simulate import simulate
from tools import needs


@pytest.mark.parametrize("kwargs, name", [
    ({"voltage_limit": 0.0}, "voltage_limit"), ({"voltage_limit": math.inf}, "voltage_limit"),
    ({"encoder_cpr": -1}, "encoder_cpr"), ({"encoder_cpr": 1.5}, "encoder_cpr"),
    ({"delay_samples": -1}, "delay_samples"), ({"pwm_bits": 8}, "pwm_bits"),
    ({"voltage_limit": 24.0, "pwm_bits": 1}, "pwm_bits")])
def test_bad_drives_are_rejected_by_name(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        DriveConfig(**kwargs)


def test_the_counter_reads_the_floor_in_both_directions():
    d = DriveConfig(encoder_cpr=4096)
    q = 2 * math.pi / 4096
    assert measured_angle(d, 0.3 * q) == 0.0
    assert measured_angle(d, 2.9 * q) == pytest.approx(2 * q)
    assert measured_angle(d, -0.1 * q) == pytest.approx(-q)
    x = np.linspace(-1.0, 1.0, 1001)
    err = x - np.array([measured_angle(d, float(v)) for v in x])
    assert err.min() >= -1e-15 and err.max() < q
    assert measured_angle(DriveConfig(), 0.123) == 0.123


def test_the_bridge_clamps_and_rounds_to_the_pwm_step():
    d = DriveConfig(voltage_limit=24.0, pwm_bits=4)       # 8 steps of 3 V up to the limit
    assert applied_voltage(d, 100.0) == 24.0 and applied_voltage(d, -100.0) == -24.0
    assert applied_voltage(d, 4.4) == 3.0 and applied_voltage(d, 4.6) == 6.0
    assert applied_voltage(DriveConfig(), 1e5) == 1e5


def test_the_delay_line_applies_each_command_k_samples_later():
    line = delay_init(DriveConfig(delay_samples=2))
    applied = []
    for v in (1.0, 2.0, 3.0, 4.0):
        now, line = delay_push(line, v)
        applied.append(now)
    assert applied == [0.0, 0.0, 1.0, 2.0]
    assert delay_push((), 5.0) == (5.0, ())


def test_an_ideal_drive_changes_nothing_bit_for_bit():
    assert controller_fields(DriveConfig()) == {}
    ctrl = ControllerConfig()
    a = simulate(ctrl, PlantConfig(), ReferenceConfig(), (0.5, 0.1), 0.3)
    b = simulate(ctrl, PlantConfig(), ReferenceConfig(), (0.5, 0.1), 0.3, drive=DriveConfig())
    for name in ("y", "x2", "v", "z1", "z2", "xi_hat", "D1_hat"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.mu_eff is None and np.array_equal(b.mu_eff, b.mu)


def test_the_command_never_leaves_the_limit_and_the_observer_sees_it_clamped():
    cfg = ControllerConfig(**controller_fields(DriveConfig(voltage_limit=12.0)))
    st = controller_init(cfg)
    v, nxt = controller_step(cfg, st, 0.5, (0.0, 1.0, 0.0))
    assert abs(v) == 12.0 and nxt.saturated and abs(nxt.v_unlimited) > 12.0
    # the observer integrated b_nom * 12 V, not the unlimited command
    x2_rate = (nxt.x2_hat - st.x2_hat) * cfg.fs_hz
    theta_phi = st.theta1_hat * st.x2_hat + st.theta2_hat * math.tanh(700 * st.x2_hat)
    assert x2_rate == pytest.approx(cfg.input_gain_nominal * v + theta_phi
                                    + cfg.L2 * (0.5 - st.x1_hat))


def test_no_estimate_moves_on_a_saturated_sample():
    cfg = ControllerConfig(voltage_limit=5.0)
    st = controller_init(cfg)
    st.k = 50                                     # past the start-up, prev fields as set
    _, nxt = controller_step(cfg, st, 0.4, (0.0, 1.0, 0.0))
    assert nxt.saturated
    for name in ("theta1_hat", "theta2_hat", "D1_hat", "xi_hat", "Xi_hat"):
        assert getattr(nxt, name) == getattr(st, name), name
    free = ControllerConfig(voltage_limit=5.0, anti_windup=False)
    _, moved = controller_step(free, st, 0.4, (0.0, 1.0, 0.0))
    assert moved.xi_hat != st.xi_hat


def test_the_funnel_widens_after_saturation_just_enough_and_then_returns():
    drive = DriveConfig(voltage_limit=24.0)
    ctrl = ControllerConfig(**controller_fields(drive))
    tr = simulate(ctrl, PlantConfig(), ReferenceConfig(), (-0.5, -0.1), 4.0, drive=drive)
    eff = np.abs(tr.mu_eff * tr.error)
    presc = np.abs(tr.mu * tr.error)
    assert presc.max() > 1.0                       # the prescribed funnel cannot be kept here
    assert eff.max() < ctrl.widening_z_cap + 0.01  # the enforced one is held at the cap
    assert np.array_equal(tr.mu_eff[-100:], tr.mu[-100:])   # and is prescribed again


def simulate_cli(capsys, *argv):
    code = main(["simulate", "--json", "--no-progress", *argv])
    return code, json.loads(capsys.readouterr().out)


def test_the_voltage_limit_has_one_name(capsys):
    code, report = simulate_cli(capsys, "--case", "1", "--duration", "0.5", "--voltage-limit", "24")
    assert report["runs"][0]["drive"]["voltage_limit"] == 24.0
    assert_refused_in_one_line(capsys, ["simulate", "--case", "1", "--output-limit", "24"],
                               "--output-limit")


def test_exit_code_follows_the_promised_funnel(capsys):
    # x0 = (-0.5, -0.1) leaves the prescribed funnel under 24 V but keeps the effective one
    code, rep = simulate_cli(capsys, "--case", "1", "--duration", "2", "--x0=-0.5,-0.1",
                             "--voltage-limit", "24")
    assert code == 0 and not rep["inside_funnel"] and rep["inside_effective_funnel"]
    assert rep["runs"][0]["promised_funnel"] == "effective"
    assert 0.0 < rep["funnel_recovered_s"] <= 2.0 and rep["prescribed_violation_s"] > 0.0
    assert rep["peak_command"] <= 24.0


@pytest.mark.parametrize("flag, value", [("--encoder-cpr", "-1"), ("--delay-samples", "x"),
                                         ("--pwm-bits", "8"), ("--voltage-limit", "0")])
def test_bad_drive_flags_exit_2_with_one_line(capsys, flag, value):
    try:
        code = main(["simulate", "--case", "1", "--duration", "0.1", "--no-progress",
                     f"{flag}={value}"])
    except SystemExit as exc:          # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err


def test_the_scenario_drive_table_and_its_errors():
    sc = parse_scenario({"defaults": {"drive": {"voltage_limit": 24, "encoder_cpr": 4096}},
                         "run": [{"drive": {"delay_samples": 1}}, {}]})
    assert sc.runs[0].drive == DriveConfig(voltage_limit=24, encoder_cpr=4096, delay_samples=1)
    assert sc.runs[1].drive.delay_samples == 0
    with pytest.raises(ScenarioError, match="drive"):
        parse_scenario({"run": [{"drive": {"volts": 3}}]})
    with pytest.raises(ScenarioError, match="encoder_cpr"):
        parse_scenario({"run": [{"drive": {"encoder_cpr": -5}}]})


def test_the_error_integral_moves_only_inside_its_zone_unsaturated_and_unwidened():
    from dataclasses import replace
    from ppaftc.discrete.controller import controller_update, error_integral
    cfg = ControllerConfig(voltage_limit=24.0, error_integral_gain=1000.0,
                           error_integral_limit=0.5)
    out, _ = controller_update(cfg, controller_init(cfg), 0.0, (0.0, 0.0, 0.0))
    h = cfg.period_s
    calm = replace(out, e=2e-3, z1=0.2, omega=0.0, saturated=False)
    assert error_integral(cfg, h, 0.1, calm) == pytest.approx(0.1 + h * 1000.0 * 2e-3)
    zone = cfg.error_integral_zone * cfg.funnel.epsilon          # 0.025 rad by default
    for held in (replace(calm, saturated=True), replace(calm, omega=1e-3),
                 replace(calm, e=-1.01 * zone)):
        assert error_integral(cfg, h, 0.1, held) == 0.1
    assert error_integral(cfg, h, 0.499, replace(calm, e=0.99 * zone)) == 0.5   # the limit
    assert error_integral(ControllerConfig(), h, 0.1, calm) == 0.1              # off by default


def test_the_integral_action_removes_the_tracking_error_the_encoder_gains_leave():
    """Case 1's first run on the physical drive, 8 s: the encoder's bounded gains alone
    leave a slow tracking error; the integral action (the default with an encoder) cuts it,
    and the command still never leaves the limit."""
    drive = DriveConfig(voltage_limit=24.0, encoder_cpr=4096, delay_samples=1)
    fields = controller_fields(drive)
    assert fields["error_integral_gain"] > 0
    steady = {}
    for gain in (0.0, fields["error_integral_gain"]):
        ctrl = ControllerConfig(**{**fields, "error_integral_gain": gain})
        tr = simulate(ctrl, PlantConfig(), ReferenceConfig(), (0.5, 0.1), 8.0, drive=drive)
        assert tr.diverged_at_s is None and np.all(np.abs(tr.v) <= 24.0)
        e = tr.error[tr.t >= 5.0]
        steady[gain] = (np.abs(e).max(), np.sqrt(np.mean(e ** 2)))
    without, with_integral = steady.values()
    assert with_integral[0] < 0.85 * without[0] and with_integral[1] < 0.6 * without[1], steady


OVERLOAD = """
name = "overload"
duration_s = 6.0
[defaults]
x0 = [0.5, 0.1]
drive = { voltage_limit = 24.0, encoder_cpr = 4096, delay_samples = 1 }
[defaults.fault]
bias_steps = [[4.0, 60.0], [4.3, -60.0]]
[[run]]
label = "a bias no 24 V command can hold, from 4.0 to 4.3 s"
"""


@pytest.mark.parametrize("arith, braking, back_within_s", [
    ("float", True, 1.0), ("float", None, None),
    pytest.param("fixed", True, 1.0, marks=needs("cc"))])
def test_after_an_overload_the_error_is_back_inside_within_one_second(arith, braking,
                                                                      back_within_s):
    """docs/drive.md 8: once the drive can hold the plant again (4.3 s) the error is back
    inside the prescribed funnel within 1 s with the braking curve (3.7), in float and in
    the C kernel; without it the law overshoots and takes longer.  All stay inside the
    funnel they enforce."""
    from ppaftc.discrete.arithmetic import get_arithmetic
    from ppaftc.discrete.runner import run_scenario
    extra = {} if braking else {"braking_fraction": None}
    (run,) = run_scenario(parse_scenario(tomllib.loads(OVERLOAD), "overload.toml"), 1000.0,
                          controller_extra=extra, arithmetic=get_arithmetic(arith))
    m = run.metrics
    assert m["inside_effective_funnel"] and m["max_funnel_ratio"] > 5.0   # truly overloaded
    back_after_s = m["funnel_recovered_s"] - 4.3
    if back_within_s is not None:
        assert back_after_s <= back_within_s, back_after_s
    else:
        assert back_after_s > 1.0, back_after_s


README_DRIVE = {"voltage_limit": 24.0, "encoder_cpr": 4096, "delay_samples": 1}


@pytest.mark.parametrize("arith", ["float", pytest.param("fixed", marks=needs("cc")),
                                   pytest.param("float32", marks=needs("cc"))])
def test_with_an_encoder_the_command_moves_at_most_one_slew_step_per_sample(arith):
    run = run_scenario(load_case(1), 1000.0, duration_s=1.5, drive_overrides=README_DRIVE,
                       arithmetic=get_arithmetic(arith))[1]
    cfg = run.spec.controller(1000.0)
    step = cfg.command_slew_rate / cfg.fs_hz
    # 24 V in 0.4 / (b_nom G_max) s, the inner loop being the faster one here: 2.03 V
    # per sample at 1 kHz with 4096 counts
    assert step == pytest.approx(24.0 * 0.36 * cfg.inner_gain_max / 0.4 / 1000.0)
    assert 2.0 < step < 2.1
    # trace.v is what the motor gets: with the one-sample delay 0 V first, then each
    # command one sample late, so the differences are those of the commands
    moves = np.abs(np.diff(np.concatenate(([0.0], run.trace.v))))
    # the start-up from x0 = (-0.5, -0.1) wants the rail at once: the slew limit binds
    assert moves.max() <= step + 2.0 ** -12 and moves[1:6].min() >= step - 2.0 ** -12
    assert np.abs(run.trace.v).max() <= 24.0


def test_the_inner_gain_bound_falls_as_the_smoothed_command_nears_the_rail():
    cfg = ControllerConfig(**controller_fields(DriveConfig(**README_DRIVE)))
    assert cfg.flicker_headroom == 2.0 and cfg.inner_gain_max > 0
    st = controller_init(cfg)
    st.k = 3000                                   # past the start-up
    ref = (0.0, 0.0, 0.0)

    def secant_gain(v_smooth: float) -> float:
        """The bound on |v / z2| that the law enforced: xi^2 beta^2 / eta (52)."""
        probe = dataclasses.replace(st, v_smooth=v_smooth, v_prev=0.0)
        out, _ = controller_update(dataclasses.replace(cfg, command_slew_time=None), probe,
                                   -2e-3, ref)
        gain = (probe.xi_hat * out.beta) ** 2 / out.eta
        assert abs(out.v / out.z2) <= gain * (1 + 1e-12)
        return gain
    far, half, near, rail = (secant_gain(v) for v in (0.0, 12.0, 21.0, -24.0))
    assert far == half == pytest.approx(cfg.inner_gain_max, rel=1e-12)   # |v_smooth| <= V / 2
    assert near == pytest.approx(far * 0.25, rel=1e-6)     # 2 (24 - 21) / 24 = 0.25, the floor
    assert rail == pytest.approx(far * 0.25, rel=1e-6)
    assert secant_gain(18.0) == pytest.approx(far * 0.5, rel=1e-6)


def test_a_scenario_tunes_the_drive_derived_bounds_but_not_the_drive_itself():
    sc = parse_scenario({"defaults": {"drive": README_DRIVE,
                                      "controller": {"command_slew_time": 0.8,
                                                     "inner_gain_max": 50.0}},
                         "run": [{}]})
    cfg = sc.runs[0].controller(1000.0)
    assert cfg.command_slew_time == 0.8 and cfg.inner_gain_max == 50.0
    # the outer slope's third (100 / 3 1/s) is faster than this inner loop (0.36 * 50)
    assert cfg.command_slew_rate == pytest.approx(24.0 * 100.0 / 3.0 / 0.8)
    assert cfg.voltage_limit == 24.0             # the bridge's limit, from [drive]
    assert cfg.flicker_headroom == 2.0 and cfg.encoder_count_rad == pytest.approx(2 * math.pi / 4096)


@pytest.mark.parametrize("kwargs, name", [
    ({"flicker_headroom": 2.0}, "flicker_headroom"),
    ({"flicker_headroom": -1.0, "voltage_limit": 24.0, "inner_gain_max": 90.0}, "flicker_headroom"),
    ({"flicker_headroom": 2.0, "voltage_limit": 24.0, "inner_gain_max": 90.0,
      "flicker_headroom_floor": 0.0}, "flicker_headroom_floor"),
    ({"flicker_headroom": 2.0, "voltage_limit": 24.0, "inner_gain_max": 90.0,
      "flicker_headroom_tau": math.nan}, "flicker_headroom_tau"),
    ({"command_slew_time": 0.4}, "command_slew_time"),
    ({"command_slew_time": 0.0, "voltage_limit": 24.0, "inner_gain_max": 90.0}, "command_slew_time"),
    ({"command_slew_time": math.inf, "voltage_limit": 24.0, "inner_gain_max": 90.0},
     "command_slew_time")])
def test_bad_headroom_and_slew_settings_are_rejected_by_name(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        ControllerConfig(**kwargs)


def test_a_diverged_voltage_limited_run_is_reported_not_a_traceback(tmp_path, capsys):
    """A disturbance far beyond the drive: the run diverges, so it has no recovery time; the
    report line said "inside from t = None" (a TypeError) until it said so."""
    path = tmp_path / "s.toml"
    path.write_text('duration_s = 0.05\n[[run]]\ndrive = { voltage_limit = 5.0 }\n'
                    'disturbance = { pulse_amplitude = 100000.0 }\n', encoding="utf-8")
    assert main(["simulate", "--scenario", str(path), "--fs", "200", "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert "effective funnel LEFT" in out and "the run diverged" in out


@pytest.mark.parametrize("fact, where", [("voltage_limit = 24.0", "voltage_limit"),
                                         ("delay_samples = 1", "delay_samples"),
                                         ("encoder_count_rad = 0.001", "encoder_cpr"),
                                         ("pwm_lsb = 0.5", "pwm_bits")])
def test_a_drive_fact_in_the_controller_table_is_refused_naming_the_drive_field(tmp_path, capsys,
                                                                                fact, where):
    """One name for each fact: the drive's limit, count, delay and PWM step are set in
    [drive] only; a controller table that states one (even the same value) is refused."""
    path = tmp_path / "s.toml"
    path.write_text(f"duration_s = 0.05\n[[run]]\ndrive = {{ voltage_limit = 24.0 }}\n"
                    f"controller = {{ {fact} }}\n", encoding="utf-8")
    assert_refused_in_one_line(capsys, ["simulate", "--scenario", str(path)],
                               f"set {where} in the [drive] table")
