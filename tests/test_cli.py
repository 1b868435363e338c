"""The command line: JSON keys, exit codes, one-line errors without tracebacks."""
import json
import subprocess
import sys

import pytest
from clitools import assert_refused_in_one_line, assert_rendered_png

from ppaftc.discrete.cli import main

REQUIRED_KEYS = {"inside_funnel", "max_funnel_ratio", "settling_time_s", "steady_max_abs_error",
                 "peak_command", "rms_command", "fs_hz", "case", "law", "step_us"}


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_json_has_the_documented_keys(capsys):
    code, out, _ = run_cli(capsys, "simulate", "--case", "1", "--fs", "1000", "--duration", "2",
                           "--json")
    report = json.loads(out)
    assert REQUIRED_KEYS <= set(report)
    assert report["case"] == 1 and report["law"] == "discrete" and report["fs_hz"] == 1000
    assert len(report["runs"]) == 2
    assert code == (0 if report["inside_funnel"] else 1)
    assert report["step_us"] > 0


def test_x0_override_applies_to_every_run(capsys):
    _, out, _ = run_cli(capsys, "simulate", "--case", "1", "--x0", "0.2,-0.3", "--duration", "1",
                        "--json")
    assert all(r["x0"] == [0.2, -0.3] for r in json.loads(out)["runs"])


def test_table_output_and_plot(capsys, tmp_path):
    plot = tmp_path / "run.png"
    code, out, _ = run_cli(capsys, "simulate", "--case", "7", "--duration", "1", "--plot", str(plot))
    assert "form A" in out and "inside" in out
    assert_rendered_png(plot)


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "--case", "9"], "there is no case 9"),
    (["simulate", "--case", "1", "--fs", "-5"], "positive number"),
    (["simulate", "--case", "1", "--fs", "abc"], "expected a number"),
    (["simulate", "--case", "1", "--x0", "1,2,3"], "X1,X2"),
    (["simulate", "--case", "1", "--law", "fast"], "invalid choice"),
    (["simulate", "--scenario", "/nonexistent.toml"], "not found"),
    (["simulate"], "required"),
    (["simulate", "--case", "1", "--plot", "/nonexistent-dir/x.png"], "does not exist"),
])
def test_bad_input_gives_one_line_and_exit_2(capsys, argv, fragment):
    assert_refused_in_one_line(capsys, argv, fragment)



BAD_SCENARIOS = [
    ("duration_s = 'long'\n", "duration_s"),
    ("[[run]]\nx0 = [0.1]\n", "x0"),
    ("[[run]]\ncontroler = { c1 = 3 }\n", "unknown key(s) controler"),
    ("[[run]]\ncontroller = { c1 = 0.2 }\n", "c1 must exceed 1/2"),
    ("[[run]]\nfunnel = { epsilon = 2.0 }\n", "epsilon"),
    ("[[run]]\ndead_zone = { slope = -1 }\n", "slope"),
    ("this is not toml = = \n", "not valid TOML"),
]


@pytest.mark.parametrize("body, fragment", BAD_SCENARIOS)
def test_bad_scenario_files_are_reported_in_one_line(capsys, tmp_path, body, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    assert_refused_in_one_line(capsys, ["simulate", "--scenario", str(path)], fragment)


def test_the_installed_command_reports_a_bad_scenario_in_one_line(tmp_path):
    """The same from outside, once: stderr of a real process is that one line."""
    body, fragment = BAD_SCENARIOS[3]
    path = tmp_path / "bad.toml"
    path.write_text(body)
    proc = subprocess.run([sys.executable, "-m", "ppaftc.discrete.cli", "simulate", "--scenario",
                           str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert fragment in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr


def help_text(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as info:
        main(list(argv))
    assert info.value.code == 0
    return capsys.readouterr().out


def test_help_explains_every_option(capsys):
    out = help_text(capsys, "simulate", "--help")
    for option in ("--case", "--scenario", "--fs", "--x0", "--law", "--json", "--plot"):
        assert option in out
    assert "Exit codes" in help_text(capsys, "--help")


@pytest.mark.parametrize("argv", [["--duration", "1e9"], ["--fs", "0.01", "--duration", "1e6"], ["--fs", "1e12"]])
def test_runs_too_large_for_a_workstation_are_refused(capsys, argv):
    code = main(["simulate", "--case", "1", *argv])
    err = capsys.readouterr().err
    assert code == 2 and "limit" in err and len(err.strip().splitlines()) == 1
