"""The identification experiments (ppaftc_discrete/excitation.py): their test signals,
the range guard, and a motor identified from the voltage experiment's record."""
import math

import numpy as np
import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.excitation import (ABORT_RANGES, SIGNALS, Excitation, RangeGuard,
                                        VoltageExcitation, excitation_signal, simulated_record)
from ppaftc.discrete.identify import identify, true_parameters

from clitools import assert_refused_in_one_line
from profiles import examples
from test_identify import DRIVE, MOTOR

FS = 1000.0


@pytest.mark.parametrize("signal", SIGNALS)
def test_each_signal_has_peak_one_and_little_mean(signal):
    """Mean within 0.15 of the peak: the chirp's first, slowest half-cycle weighs most."""
    s = excitation_signal(signal, 20000, FS, 5.0, seed=3)
    assert s.shape == (20000,)
    assert np.max(np.abs(s)) == pytest.approx(1.0, abs=1e-9)
    assert abs(np.mean(s)) < 0.15


def test_the_prbs_is_binary_held_per_clock_and_set_by_its_seed():
    s = excitation_signal("prbs", 4000, FS, 10.0, seed=1)
    assert set(np.unique(s)) == {-1.0, 1.0}
    clock = round(FS / (2.5 * 10.0))                  # 40 samples per bit
    assert np.all(s.reshape(-1, clock) == s[::clock, None])
    assert not np.array_equal(s, excitation_signal("prbs", 4000, FS, 10.0, seed=2))


def test_a_chirp_sweeps_up_to_its_bandwidth():
    """The zero crossings of the last second are about 2 per period of the top frequency."""
    s = excitation_signal("chirp", 20000, FS, 5.0)
    crossings = np.count_nonzero(np.diff(np.signbit(s[-1000:])))
    assert 8 <= crossings <= 11                       # 5 Hz over 1 s: 10 crossings


def run_against(gain: float, damping: float, experiment, n: int, limit=24.0):
    """The experiment against a unit-inertia motor x'' = gain v - damping x2, the command
    held over each period and the period solved exactly: the commands, the angles and
    the final state."""
    h = 1.0 / FS
    decay = math.exp(-damping * h)
    rise = (1.0 - decay) / damping                  # integral of exp(-damping t) over h
    state = experiment.init(FS, limit)
    x1 = x2 = 0.0
    vs, ys = np.empty(n), np.empty(n)
    for k in range(n):
        v, state = experiment.step(state, k, x1)
        vs[k], ys[k] = v, x1
        top = gain * v / damping                    # the speed the held command tends to
        x1, x2 = x1 + rise * x2 + top * (h - rise), decay * x2 + top * (1.0 - decay)
    return vs, ys, state


# The random examples rarely leave twice the range (4 % of them did): the explicit ones
# run every branch on each run: the end reached for each signal after braking, never
# leaving the range, and braking without an abort.
@settings(max_examples=examples(4), deadline=None)
@example(amplitude=24.0, gain=50.0, damping=0.1, signal="prbs", angle_range=0.2)
@example(amplitude=24.0, gain=50.0, damping=0.1, signal="chirp", angle_range=0.2)
@example(amplitude=24.0, gain=50.0, damping=0.1, signal="multisine", angle_range=0.2)
@example(amplitude=12.0, gain=20.0, damping=1.0, signal="chirp", angle_range=0.5)
@example(amplitude=6.0, gain=5.0, damping=5.0, signal="prbs", angle_range=1.0)
@given(amplitude=st.floats(1.0, 24.0), gain=st.floats(0.5, 50.0), damping=st.floats(0.1, 20.0),
       signal=st.sampled_from(SIGNALS), angle_range=st.floats(0.2, 3.0))
def test_the_command_stays_within_the_limit_and_the_guard_holds(amplitude, gain, damping,
                                                                signal, angle_range):
    """|v| <= the limit always; outside the range and moving out the command brakes
    (its sign opposes the motion); past twice the range the experiment ends: it brakes
    while the motor moves outward, then commands 0 V to the end."""
    exp = RangeGuard(VoltageExcitation(amplitude, 3.0, angle_range, signal, 5.0), angle_range)
    vs, ys, state = run_against(gain, damping, exp, 3000)
    assert np.all(np.abs(vs) <= 24.0)
    speed = np.r_[np.zeros(5), (ys[5:] - ys[:-5]) * FS / 5]
    outward = ys * speed > 0
    end = 3000 if state.aborted_at is None else state.aborted_at
    brake = (np.abs(ys) > angle_range) & outward
    assert np.all(vs[:end][brake[:end]] == -24.0 * np.sign(speed[:end][brake[:end]]))
    event("ran to the end" if state.aborted_at is None else "aborted")
    if state.aborted_at is None:
        assert np.max(np.abs(ys)) <= ABORT_RANGES * angle_range
    else:
        k0 = state.aborted_at
        assert np.max(np.abs(ys[:k0])) <= ABORT_RANGES * angle_range < abs(ys[k0])
        stop = k0 + int(np.argmax(~outward[k0:])) if not np.all(outward[k0:]) else 3000
        assert np.all(vs[k0:stop] == -24.0 * np.sign(speed[k0:stop]))
        assert np.all(vs[stop:] == 0.0)


