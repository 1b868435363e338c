"""The ``ppaftc compare`` and ``ppaftc sweep`` subcommands (registered by ``cli.py``)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .arithmetic import ARITHMETICS
from .cliargs import (EXIT_OK, EXIT_VIOLATION, add_command, add_drive_arguments,
                      add_duration_argument, add_fs_argument, add_json_argument,
                      add_no_progress_argument, add_out_dir_argument, add_plot_argument,
                      add_scenario_arguments, add_seed_argument, checked_duration,
                      drive_overrides, input_file, load_selected_scenario, make_output_dir,
                      one_line, output_dir,
                      positive_float, positive_int, print_report, whole_number_in,
                      with_progress)
from .errors import UsageError


def cmd_compare(args: argparse.Namespace) -> int:
    from .baselines import BASELINES
    from .baselines.tune import baseline_config
    from .compare import compare_controllers, comparison_drive, format_table, plot_comparison
    scenario = load_selected_scenario(args)
    checked_duration(args.duration, scenario, args.fs)
    overrides = drive_overrides(args)
    drive = comparison_drive(scenario, overrides)    # every config, checked before any run
    for spec in scenario.runs:
        spec.with_drive(overrides).controller(args.fs)
    for name in BASELINES:
        baseline_config(name, drive)
    rows = with_progress(args, f"compare on {scenario.name} at {args.fs:g} Hz",
                         lambda update: compare_controllers(
                             scenario, args.fs, case=args.case, duration_s=args.duration,
                             progress=update, drive_overrides=overrides))
    if args.plot:
        plot_comparison(rows, args.plot, f"{scenario.name}: PPAFTC and the baselines, "
                                         f"{args.fs:g} Hz, same plant, dead zone and faults")
    print_report(args, [row.report for row in rows], lambda _: print(format_table(rows)))
    return EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    from .campaign import CampaignSpec
    from .drive import DriveConfig
    from .sweep import plot_sweep, sweep
    checked_duration(args.duration, None, args.fs)
    drive = DriveConfig(**drive_overrides(args))
    spec = CampaignSpec(n=args.n, seed=args.seed, fs_hz=args.fs, duration_s=args.duration,
                        arith=args.arith, drive=drive, chunk=args.chunk)
    # the controller for this drive, and whether the arithmetic accepts it, before any work
    spec.check()
    if args.results is not None or args.workers is not None or args.scheduler is not None:
        return _chunked_sweep(args, spec)
    arithmetic = spec.arithmetic()
    make_output_dir(args.out)   # before the long run, so that its results are never lost
    report, metrics = with_progress(
        args, f"sweep {args.n} scenarios at {args.fs:g} Hz",
        lambda update: sweep(args.n, args.fs, args.seed, args.duration, arithmetic,
                             worst=args.worst, out_dir=args.out, progress=update, drive=drive))
    if args.plot:
        plot_sweep(metrics, args.plot, f"sweep of {args.n} scenarios, seed {args.seed}, "
                                       f"{args.fs:g} Hz, {args.arith}")
    print_report(args, report, _print_sweep)
    return EXIT_OK if report["violations"] == 0 else EXIT_VIOLATION


def _chunked_sweep(args: argparse.Namespace, spec) -> int:
    """``ppaftc sweep`` in chunks (``campaign.py``): a results folder, a cluster, or both."""
    from .campaign import sweep_report
    from .sweep import plot_sweep
    [result], wall = run_chunked(args, [(spec, args.results)],
                                 f"sweep {args.n} scenarios at {args.fs:g} Hz")
    make_output_dir(args.out)
    report = with_progress(args, "re-run the worst cases",
                           lambda update: sweep_report(result, args.worst, args.out, wall, update))
    report["results"] = None if args.results is None else str(args.results)
    if args.plot:
        plot_sweep(result.rows, args.plot, f"sweep of {args.n} scenarios, seed {args.seed}, "
                                           f"{args.fs:g} Hz, {args.arith}")
    print_report(args, report, _print_sweep)
    return EXIT_OK if report["violations"] == 0 else EXIT_VIOLATION


def run_chunked(args: argparse.Namespace, jobs: list, desc: str):
    """([the complete ``CampaignResult`` of each (spec, results folder or None) of
    ``jobs``], wall s), one after another on the backend of --workers / --scheduler;
    every input checked first."""
    import time

    from .campaign import ResultsFolder, make_backend, run_campaign
    for spec, results in jobs:
        spec.check()
        if results is not None:
            ResultsFolder(results, spec)    # another campaign's folder: refused here
    backend = make_backend(args.workers, args.scheduler)
    total = sum(spec.n for spec, _ in jobs)
    try:
        if backend.dashboard_link:
            print(f"Dask dashboard: {backend.dashboard_link}", file=sys.stderr)
        c0 = time.perf_counter()

        def work(update):
            out, done = [], 0
            for spec, results in jobs:
                sub = None if update is None else (
                    lambda f, base=done, n=spec.n: update((base + f * n) / total))
                out.append(run_campaign(spec, backend, results, sub))
                done += spec.n
            return out
        return with_progress(args, desc, work), time.perf_counter() - c0
    finally:
        backend.close()


def add_cluster_arguments(p, chunk_help: str) -> None:
    """--results, --workers, --scheduler, --chunk: the chunked campaign of campaign.py."""
    from .campaign import DEFAULT_CHUNK, MAX_CHUNK
    p.add_argument("--results", type=output_dir, metavar="DIR",
                   help="write one Parquet file per chunk (one row per scenario) and a "
                        "manifest there; a second run with the same arguments skips the "
                        "finished chunks (needs pyarrow: pip install 'ppaftc[distributed]')")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=whole_number_in(1, 1024), metavar="N",
                       help="run the chunks on a new dask.distributed LocalCluster of N "
                            "processes on this machine (one thread each)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run the chunks on an existing Dask cluster, e.g. "
                            "tcp://10.0.0.5:8786 (every worker needs ppaftc installed)")
    p.add_argument("--chunk", type=whole_number_in(1, MAX_CHUNK), default=DEFAULT_CHUNK,
                   metavar="K", help=chunk_help)


def _print_sweep(r: dict) -> None:
    print(f"sweep  n={r['n']}  seed={r['seed']}  fs={r['fs_hz']:g} Hz  arith={r['arith']} "
          f"({r['mode']})  duration={r['duration_s']:g} s  wall={r['wall_s']:.1f} s "
          f"(sweep {r['sweep_wall_s']:.1f} s, {r['scenario_steps_per_s']:,} scenario-steps/s)")
    limited = r["drive"]["voltage_limit"] is not None
    print(f"funnel violations: {r['violations']} of {r['n']} ({100 * r['violation_rate']:.2f} %"
          f"{', effective funnel under the voltage limit' if limited else ''}), "
          f"diverged: {r['diverged']}")
    if limited:
        print(f"left the prescribed funnel at some time: {r['prescribed_violations']} of {r['n']}")
    q = r["settling_time_s"]
    if q:
        print("settling time s (last |e| > epsilon): "
              + "  ".join(f"{k}={v:.3f}" for k, v in q.items()))
    print("histogram: " + "  ".join(
        f"[{b['from_s']:g},{'inf' if b['to_s'] is None else format(b['to_s'], 'g')}):{b['count']}"
        for b in r["settling_histogram"]))
    print(f"{'rank':>4} {'index':>6} {'inside':>6} {'max mu|e|':>10} {'settle s':>9} "
          f"{'IAE':>8} {'peak |v|':>10} {'vec dev':>8}  file")
    for w in r["worst"]:
        m = w["metrics"]
        ratio = "-" if m["max_funnel_ratio"] is None else f"{m['max_funnel_ratio']:.4f}"
        settle = "-" if m["settling_time_s"] is None else f"{m['settling_time_s']:.3f}"
        peak = "-" if m["peak_command"] is None else f"{m['peak_command']:.3g}"
        dev = w.get("max_rel_deviation", "n/a")
        dev = "differs" if dev is None else dev if isinstance(dev, str) else f"{dev:.1e}"
        print(f"{w['rank']:>4} {w['index']:>6} {'yes' if m['inside_funnel'] else 'NO':>6} "
              f"{ratio:>10} {settle:>9} {m['iae'] or 0:8.4f} {peak:>10} {dev:>8}  "
              f"{w['file'] or '-'}")
    if r["mode"] == "vectorized":
        print("worst cases re-run one by one through the scalar loop (what a replay runs); "
              "'vec dev' = largest relative difference from the vectorised metrics")


COMPARE_DESCRIPTION = """
Run PPAFTC and the four baselines (Nussbaum-gain backstepping, PID with
anti-windup, MPC solved by OSQP every sample, sliding mode with a boundary
layer) at the same sample rate through the same plant, dead zone, faults,
disturbances and drive, and print one row per controller.  Baseline gains:
docs/baselines.md.  With a drive (--voltage-limit etc.) every controller runs
through it; each baseline's own command limit becomes the voltage limit (its
anti-windup acts at the rail) and its gains are re-tuned for the drive by the
same grid search on case 2 (python -m ppaftc.discrete.baselines.tune; a few
minutes); the JSON says which gains under "tuning".
"""
SWEEP_DESCRIPTION = """
Draw N random scenarios (initial state, motor parameters, dead zone, gain/bias
faults with steps, pulse/cosine/noise disturbances; bounds in
docs/robustness.md), run PPAFTC on all of them and report the rate of funnel
violations, the settling-time distribution and the worst cases, each saved as
a scenario file that 'ppaftc simulate --scenario FILE --fs HZ' replays.
--arith float runs all scenarios at once, vectorised with numpy; --arith fixed
runs the compiled fixed-point kernel on all of them at once (needs a C
compiler).  The drive flags put the same physical drive under every scenario
(and into its scenario file); under a voltage limit a violation means leaving
the effective (input-constrained) funnel, as for 'ppaftc simulate'.  An
arithmetic whose batch step does not report its funnel widening runs a
voltage-limited campaign one scenario after another.
"""


def register(sub) -> None:
    p = add_command(sub, "compare", cmd_compare,
                    "PPAFTC against PID, SMC, MPC and Nussbaum baselines on one scenario",
                    COMPARE_DESCRIPTION, "Example: ppaftc compare --case 2 --plot fig5.png.  "
                                         "Exit code 0 whichever controller left the funnel.")
    add_scenario_arguments(p)
    add_fs_argument(p, "sample rate of every controller in Hz (default 1000)")
    add_duration_argument(p)
    add_drive_arguments(p, "default: the scenario's [drive] table, else ideal; the "
                           "baselines are re-tuned for it")
    add_json_argument(p, "print a JSON list, one object per controller with the keys of "
                         "'ppaftc simulate --json' plus 'controller'")
    add_plot_argument(p, "save y, e in the funnel, |e| (log) and v of every controller")
    add_no_progress_argument(p)

    p = add_command(sub, "sweep", cmd_sweep, "Monte-Carlo robustness campaign over random "
                                             "scenarios", SWEEP_DESCRIPTION,
                    "Example: ppaftc sweep --n 1000 --fs 1000 --out out/sweep --voltage-limit 24.  "
                    "Exit code 1: some scenario left the funnel it promised or diverged.")
    p.add_argument("--n", type=positive_int, required=True, metavar="N",
                   help="number of random scenarios")
    add_fs_argument(p)
    p.add_argument("--arith", choices=ARITHMETICS, default="float",
                   help="'float' (default) or 'fixed' (the C kernel), both vectorised")
    add_seed_argument(p, "--seed", "seed of the campaign; scenario i depends only on (S, i) "
                                   "(default 1)", default=1, metavar="S")
    add_duration_argument(p, "simulated seconds per scenario (default 20, as the paper's cases)",
                          default=20.0)
    add_drive_arguments(p, "the same drive under every scenario; default: ideal")
    p.add_argument("--worst", type=positive_int, default=5, metavar="K",
                   help="how many worst cases to report and save (default 5)")
    add_out_dir_argument(p, "directory for the worst-case scenario files (default out/sweep)",
                         default=Path("out/sweep"))
    add_json_argument(p)
    add_plot_argument(p, "save histograms of settling time and max mu|e|")
    add_no_progress_argument(p)
    add_cluster_arguments(p, "scenarios per chunk with --results/--workers/--scheduler "
                             "(default %(default)s)")
    register_campaign(sub)


CAMPAIGN_DESCRIPTION = """
The fault-tolerance comparison.  Every controller is tuned once on the nominal
motor with no fault and no disturbance: PPAFTC keeps the paper's parameters,
and each baseline (Nussbaum, PID, MPC, SMC) gets the grid search of
docs/baselines.md on case 2 with the nominal plant, behind the campaign's
drive.  Then every controller runs the same N random scenarios of
'ppaftc sweep' (gain and bias faults with steps, dead zones, disturbances,
initial states; docs/robustness.md) behind that drive, and the table gives per
controller the fraction that kept the prescribed funnel (and the effective
one PPAFTC promises under a voltage limit), the worst max mu|e|, the IAE and
settling-time distributions (median, p95, p99, worst), the divergences and the
steady RMS command.  The MPC solves a QP per loop and sample and runs one loop
at a time: --one-by-one-n limits it to the first M of the same scenarios.
docs/fault-tolerance.md has the table and what it says.
"""


def cmd_campaign(args: argparse.Namespace) -> int:
    import dataclasses
    import json

    from .drive import DriveConfig
    from .fault_tolerance import (DEFAULT_DRIVE, Tuning, campaign_specs, controller_summary,
                                  format_table, plot_cdfs, tune_controllers)
    checked_duration(args.duration, None, args.fs)
    base = DriveConfig() if args.ideal_drive else DEFAULT_DRIVE
    drive = DriveConfig(**{**dataclasses.asdict(base), **drive_overrides(args)})
    controllers = tuple(dict.fromkeys(args.controllers))
    arguments = {"n": args.n, "seed": args.seed, "fs_hz": args.fs, "duration_s": args.duration,
                 "arith": args.arith, "drive": dataclasses.asdict(drive), "chunk": args.chunk,
                 "controllers": list(controllers), "tuning_duration_s": args.tuning_duration,
                 "one_by_one_n": args.one_by_one_n}
    tunings = None
    record = None if args.results is None else args.results / "comparison.json"
    if record is not None:
        from .campaign import require_pyarrow
        require_pyarrow()
        if record.exists():
            found = json.loads(record.read_text(encoding="utf-8"))
            if found.get("arguments") != json.loads(json.dumps(arguments)):
                raise UsageError(f"--results: {args.results} holds another comparison "
                                 "(its comparison.json has other arguments)")
            tunings = [Tuning(**t) for t in found["tuning"]]
        elif args.results.exists() and any(args.results.iterdir()):
            raise UsageError(f"--results: {args.results} is not empty and has no "
                             "comparison.json: choose another folder")
    if tunings is None and args.tuning is not None:
        tunings = _reused_tuning(args.tuning, arguments)
    # the controllers and the drive, checked before the tuning (a bad drive fails here)
    for spec in campaign_specs([Tuning(c, {}, None, 0) for c in controllers], args.n,
                               args.seed, args.fs, args.duration, drive, args.chunk,
                               args.arith, args.one_by_one_n):
        spec.check()
    if tunings is None:
        tunings = with_progress(args, "tune the baselines on the nominal plant",
                                lambda update: tune_controllers(
                                    controllers, args.fs, drive, args.tuning_duration, update))
        if record is not None:
            args.results.mkdir(parents=True, exist_ok=True)
            text = json.dumps({"arguments": arguments,
                               "tuning": [dataclasses.asdict(t) for t in tunings]}, indent=1)
            tmp = record.with_name(record.name + ".tmp")
            tmp.write_text(text, encoding="utf-8")
            tmp.replace(record)
    specs = campaign_specs(tunings, args.n, args.seed, args.fs, args.duration, drive,
                           args.chunk, args.arith, args.one_by_one_n)
    jobs = [(spec, None if args.results is None else args.results / spec.controller)
            for spec in specs]
    results, wall = run_chunked(args, jobs, f"campaign: {len(specs)} controllers")
    report = {**{k: arguments[k] for k in ("seed", "fs_hz", "duration_s", "arith", "drive")},
              "n": args.n, "wall_s": round(wall, 1),
              "controllers": [{"controller": t.controller, "tuning": dataclasses.asdict(t),
                               "summary": controller_summary(
                                   r.rows, t.controller == "ppaftc"
                                   and drive.voltage_limit is not None)}
                              for t, r in zip(tunings, results)]}
    if args.plot:
        plot_cdfs({t.controller: r.rows for t, r in zip(tunings, results)}, args.plot,
                  f"fault-tolerance campaign: seed {args.seed}, {args.fs:g} Hz, "
                  f"tuned on the nominal plant")
    print_report(args, report, lambda r: print(format_table(r)))
    return EXIT_OK


# what a tuning depends on: a comparison.json with these arguments can lend its tuning
TUNING_ARGUMENTS = ("fs_hz", "drive", "controllers", "tuning_duration_s")


def _reused_tuning(path: Path, arguments: dict) -> list:
    """The tuning recorded in another comparison's ``comparison.json`` (--tuning), if it was
    tuned for the same sample rate, drive, controllers and tuning duration."""
    import json

    from .fault_tolerance import Tuning
    from .validation import read_text_file
    try:
        found = json.loads(read_text_file(path, "tuning file", 1_000_000))
        tunings = [Tuning(**t) for t in found["tuning"]]
        theirs = {k: found["arguments"][k] for k in TUNING_ARGUMENTS}
    except (ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"--tuning: {path} is not a comparison.json ({one_line(exc)})") from None
    ours = json.loads(json.dumps({k: arguments[k] for k in TUNING_ARGUMENTS}))
    if theirs != ours:
        differ = ", ".join(k for k in TUNING_ARGUMENTS if theirs[k] != ours[k])
        raise UsageError(f"--tuning: {path} was tuned for another {differ}")
    return tunings


def register_campaign(sub) -> None:
    from .baselines import CONTROLLERS
    from .baselines.tune import TUNING_DURATION_S
    p = add_command(sub, "campaign", cmd_campaign,
                    "fault-tolerance comparison: every controller tuned on the nominal "
                    "motor, run on the same random faults", CAMPAIGN_DESCRIPTION,
                    "Example: ppaftc campaign --n 1000 --workers 2 --results out/ft "
                    "--plot ft.png.  Exit code 0 whichever controller left the funnel.")
    p.add_argument("--n", type=positive_int, required=True, metavar="N",
                   help="number of random scenarios (the same for every controller)")
    add_fs_argument(p, "sample rate of every controller in Hz (default 1000)")
    p.add_argument("--arith", choices=ARITHMETICS, default="float",
                   help="PPAFTC's arithmetic: 'float' (default) or 'fixed' (the C kernel); "
                        "the baselines are float")
    add_seed_argument(p, "--seed", "seed of the scenarios (default 1)", default=1, metavar="S")
    add_duration_argument(p, "simulated seconds per scenario (default 20)", default=20.0)
    p.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS),
                   metavar="NAME", help=f"which of {', '.join(CONTROLLERS)} (default all)")
    p.add_argument("--tuning-duration", type=positive_float, default=TUNING_DURATION_S,
                   metavar="S", help="seconds of the nominal case 2 per grid point "
                                     "(default %(default)s)")
    p.add_argument("--tuning", type=input_file, metavar="FILE",
                   help="reuse the tuning of an earlier comparison (its DIR/comparison.json), "
                        "if tuned for the same --fs, drive, --controllers and "
                        "--tuning-duration")
    p.add_argument("--one-by-one-n", type=positive_int, metavar="M",
                   help="a controller without a batch step (the MPC) runs only the first M "
                        "of the N scenarios (default: all N), in chunks 50 times smaller")
    add_drive_arguments(p, "default: 24 V, 4096 counts, one sample of delay")
    p.add_argument("--ideal-drive", action="store_true",
                   help="start from the paper's ideal drive instead of the default one")
    add_cluster_arguments(p, "scenarios per chunk (default %(default)s)")
    add_json_argument(p)
    add_plot_argument(p, "save the empirical CDFs of max mu|e| and IAE, one line per controller")
    add_no_progress_argument(p)
