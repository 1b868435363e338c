"""The chunked campaign (ppaftc_discrete/campaign.py): in-process and on a dask
LocalCluster, resumed, with a worker killed mid-chunk, and its bad inputs."""
import dataclasses
import json
import os
import sys
from functools import partial

import pytest

from clitools import assert_refused_in_one_line
from ppaftc.discrete.arithmetic import get_arithmetic
from ppaftc.discrete.campaign import (MANIFEST, CampaignSpec, ResultsFolder,
                                      run_campaign, run_chunk)
from ppaftc.discrete.drive import DriveConfig
from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.plant import DeadZoneConfig, MotorConfig
from ppaftc.discrete.sweep import draw_scenario, run_vectorized, runs_vectorized, sweep_controller
import tools
from tools import needs

pytestmark = needs("distributed")

DRIVE = DriveConfig(voltage_limit=24.0, encoder_cpr=4096, delay_samples=1)
# small and short: 3 chunks, one of them partial
SPEC = CampaignSpec(n=10, seed=7, fs_hz=1000.0, duration_s=0.2, drive=DRIVE, chunk=4)
CLUSTER_TIMEOUT_S = 240.0      # generous: a loaded 2-core box; nothing sleeps


@pytest.fixture(scope="module")
def cluster():
    """A 2-worker LocalCluster on 127.0.0.1 for the module (processes, one thread each)."""
    import cloudpickle

    from ppaftc.discrete.campaign import DaskBackend
    # the workers unpickle this module's chunk functions by value (they do not import tests)
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    backend = DaskBackend(workers=2, dashboard=False, timeout_s=CLUSTER_TIMEOUT_S)
    yield backend
    backend.close()


def fixed_or_skip():
    tools.require("cc")          # skipped without a C compiler, a failure in CI
    arithmetic = get_arithmetic("fixed")
    assert runs_vectorized(arithmetic, DRIVE)     # the batch path, not one by one
    return arithmetic


def test_rows_are_the_scenarios_of_their_index_with_every_metric():
    result = run_campaign(SPEC)
    assert result.complete and result.chunks_total == 3 and result.chunks_run == 3
    assert [r["index"] for r in result.rows] == list(range(SPEC.n))
    # each row is the vectorised run of scenario (seed, index) alone, but for the last
    # ulps of the sums (numpy's summation order depends on the batch's width)
    alone = run_vectorized([draw_scenario(SPEC.seed, 5, drive=DRIVE)],
                           sweep_controller(SPEC.fs_hz, DRIVE), SPEC.duration_s).metrics[0]
    row = result.rows[5]
    assert row["seed"] == 7 and row["drive_voltage_limit"] == 24.0
    assert row["drive_encoder_cpr"] == 4096 and row["drive_delay_samples"] == 1
    assert set(row) - set(alone) == {"seed", "index", *(f"drive_{k}" for k in
                                                       dataclasses.asdict(DRIVE))}
    for key, value in alone.items():
        if key == "step_us":              # wall clock: not in a row
            assert key not in row
        elif isinstance(value, float):
            assert row[key] == pytest.approx(value, rel=1e-12), key
        else:
            assert row[key] == value, key


@pytest.mark.slow
@pytest.mark.dask
def test_in_process_and_local_cluster_give_identical_rows_float(cluster):
    assert run_campaign(SPEC, cluster).rows == run_campaign(SPEC).rows


@pytest.mark.slow
@pytest.mark.dask
def test_in_process_and_local_cluster_give_identical_rows_fixed(cluster):
    fixed_or_skip()
    spec = dataclasses.replace(SPEC, arith="fixed")
    local = run_campaign(spec).rows
    assert run_campaign(spec, cluster).rows == local
    assert local != run_campaign(SPEC).rows       # the fixed kernel did run


def test_resume_after_an_interrupted_campaign_gives_the_uninterrupted_rows(tmp_path):
    whole = run_campaign(SPEC).rows
    first = run_campaign(SPEC, results=tmp_path / "r", max_chunks=2)   # stopped after 2 chunks
    assert not first.complete and first.chunks_run == 2 and len(first.rows) == 8
    manifest = json.loads((tmp_path / "r" / MANIFEST).read_text())
    assert sorted(manifest["chunks"]) == ["0", "4"]
    second = run_campaign(SPEC, results=tmp_path / "r")
    assert second.complete and second.chunks_run == 1 and second.scenarios_run == 2
    assert second.rows == whole
    third = run_campaign(SPEC, results=tmp_path / "r")     # all done: nothing runs
    assert third.chunks_run == 0 and third.rows == whole


