"""The exit-code contract of every command on bad input.

Bad input (a flag, a scenario field, a file) gets exit 2 and exactly one line
on stderr naming the flag, the field or the file, never a traceback, and it is
refused before any work starts.  Exit 1 is kept for a run that left the funnel
or diverged.  A table of concrete malformed invocations, then hypothesis
properties over generated scenario files and argument lists.

Commands run in process through ``ppaftc.discrete.cli.main``; the work behind
each command (simulation, sweep, export, HIL launcher, node bus) is replaced by
a function that fails the test, so that an error found only after the work has
started shows as such.
"""
from __future__ import annotations

import dataclasses
import io
import json
import os
import subprocess
import sys
from contextlib import redirect_stderr, redirect_stdout

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ppaftc.firmware.ckernel
import ppaftc.firmware.export
import ppaftc.hil.cli
import ppaftc.hil.nodes
import ppaftc.hil.launcher
import ppaftc.discrete.compare
import ppaftc.discrete.figures
import ppaftc.discrete.runner
import ppaftc.discrete.sweep
from ppaftc.discrete.cli import main
from ppaftc.discrete.controller import ControllerConfig
from ppaftc.discrete.funnel import FunnelConfig
from ppaftc.discrete.plant import DeadZoneConfig, DisturbanceConfig, FaultConfig, MotorConfig
from ppaftc.discrete.reference import ReferenceConfig
from profiles import examples


class WorkStarted(Exception):
    """Raised in place of a command's real work."""


WORK = [(ppaftc.discrete.runner, "run_scenario"), (ppaftc.discrete.compare, "compare_controllers"),
        (ppaftc.discrete.sweep, "sweep"), (ppaftc.discrete.figures, "make_figures"),
        (ppaftc.firmware.export, "write_controller_files"), (ppaftc.firmware.ckernel, "golden_rows"),
        (ppaftc.hil.launcher, "run_launcher"), (ppaftc.hil.nodes, "node_bus")]


def _refuse_work(*args, **kwargs):
    raise WorkStarted


def invoke(argv: list[str]) -> tuple[object, str]:
    """(exit code, stderr) of ``ppaftc ARGV`` run in this process; "work" when
    the command got past its checks to the (replaced) work."""
    err = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        except WorkStarted:
            code = "work"
    return code, err.getvalue()


def assert_refused(code, err: str, fragment: str) -> None:
    assert code == 2, f"exit {code}, stderr {err!r}"
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"{len(lines)} lines on stderr: {err!r}"
    assert "Traceback" not in err
    assert fragment in lines[0], f"{fragment!r} not named in {lines[0]!r}"


# --- files the invocations name ------------------------------------------------