def test_inside_the_range_the_command_is_the_signal_around_the_p_loop():
    exp = VoltageExcitation(6.0, 1.0, 1e3, "multisine", 5.0)      # a range never left
    vs, ys, _ = run_against(2.0, 1.0, RangeGuard(exp, 1e3), 1000)
    s = excitation_signal("multisine", 1000, FS, 5.0)
    assert vs == pytest.approx(np.clip(6.0 * s - exp.kp * ys, -24.0, 24.0), abs=1e-12)
    assert exp.kp == pytest.approx(2 * 6.0 / 1e3)


def test_the_guard_runs_its_experiment_on_the_angle_from_the_start():
    """A PD experiment started at y = 5 rad sees 0: the same commands as started at 0."""
    pd = Excitation(kp=10.0, kd=1.0, angle_rad=0.5, omega_rad_s=3.0)
    guard = RangeGuard(pd, 1.0)
    at_zero = guard.init(FS, 24.0)
    at_five = guard.init(FS, 24.0)
    for k, y in enumerate(np.linspace(0.0, 0.3, 50)):
        v0, at_zero = guard.step(at_zero, k, float(y))
        v5, at_five = guard.step(at_five, k, float(y) + 5.0)
        assert v5 == pytest.approx(v0, abs=1e-9)


def test_an_experiment_out_of_reach_of_the_drive_is_refused():
    with pytest.raises(ParameterError, match="above the drive's limit"):
        VoltageExcitation(30.0, 5.0).init(FS, 24.0)
    with pytest.raises(ParameterError, match="quarter of the rate"):
        VoltageExcitation(5.0, 5.0, bandwidth_hz=300.0).init(FS, 24.0)
    with pytest.raises(ParameterError, match="unknown excitation signal"):
        VoltageExcitation(5.0, 5.0, signal="square")
    with pytest.raises(ParameterError, match="positive and finite"):
        VoltageExcitation(5.0, math.inf)
    with pytest.raises(ParameterError, match="needs the drive's voltage limit"):
        RangeGuard(VoltageExcitation(5.0, 5.0), 1.0).init(FS, None)


def test_the_voltage_experiment_identifies_a_motor():
    """In process, behind 24 V, 4096 counts, one sample of delay and 1 mrad of noise, an
    8 s record: k psi/J and D/J within 2 %, f_c/J and the break points within 10 %, the
    bias within 0.05 V (measured: 0.002 %, 0.005 %, 0.007 %, 0.005 %, 0.02 %, 0.0003 V;
    12 s gave the same, 4 s misses the break points)."""
    exp = RangeGuard(VoltageExcitation(12.0, 12.0, 3.0, "prbs", 5.0), 3.0)
    record = simulated_record(MOTOR, DRIVE, exp, 8.0, FS, 1e-3, seed=4)
    fit = identify(record, DRIVE)
    truth = true_parameters(MOTOR)
    for name, tolerance in (("input_gain", 0.02), ("damping", 0.02), ("coulomb", 0.10),
                            ("b_left", 0.10), ("b_right", 0.10)):
        assert fit.value(name) == pytest.approx(truth[name], rel=tolerance), name
    assert fit.value("bias") == pytest.approx(truth["bias"], abs=0.05)


@pytest.mark.parametrize("extra, fragment", [
    (["--amplitude", "30"], "above the drive's limit"),
    (["--bandwidth", "400"], "quarter of the rate"),
    (["--voltage-limit", "0"], "--voltage-limit"),
])
def test_hil_identify_refuses_bad_experiments_in_one_line(extra, fragment, tmp_path, capsys):
    argv = ["hil", "identify", "--case", "1", "--out", str(tmp_path), "--no-progress",
            "--voltage-limit", "24", *extra]
    assert_refused_in_one_line(capsys, argv, fragment)


def test_hil_identify_needs_a_voltage_limit(tmp_path, capsys):
    """Case 1 has no [drive] table: the ideal drive, no limit to brake with."""
    assert_refused_in_one_line(capsys, ["hil", "identify", "--case", "1", "--out",
                                        str(tmp_path), "--no-progress"], "give --voltage-limit")