def _killing_chunk(marker: str, kill_at: int, spec, start, stop, progress=None):
    """run_chunk, except that the first chunk starting at ``kill_at`` kills its own
    worker process (once: the marker file says it happened)."""
    if start == kill_at and not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return run_chunk(spec, start, stop, progress)


@pytest.mark.slow
@pytest.mark.dask
def test_a_worker_killed_during_a_chunk_loses_nothing(cluster, tmp_path):
    marker = tmp_path / "killed"
    rows = run_campaign(SPEC, cluster, results=tmp_path / "r",
                        chunk_fn=partial(_killing_chunk, str(marker), 4)).rows
    assert marker.exists()                     # a worker did die mid-chunk
    assert rows == run_campaign(SPEC).rows


def test_a_results_folder_of_another_campaign_is_refused(tmp_path):
    run_campaign(SPEC, results=tmp_path / "r", max_chunks=1)
    with pytest.raises(ParameterError, match="another campaign"):
        ResultsFolder(tmp_path / "r", dataclasses.replace(SPEC, seed=8))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(ParameterError, match="not empty"):
        ResultsFolder(tmp_path / "other", SPEC)


SWEEP = ["sweep", "--n", "10", "--duration", "0.2", "--no-progress"]


def test_sweep_refuses_an_unreachable_scheduler_before_any_work(capsys, tmp_path):
    import socket
    with socket.socket() as s:               # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert_refused_in_one_line(capsys, [*SWEEP, "--scheduler", f"tcp://127.0.0.1:{port}",
                                        "--out", str(tmp_path / "w")], "cannot reach")
    assert not (tmp_path / "w").exists()


def test_sweep_refuses_zero_workers(capsys):
    assert_refused_in_one_line(capsys, [*SWEEP, "--workers", "0"], "--workers")


def test_sweep_refuses_the_results_folder_of_another_campaign(capsys, tmp_path):
    run_campaign(dataclasses.replace(SPEC, n=3), results=tmp_path / "r")
    before = sorted(p.name for p in (tmp_path / "r").iterdir())
    assert_refused_in_one_line(capsys, [*SWEEP, "--results", str(tmp_path / "r"),
                                        "--out", str(tmp_path / "w")], "another campaign")
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == before
    assert not (tmp_path / "w").exists()


def test_sweep_with_a_results_folder_reports_as_the_sweep(capsys, tmp_path):
    from ppaftc.discrete.cli import main
    argv = [*SWEEP, "--results", str(tmp_path / "r"), "--chunk", "4", "--worst", "2",
            "--out", str(tmp_path / "w"), "--json"]
    chunked_code = main(argv)
    chunked = json.loads(capsys.readouterr().out)
    whole_code = main([*SWEEP, "--worst", "2", "--out", str(tmp_path / "w2"), "--json"])
    whole = json.loads(capsys.readouterr().out)
    assert chunked_code == whole_code == (0 if whole["violations"] == 0 else 1)
    assert chunked["chunks"] == 3 and chunked["chunks_run"] == 3
    for key in ("violations", "prescribed_violations", "diverged", "settling_histogram"):
        assert chunked[key] == whole[key], key
    assert [w["index"] for w in chunked["worst"]] == [w["index"] for w in whole["worst"]]
    assert all(os.path.exists(w["file"]) for w in chunked["worst"])


