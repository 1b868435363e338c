"""The float32 kernel generated from the float law (firmware_model/float32.py): it compiles
with no double in it, follows the float64 law within its stated tolerance on golden steps
(over the drive envelope too), keeps the funnel in the closed loop, and runs on the
emulated Cortex-M4's FPU; its rational tanh is within its stated error."""
import ctypes
import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ppaftc.firmware import float32 as f32
from ppaftc.firmware import qemu
from ppaftc.firmware.ckernel import host_compiler
from ppaftc.discrete.cli import main
from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.funnel import FunnelConfig
from ppaftc.discrete.scenario import load_case
from tools import needs, require
from profiles import examples

DRIVE = {"voltage_limit": 24.0, "encoder_cpr": 4096, "delay_samples": 1}
needs_cc = needs("cc")
needs_arm = needs("arm-qemu")


def replay_case(case: int, run: int, duration_s: float, drive=None, fs: float = 1000.0,
                **controller):
    spec = load_case(case).runs[run - 1].with_drive(drive)
    cfg = spec.controller(fs, **controller)
    rows = f32.golden_rows(cfg, spec, duration_s)
    return cfg, rows, f32.replay(cfg, f32.kernel_for(cfg), rows)


@needs_cc
def test_the_host_flags_refuse_a_double_and_the_kernel_compiles_under_them(tmp_path):
    """-Wdouble-promotion -Werror is what keeps doubles out: a float times a double
    literal fails under the kernel's flags, and the generated kernel (drive law, delay of
    two, PWM step) compiles under them."""
    bad = tmp_path / "bad.c"
    bad.write_text("float f(float x) { return x * 0.5; }\n")
    res = subprocess.run([host_compiler(), *f32.CFLAGS, "-c", str(bad), "-o", str(tmp_path / "b.o")],
                         capture_output=True, text=True)
    assert res.returncode != 0 and "double" in res.stderr
    cfg = ControllerConfig(voltage_limit=24.0, pwm_lsb=24.0 / 1024, delay_samples=2,
                           encoder_count_rad=2 * np.pi / 4096, braking_fraction=1.0,
                           error_integral_gain=1000.0, inner_gain_max=50.0,
                           outer_slope_max=100.0)
    f32.write_float32_files(tmp_path / "k", cfg)
    res = subprocess.run([host_compiler(), *f32.CFLAGS, "-c", str(tmp_path / "k" / "ppaftc_kernel.c"),
                          "-o", str(tmp_path / "k.o")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    source = (tmp_path / "k" / "ppaftc_kernel.c").read_text()
    assert "double" not in source and "tanhf(" not in source.replace("ppaftc_tanhf(", "")
    assert "v_line1" in (tmp_path / "k" / "ppaftc_kernel.h").read_text()


@needs_cc
@pytest.mark.parametrize("drive", [None, DRIVE], ids=["ideal", "physical-drive"])
@pytest.mark.parametrize("case", [1, 5])
def test_golden_steps_replay_within_the_tolerance(case, drive):
    cfg, rows, res = replay_case(case, 1, 5.0, drive)
    assert res.steps == 5001
    assert res.outside == 0, res
    # and it is not the tolerance that does the work: the replay is far closer than it
    assert res.max_share < 1 / 3
    # a command off by twice the tolerance would be seen at every step
    shifted = [r[:5] + (r[5] + 2 * res.tolerance_v,) + r[6:] for r in rows]
    assert f32.replay(cfg, f32.kernel_for(cfg), shifted).outside == len(rows)


@needs_cc
@pytest.mark.slow
def test_golden_steps_of_every_case_replay_within_the_tolerance():
    for case in range(1, 8):
        for run in range(1, len(load_case(case).runs) + 1):
            for drive in (None, DRIVE):
                res = replay_case(case, run, 20.0, drive)[2]
                assert res.outside == 0, (case, run, drive, res)


ENVELOPE = dict(limit=st.floats(12.0, 48.0), cpr=st.integers(1024, 65536),
                delay=st.integers(0, 1), fs=st.sampled_from([1000.0, 4000.0]),
                case=st.sampled_from([1, 3, 5]), integral=st.booleans())


def assert_the_generator_follows_the_law(limit, cpr, delay, fs, case, integral):
    """Within the tolerance over the run, or, where the law itself amplifies its rounding
    beyond it (a fine encoder raises the gain bound, and the anti-windup and the widening
    switch on |v| > V: at 31 V, 51,073 counts and 4 kHz the run's commands drifted 3.3 V
    apart, the integer kernel's 0.6 V), within it at every step from the kernel's own
    state: the kernel computes the law."""
    drive = {"voltage_limit": limit, "encoder_cpr": cpr, "delay_samples": delay}
    extra = {} if integral else {"error_integral_gain": 0.0}
    cfg, rows, res = replay_case(case, 1, 1.0, drive, fs, **extra)
    if res.outside:
        stepwise = f32.replay_stepwise(cfg, f32.kernel_for(cfg), rows)
        assert stepwise.outside == 0, (cfg, res, stepwise)


# An example compiles its own kernel (the drive's constants are in the source): the fast
# tier draws a quarter of the profile's count, the slow tier the count.
@needs_cc
@settings(max_examples=examples(1 / 4))
@given(**ENVELOPE)
def test_the_generator_follows_the_law_over_the_drive_envelope(**drawn):
    assert_the_generator_follows_the_law(**drawn)


@needs_cc
@pytest.mark.slow
@settings(max_examples=examples(1))
@given(**ENVELOPE)
def test_the_generator_follows_the_law_over_more_of_the_drive_envelope(**drawn):
    assert_the_generator_follows_the_law(**drawn)


@needs_cc
def test_from_its_own_state_the_kernel_follows_the_law_where_the_run_drifts_apart():
    """The example above: the run leaves the tolerance (the law's own sensitivity), no step
    does; and a kernel that computes another law (a gain bound 10 % higher) fails the
    stepwise check."""
    drive = {"voltage_limit": 30.994658917046333, "encoder_cpr": 51073, "delay_samples": 1}
    cfg, rows, res = replay_case(5, 1, 1.0, drive, 4000.0)
    stepwise = f32.replay_stepwise(cfg, f32.kernel_for(cfg), rows)
    assert res.outside > 0 and stepwise.outside == 0
    assert stepwise.max_abs_error < 0.5 * stepwise.tolerance_v < res.max_abs_error
    other = dataclasses.replace(cfg, inner_gain_max=cfg.inner_gain_max * 1.1)
    assert f32.replay_stepwise(cfg, f32.kernel_for(other), rows).outside > 0


@needs_cc
def test_every_switch_of_the_law_is_generated_faithfully():
    """PWM rounding (rintf), a delay of two, the polynomial funnel, encoder interpolation,
    both deadbands, no anti-windup, the integral action and the braking curve at once."""
    base = load_case(3).runs[1].with_drive({"voltage_limit": 12.0, "encoder_cpr": 1024,
                                            "delay_samples": 2, "pwm_bits": 8})
    spec = dataclasses.replace(base, funnel=FunnelConfig(form="polynomial", p=3,
                                                         settling_time_s=2.0))
    cfg = spec.controller(2000.0, encoder_interpolation=True, error_deadband=1e-4,
                                innovation_deadband=1e-4, anti_windup=False,
                                braking_fraction=0.3, braking_release=0.05)
    assert cfg.pwm_lsb > 0 and cfg.error_integral_gain > 0
    rows = f32.golden_rows(cfg, spec, 3.0)
    res = f32.replay(cfg, f32.kernel_for(cfg), rows)
    assert res.steps == 6001 and res.outside == 0, res
    assert res.tolerance_v == pytest.approx(0.12 + cfg.pwm_lsb)
    assert "rintf(" in f32.kernel_texts(cfg)[f32.KERNEL_SOURCE_NAME]


@needs_cc
def test_the_float32_kernel_keeps_the_funnel_in_the_closed_loop(capsys):
    flags = ["--case", "1", "--voltage-limit", "24", "--encoder-cpr", "4096",
             "--delay-samples", "1", "--duration", "6", "--json"]
    results = {}
    for arith in ("float", "float32"):
        assert main(["simulate", *flags, "--arith", arith]) == 0
        results[arith] = json.loads(capsys.readouterr().out)
    a, b = results["float"], results["float32"]
    assert b["arith"] == "float32" and b["inside_effective_funnel"]
    assert b["peak_command"] <= 24.0
    assert b["max_effective_funnel_ratio"] == pytest.approx(a["max_effective_funnel_ratio"], abs=1e-3)
    assert b["steady_rms_command"] == pytest.approx(a["steady_rms_command"], rel=1e-2)


def test_the_literal_law_is_refused_in_one_line():
    with pytest.raises(ParameterError, match="discrete law"):
        f32.trace_step(ControllerConfig(law="literal"))


# The floats of [2^-12, 12] by bit pattern, every `step`-th one (in C: about 1.3e8 values
# for step 1, a few seconds); below 2^-12 tanh(x) = x to within x^3/3 < 3e-11, checked
# on a sparse grid.
TANH_SWEEP = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>
#include "ppaftc_kernel.c"
float shim_tanhf(float x) { return ppaftc_tanhf(x); }
double shim_sweep(uint32_t lo, uint32_t hi, uint32_t step, uint32_t *worst_bits)
{
    double worst = 0.0;
    for (uint32_t b = lo; b < hi; b += step) {
        float x;
        memcpy(&x, &b, sizeof x);
        const double err = fabs((double)ppaftc_tanhf(x) - tanh((double)x));
        if (err > worst) {
            worst = err;
            *worst_bits = b;
        }
    }
    return worst;
}
"""


def float_bits(x: float) -> int:
    return int(np.array(x, dtype=np.float32).view(np.uint32))


@pytest.fixture(scope="module")
def tanh_shim(tmp_path_factory):
    """The generated kernel's ppaftc_tanhf and a sweep of its error, built once."""
    require("cc")
    where = tmp_path_factory.mktemp("tanh")
    f32.write_float32_files(where, ControllerConfig())
    shim = where / "shim.c"
    shim.write_text(TANH_SWEEP)
    lib = where / "libshim.so"
    subprocess.run([host_compiler(), *f32.HOST_FLAGS, "-o", str(lib), str(shim), "-lm"], check=True)
    so = ctypes.CDLL(str(lib))
    so.shim_tanhf.restype, so.shim_tanhf.argtypes = ctypes.c_float, [ctypes.c_float]
    so.shim_sweep.restype = ctypes.c_double
    so.shim_sweep.argtypes = [ctypes.c_uint32, ctypes.c_uint32, ctypes.c_uint32,
                              ctypes.POINTER(ctypes.c_uint32)]
    return so


def tanh_error(so, step: int) -> float:
    """The largest error over every ``step``-th float of [2^-12, 12], checked within the
    stated bound."""
    worst_bits = ctypes.c_uint32(0)
    worst = so.shim_sweep(float_bits(2.0 ** -12), float_bits(12.0) + 1, step,
                          ctypes.byref(worst_bits))
    at = float(np.array(worst_bits.value, dtype=np.uint32).view(np.float32))
    assert worst <= f32.TANH_MAX_ERROR, f"{worst:.3g} at x = {at!r}"
    return worst


@needs_cc
def test_the_rational_tanh_is_within_its_stated_error(tanh_shim):
    """Every 101st float of [2^-12, 12] (1.3 million; the slow tier sweeps them all), the
    tiny ones, saturation and oddness."""
    tanh_error(tanh_shim, 101)
    fn = tanh_shim.shim_tanhf
    tiny = np.geomspace(1e-30, 2.0 ** -12, 400).astype(np.float32)
    got = np.array([fn(float(x)) for x in tiny])
    assert np.max(np.abs(got - np.tanh(tiny.astype(np.float64)))) <= f32.TANH_MAX_ERROR
    xs = np.linspace(-12, 12, 48001).astype(np.float32)
    got = np.array([fn(float(x)) for x in xs])
    assert np.all(np.abs(got) <= 1.0) and fn(20.0) == 1.0 and fn(-20.0) == -1.0
    assert np.array_equal(got, -got[::-1])      # odd


@needs_cc
@pytest.mark.slow
def test_the_rational_tanh_is_within_its_stated_error_on_every_float(tanh_shim):
    """... and the stated bound is no looser than 10 % above the largest error."""
    assert tanh_error(tanh_shim, 1) > 0.9 * f32.TANH_MAX_ERROR


@needs_arm
@pytest.mark.slow
def test_the_float32_kernel_runs_on_the_m4_fpu_within_the_tolerance(tmp_path, capsys):
    out = tmp_path / "fw"
    assert main(["export", "--out", str(out), "--case", "1", "--arith", "float32",
                 "--target", "cortex-m4", "--golden-duration", "2", "--no-progress",
                 "--voltage-limit", "24", "--encoder-cpr", "4096", "--delay-samples", "1"]) == 0
    capsys.readouterr()
    run = out / "run1"
    image = qemu.build(run, "cortex-m4", image="harness_f32")
    assert image.forbidden_helpers == ()          # no soft-float, no double
    result = qemu.run_float32(run)
    assert result.exit_status == 0, result.output
    assert result.steps == 2001 and result.outside == 0
    assert 0 < result.max_error_uv < result.tolerance_uv
    assert 200 < result.instructions_per_step < 2000
    # the harness fails a wrong command: a golden file with every command moved by 2 tolerances
    data = bytearray((run / f32.GOLDEN_BIN_NAME).read_bytes())
    rows = np.frombuffer(bytes(data[20:]), dtype="<f4").reshape(-1, 5).copy()
    tolerance = np.frombuffer(bytes(data[16:20]), dtype="<f4")[0]
    rows[:, 4] += 2 * tolerance
    Path(run / f32.GOLDEN_BIN_NAME).write_bytes(bytes(data[:20]) + rows.tobytes())
    bad = qemu.run_float32(run)
    assert bad.exit_status == 1 and bad.outside == 2001


@needs_arm
@pytest.mark.slow
def test_on_the_m3_the_float32_kernel_is_soft_float_and_gives_the_m4_fpus_commands(tmp_path,
                                                                                  capsys):
    """The M3 has no FPU: its build calls libgcc's helpers.  IEEE single precision, with the
    same correctly rounded sqrtf, gives the same commands as the M4's FPU (max error alike)."""
    out = tmp_path / "fw"
    assert main(["export", "--out", str(out), "--case", "1", "--arith", "float32",
                 "--target", "cortex-m3", "--golden-duration", "1", "--no-progress"]) == 0
    capsys.readouterr()
    run = out / "run1"
    assert "cortex-m3" in (run / qemu.RUN_SCRIPT).read_text()
    image = qemu.build(run, "cortex-m3", image="harness_f32")
    assert {"__aeabi_fmul", "__aeabi_fadd", "__aeabi_fdiv"} <= set(image.forbidden_helpers)
    soft, fpu = qemu.run_float32(run, target="cortex-m3"), qemu.run_float32(run)
    assert soft.exit_status == 0 and soft.steps == 1001 and soft.outside == 0, soft.output
    assert soft.max_error_uv == fpu.max_error_uv
    # the helpers are counted: several times the FPU's instructions per step
    assert soft.instructions_per_step > 5 * fpu.instructions_per_step
