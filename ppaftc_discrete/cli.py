"""The ``ppaftc`` command line.

Exit codes: ``cliargs.EXIT_CODES``.  A user mistake gets a one-line message on
stderr, never a traceback, and is found before any work starts.
"""
from __future__ import annotations

import argparse
import json
from importlib.metadata import entry_points
import sys
from pathlib import Path

from .cliargs import (EXIT_CODES, add_drive_arguments, drive_overrides, EXIT_INTERRUPTED, EXIT_OK, EXIT_RUNTIME, EXIT_USAGE, EXIT_VIOLATION,
                      Parser, UsageError, add_arith_argument, add_command, add_duration_argument, add_fs_argument,
                      add_json_argument, add_no_progress_argument, add_out_dir_argument,
                      add_plot_argument, add_scenario_arguments, checked_duration, float_pair,
                      load_selected_scenario, make_output_dir, one_line,
                      print_report, progress_bar, show_progress)
from .controller import LAWS
from .errors import InputFileError, ParameterError, RuntimeFailure


def cmd_simulate(args: argparse.Namespace) -> int:
    from .arithmetic import get_arithmetic
    from .runner import run_scenario, scenario_report
    arithmetic = get_arithmetic(args.arith)
    scenario = load_selected_scenario(args)
    checked_duration(args.duration, scenario, args.fs)
    overrides = drive_overrides(args)
    for spec in scenario.runs:          # every run's drive and controller, checked before any runs
        spec.with_drive(overrides).controller(args.fs, args.law)
    update, close = progress_bar(show_progress(args), f"simulate {scenario.name} at {args.fs:g} Hz")
    try:
        results = run_scenario(scenario, args.fs, args.law, x0=args.x0, duration_s=args.duration,
                               progress=update, arithmetic=arithmetic,
                               drive_overrides=drive_overrides(args))
    finally:
        close()
    report = scenario_report(scenario, results, args.fs, args.law, args.case, args.arith)
    if args.plot:
        from .plotting import plot_runs
        plot_runs(results, args.plot, f"{scenario.name}: {scenario.title} "
                                      f"({args.law} law, {args.fs:g} Hz)")
    print_report(args, report, _print_summary)
    # the funnel promised: the prescribed one, or the effective one under a voltage limit
    return EXIT_OK if report["inside_promised_funnel"] else EXIT_VIOLATION


def _print_summary(report: dict) -> None:
    from .runner import effective_funnel_line, target_line
    def fmt(x, spec):
        width = int(spec.split(".")[0])
        return "-".rjust(width) if x is None else format(x, spec)
    print(f"{report['scenario']}  law={report['law']}  arith={report['arith']}  "
          f"fs={report['fs_hz']:g} Hz")
    print(f"{'run':<38} {'inside':>6} {'max mu|e|':>10} {'settle s':>9} "
          f"{'steady|e|':>10} {'peak |v|':>10} {'rms v':>8}")
    for r in report["runs"]:
        status = "yes" if r["inside_funnel"] else "NO"
        print(f"{r['label'][:38]:<38} {status:>6} {fmt(r['max_funnel_ratio'], '10.4f')} "
              f"{fmt(r['settling_time_s'], '9.3f')} {fmt(r['steady_max_abs_error'], '10.2e')} "
              f"{fmt(r['peak_command'], '10.3g')} {fmt(r['rms_command'], '8.3g')}")
        for line in (effective_funnel_line(r), target_line(r)):
            if line is not None:
                print(f"  {line}")
        if r["diverged_at_s"] is not None:
            print(f"  diverged at t = {r['diverged_at_s']:.4f} s: the state left every "
                  "physical range and the run was stopped there")
    print(f"controller step: {report['step_us']:.1f} us on average")


def cmd_feasibility(args: argparse.Namespace) -> int:
    from .feasibility import feasibility_report
    scenario = load_selected_scenario(args)
    report = feasibility_report(scenario, args.duration, drive_overrides(args))
    report.update({"case": args.case, "fs_hz": args.fs})
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        need = report["min_voltage_limit"]
        print(f"{report['scenario']}: {'feasible' if report['feasible'] else 'NOT feasible'}; "
              f"smallest voltage limit for every run: {'-' if need is None else format(need, '.1f')} V")
        for r in report["runs"]:
            line = (f"  {r['label'][:38]:<38} {'yes' if r['feasible'] else 'NO':>4}  "
                    f"needs >= {'-' if r['min_voltage_limit'] is None else format(r['min_voltage_limit'], '.1f')} V")
            ts = r.get("least_change", {}).get("settling_time_s")
            if ts is not None:
                line += f"; with this drive: settling time Ts >= {ts:.2f} s"
            print(line)
    return EXIT_OK if report["feasible"] else EXIT_VIOLATION


