"""The ``ppaftc`` command line.

Exit codes: ``cliargs.EXIT_CODES``.  A user mistake gets a one-line message on
stderr, never a traceback, and is found before any work starts.
"""
from __future__ import annotations

import argparse
import functools
from importlib.metadata import entry_points
import sys
from pathlib import Path

from .cliargs import (EXIT_CODES, add_drive_arguments, drive_overrides, EXIT_INTERRUPTED, EXIT_OK, EXIT_RUNTIME, EXIT_USAGE, EXIT_VIOLATION,
                      Parser, UsageError, add_arith_argument, add_command, add_duration_argument, add_fs_argument,
                      add_json_argument, add_no_progress_argument, add_out_dir_argument,
                      add_plot_argument, add_scenario_arguments, checked_duration, float_pair,
                      load_selected_scenario, make_output_dir, one_line,
                      print_report, progress_bar, show_progress,
                      add_seed_argument, output_file, whole_number_in, with_progress)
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


EXIT_UNKNOWN = 4                 # feasibility / design: neither verified nor impossible
FEASIBILITY_EXITS = ("Here exit 0 means verified, 1 impossible (no controller with this drive "
                     "keeps the funnel), 4 unknown; in the general list:")
VERDICT_EXIT = {"verified": EXIT_OK, "impossible": EXIT_VIOLATION, "unknown": EXIT_UNKNOWN}


def _checked_verification_input(args: argparse.Namespace):
    """(scenario, arithmetic): everything feasibility and design simulate, checked before
    any work (one-line errors)."""
    from .arithmetic import get_arithmetic
    from .sweep import runs_vectorized
    arithmetic = get_arithmetic(args.arith)
    scenario = load_selected_scenario(args)
    checked_duration(args.duration, scenario, args.fs)
    for spec in scenario.runs:
        spec = spec.with_drive(drive_overrides(args))
        spec.controller(args.fs)
        if not runs_vectorized(arithmetic, spec.drive):
            raise UsageError(f"--arith {args.arith} has no batch step for this drive: the "
                             "verification runs every envelope sample at once; use float or fixed")
    return scenario, arithmetic


def _verification_report(args: argparse.Namespace, make_report) -> tuple:
    """(scenario, report): ``make_report`` (feasibility_report or design_report) of the
    checked input under a progress bar."""
    scenario, arithmetic = _checked_verification_input(args)
    report = with_progress(args, f"{args.command} {scenario.name}", lambda update: make_report(
        scenario, args.fs, args.duration, drive_overrides(args), arithmetic, args.interior,
        args.search_sims, args.seed, progress=update))
    report["case"] = args.case
    return scenario, report


def cmd_feasibility(args: argparse.Namespace) -> int:
    from .feasibility import feasibility_report
    _, report = _verification_report(args, feasibility_report)
    print_report(args, report, _print_feasibility)
    return VERDICT_EXIT[report["verdict"]]


def _volts(v) -> str:
    return "none found" if v is None else f"{v:.1f} V"


def _print_feasibility(report: dict) -> None:
    need = report["min_voltage_limit"]
    print(f"{report['scenario']}: {report['verdict'].upper()}  (arith={report['arith']}, "
          f"fs={report['fs_hz']:g} Hz, {report['duration_s']:g} s)")
    print(f"  every run needs a limit >= {_volts(need['necessary'])} (necessary); "
          f"verified at {_volts(need['verified'])}")
    for r in report["runs"]:
        lim = r["min_voltage_limit"]
        print(f"  {r['label'][:38]:<38} {r['verdict']:<10} necessary >= {_volts(lim['necessary'])}"
              f", verified at {_volts(lim['verified'])}")
        v, n = r["verification"], r["necessary"]
        if v is not None:
            ratio = "diverged" if v["max_funnel_ratio"] is None else f"{v['max_funnel_ratio']:.3f}"
            print(f"    {v['samples']} envelope samples simulated; worst '{v['worst_sample']}', "
                  f"max mu|e| {ratio}")
        if not n["holds"] and n["test"] == "lp":
            print(f"    no controller can, for '{n['sample']}': no input within the limit keeps "
                  f"max mu|e| below {n['demand_ratio']:.3f} (LP, tight at t = {n['at_s']:.3f} s)")
        elif not n["holds"]:
            print(f"    no controller can, for '{n['sample']}': the {n['condition']} demand at "
                  f"t = {n['at_s']:.3f} s is {n['demand_ratio']:.2f} x what the drive and the "
                  "funnel allow")
        if "closest_to_failing" in r:
            print(f"    closest to failing: {r['closest_to_failing']}")
        for t0, t1 in r["reference_infeasible_intervals"][:5]:
            print(f"    the reference asks more than the drive can give in {t0:.3f}-{t1:.3f} s")
    print("  (simulation verifies the sampled faults only: docs/drive.md section 5)")


