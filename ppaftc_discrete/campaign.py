"""Chunked robustness campaigns: in this process, or on a Dask cluster.

A campaign (``CampaignSpec``) is N random scenarios of one seed (``sweep.draw_scenario``:
scenario i depends only on (seed, i)) run by one controller at one sample rate
behind one drive.  It is cut into chunks, each a range of scenario indices, and
each chunk runs vectorised (``sweep.run_vectorized``) when the controller has a
batch step, else one scenario after another (``sweep.run_one_by_one``).  A
chunk's result is a list of rows, one per scenario: its seed, its index, the
drive and every metric of ``metrics.finish`` (except the wall-clock ``step_us``,
so rows compare bit for bit).

With a results folder every finished chunk is written at once as one Parquet
file and recorded in ``manifest.json`` (each by a temporary file and a rename,
so a killed run leaves whole files only).  The manifest carries the campaign's
arguments; a second run with the same arguments skips the finished chunks, and
a folder of another campaign is refused before any work.

Backends: ``InProcess`` (the default; imports neither dask nor pyarrow unless a
results folder is given) and ``DaskBackend`` (``dask.distributed``: a
``LocalCluster`` of processes with one thread each, or the scheduler of an
existing cluster).  The client process draws nothing and simulates nothing: it
submits (spec, start, stop), collects the rows and writes the files, so the
workers need no shared file system.  A chunk whose worker dies is resubmitted
by the scheduler (``distributed.scheduler.allowed-failures``) and one that
raises is retried (``retries``); a chunk is a pure function of its arguments,
so the rows are the same either way.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .arithmetic import get_arithmetic
from .drive import DriveConfig
from .errors import ParameterError, RuntimeFailure
from .sweep import (SweepBounds, draw_scenario, run_one_by_one, run_vectorized, runs_vectorized,
                    summarise, sweep_controller, worst_entries)

MANIFEST = "manifest.json"
FORMAT = 1                       # of the manifest and the rows; a change refuses old folders
DEFAULT_CHUNK = 2000             # scenarios per chunk: wide enough to vectorise (docs/robustness.md)
MAX_CHUNK = 100_000              # scenarios per chunk: its arrays stay within a worker's memory
MAX_CHUNKS = 1_000_000           # cap on the chunks of one campaign
CONNECT_TIMEOUT_S = 5.0          # to reach an existing scheduler
RETRIES = 2                      # of a chunk that raised

# metrics.finish's keys that go into a row, by Parquet type (step_us is wall clock: left out)
BOOL_METRICS = ("inside_funnel", "inside_effective_funnel", "inside_promised_funnel")
STRING_METRICS = ("promised_funnel",)
INT_METRICS = ("saturated_samples",)
FLOAT_METRICS = ("max_funnel_ratio", "max_effective_funnel_ratio", "funnel_recovered_s",
                 "prescribed_violation_s", "settling_time_s", "steady_max_abs_error", "iae",
                 "peak_command", "rms_command", "steady_peak_command", "steady_rms_command",
                 "steady_saturated_fraction", "diverged_at_s", "completed_s", "duration_s")
METRICS = BOOL_METRICS + STRING_METRICS + INT_METRICS + FLOAT_METRICS
DRIVE_COLUMNS = tuple(f"drive_{f.name}" for f in dataclasses.fields(DriveConfig))


@dataclass(frozen=True)
class CampaignSpec:
    """Everything a campaign's rows depend on (and so the key of its results folder).

    ``controller`` is "ppaftc" (the paper's parameters, knowing the drive:
    ``sweep.sweep_controller``) or a baseline of ``baselines.BASELINES`` with the
    Config fields ``params`` (its tuned gains; the rest are its defaults)."""

    n: int
    seed: int
    fs_hz: float
    duration_s: float
    arith: str = "float"
    drive: DriveConfig = DriveConfig()
    chunk: int = DEFAULT_CHUNK
    controller: str = "ppaftc"
    params: tuple[tuple[str, float], ...] = ()
    bounds: SweepBounds = field(default_factory=SweepBounds)

    def __post_init__(self) -> None:
        if self.n < 1 or not 1 <= self.chunk <= MAX_CHUNK:
            raise ParameterError(f"a campaign needs n >= 1 and 1 <= chunk <= {MAX_CHUNK}, got n={self.n}, "
                                 f"chunk={self.chunk}")
        if -(-self.n // self.chunk) > MAX_CHUNKS:
            raise ParameterError(f"{self.n} scenarios in chunks of {self.chunk} are more than "
                                 f"{MAX_CHUNKS} chunks: take larger chunks")
        if self.controller != "ppaftc" and self.arith != "float":
            raise ParameterError(f"the {self.controller} baseline has only a float step, "
                                 f"got arith={self.arith!r}")

    def key(self) -> dict:
        """The JSON form that a results folder's manifest records."""
        d = dataclasses.asdict(self)
        d["params"] = dict(self.params)
        return json.loads(json.dumps({"format": FORMAT, **d}))   # tuples as JSON reads them

    def chunks(self) -> list[tuple[int, int]]:
        return [(start, min(start + self.chunk, self.n)) for start in range(0, self.n, self.chunk)]

    def arithmetic(self):
        """The controller step of every loop (an ``Arithmetic``)."""
        if self.controller == "ppaftc":
            return get_arithmetic(self.arith)
        from .baselines import baseline_arithmetic
        from .baselines.tune import baseline_config
        return baseline_arithmetic(self.controller,
                                   baseline_config(self.controller, self.drive, **dict(self.params)))

    def check(self) -> None:
        """Every configuration of a chunk, built once (ParameterError before any work)."""
        arithmetic = self.arithmetic()
        ctrl = sweep_controller(self.fs_hz, self.drive)
        if arithmetic.batch_init is not None:
            arithmetic.batch_init(ctrl, 1)
        else:
            arithmetic.init(ctrl)


