"""The exported C kernel: strict C99 build, Cortex-M4 build, export files, golden vectors,
and bit-exactness with the Python model on hostile inputs and at 10 kHz."""
import json
import random
import shutil
import subprocess
from pathlib import Path

import pytest

from firmware_model.ckernel import ARM_FLAGS, CKernel, build_shared, host_compiler
from firmware_model.coefficients import derive_coefficients
from firmware_model.export import golden_rows, read_golden
from firmware_model.model import STATE_FIELDS, state_init, state_ints, step_q
from ppaftc_discrete.cli import main
from ppaftc_discrete.controller import ControllerConfig
from ppaftc_discrete.funnel import FunnelConfig
from ppaftc_discrete.scenario import load_case

needs_cc = pytest.mark.skipif(host_compiler() is None, reason="no C compiler")


@needs_cc
@pytest.mark.parametrize("cfg", [
    ControllerConfig(), ControllerConfig(fs_hz=10000.0, output_limit=50.0),
    ControllerConfig(funnel=FunnelConfig(form="polynomial", p=3), c1=10.0)],
    ids=["default", "10kHz-limited", "polynomial"])
def test_kernel_matches_python_on_hostile_inputs(cfg, tmp_path):
    """Random, jumping, saturating measurements: every path (guard, clamps, limits)."""
    kernel = CKernel(build_shared(cfg, tmp_path))
    st = state_init(derive_coefficients(cfg))
    rng = random.Random(7)
    for k in range(3000):
        big = rng.random() < 0.05
        y = rng.randint(-(1 << 31), (1 << 31) - 1) if big else rng.randint(-(1 << 25), 1 << 25)
        ref = [rng.randint(-(1 << 24), 1 << 24) for _ in range(3)]
        v, st = step_q(st, y, *ref)
        assert kernel.step(y, *ref) == v, k
        assert kernel.state_ints() == state_ints(st), k
    assert st.sat_events > 0          # the hostile inputs did reach the saturating paths


@needs_cc
@pytest.mark.parametrize("case", range(1, 8))
def test_kernel_matches_python_at_10khz(case, tmp_path):
    for i, spec in enumerate(load_case(case).runs):
        cfg = spec.controller(10000.0)
        kernel = CKernel(build_shared(cfg, tmp_path / f"run{i}"))
        for row in golden_rows(cfg, spec, 0.2):
            assert kernel.step(*row[1:5]) == row[5]
            assert tuple(kernel.state_ints().values()) == row[6:]


def test_export_writes_the_documented_files(tmp_path, capsys):
    out = tmp_path / "fw"
    assert main(["export", "--out", str(out), "--case", "1", "--golden-duration", "0.5",
                 "--no-progress"]) == 0
    for run in ("run1", "run2"):
        names = {p.name for p in (out / run).iterdir()}
        assert {"ppaftc_coefficients.h", "ppaftc_coefficients.json", "ppaftc_kernel.h",
                "ppaftc_kernel.c", "golden_vectors.csv"} <= names
    cfg = load_case(1).runs[0].controller(1000.0)
    coef = derive_coefficients(cfg)
    data = json.loads((out / "run1" / "ppaftc_coefficients.json").read_text())
    assert {k: v["q"] for k, v in data["coefficients"].items()} == coef.q
    assert data["tanh_table"]["values_q30"] == list(coef.tanh)
    header = (out / "run1" / "ppaftc_coefficients.h").read_text()
    c1 = next(c for c in coef.coefs if c.name == "c1")
    assert f"#define PPAFTC_C1 ((int32_t){c1.q})  /* 25.5, Q{31 - c1.frac}.{c1.frac}:" in header


@needs_cc
def test_golden_vectors_replay_in_python_and_c(tmp_path, capsys):
    out = tmp_path / "fw"
    assert main(["export", "--out", str(out), "--case", "7", "--golden-duration", "1",
                 "--no-progress"]) == 0
    for i, spec in enumerate(load_case(7).runs, start=1):
        run_dir = out / f"run{i}"
        lib = run_dir / "lib.so"
        subprocess.run([host_compiler(), "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2",
                        "-fPIC", "-shared", "-o", str(lib), str(run_dir / "ppaftc_kernel.c")],
                       check=True)
        kernel = CKernel(lib)
        st = state_init(derive_coefficients(spec.controller(1000.0)))
        rows = read_golden(run_dir / "golden_vectors.csv")
        assert len(rows) == 1001
        for row in rows:
            inputs = (row["y"], row["yd"], row["dyd"], row["ddyd"])
            v, st = step_q(st, *inputs)
            assert v == row["v"] == kernel.step(*inputs)
            expected = {name: row[name] for name in STATE_FIELDS}
            assert state_ints(st) == expected == kernel.state_ints()


@pytest.mark.parametrize("argv, fragment", [
    (["export"], "required"),
    (["export", "--out", "/dev/null"], "not a directory"),
    (["export", "--out", "/tmp/x", "--fs", "0"], "positive number"),
    (["export", "--out", "/tmp/x", "--case", "8"], "there is no case 8"),
])
def test_export_bad_input_one_line_exit_2(capsys, argv, fragment):
    with pytest.raises(SystemExit) as info:
        raise SystemExit(main(argv))
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1


def test_export_rejects_a_config_that_does_not_fit_the_formats():
    from ppaftc_discrete.errors import ParameterError
    with pytest.raises(ParameterError, match="barrier_guard"):
        derive_coefficients(ControllerConfig(barrier_guard=1e-5))


ARM_CC = shutil.which("arm-none-eabi-gcc")


@pytest.mark.skipif(ARM_CC is None, reason="arm-none-eabi-gcc not installed")
def test_kernel_builds_for_cortex_m4_without_float_helpers(tmp_path):
    from firmware_model.export import write_controller_files
    write_controller_files(tmp_path, ControllerConfig())
    obj = tmp_path / "ppaftc_kernel.o"
    res = subprocess.run([ARM_CC, *ARM_FLAGS, "-c", "-o", str(obj),
                          str(tmp_path / "ppaftc_kernel.c")], capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    nm = shutil.which("arm-none-eabi-nm")
    assert nm is not None
    symbols = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout
    assert "ppaftc_step" in symbols
    assert not [s for s in symbols.split() if s.startswith(("__aeabi_f", "__aeabi_d"))]
