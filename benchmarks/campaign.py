"""The goals of the chunked campaign (ppaftc_discrete/campaign.py), as figures.

    python -m benchmarks.campaign [--n 4000] [--duration 0.25] [--chunk 2000] [--quick]

One run, one figure after another in this process (ratios compare like with like):

- the vectorised sweep against the per-period ``solve_ivp`` loop (``python -m benchmarks``'s rows);
- today's ``sweep.sweep`` against the in-process chunked campaign, same scenarios;
- 1 against 2 workers of a ``LocalCluster`` (throughput, cluster start-up excluded);
- the scheduler's and serialisation's share of a chunk's time: on one worker, the
  wall time of the campaign less the compute time of its tasks (dask's task stream),
  over that wall time; and that overhead per chunk in seconds (each worker has run
  a tiny chunk first, so the one-off imports are not counted);
- the peak resident memory of a worker after its chunks.

A benchmark prints; it asserts nothing (the tests check correctness).
"""
from __future__ import annotations

import argparse
import sys
import time

from ppaftc.discrete.campaign import (DEFAULT_CHUNK, CampaignSpec, DaskBackend, InProcess,
                                      run_campaign, run_chunk)
from ppaftc.discrete.sweep import sweep

from .core import format_rows, machine, sweep_rows


def _peak_rss_mb() -> float:
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # Linux: KiB


def _on_cluster(spec: CampaignSpec, workers: int) -> dict:
    """Wall s of ``spec`` on a new LocalCluster of ``workers`` (start-up excluded), the
    compute s of its tasks, and the peak RSS of each worker."""
    from dask.distributed import get_task_stream
    backend = DaskBackend(workers=workers, dashboard=False)
    try:
        backend.client.wait_for_workers(workers)
        # a tiny chunk on every worker first: its imports are a one-off, not a chunk's overhead
        warm = CampaignSpec(n=1, seed=1, fs_hz=spec.fs_hz, duration_s=0.01, drive=spec.drive)
        backend.client.run(run_chunk, warm, 0, 1)
        with get_task_stream(backend.client) as stream:
            c0 = time.perf_counter()
            run_campaign(spec, backend)
            wall = time.perf_counter() - c0
        compute = sum(s["stop"] - s["start"] for task in stream.data
                      for s in task["startstops"] if s["action"] == "compute")
        rss = backend.client.run(_peak_rss_mb)
        return {"wall": wall, "compute": compute, "rss_mb": max(rss.values())}
    finally:
        backend.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.campaign",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=4000, help="scenarios (default 4000: two chunks)")
    p.add_argument("--duration", type=float, default=0.25, help="seconds each (default 0.25)")
    p.add_argument("--chunk", type=int, default=DEFAULT_CHUNK,
                   help=f"scenarios per chunk (default {DEFAULT_CHUNK})")
    p.add_argument("--fs", type=float, default=1000.0)
    p.add_argument("--quick", action="store_true", help="n 200, 0.3 s, chunk 50 (a smoke run)")
    args = p.parse_args(argv)
    if args.quick:
        args.n, args.duration, args.chunk = 200, 0.3, 50
    steps = args.n * (round(args.duration * args.fs) + 1)
    spec = CampaignSpec(n=args.n, seed=1, fs_hz=args.fs, duration_s=args.duration,
                        chunk=args.chunk)
    print(machine(), file=sys.stderr)
    rows = []

    def note(what: str) -> None:
        print(f"{what} ...", file=sys.stderr, flush=True)

    note("python -m benchmarks' sweep rows")
    bench = sweep_rows(args.fs, args.n, args.duration, 1 if args.quick else 3,
                       0.2 if args.quick else 1.0)
    rows += [r for r in bench if "solve_ivp" in r[0] or r[0].startswith("vectorised sweep, ")]
    note("today's sweep")
    c0 = time.perf_counter()
    sweep(args.n, args.fs, 1, args.duration, worst=0)
    today = time.perf_counter() - c0
    note("in-process campaign")
    c0 = time.perf_counter()
    run_campaign(spec, InProcess())
    inproc = time.perf_counter() - c0
    rows += [(f"today's sweep, {args.n} x {args.duration:g} s", steps / today, "scenario-steps/s"),
             (f"in-process campaign, chunks of {args.chunk}", steps / inproc, "scenario-steps/s"),
             ("in-process campaign / today's sweep, wall", inproc / today, "ratio")]
    note("1 worker")
    one = _on_cluster(spec, 1)
    note("2 workers")
    two = _on_cluster(spec, 2)
    chunks = len(spec.chunks())
    overhead = one["wall"] - one["compute"]
    rows += [("LocalCluster, 1 worker", steps / one["wall"], "scenario-steps/s"),
             ("LocalCluster, 2 workers", steps / two["wall"], "scenario-steps/s"),
             ("2 workers / 1 worker, throughput", one["wall"] / two["wall"], "x"),
             (f"scheduler + serialisation share of a chunk of {args.chunk} (1 worker)",
              100 * overhead / one["wall"], "%"),
             ("  = overhead per chunk", overhead / chunks, "s"),
             ("  compute per chunk", one["compute"] / chunks, "s"),
             ("per-worker throughput inside its tasks", steps / one["compute"], "scenario-steps/s"),
             ("peak RSS of a worker (1-worker cluster)", one["rss_mb"], "MB"),
             ("peak RSS of a worker (2-worker cluster)", two["rss_mb"], "MB")]
    print(format_rows(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
