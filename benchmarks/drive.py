"""The goals of the physical drive, as the tables of docs/paper-reproduction.md.

    python -m benchmarks.drive [--fs 1000 10000] [--arith float fixed] [--cases 1 3 4 5 7]

Each case runs its whole duration with the README's drive (24 V, a 4096-count
encoder, one-sample delay), and again without the encoder for the RMS
reference, as ``ppaftc simulate --case N --fs F --voltage-limit 24
--encoder-cpr 4096 --delay-samples 1 --json`` would.  Printed in Markdown: a
row per run for float, a row per case for fixed point (with its largest
difference from float in steady max |e|), ✗ where a goal is missed:

- exit 0 (inside the funnel it promises, peak command <= 24 V);
- funnel_recovered_s <= 2.0 s;
- steady_max_abs_error <= 1.6e-3 rad (about one count);
- steady_rms_command <= 1.25 x the run without the encoder;
- steady_saturated_fraction = 0.

A benchmark prints; it asserts nothing (the tests check correctness).
"""
from __future__ import annotations

import argparse
import sys

from ppaftc.discrete.arithmetic import get_arithmetic
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import load_case

DRIVE = {"voltage_limit": 24.0, "encoder_cpr": 4096, "delay_samples": 1}
NO_ENCODER = {"voltage_limit": 24.0, "encoder_cpr": 0, "delay_samples": 1}
GOAL_STEADY_MAX, GOAL_RECOVERED, GOAL_RMS_RATIO = 1.6e-3, 2.0, 1.25


def _mark(miss: bool) -> str:
    return " ✗" if miss else ""


def measure(case: int, fs_hz: float, arith: str) -> list[dict]:
    """Per run: its metrics with the drive, and the steady RMS command without encoder."""
    scenario, arithmetic = load_case(case), get_arithmetic(arith)
    with_encoder = run_scenario(scenario, fs_hz, arithmetic=arithmetic, drive_overrides=DRIVE)
    without = run_scenario(scenario, fs_hz, arithmetic=arithmetic, drive_overrides=NO_ENCODER)
    rows = []
    for run, ref in zip(with_encoder, without):
        m = dict(run.metrics, label=run.spec.label,
                 rms_reference=ref.metrics["steady_rms_command"])
        m["rms_ratio"] = m["steady_rms_command"] / m["rms_reference"]
        rows.append(m)
    return rows


def exit_code(rows: list[dict]) -> int:
    return 0 if all(r["inside_promised_funnel"] for r in rows) else 1


def float_table(results: dict) -> list[str]:
    lines = ["| case | fs kHz | exit | run | peak V | recovered s | steady max \\|e\\| | "
             "steady RMS v | without encoder | ratio | saturated | max μ_eff\\|e\\| | max μ\\|e\\| |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (case, fs_hz), rows in results.items():
        for i, r in enumerate(rows):
            head = (f"| {case} | {fs_hz / 1000:g} | {exit_code(rows)}" if i == 0 else "|  |  | ")
            lines.append(
                f"{head} | {r['label']} | {r['peak_command']:.1f} | "
                f"{r['funnel_recovered_s']:.3f}{_mark(r['funnel_recovered_s'] > GOAL_RECOVERED)} | "
                f"{r['steady_max_abs_error']:.2e}{_mark(r['steady_max_abs_error'] > GOAL_STEADY_MAX)} | "
                f"{r['steady_rms_command']:.2f} | {r['rms_reference']:.2f} | "
                f"{r['rms_ratio']:.2f}{_mark(r['rms_ratio'] > GOAL_RMS_RATIO)} | "
                f"{r['steady_saturated_fraction']:.2g}{_mark(r['steady_saturated_fraction'] > 0)} | "
                f"{r['max_effective_funnel_ratio']:.3f} | {r['max_funnel_ratio']:.2f} |")
    return lines


def fixed_table(results: dict, reference: dict) -> list[str]:
    lines = ["| case | fs kHz | exit | peak V | recovered s (max) | steady max \\|e\\| | RMS ratio | "
             "runs saturated in steady state (max fraction) | largest difference from float "
             "in steady max \\|e\\| |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for key, rows in results.items():
        case, fs_hz = key
        steady = [r["steady_max_abs_error"] for r in rows]
        misses = sum(e > GOAL_STEADY_MAX for e in steady)
        ratios = [r["rms_ratio"] for r in rows]
        saturated = [r["steady_saturated_fraction"] for r in rows]
        n_sat = sum(f > 0 for f in saturated)
        diff = "-"
        if key in reference:
            diff = f"{100 * max(abs(r['steady_max_abs_error'] / f['steady_max_abs_error'] - 1) for r, f in zip(rows, reference[key])):.1f} %"
        lines.append(
            f"| {case} | {fs_hz / 1000:g} | {exit_code(rows)} | "
            f"{max(r['peak_command'] for r in rows):.1f} | "
            f"{max(r['funnel_recovered_s'] for r in rows):.3f} | "
            f"{min(steady):.2e} – {max(steady):.2e}"
            f"{f' ({misses} of {len(rows)} ✗)' if misses else ''} | "
            f"{min(ratios):.2f} – {max(ratios):.2f} | "
            f"{n_sat} of {len(rows)}{f' ✗ ({max(saturated):.2g})' if n_sat else ''} | {diff} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.drive",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--fs", type=float, nargs="+", default=[1000.0, 10000.0], metavar="HZ")
    p.add_argument("--arith", nargs="+", default=["float", "fixed"], choices=("float", "fixed"))
    p.add_argument("--cases", type=int, nargs="+", default=[1, 3, 4, 5, 7], metavar="N")
    args = p.parse_args(argv)
    results: dict[str, dict] = {}
    for arith in args.arith:
        results[arith] = {}
        for fs_hz in args.fs:
            for case in args.cases:
                print(f"{arith} case {case} at {fs_hz:g} Hz ...", file=sys.stderr, flush=True)
                results[arith][(case, fs_hz)] = measure(case, fs_hz, arith)
    if "float" in results:
        print("\n".join(float_table(results["float"])) + "\n")
    if "fixed" in results:
        print("\n".join(fixed_table(results["fixed"], results.get("float", {}))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