def cmd_design(args: argparse.Namespace) -> int:
    from .design import design_report, design_scenario_text
    scenario, report = _verification_report(args, design_report)
    if args.out is not None:
        args.out.write_text(design_scenario_text(scenario, report, drive_overrides(args),
                                                 args.duration), encoding="utf-8")
        report["out"] = str(args.out)
    print_report(args, report, _print_design)
    return VERDICT_EXIT[report["verdict"]]


def _print_design(report: dict) -> None:
    print(f"{report['scenario']}: designed funnel {report['verdict'].upper()}  "
          f"(arith={report['arith']}, fs={report['fs_hz']:g} Hz)")
    for r in report["runs"]:
        print(f"  {r['label'][:38]:<38} {r['verdict']:<10} {r['traded']}")
    if report.get("out"):
        print(f"  wrote {report['out']}")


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
        "can this drive keep the prescribed funnel? impossible / verified / unknown",
        "For each run of a case or scenario: 'impossible' when a necessary condition fails for "
        "the run or a vertex of its fault envelope, so no controller can keep the funnel: a "
        "closed form (the reference's demand or the funnel's decay against the best "
        "acceleration any input within the voltage limit can give) and, where the simulation "
        "did not verify, a linear programme over every input sequence within the limit; "
        "'verified' when the closed loop of this controller, behind the drive and in --arith, "
        "keeps the prescribed funnel for every sample of the fault envelope (its vertices and "
        "--interior random points, simulated at once); 'unknown' otherwise, with the condition "
        "closest to failing.  Also the smallest voltage limit of each bound, and when the "
        "reference asks more than the drive can give.  Simulation verifies the sampled faults "
        "only (docs/drive.md section 5).  Time: (1 + --search-sims) simulations of the horizon "
        "per run.  Example: ppaftc feasibility --case 7 --voltage-limit 24 --duration 5.",
        FEASIBILITY_EXITS)
    _add_verification_arguments(p, 3)

    p = add_command(
        sub, "design", cmd_design,
        "the tightest funnel this drive keeps, verified, written as a scenario",
        "For each run: the smallest settling time Ts, then the smallest epsilon, that are "
        "'verified' as in ppaftc feasibility (the funnel forms start infinitely wide, so the "
        "initial width is no lever), searched with at most --search-sims simulations each "
        "between the necessary bound and a verified value.  The controller keeps the gains the "
        "drive derives (drive.controller_fields), written out.  --out writes a scenario that "
        "simulate, hil run and export take as it is.  Example: ppaftc design --case 1 "
        "--voltage-limit 24 --encoder-cpr 4096 --duration 5 --out case1-24V.toml.",
        FEASIBILITY_EXITS)
    _add_verification_arguments(p, 5)
    p.add_argument("--out", type=output_file, metavar="FILE",
                   help="write the designed scenario (TOML) here")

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


def _add_verification_arguments(p, search_sims: int) -> None:
    """The options feasibility and design share."""
    add_scenario_arguments(p)
    add_drive_arguments(p)
    add_fs_argument(p, "sample rate of the simulated loop in Hz (default 1000)")
    add_arith_argument(p, "arithmetic of the simulated controller (float or fixed: the "
                          "verification runs every envelope sample at once)")
    add_duration_argument(p, "horizon in seconds (default: the scenario's)")
    p.add_argument("--interior", type=whole_number_in(0, 256), default=8, metavar="N",
                   help="random interior points of the fault envelope per run, besides its "
                        "vertices (default 8)")
    p.add_argument("--search-sims", type=whole_number_in(0, 20), default=search_sims,
                   metavar="N", help="simulations each search may use per run (feasibility: "
                                     "the verified voltage; design: Ts, then epsilon; default "
                                     f"{search_sims})")
    add_seed_argument(p, "--seed", "seed of the interior points (default 0)")
    add_json_argument(p, "print one JSON object")
    add_no_progress_argument(p)


def _extension_registrars():
    """Subcommands of the other parts (campaigns, firmware export, HIL, identification), as
    registered under the entry point group ``ppaftc.commands`` of the installed package."""
    return [ep.load() for ep in sorted(entry_points(group="ppaftc.commands"), key=lambda e: e.name)]


@functools.cache
def _parser() -> argparse.ArgumentParser:
    """The parser main() uses, built once per process: building it scans the installed
    entry points and creates some forty subparsers (about 0.1 s), and parsing leaves
    it unchanged."""
    return build_parser()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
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
