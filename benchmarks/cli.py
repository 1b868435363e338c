"""``python -m benchmarks``: every benchmark figure, measured side by side in one run.

The benchmarks run from a checkout; they are not installed with ppaftc."""
from __future__ import annotations

import argparse

from ppaftc.discrete.cliargs import (EXIT_OK, Parser, add_json_argument, add_no_progress_argument,
                                     print_report, with_progress)

DESCRIPTION = """
Measure, one after another in this process: the wall time of one controller
step (PPAFTC float, fixed point where a C compiler is present, and each
baseline) in the case-1 loop at 1 kHz; the throughput of the vectorised sweep;
the same closed loop one scenario at a time, with the project's RK4 loop and
with scipy's solve_ivp (RK45, default tolerances, one call per control period),
as ratios; and the rows of benchmarks.firmware and benchmarks.hil where those
exist.  Results and the machine they came from: docs/benchmarks.md.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="smaller sizes (seconds instead of about a minute); noisier figures")
    add_json_argument(p, "print a JSON object instead of a table")
    add_no_progress_argument(p)


def run(args: argparse.Namespace) -> int:
    from .core import format_rows, machine, run_all
    rows = with_progress(args, "benchmarks", lambda update: run_all(quick=args.quick,
                                                                    progress=update))
    report = {"machine": machine(), "quick": args.quick,
              "rows": [{"figure": f, "value": v, "unit": u} for f, v, u in rows]}
    print_report(args, report, lambda r: print(f"machine: {r['machine']}\n{format_rows(rows)}"))
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python -m benchmarks", description=DESCRIPTION)
    add_arguments(parser)
    return run(parser.parse_args(argv))