def run_chunk(spec: CampaignSpec, start: int, stop: int, progress=None) -> list[dict]:
    """The rows of scenarios start..stop-1 (a pure function of its arguments)."""
    scenarios = [draw_scenario(spec.seed, i, spec.bounds, spec.drive) for i in range(start, stop)]
    arithmetic = spec.arithmetic()
    if runs_vectorized(arithmetic, spec.drive):
        metrics = run_vectorized(scenarios, sweep_controller(spec.fs_hz, spec.drive),
                                 spec.duration_s, progress, arithmetic=arithmetic).metrics
    else:
        metrics = run_one_by_one(scenarios, spec.fs_hz, spec.duration_s, arithmetic, progress)
    drive = {f"drive_{k}": v for k, v in dataclasses.asdict(spec.drive).items()}
    return [{"seed": spec.seed, "index": s.index, **drive, **{k: m[k] for k in METRICS}}
            for s, m in zip(scenarios, metrics)]


# ----------------------------------------------------------- results folder


def _schema():
    import pyarrow as pa
    types = ([("seed", pa.int64()), ("index", pa.int64())]
             + [(c, pa.float64() if c == "drive_voltage_limit" else pa.int64())
                for c in DRIVE_COLUMNS]
             + [(k, pa.bool_()) for k in BOOL_METRICS] + [(k, pa.string()) for k in STRING_METRICS]
             + [(k, pa.int64()) for k in INT_METRICS] + [(k, pa.float64()) for k in FLOAT_METRICS])
    return pa.schema(types)


def require_pyarrow() -> None:
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise ParameterError("a results folder needs pyarrow: pip install 'ppaftc[distributed]'"
                             ) from None


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)        # a killed run never leaves half a file


def chunk_file(start: int) -> str:
    return f"chunk-{start:09d}.parquet"