def test_in_process_backend_needs_no_dask():
    import subprocess
    code = ("import sys; from ppaftc.discrete.campaign import CampaignSpec, run_campaign; "
            "run_campaign(CampaignSpec(n=2, seed=1, fs_hz=1000.0, duration_s=0.05)); "
            "sys.exit('dask' in sys.modules or 'pyarrow' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# ------------------------------------------------ the fault-tolerance comparison


def test_the_baselines_are_tuned_on_scenarios_without_any_fault_or_disturbance(monkeypatch):
    from ppaftc.discrete.baselines import tune
    from ppaftc.discrete.fault_tolerance import DEFAULT_DRIVE, tune_controllers
    seen = []

    class Result:
        metrics = {"diverged_at_s": None, "iae": 1.0, "rms_command": 1.0, "inside_funnel": True}

    def recording_run(scenario, fs_hz, duration_s=None, arithmetic=None, drive_overrides=None):
        seen.append((scenario, drive_overrides))
        return [Result()]
    monkeypatch.setattr(tune, "run_scenario", recording_run)
    tunings = tune_controllers(("ppaftc", "pid", "mpc"), 1000.0, DEFAULT_DRIVE, 0.1)
    assert [t.controller for t in tunings] == ["ppaftc", "pid", "mpc"]
    assert tunings[0].params == {} and tunings[1].grid_points == len(list(tune.grid_points("pid")))
    assert len(seen) == len(list(tune.grid_points("pid"))) + len(list(tune.grid_points("mpc")))
    for scenario, drive in seen:
        assert drive == {"voltage_limit": 24.0, "encoder_cpr": 4096, "delay_samples": 1}
        for run in scenario.runs:
            f, d = run.plant.fault, run.plant.disturbance
            assert (f.gain_offset, f.gain_amplitude, f.bias_offset, f.bias_amplitude,
                    f.bias_steps) == (1.0, 0.0, 0.0, 0.0, ())
            assert (d.pulse_amplitude, d.cos_amplitude, d.noise_std) == (0.0, 0.0, 0.0)
            assert run.sensor_noise_std == 0.0
            assert run.plant.motor == MotorConfig() and run.plant.dead_zone == DeadZoneConfig()


def test_the_summary_counts_a_divergence_as_the_worst_case():
    from ppaftc.discrete.fault_tolerance import controller_summary
    base = {"inside_funnel": True, "inside_effective_funnel": True, "max_funnel_ratio": 0.5,
            "iae": 0.1, "settling_time_s": 1.0, "steady_rms_command": 2.0,
            "diverged_at_s": None}
    rows = [{**base, "iae": 0.1 * (i + 1)} for i in range(99)]
    rows.append({**base, "inside_funnel": False, "inside_effective_funnel": False,
                 "diverged_at_s": 3.0, "max_funnel_ratio": 7.0})
    s = controller_summary(rows, promises_effective=False)
    assert s["n"] == 100 and s["diverged"] == 1 and s["inside_prescribed_fraction"] == 0.99
    assert s["inside_effective_fraction"] is None
    assert s["worst_max_funnel_ratio"] is None and s["iae"]["p100"] is None   # inf
    assert s["iae"]["p50"] == pytest.approx(5.0) and s["iae"]["p99"] == pytest.approx(9.9)
    assert controller_summary(rows, True)["inside_effective_fraction"] == 0.99


@pytest.mark.slow
def test_campaign_command_runs_every_controller_on_the_same_scenarios(capsys, tmp_path):
    from ppaftc.discrete.cli import main
    argv = ["campaign", "--n", "4", "--duration", "0.2", "--chunk", "2",
            "--controllers", "ppaftc", "smc", "--tuning-duration", "0.05",
            "--results", str(tmp_path / "r"), "--json", "--no-progress"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert [c["controller"] for c in report["controllers"]] == ["ppaftc", "smc"]
    assert report["controllers"][1]["tuning"]["grid_points"] == 60
    import pyarrow.parquet as pq
    for name in ("ppaftc", "smc"):        # one Parquet file per chunk, the same indices
        folder = tmp_path / "r" / name
        files = json.loads((folder / MANIFEST).read_text())["chunks"]
        assert [i for f in sorted(files.values())
                for i in pq.read_table(folder / f)["index"].to_pylist()] == [0, 1, 2, 3]
    assert main(argv) == 0                    # resumed: the tuning and the chunks are read back
    assert json.loads(capsys.readouterr().out)["controllers"] == report["controllers"]
    # another N lends the tuning through --tuning (it does not depend on the scenarios)
    recorded = str(tmp_path / "r" / "comparison.json")
    other = [a if a != str(tmp_path / "r") else str(tmp_path / "r2") for a in argv]
    other[other.index("--n") + 1] = "2"
    assert main([*other, "--tuning", recorded]) == 0
    lent = json.loads(capsys.readouterr().out)["controllers"]
    assert [c["tuning"] for c in lent] == [c["tuning"] for c in report["controllers"]]
    assert_refused_in_one_line(capsys, [*other[:-4], "--fs", "2000", "--tuning", recorded],
                               "tuned for another fs_hz")