SCENARIOS = {   # name -> body; each is refused
    "duration_huge": "duration_s = 1e308\n",
    "duration_bool": "duration_s = true\n",
    "duration_zero": "duration_s = 0.0\n",
    "duration_inf": "duration_s = inf\n",
    "inertia_bool": "[[run]]\nmotor = { inertia = true }\n",
    "inertia_str": "[[run]]\nmotor = { inertia = \"1\" }\n",
    "inertia_overflow": "[[run]]\nmotor = { inertia = 1e400 }\n",
    "seed_negative": "[[run]]\ndisturbance = { seed = -1 }\n",
    "seed_fraction": "[[run]]\ndisturbance = { seed = 1.5 }\n",
    "seed_bool": "[[run]]\ndisturbance = { seed = true }\n",
    "bias_steps_text": "[[run]]\nfault = { bias_steps = [[1.0, \"a\"]] }\n",
    "bias_steps_short": "[[run]]\nfault = { bias_steps = [[1.0]] }\n",
    "bias_steps_scalar": "[[run]]\nfault = { bias_steps = 3 }\n",
    "bias_steps_bool": "[[run]]\nfault = { bias_steps = [[true, 1.0]] }\n",
    "x_hat0_text": "[[run]]\ncontroller = { x_hat0 = \"ab\" }\n",
    "x_hat0_bool": "[[run]]\ncontroller = { x_hat0 = [1.0, true] }\n",
    "x_hat0_nested": "[[run]]\ncontroller = { x_hat0 = [[1.0], [2.0]] }\n",
    "c1_bool": "[[run]]\ncontroller = { c1 = true }\n",
    "c1_text": "[[run]]\ncontroller = { c1 = \"25\" }\n",
    "x0_bool": "[[run]]\nx0 = [true, 0.1]\n",
    "x0_text": "[[run]]\nx0 = \"ab\"\n",
    "x0_deep": "[[run]]\nx0 = " + "[" * 100_000 + "]" * 100_000 + "\n",
    "x0_deep_20": "[[run]]\nx0 = " + "[" * 20 + "]" * 20 + "\n",
    "noise_bool": "[[run]]\nsensor_noise_std = true\n",
    "funnel_p_fraction": "[[run]]\nfunnel = { form = \"polynomial\", p = 2.5 }\n",
    "funnel_ts_bool": "[[run]]\nfunnel = { settling_time_s = true }\n",
    "funnel_form_list": "[[run]]\nfunnel = { form = [1] }\n",
    "funnel_ts_huge": "[[run]]\nfunnel = { settling_time_s = 1e308 }\n",
    "funnel_ts_tiny": "[[run]]\nfunnel = { form = \"polynomial\", settling_time_s = 1e-320 }\n",
    "funnel_rho_tiny": "[[run]]\nfunnel = { rho = 1e-320 }\n",
    "funnel_eps_tiny": "[[run]]\nfunnel = { epsilon = 1e-320 }\n",
    "reference_text": "[[run]]\nreference = { amplitude = \"a\" }\n",
    "name_number": "name = 5\n",
    "name_path": "name = \"../../escape\"\n",
    "label_number": "[[run]]\nlabel = 3\n",
    "run_scalar": "run = 5\n",
    "not_toml": "this is = = not toml\n",
}
SCENARIO_FIELD = {  # what the message must name
    "duration_huge": "duration_s", "duration_bool": "duration_s", "duration_zero": "duration_s",
    "duration_inf": "duration_s", "inertia_bool": "inertia", "inertia_str": "inertia",
    "inertia_overflow": "inertia", "seed_negative": "seed", "seed_fraction": "seed",
    "seed_bool": "seed", "bias_steps_text": "bias_steps", "bias_steps_short": "bias_steps",
    "bias_steps_scalar": "bias_steps", "bias_steps_bool": "bias_steps",
    "x_hat0_text": "x_hat0", "x_hat0_bool": "x_hat0", "x_hat0_nested": "x_hat0",
    "c1_bool": "c1", "c1_text": "c1", "x0_bool": "x0", "x0_text": "x0", "x0_deep": "nested",
    "x0_deep_20": "nested", "noise_bool": "sensor_noise_std", "funnel_p_fraction": "funnel.p",
    "funnel_ts_bool": "settling_time_s", "funnel_form_list": "funnel.form",
    "funnel_ts_huge": "settling_time_s", "funnel_ts_tiny": "settling_time_s",
    "funnel_rho_tiny": "rho", "funnel_eps_tiny": "epsilon",
    "reference_text": "amplitude", "name_number": "name", "name_path": "name",
    "label_number": "label", "run_scalar": "[[run]]", "not_toml": "not valid TOML",
}
LOG_SUFFIXES = (".asc", ".csv", ".trc", ".blf", ".log")