def cmd_figures(args: argparse.Namespace) -> int:
    from .figures import make_figures
    from .scenario import CASE_NUMBERS, load_case
    for number in CASE_NUMBERS:
        checked_duration(args.duration, load_case(number), args.fs)
    make_output_dir(args.out)
    paths = make_figures(args.out, fs_hz=args.fs, show_progress=show_progress(args),
                         duration_s=args.duration)
    for p in paths:
        print(p)
    return EXIT_OK


SIMULATE_DESCRIPTION = """
Run the controller at a sample rate fs against the motor plant (zero-order
hold, RK4 between samples) and report the funnel metrics.  Multi-run cases
report the worst run first, then each run.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="ppaftc",
        description="Prescribed-performance adaptive fault-tolerant control (PPAFTC) of a DC "
                    "motor with dead zone and actuator faults: discrete-time simulation, "
                    "figures of the paper, and (where installed) firmware export and HIL.",
        epilog=EXIT_CODES)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True

    p = add_command(sub, "simulate", cmd_simulate, "run a case or scenario in the sampled-data "
                                                   "loop", SIMULATE_DESCRIPTION,
                    "Example: ppaftc simulate --case 1 --fs 1000 --json.")
    add_scenario_arguments(p)
    add_fs_argument(p)
    p.add_argument("--x0", type=float_pair, metavar="X1,X2",
                   help="initial plant state (angle rad, speed rad/s) for every run")
    p.add_argument("--law", choices=LAWS, default="discrete",
                   help="'discrete': the sample-aware law (default); 'literal': the paper's "
                        "equations, forward Euler (diverges when sampled)")
    add_arith_argument(p)
    add_duration_argument(p)
    add_drive_arguments(p)
    add_json_argument(p)
    add_plot_argument(p, "save a plot of y, the error inside its funnel, and v (PNG, PDF, SVG)")
    add_no_progress_argument(p)

    p = add_command(
        sub, "feasibility", cmd_feasibility,
        "can this drive keep the prescribed funnel? (before any run)",
        "For each run of a case or scenario, bound the voltage needed to follow the reference "
        "and the funnel's prescribed error decay with the weakest actuator, largest bias, dead "
        "zone, friction and disturbance of its fault envelope (docs/drive.md).  If the drive is "
        "too weak: the smallest voltage limit, and the smallest settling time Ts this drive can "
        "keep.  Example: ppaftc feasibility --case 1 --voltage-limit 24 --json.  Exit codes: "
        "0 feasible, 1 not feasible, 2 bad input.")
    add_scenario_arguments(p)
    add_drive_arguments(p)
    add_fs_argument(p, "sample rate in Hz (reported; the bound is a continuous-time one)")
    add_duration_argument(p, "horizon of the reference in seconds (default: the scenario's)")
    add_json_argument(p, "print one JSON object")

    p = add_command(sub, "figures", cmd_figures, "reproduce the paper's Figures 3-10",
                    "Simulate the paper's cases and write Figures 3-10 as PNG files.")
    add_out_dir_argument(p, "output directory (created if missing; default docs/figures)",
                         default=Path("docs/figures"))
    add_fs_argument(p)
    add_duration_argument(p, "shorten every case to S seconds (default: each case's own)")
    add_no_progress_argument(p)

    for register in _extension_registrars():
        register(sub)
    return parser


def _extension_registrars():
    """Subcommands of the other parts (campaigns, firmware export, HIL, benchmarks), as
    registered under the entry point group ``ppaftc.commands`` of the installed package."""
    return [ep.load() for ep in sorted(entry_points(group="ppaftc.commands"), key=lambda e: e.name)]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = " ".join(filter(None, ("ppaftc", args.command, getattr(args, "hil_command", None))))
    try:
        return args.handler(args)
    except (ParameterError, InputFileError, UsageError) as exc:
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except RuntimeFailure as exc:
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
