"""``ppaftc bench``: every benchmark figure, measured side by side in one run."""
from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="smaller sizes (seconds instead of about a minute); noisier figures")
    p.add_argument("--json", action="store_true", help="print a JSON object instead of a table")
    p.add_argument("--no-progress", action="store_true", help="never show a progress bar")


def run(args: argparse.Namespace) -> int:
    from ppaftc_discrete.cli import EXIT_OK
    from ppaftc_discrete.cli_campaign import with_progress

    from .core import format_rows, machine, run_all
    rows = with_progress(args, "benchmarks", lambda update: run_all(quick=args.quick,
                                                                    progress=update))
    if args.json:
        print(json.dumps({"machine": machine(), "quick": args.quick,
                          "rows": [{"figure": f, "value": v, "unit": u} for f, v, u in rows]},
                         indent=2))
    else:
        print(f"machine: {machine()}")
        print(format_rows(rows))
    return EXIT_OK


def register(sub) -> None:
    p = sub.add_parser(
        "bench", help="benchmarks: controller step times, sweep throughput against solve_ivp",
        description="Measure, one after another in this process: the wall time of one "
                    "controller step (PPAFTC float, fixed point where firmware_model is "
                    "installed, and each baseline) in the case-1 loop at 1 kHz; the throughput "
                    "of the vectorised sweep; the same closed loop one scenario at a time, with "
                    "the project's RK4 loop and with scipy's solve_ivp (RK45, default tolerances, "
                    "one call per control period), as ratios; and the rows of benchmarks.firmware "
                    "and benchmarks.hil where those exist.  Same as 'python -m benchmarks'.",
        epilog="Results and the machine they came from: docs/benchmarks.md.")
    add_arguments(p)
    p.set_defaults(handler=run)