@pytest.fixture(scope="module")
def paths(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("contract")
    p = {"dir": str(d), "missing": str(d / "missing.toml")}
    for name, body in SCENARIOS.items():
        (d / f"{name}.toml").write_text(body, encoding="utf-8")
        p[name] = str(d / f"{name}.toml")
    (d / "non_utf8.toml").write_bytes(b'name = "\xff\xfe"\n')
    (d / "huge.toml").write_text("# " + "x" * (1 << 20) + "\n")
    os.mkfifo(d / "fifo.toml")
    (d / "existing.txt").write_text("not a directory\n")
    (d / "subdir").mkdir()
    p.update(non_utf8=str(d / "non_utf8.toml"), huge=str(d / "huge.toml"),
             fifo=str(d / "fifo.toml"), existing=str(d / "existing.txt"),
             subdir=str(d / "subdir"))
    for suffix in LOG_SUFFIXES:
        kind = suffix.lstrip(".")
        (d / f"garbage{suffix}").write_bytes(bytes(range(7, 256, 3)) * 4)
        (d / f"text{suffix}").write_text("hello\nworld 1 2 3\n")
        (d / f"nonutf8{suffix}").write_bytes(b"\xff\xfe\x80 bad\n")
        for stem in ("garbage", "text", "nonutf8"):
            p[f"{stem}_{kind}"] = str(d / f"{stem}{suffix}")
    (d / "garbage.dbc").write_text("garbage\n")
    (d / "nosensor.dbc").write_text('VERSION ""\n')
    p.update(garbage_dbc=str(d / "garbage.dbc"), nosensor_dbc=str(d / "nosensor.dbc"))
    for name, text, mode in (("bad", "not hex\n", 0o600), ("open", "00" * 16 + "\n", 0o644),
                             ("good", "00" * 16 + "\n", 0o600)):
        (d / f"{name}.key").write_text(text)
        os.chmod(d / f"{name}.key", mode)
        p[f"{name}_key"] = str(d / f"{name}.key")
    return p


# (argv with {placeholders} of ``paths``, what the one line must name)
SIMULATE = [["simulate", "--case", "1"] + a for a in (
    ["--fs", "1e308"], ["--fs", "1e-320"], ["--fs", "inf"], ["--fs", "nan"], ["--fs", "-1"],
    ["--fs", "0"], ["--fs", "abc"], ["--fs", ""], ["--fs", "1e400"], ["--fs", "true"],
    ["--duration", "1e308"], ["--duration", "inf"], ["--duration", "nan"], ["--duration", "0"],
    ["--duration", "-2"], ["--duration", "x"], ["--duration", "1e9"],
    ["--fs", "0.01", "--duration", "1e6"], ["--fs", "1e12"],
    ["--x0", "1,nan"], ["--x0", "1"], ["--x0", "a,b"], ["--x0", "1,2,3"], ["--x0", "1e400,0"],
    ["--voltage-limit", "0"], ["--voltage-limit", "inf"], ["--voltage-limit", "true"],
    ["--law", "fast"], ["--arith", "double"],
    ["--plot", "{dir}/x.xyz"], ["--plot", "{dir}/noext"], ["--plot", "{dir}/no-such-dir/x.png"],
    ["--plot", "{subdir}"], ["--plot", "{fifo}"])]
TABLE = [(argv, next(a for a in argv if a.startswith("--") and a not in ("--case",)))
         for argv in SIMULATE]
TABLE += [(["simulate", "--case", c], "--case") for c in ("0", "8", "1.5", "true", "abc", "")]
TABLE += [(["simulate", "--scenario", "{%s}" % name], field)
          for name, field in SCENARIO_FIELD.items()]
TABLE += [(["simulate", "--scenario", "{%s}" % name], fragment) for name, fragment in (
    ("fifo", "not a regular file"), ("subdir", "not a regular file"),
    ("missing", "not found"), ("non_utf8", "not valid UTF-8"), ("huge", "limit"))]
TABLE += [(["simulate", "--scenario", "/dev/zero"], "not a regular file"),
          (["simulate"], "required"), (["simulate", "--case", "1", "--bogus"], "--bogus")]
TABLE += [(["sweep", "--n", "2"] + a, flag) for a, flag in (
    (["--seed", "-1"], "--seed"), (["--seed", "1.5"], "--seed"), (["--seed", "abc"], "--seed"),
    (["--n", "0"], "--n"), (["--n", "1.5"], "--n"), (["--worst", "0"], "--worst"),
    (["--duration", "1e308"], "--duration"), (["--fs", "1e308"], "--fs"),
    (["--fs", "1e-320"], "--fs"), (["--out", "{existing}"], "--out"),
    (["--out", "{existing}/below"], "--out"), (["--plot", "{dir}/x.xyz"], "--plot"),
    (["--arith", "double"], "--arith"))]
TABLE += [(["compare", "--case", "2"] + a, flag) for a, flag in (
    (["--plot", "{dir}/x.xyz"], "--plot"), (["--fs", "1e308"], "--fs"),
    (["--duration", "1e308"], "--duration"), (["--fs", "nan"], "--fs"))]
TABLE += [(["compare", "--scenario", "{duration_huge}"], "duration_s")]
TABLE += [(["figures"] + a, flag) for a, flag in (
    (["--out", "{existing}"], "--out"), (["--fs", "1e308"], "--fs"), (["--fs", "1e-320"], "--fs"),
    (["--duration", "inf"], "--duration"))]
TABLE += [(["export"] + a, flag) for a, flag in (
    (["--out", "{dir}/fw", "--fs", "1e308"], "--fs"), (["--out", "{dir}/fw", "--fs", "1e-320"], "--fs"),
    (["--out", "{existing}"], "--out"),
    (["--out", "{dir}/fw", "--case", "9"], "--case"),
    (["--out", "{dir}/fw", "--case", "1", "--fs", "1e308"], "--fs"),
    (["--out", "{dir}/fw", "--case", "1", "--golden-duration", "1e308"], "--golden-duration"),
    (["--out", "{dir}/fw", "--scenario", "{seed_negative}"], "seed"), ([], "--out"))]
TABLE += [(["hil", "run", "--case", "1"] + a, flag) for a, flag in (
    (["--out", "{existing}"], "--out"), (["--log", "{dir}/no-such-dir/x.asc"], "--log"),
    (["--log", "{subdir}"], "--log"), (["--fs", "1e308"], "--fs"),
    (["--duration", "1e308"], "--duration"), (["--fault-seed", "-1"], "--fault-seed"),
    (["--drop", "101"], "--drop"), (["--delay-ms", "nan"], "--delay-ms"),
    (["--mode", "fast"], "--mode"), (["--watchdog", "0"], "--watchdog"),
    (["--rt-priority", "100"], "--rt-priority"), (["--rt-priority", "0"], "--rt-priority"))]
TABLE += [(["hil", "run", "--scenario", "{duration_huge}"], "duration_s")]
TABLE += [(["hil", node, "--case", "1"] + a, flag) for node in ("emulator", "controller")
          for a, flag in ((["--fault-seed", "1.5"], "--fault-seed"), (["--dbc", "{subdir}"], "--dbc"),
                          (["--dbc", "{garbage_dbc}"], "garbage.dbc"), (["--run", "3"], "run"),
                          (["--fs", "1e-320"], "--fs"))]
# The scenario of a run configuration (hil/runconfig.read_scenario) gets the
# same file checks as every command's: no hang on a FIFO or /dev/zero.
TABLE += [(["hil", node, "--no-auth", "--scenario", scenario], fragment)
          for node in ("emulator", "controller")
          for scenario, fragment in (
              ("{fifo}", "not a regular file"), ("/dev/zero", "not a regular file"),
              ("{huge}", "limit"), ("{non_utf8}", "not valid UTF-8"), ("{missing}", "not found"),
              ("{x0_deep}", "nested"), ("{not_toml}", "not valid TOML"))]
TABLE += [(["hil", "node", "emulator", "--config", config], fragment) for config, fragment in (
    ("{fifo}", "not a regular file"), ("{non_utf8}", "not valid UTF-8"),
    ("{existing}", "not a valid run configuration"))]
TABLE += [(["hil", "emulator", "--case", "1"] + a, flag) for a, flag in (
    (["--duration", "1e308"], "--duration"), (["--trace", "{dir}/no-such-dir/x.npz"], "--trace"))]
TABLE += [(["hil", "decode", "{%s_%s}" % (stem, s.lstrip("."))], f"{stem}{s}")
          for stem in ("garbage", "text", "nonutf8") for s in LOG_SUFFIXES]
TABLE += [(["hil", "decode"] + a, fragment) for a, fragment in (
    (["{missing}"], "no such file"), (["{subdir}"], "not a regular file"),
    (["{fifo}"], "not a regular file"), (["--dbc", "{missing}", "{text_asc}"], "--dbc"),
    (["--dbc", "{subdir}", "{text_asc}"], "--dbc"),
    (["--dbc", "{garbage_dbc}", "{text_asc}"], "garbage.dbc"),
    (["--dbc", "{nosensor_dbc}", "{text_asc}"], "Sensor"),
    (["--limit", "0", "{text_asc}"], "--limit"),
    (["--unverified", "drop", "{text_asc}"], "--unverified"),
    (["--unverified", "all", "{text_asc}"], "--unverified"),
    (["--key-file", "{fifo}", "{text_asc}"], "--key-file"),
    (["--key-file", "{missing}", "{text_asc}"], "--key-file"),
    (["--key-file", "{bad_key}", "{text_asc}"], "bad.key"),
    (["--key-file", "{open_key}", "{text_asc}"], "readable by others"))]
TABLE += [(["hil", "run", "--case", "1"] + a, fragment) for a, fragment in (
    (["--key-file", "{fifo}"], "--key-file"), (["--key-file", "{bad_key}"], "bad.key"),
    (["--key-file", "{open_key}"], "readable by others"),
    (["--key-file", "{good_key}", "--no-auth"], "--no-auth"),
    (["--freshness-window", "9,0.3"], "--freshness-window"),
    (["--freshness-window", "8,0"], "--freshness-window"),
    (["--freshness-window", "8"], "--freshness-window"),
    (["--freshness-window", "inf,1"], "--freshness-window"))]
TABLE += [(["hil", "controller", "--case", "1", "--no-auth", "--freshness-window", w],
           "--freshness-window") for w in ("0,0.3", "8,9", "a,b")]
TABLE += [(["hil", "decode", "--freshness-window", "8,9", "{text_asc}"], "--freshness-window")]
TABLE += [(["hil", "plot"] + a, fragment) for a, fragment in (
    (["{garbage_asc}"], "garbage.asc"), (["--out", "{dir}/x.xyz", "{text_asc}"], "--out"),
    (["--fs", "inf", "{text_asc}"], "--fs"))]


@pytest.fixture
def no_work(monkeypatch):
    for module, name in WORK:
        monkeypatch.setattr(module, name, _refuse_work)


@pytest.mark.parametrize("template, fragment", TABLE,
                         ids=[" ".join(t)[:80] for t, _ in TABLE])
def test_malformed_invocation_is_refused_in_one_line_before_any_work(
        paths, no_work, template, fragment):
    argv = [a.format(**paths) for a in template]
    code, err = invoke(argv)
    assert code != "work", "the command started its work before refusing the input"
    assert_refused(code, err, fragment.format(**paths))


@pytest.mark.parametrize("argv", [["simulate", "--case", "7", "--duration", "0.05", "--fs", "200"],
                                  ["simulate", "--case", "1", "--duration", "0.05", "--json"]])
def test_valid_input_still_runs(argv):
    """Both keep the funnel over their 50 ms: exit 0."""
    code, err = invoke(argv)
    assert code == 0 and "error" not in err, (code, err)


def test_export_of_a_valid_rate_still_writes_every_constant(tmp_path):
    code, err = invoke(["export", "--out", str(tmp_path), "--fs", "10000"])
    assert code == 0, err
    data = json.loads((tmp_path / "ppaftc_coefficients.json").read_text())
    assert data["fs_hz"] == 10000.0
    h = data["coefficients"]["h"]
    assert h["real"] == 1e-4 and h["q"] == round(1e-4 * 2 ** h["frac_bits"])
    for name, c in data["coefficients"].items():      # every constant fits its word
        assert -2 ** (c["word_bits"] - 1) <= c["q"] < 2 ** (c["word_bits"] - 1), name


@pytest.mark.slow
@pytest.mark.parametrize("argv", [
    ["simulate", "--scenario", "{fifo}"],
    ["simulate", "--scenario", "{x0_deep}"],
    ["hil", "decode", "{text_trc}"],
    ["hil", "decode", "--dbc", "{garbage_dbc}", "{text_asc}"],
])
def test_the_installed_command_refuses_in_one_line(paths, argv):
    """The same contract seen from outside: stderr of a real process (no
    warnings, logging or progress output besides the one line)."""
    proc = subprocess.run([sys.executable, "-m", "ppaftc.discrete.cli",
                           *[a.format(**paths) for a in argv]],
                          capture_output=True, text=True, timeout=60)
    assert_refused(proc.returncode, proc.stderr, "error")


def test_help_lists_the_exit_codes():
    for argv in (["--help"], ["simulate", "--help"], ["hil", "run", "--help"]):
        out = io.StringIO()
        with redirect_stdout(out), pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 0
        text = " ".join(out.getvalue().split())
        for code in ("0 success", "1 left the funnel", "2 bad input", "130 interrupted"):
            assert code in text, (argv, code)


# --- properties ----------------------------------------------------------------

CHEAP_SAMPLES = 400
# Eight times the profile's examples (tests/conftest.py): each is a few milliseconds.
EXAMPLES = examples(8)


def _cheap_runs_only(real):
    """run_scenario for runs of at most CHEAP_SAMPLES samples; a longer one has
    passed every check, which is all a property test needs to know."""
    def run(scenario, fs_hz, law="discrete", x0=None, duration_s=None, **kwargs):
        duration = duration_s or scenario.duration_s
        if duration * fs_hz * len(scenario.runs) > CHEAP_SAMPLES:
            raise WorkStarted
        return real(scenario, fs_hz, law, x0=x0, duration_s=duration_s, **kwargs)
    return run


def check_contract(argv: list[str]) -> object:
    with pytest.MonkeyPatch.context() as mp:
        for module, name in WORK:
            if (module, name) != (ppaftc.discrete.runner, "run_scenario"):
                mp.setattr(module, name, _refuse_work)
        mp.setattr(ppaftc.discrete.runner, "run_scenario",
                   _cheap_runs_only(ppaftc.discrete.runner.run_scenario))
        code, err = invoke(argv)
    assert code in (0, 1, 2, "work"), (argv, code, err)
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, (argv, err)
        assert "error" in lines[0]
    return code


SCALARS = st.one_of(
    st.booleans(), st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1e-320, 0.0, -1.0, 1.5, 2, 0.5]),
    st.text(st.characters(exclude_categories=("Cs",)), max_size=4))   # TOML holds no surrogates
