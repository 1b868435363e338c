"""``python -m benchmarks.drive`` prints the drive-goal tables of docs/paper-reproduction.md
from the same runs as ``ppaftc simulate`` (a reporting check, not a timing)."""
import pytest

from benchmarks import drive as bench
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import load_case


@pytest.mark.slow   # a 20 s run of case 1 behind the drive
def test_the_table_rows_are_the_runs_metrics_with_the_misses_marked(capsys):
    assert bench.main(["--fs", "1000", "--arith", "float", "--cases", "7"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 7 |")
            or line.startswith("|  |")]
    runs = run_scenario(load_case(7), 1000.0, drive_overrides=bench.DRIVE)
    assert len(rows) == len(runs) == 2
    for row, run in zip(rows, runs):
        cells = [c.strip() for c in row.strip("|").split("|")]
        m = run.metrics
        assert cells[3] == run.spec.label
        assert cells[5].split()[0] == f"{m['funnel_recovered_s']:.3f}"
        assert cells[6].split()[0] == f"{m['steady_max_abs_error']:.2e}"
        assert cells[6].endswith("✗") == (m["steady_max_abs_error"] > bench.GOAL_STEADY_MAX)
        assert cells[10].endswith("✗") == (m["steady_saturated_fraction"] > 0)
        assert cells[12] == f"{m['max_funnel_ratio']:.2f}"
    assert rows[0].split("|")[3].strip() == "0"      # case 7 keeps its promised funnel