class ResultsFolder:
    """A campaign's folder: one Parquet file per finished chunk and ``manifest.json``."""

    def __init__(self, path: Path, spec: CampaignSpec):
        require_pyarrow()
        self.path, self.spec = path, spec
        manifest = path / MANIFEST
        if manifest.exists():
            try:
                found = json.loads(manifest.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise ParameterError(f"{manifest}: not a campaign manifest ({exc})") from None
            if found.get("campaign") != spec.key():
                raise ParameterError(f"{path} holds the results of another campaign "
                                     f"(its {MANIFEST} has other arguments): choose another folder")
            self.done = {int(k): v for k, v in found.get("chunks", {}).items()
                         if (path / v).is_file()}
        elif path.exists() and any(path.iterdir()):
            raise ParameterError(f"{path} is not empty and has no {MANIFEST}: choose another folder")
        else:
            path.mkdir(parents=True, exist_ok=True)
            self.done = {}
            self._write_manifest()

    def _write_manifest(self) -> None:
        text = json.dumps({"campaign": self.spec.key(),
                           "chunks": {str(k): v for k, v in sorted(self.done.items())}}, indent=1)
        _write_atomic(self.path / MANIFEST, lambda p: p.write_text(text, encoding="utf-8"))

    def add(self, start: int, rows: list[dict]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq
        name = chunk_file(start)
        table = pa.Table.from_pylist(rows, schema=_schema())
        _write_atomic(self.path / name, lambda p: pq.write_table(table, p))
        self.done[start] = name
        self._write_manifest()

    def rows(self, start: int) -> list[dict]:
        import pyarrow.parquet as pq
        return pq.read_table(self.path / self.done[start]).to_pylist()


# ----------------------------------------------------------------- backends


class InProcess:
    """Every chunk in this process, one after another."""

    dashboard_link = None

    def run(self, spec: CampaignSpec, pending: list[tuple[int, int]], on_chunk, progress,
            chunk_fn) -> None:
        done = 0
        for start, stop in pending:
            sub = None if progress is None else (
                lambda f, base=done, size=stop - start: progress(base + f * size))
            on_chunk(start, chunk_fn(spec, start, stop, sub))
            done += stop - start

    def close(self) -> None:
        pass


class DaskBackend:
    """The chunks as tasks of a ``dask.distributed`` cluster: a new ``LocalCluster``
    of ``workers`` processes (one thread each), or the scheduler at ``address``."""

    def __init__(self, workers: int | None = None, address: str | None = None,
                 retries: int = RETRIES, dashboard: bool = True, timeout_s: float | None = None):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ParameterError("--workers and --scheduler need dask.distributed: "
                                 "pip install 'ppaftc[distributed]'") from None
        # timeout_s: of one campaign's run (None: none; the tests bound theirs)
        self.retries, self.cluster, self.timeout_s = retries, None, timeout_s
        if address is not None:
            try:
                self.client = Client(address, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ParameterError(f"cannot reach the Dask scheduler at {address}: "
                                     f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                                     ) from None
        else:
            if workers is None or workers < 1:
                raise ParameterError(f"a local cluster needs at least 1 worker, got {workers}")
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        host="127.0.0.1",
                                        dashboard_address="127.0.0.1:0" if dashboard else None)
            self.client = Client(self.cluster)

    @property
    def dashboard_link(self) -> str | None:
        try:
            return self.client.dashboard_link
        except Exception:      # no dashboard (bokeh missing, or disabled)
            return None

    def run(self, spec: CampaignSpec, pending: list[tuple[int, int]], on_chunk, progress,
            chunk_fn) -> None:
        from dask.distributed import as_completed
        from distributed.scheduler import KilledWorker
        futures = {self.client.submit(chunk_fn, spec, start, stop, retries=self.retries,
                                      pure=False):
                   (start, stop) for start, stop in pending}
        done = 0
        try:
            for future in as_completed(futures, timeout=self.timeout_s):
                start, stop = futures[future]
                try:
                    rows = future.result()
                except KilledWorker as exc:
                    raise RuntimeFailure(f"chunk {start}-{stop - 1} killed its workers too often "
                                         f"(distributed.scheduler.allowed-failures): {exc}") from None
                on_chunk(start, rows)
                done += stop - start
                if progress is not None:
                    progress(done)
        finally:
            for future in futures:
                future.cancel()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_backend(workers: int | None, scheduler: str | None):
    """InProcess without either; else a DaskBackend (ParameterError: bad or unreachable)."""
    if workers is not None and scheduler is not None:
        raise ParameterError("give --workers or --scheduler, not both")
    if workers is None and scheduler is None:
        return InProcess()
    return DaskBackend(workers=workers, address=scheduler)


# ------------------------------------------------------------------ running


@dataclass(frozen=True)
class CampaignResult:
    spec: CampaignSpec
    rows: list[dict]            # by index; only the finished chunks' when not complete
    complete: bool
    chunks_run: int             # by this call (the rest were found in the results folder)
    chunks_total: int
    scenarios_run: int          # by this call


def run_campaign(spec: CampaignSpec, backend=None, results: Path | None = None, progress=None,
                 max_chunks: int | None = None,
                 chunk_fn: Callable = run_chunk) -> CampaignResult:
    """Run the chunks of ``spec`` that ``results`` (a folder, or None: keep rows in
    memory) does not hold yet, at most ``max_chunks`` of them; ``progress(fraction)``
    over the scenarios.  ``chunk_fn(spec, start, stop, progress)`` is ``run_chunk``
    (another one only for tests)."""
    backend = backend or InProcess()
    folder = ResultsFolder(results, spec) if results is not None else None
    chunks = spec.chunks()
    done = dict.fromkeys(folder.done if folder else ())
    pending = [c for c in chunks if c[0] not in done]
    if max_chunks is not None:
        pending = pending[:max_chunks]
    rows_of: dict[int, list[dict]] = {}
    base = sum(stop - start for start, stop in chunks if start in done)

    def on_chunk(start: int, rows: list[dict]) -> None:
        if folder is not None:
            folder.add(start, rows)
        rows_of[start] = rows

    sub = None if progress is None else (lambda count: progress((base + count) / spec.n))
    backend.run(spec, pending, on_chunk, sub, chunk_fn)
    for start in done:
        rows_of[start] = folder.rows(start)
    rows = [row for start in sorted(rows_of) for row in rows_of[start]]
    return CampaignResult(spec, rows, len(rows_of) == len(chunks), len(pending), len(chunks),
                          sum(stop - start for start, stop in pending))


def sweep_report(result: CampaignResult, worst: int, out_dir: Path | None, wall_s: float,
                 progress=None) -> dict:
    """The JSON object of ``ppaftc sweep`` from the merged rows of a complete campaign:
    ``sweep.summarise``, and the worst cases saved and re-run as ``sweep.sweep`` does."""
    c0 = time.perf_counter()
    spec, rows = result.spec, result.rows
    arithmetic = spec.arithmetic()
    vectorized = runs_vectorized(arithmetic, spec.drive)
    report = {"n": spec.n, "fs_hz": spec.fs_hz, "arith": spec.arith,
              "mode": "vectorized" if vectorized else "one by one", "seed": spec.seed,
              "duration_s": spec.duration_s, "drive": dataclasses.asdict(spec.drive),
              **summarise(rows, worst)}
    picked = [rows[i] for i in report.pop("worst_indices")]
    scenarios = [draw_scenario(spec.seed, r["index"], spec.bounds, spec.drive) for r in picked]
    report["worst"] = worst_entries(scenarios, picked, out_dir, spec.duration_s, spec.fs_hz,
                                    arithmetic, vectorized, progress)
    steps = result.scenarios_run * (round(spec.duration_s * spec.fs_hz) + 1)
    report.update(wall_s=round(wall_s + time.perf_counter() - c0, 2), sweep_wall_s=round(wall_s, 2),
                  scenario_steps_per_s=round(steps / max(wall_s, 1e-9)),
                  chunk=spec.chunk, chunks=result.chunks_total, chunks_run=result.chunks_run)
    return report