WILD = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=3)
                    | st.dictionaries(st.sampled_from(["a", "x0", "c1"]), inner, max_size=2),
                    max_leaves=6)


def _default(f: dataclasses.Field):
    value = f.default_factory() if f.default is dataclasses.MISSING else f.default
    return list(value) if isinstance(value, tuple) else value


def _fields(table: str, cls, skip=()) -> list[tuple[str, str, object]]:
    return [(table, f.name, _default(f)) for f in dataclasses.fields(cls)
            if f.init and f.name not in skip and _default(f) is not None
            and not dataclasses.is_dataclass(_default(f))]


# Every place a scenario holds a value: (table or None for the run itself, key, default).
PLACES = ([(None, "x0", [0.5, 0.1]), (None, "sensor_noise_std", 0.0), (None, "label", "run"),
           ("controller", "voltage_limit", 5.0)]
          + _fields("motor", MotorConfig) + _fields("dead_zone", DeadZoneConfig)
          + _fields("fault", FaultConfig) + _fields("disturbance", DisturbanceConfig)
          + _fields("funnel", FunnelConfig) + _fields("reference", ReferenceConfig)
          + _fields("controller", ControllerConfig, skip=("fs_hz", "law")))


def _near(default) -> st.SearchStrategy:
    """Values of the default's kind, valid or not: scaled, negated, zero."""
    if isinstance(default, bool) or not isinstance(default, (int, float, list)):
        return st.just(default)
    if isinstance(default, list):       # a pair, or the list of [t, height] bias steps
        element = st.one_of(*(_near(d) for d in default)) if default else _near([4.0, 2.0])
        return st.lists(element, max_size=3)
    values = st.sampled_from([default, -default, 0, 2 * default, default / 2, default * 1e6])
    return values.map(type(default)) if isinstance(default, int) else values


def _scenario(changes) -> dict:
    """A valid short scenario (defaults everywhere) with ``changes`` applied."""
    doc: dict = {"duration_s": 0.05, "run": [{}]}
    for where, (table, key, _), value in changes:
        if key == "duration_s":
            doc["duration_s"] = value
            continue
        run = doc["run"][0] if where == "run" else doc.setdefault("defaults", {})
        (run if table is None else run.setdefault(table, {}))[key] = value
    return doc


CHANGE = st.tuples(st.sampled_from(["run", "defaults"]),
                   st.sampled_from(PLACES + [(None, "duration_s", 0.05)])).flatmap(
    lambda wp: st.one_of(WILD, _near(wp[1][2]),
                         st.sampled_from([1e5, 1e308, 1e-320])).map(lambda v: (*wp, v)))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(changes=st.lists(CHANGE, min_size=1, max_size=3), fs=st.sampled_from(["200", "1000"]))
def test_generated_scenario_files_follow_the_contract(tmp_path_factory, changes, fs):
    path = tmp_path_factory.mktemp("generated") / "s.toml"
    path.write_text(tomli_w.dumps(_scenario(changes)), encoding="utf-8")
    check_contract(["simulate", "--scenario", str(path), "--fs", fs, "--no-progress"])


NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.sampled_from(["true", "false", "", "abc", "1e400", "-0", "1e-320", "0x10", "1_0", "1e308",
                     "5e-324", "nan", "-inf", "1,2", "0.5,0.1", "1,nan", "3", "0.02"]),
    st.text(max_size=6))
SIMULATE_FLAGS = ["--fs", "--duration", "--x0", "--voltage-limit", "--case", "--law", "--plot"]
SWEEP_FLAGS = ["--n", "--fs", "--seed", "--duration", "--worst", "--out", "--plot", "--arith"]
EXPORT_FLAGS = ["--fs", "--case", "--golden-duration", "--out"]
PATH_TEXT = st.sampled_from(["{dir}/p.png", "{dir}/p.xyz", "{dir}/p", "{existing}", "{subdir}",
                             "{dir}/gen-missing/p.png", "{fifo}", "{dir}/new/deeper"])


def _argument_pairs(flags):
    return st.lists(st.sampled_from(flags).flatmap(
        lambda flag: (PATH_TEXT if flag in ("--plot", "--out") else NUMBER_TEXT).map(
            lambda v: (flag, v))), max_size=4)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(command=st.sampled_from(["simulate", "sweep", "export"]), data=st.data())
def test_generated_argument_lists_follow_the_contract(paths, command, data):
    flags = {"simulate": SIMULATE_FLAGS, "sweep": SWEEP_FLAGS, "export": EXPORT_FLAGS}[command]
    base = {"simulate": ["--case", "7", "--duration", "0.05"],
            "sweep": ["--n", "2", "--out", "{dir}/sweep"],
            "export": ["--out", "{dir}/fw"]}[command]
    argv = [command, *(a.format(**paths) for a in base)]
    for flag, value in data.draw(_argument_pairs(flags)):
        argv += [flag, value.format(**paths) if flag in ("--plot", "--out") else value]
    check_contract(argv)
