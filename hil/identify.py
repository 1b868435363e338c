"""``ppaftc identify LOG``: the motor's model from a recorded run (a CAN log of the
project's frames, or a CSV of t, v, y), fitted by ``ppaftc.discrete.identify``;
``ppaftc hil identify``: the identification experiment (``excitation.VoltageExcitation``)
run by the controller node against the emulator or a drive over the bus, recorded by
the launcher, and fitted in the same command.

Here, not in the core package, because a CAN log is read with the HIL's DBC and log
tools (the core imports none of the other parts)."""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from ppaftc.discrete.cliargs import (EXIT_OK, add_command, add_drive_arguments,
                                     add_json_argument, add_no_progress_argument,
                                     add_plot_argument, drive_overrides, input_file,
                                     output_file, positive_float, print_report, sample_rate,
                                     with_progress)
from ppaftc.discrete.errors import InputFileError, UsageError
from ppaftc.discrete.excitation import ABORT_RANGES

# the experiment's default amplitude, a share of the drive's limit: above most dead
# zones (up to 30 % of the limit), with room for the P loop and the brake
DEFAULT_AMPLITUDE_SHARE = 0.5

FORMATS = {"asc": (".asc",), "blf": (".blf",), "candump": (".log",), "csv": (".csv",)}


def log_format(path: Path, given: str | None) -> str:
    """The format of LOG: --format, else its suffix; a CAN log's suffix must be its
    format's (python-can picks its reader by the suffix)."""
    suffix = path.suffix.lower()
    by_suffix = next((name for name, suffixes in FORMATS.items() if suffix in suffixes), None)
    if given is None:
        if by_suffix is None:
            raise UsageError(f"cannot tell the format of {path} from its suffix; give "
                             f"--format ({', '.join(FORMATS)})")
        return by_suffix
    if given != "csv" and suffix not in FORMATS[given]:
        raise UsageError(f"--format {given}: the log's name must end in "
                         f"{' or '.join(FORMATS[given])} (python-can reads it by its suffix)")
    return given


def can_record(log: Path, fs_hz: float, count_rad: float, dbc: Path | None = None,
               key_file: Path | None = None):
    """The record (v of the Command frames, y of the Sensor frames, matched by sequence
    number) of the longest stretch of steps where both are present.  With ``key_file``
    every Sensor and Command frame's MAC must check."""
    from ppaftc.discrete.identify import Record
    from .logtools import log_series, verified_frames
    if key_file is not None:
        from .secoc import read_key_file
        key, bad = read_key_file(key_file), 0
        for _, verdict, frame in verified_frames(log, key, dbc):
            if not isinstance(frame, str) and frame.name in ("Sensor", "Command") \
                    and verdict != "ok":
                bad += 1
        if bad:
            raise InputFileError(f"{log}: {bad} Sensor or Command frame(s) fail the MAC check "
                                 f"under {key_file}")
    series = log_series(log, dbc, count_rad)
    y, v = series["y"], series["v"]
    if y.k.size == 0 or v.k.size == 0:
        raise InputFileError(f"{log}: no Sensor and Command frames of the ppaftc DBC (a log "
                             "of another bus or DBC?)")
    if y.unit == "counts":
        raise UsageError(f"{log} carries encoder counts: give --encoder-cpr")
    y_of = dict(zip(y.k.tolist(), y.values.tolist()))
    v_of = dict(zip(v.k.tolist(), v.values.tolist()))
    steps = sorted(set(y_of) & set(v_of))
    if not steps:
        raise InputFileError(f"{log}: no step has both its Sensor and its Command frame")
    breaks = np.flatnonzero(np.diff(steps) != 1) + 1
    stretches = np.split(np.array(steps), breaks)
    longest = max(stretches, key=len)
    return Record(v=np.array([v_of[k] for k in longest.tolist()]),
                  y=np.array([y_of[k] for k in longest.tolist()]), fs_hz=fs_hz,
                  source=str(log)), len(steps) - len(longest)


def cmd_identify(args: argparse.Namespace) -> int:
    from ppaftc.discrete.drive import DriveConfig
    from ppaftc.discrete.identify import read_csv_record
    fmt = log_format(args.log, args.format)
    drive = DriveConfig(**drive_overrides(args))
    if fmt == "csv":
        record = read_csv_record(args.log, args.fs, drive.count_rad, args.y_unit)
        skipped = 0
    else:
        record, skipped = can_record(args.log, args.fs or 1000.0, drive.count_rad, args.dbc,
                                     args.key_file)
    _, report = fit_record(args, record, drive, args.out, args.plot)
    report["steps_left_out"] = skipped
    print_report(args, report, _print_fit)
    return EXIT_OK


def fit_record(args, record, drive, scenario_out: Path | None, plot: Path | None):
    """Fit ``record`` behind ``drive``; write the scenario and the plot where asked; the
    fit and its report (``identify.fit_report``)."""
    from ppaftc.discrete.identify import fit_report, identify, scenario_of
    source = Path(record.source).name
    fit = with_progress(args, f"identify {source}",
                        lambda update: identify(record, drive, args.coulomb_slope))
    report = fit_report(fit, record, args.inertia, args.dead_zone_slope)
    if scenario_out:
        duration = round(min(max((record.n - 1) / record.fs_hz, 1.0), 60.0), 6)
        scenario_out.write_text(scenario_of(fit, scenario_out.stem, args.inertia,
                                            args.dead_zone_slope, duration_s=duration,
                                            source=source))
        report["scenario"] = str(scenario_out)
    if plot:
        plot_fit(fit, record, plot)
        report["plot"] = str(plot)
    return fit, report


def experiment_law(experiment: dict, ctrl, voltage_limit: float | None):
    """The controller node's law for ``hil identify``: the run configuration's
    ``excitation`` (``guarded_experiment``'s arguments); its telemetry carries the
    angle from the start as z1 and "braking" as saturated."""
    from ppaftc.discrete.arithmetic import Telemetry
    from ppaftc.discrete.excitation import guarded_experiment
    from .controller_node import NodeLaw
    guarded = guarded_experiment(**experiment)
    fs_hz = 1.0 / ctrl.period_s
    return NodeLaw(init=lambda: guarded.init(fs_hz, voltage_limit), step=guarded.step,
                   telemetry=lambda st: Telemetry(*(0.0,) * 7, st.deviation, 0.0, st.braking),
                   period_s=ctrl.period_s, encoder_count_rad=ctrl.encoder_count_rad)


class _Stopped(Exception):
    """A session of ``hil identify`` that did not end well: its exit code."""

    def __init__(self, code: int):
        self.code = code


def _record_stage(args, session, kind: str, experiment, duration_s: float, log: Path):
    """One session of the experiment on ``session`` (``launcher.session_bus``); its
    record (the longest stretch of whole steps)."""
    import signal
    import sys
    from .launcher import record_experiment, session_failure
    fields = {"kind": kind, "fields": dataclasses.asdict(experiment),
              "angle_range_rad": args.angle_range}
    stage_args = argparse.Namespace(**(vars(args) | {"log": log, "duration": duration_s}))
    spec, log, outcome = record_experiment(stage_args, fields, *session)
    if outcome.signum is not None:
        print(f"hil identify: interrupted ({signal.Signals(outcome.signum).name}); the CAN "
              f"log is kept ({log})", file=sys.stderr)
        raise _Stopped(128 + outcome.signum)
    failure = session_failure(outcome)
    if failure is not None:
        print(f"ppaftc hil identify: error: {failure[1]}", file=sys.stderr)
        raise _Stopped(failure[0])
    record, skipped = can_record(log, args.fs, spec.drive.count_rad, args.dbc)
    return record, skipped, log


def cmd_hil_identify(args: argparse.Namespace) -> int:
    import signal
    import sys
    from ppaftc.discrete.excitation import VoltageExcitation
    from .launcher import interrupt_on_signals, session_bus
    spec, name = _selected_run(args)
    drive = spec.drive
    if drive.voltage_limit is None:
        raise UsageError("the experiment brakes with the drive's voltage limit: give "
                         "--voltage-limit (or a [drive] table with one)")
    amplitude = args.amplitude if args.amplitude is not None else \
        DEFAULT_AMPLITUDE_SHARE * drive.voltage_limit
    probe = VoltageExcitation(amplitude, args.probe_duration if not args.probe_only
                              else args.duration, args.angle_range, args.signal,
                              args.bandwidth, args.excitation_seed, args.kp)
    probe.check_drive(args.fs, drive.voltage_limit)
    interrupt_on_signals()
    try:
        with session_bus(args, "hil identify") as session:
            return _identify_over_the_bus(args, session, probe, drive, name)
    except _Stopped as stop:
        return stop.code
    except KeyboardInterrupt as exc:          # between the sessions
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"hil identify: interrupted ({signal.Signals(signum).name})", file=sys.stderr)
        return 128 + signum


def _identify_over_the_bus(args, session, probe, drive, name: str) -> int:
    """The probe, the designed experiment sized from its fit (unless --probe-only), the
    fit of the last record, the files and the report."""
    from ppaftc.discrete.excitation import excitation_for
    from ppaftc.discrete.identify import identified_plant
    base = args.log.with_suffix("") if args.log else args.out / f"identify-{name}"
    suffix = args.log.suffix if args.log else ".asc"
    scenario_out = args.out / f"identified-{name}.toml"
    plot = None if args.no_plot else args.out / f"identify-{name}.png"
    record, skipped, log = _record_stage(
        args, session, "voltage", probe, probe.duration_s,
        base.with_name(base.name + ("" if args.probe_only else "-probe") + suffix))
    stages = {"probe": probe.describe() | experiment_figures(record, args.angle_range,
                                                             drive.voltage_limit)
              | {"log": str(log)}}
    if not args.probe_only:
        probe_fit, _ = fit_record(args, record, drive, None, None)
        designed = excitation_for(identified_plant(probe_fit), drive,
                                  angle_rad=args.angle_range, seed=args.excitation_seed)
        stages["probe"]["fit"] = {n: probe_fit.value(n) for n in ("input_gain", "damping")}
        record, skipped, log = _record_stage(args, session, "pd", designed, args.duration,
                                             base.with_name(base.name + suffix))
        stages["designed"] = designed.describe() | experiment_figures(
            record, args.angle_range, drive.voltage_limit) | {"log": str(log)}
    _, report = fit_record(args, record, drive, scenario_out, plot)
    report["steps_left_out"] = skipped
    report["experiment"] = stages
    report["log"] = str(log)
    (args.out / f"identify-{name}.json").write_text(json.dumps(report, indent=2))
    print_report(args, report, _print_experiment_and_fit)
    return EXIT_OK


def _selected_run(args):
    """The run the experiment drives (its plant is the emulator's), with the command
    line's drive, and the scenario's name."""
    from ppaftc.discrete.cliargs import load_selected_scenario
    from ppaftc.discrete.errors import ParameterError
    scenario = load_selected_scenario(args)
    if not 1 <= args.run <= len(scenario.runs):
        raise ParameterError(f"{scenario.name} has {len(scenario.runs)} run(s), not {args.run}")
    return scenario.runs[args.run - 1].with_drive(drive_overrides(args)), scenario.name


def experiment_figures(record, angle_range: float, limit: float) -> dict:
    """What an experiment did, read off its record: how far the angle went from its
    start, how often the command sat at the limit, when the guard ended it."""
    deviation = np.abs(record.y - record.y[0])
    past = np.flatnonzero(deviation > ABORT_RANGES * angle_range)
    return {"max_deviation_rad": float(np.max(deviation)),
            "ended_at_s": float(past[0] / record.fs_hz) if past.size else None,
            "outside_range_share": float(np.mean(deviation > angle_range)),
            "at_limit_share": float(np.mean(np.abs(record.v) >= limit))}


def _print_experiment_and_fit(report: dict) -> None:
    stages = report["experiment"]
    p = stages["probe"]
    print(f"probe: {p['signal']} of {p['amplitude_v']:g} V up to {p['bandwidth_hz']:g} Hz for "
          f"{p['duration_s']:g} s around a P loop of {p['kp_v_per_rad']:.3g} V/rad"
          + (f"; k psi/J {p['fit']['input_gain']:.4g}, D/J {p['fit']['damping']:.4g}"
             if "fit" in p else ""))
    if "designed" in stages:
        d = stages["designed"]
        print(f"designed: PD loop kp {d['kp_v_per_rad']:.3g} V/rad, kd {d['kd_v_s_per_rad']:.3g} "
              f"V s/rad around a multisine of {d['angle_rad']:g} rad up to "
              f"{d['omega_rad_s']:.3g} rad/s")
    for label, e in stages.items():
        print(f"{label}: the angle went {e['max_deviation_rad']:.3g} rad from its start (range "
              f"{report['experiment']['probe']['angle_range_rad']:g}; outside it "
              f"{100 * e['outside_range_share']:.1f} % of the time), the command at the limit "
              f"{100 * e['at_limit_share']:.1f} % of the time; log {e['log']}")
        if e["ended_at_s"] is not None:
            print(f"warning: {label}: the angle left {ABORT_RANGES:g} times the range at "
                  f"t = {e['ended_at_s']:.3f} s and the experiment ended there (0 V): lower "
                  "--amplitude, or widen --angle-range")
    _print_fit(report)


def _print_fit(report: dict) -> None:
    print(f"{report['source']}: {report['samples']} samples at {report['fs_hz']:g} Hz, "
          f"NRMSE {report['nrmse']:.4f}, residual std {report['residual_std_rad']:.3g} rad, "
          f"{report['evaluations']} evaluations")
    print(f"{'parameter':<11} {'is':<16} {'estimate':>12} {'std err':>10}  "
          f"{'95 % interval':<25} unit")
    for name, e in report["estimates"].items():
        low, high = e["ci95"]
        print(f"{name:<11} {e['is']:<16} {e['value']:12.6g} {e['stderr']:10.3g}  "
              f"[{low:.6g}, {high:.6g}]".ljust(78) + f" {e['unit']}")
    acf = ", ".join(f"lag {k}: {v:+.3f}" for k, v in report["residual_autocorrelation"].items())
    print(f"residual autocorrelation: {acf}")
    s = report["scale"]
    m = report["motor"]
    print(f"with J = {s['inertia']:g}, psi = {s['dead_zone_slope']:g}: torque_constant "
          f"{m['torque_constant']:.6g}, viscous_friction {m['viscous_friction']:.6g}, "
          f"coulomb_friction {m['coulomb_friction']:.6g}, bias {report['bias_fault']:.4g}")
    for warning in report["warnings"]:
        print(f"warning: {warning}")
    if "scenario" in report:
        print(f"scenario written: {report['scenario']}")
    if "plot" in report:
        print(f"plot: {report['plot']}")


def plot_fit(fit, record, out: Path) -> Path:
    """Measured against simulated y, and the residuals."""
    from ppaftc.discrete.plotting import save_figure
    import matplotlib.pyplot as plt
    t = record.t
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    top.plot(t, record.y, lw=0.8, label="measured y")
    top.plot(t, fit.simulated, lw=0.8, ls="--", label="simulated (identified model)")
    top.set_ylabel("y [rad]")
    top.legend(loc="best", fontsize=8)
    bottom.plot(t, fit.residuals * 1e3, lw=0.6)
    bottom.set_ylabel("residual [mrad]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    return save_figure(fig, out, f"identify {Path(record.source).name}: NRMSE {fit.nrmse:.4f}")


IDENTIFY_DESCRIPTION = """
Fit the motor model of ppaftc (the plant behind the declared drive: voltage limit,
encoder, delay) to a recorded run by output error, and write it as a scenario.  From
angle and voltage only k psi/J, D/J, f_c/J, the dead-zone break points and a constant
bias are identifiable; --inertia and --dead-zone-slope fix the scale of the scenario
(docs/identification.md).  LOG is a CAN log of the project's frames (asc, blf,
candump; Command v and Sensor y matched by sequence number) or a CSV with a header
naming the columns t (s), v (V, commanded) and y (rad, or counts with --y-unit
counts).  Example: ppaftc identify run.blf --encoder-cpr 4096 --delay-samples 1
--voltage-limit 24 --out motor.toml --plot fit.png.
"""


def add_fit_arguments(p: argparse.ArgumentParser) -> None:
    """The scale of the written scenario and the fixed friction slope."""
    from ppaftc.discrete.identify import DEFAULT_COULOMB_SLOPE
    p.add_argument("--inertia", type=positive_float, default=1.0, metavar="J",
                   help="J of the written scenario, kg m^2 (default 1; the data fix only k/J)")
    p.add_argument("--dead-zone-slope", type=positive_float, default=1.0, metavar="PSI",
                   help="psi of the written scenario (default 1; the data fix only k psi)")
    p.add_argument("--coulomb-slope", type=positive_float, default=DEFAULT_COULOMB_SLOPE,
                   metavar="FS", help="f_s of the friction term tanh(f_s x2), s/rad, fixed "
                                      f"(default {DEFAULT_COULOMB_SLOPE:g}, the plant's)")


def register(sub) -> None:
    p = add_command(sub, "identify", cmd_identify,
                    "fit the motor model to a recorded run; write a scenario",
                    IDENTIFY_DESCRIPTION,
                    "Exit 2 (one line) for a record that cannot identify anything: empty, "
                    "too short, NaN, non-monotonic time, never moved, no excitation, "
                    "saturated throughout, frames of another DBC.")
    p.add_argument("log", type=input_file, metavar="LOG", help="the recorded run")
    p.add_argument("--format", choices=sorted(FORMATS),
                   help="format of LOG (default: from its suffix: .asc, .blf, .log, .csv)")
    p.add_argument("--fs", type=sample_rate, metavar="HZ",
                   help="sample rate in Hz (default: a CSV's time column; 1000 for a CAN log)")
    p.add_argument("--y-unit", choices=("rad", "counts"), default="rad",
                   help="unit of a CSV's y column (counts needs --encoder-cpr)")
    add_fit_arguments(p)
    p.add_argument("--dbc", type=input_file, help="the DBC file (default: the bundled one)")
    p.add_argument("--key-file", type=input_file, metavar="FILE",
                   help="check every Sensor and Command frame's MAC under this session key")
    p.add_argument("--out", type=output_file, metavar="FILE",
                   help="write the identified scenario (TOML) here")
    add_drive_arguments(p, "default: ideal; give the drive the run was recorded behind")
    add_json_argument(p)
    add_plot_argument(p, "save a plot of measured and simulated y and the residuals")
    add_no_progress_argument(p)



HIL_IDENTIFY_DESCRIPTION = """
The identification experiment over the bus, recorded and fitted in one command.  The
scenario's run sets the emulator's plant, as for `hil run`; the identifier does not
read it.  Two sessions: the probe, v = A s(t) - kp (y - y0), a test signal s of peak 1
(prbs, chirp or multisine, up to --bandwidth) around a weak P loop that holds the angle
near its start (open loop the angle drifts without bound); then a PD loop around a
multisine angle reference, sized from the probe's fit, whose record is the one
identified.  Past --angle-range the drive brakes; past twice the range the experiment
ends at 0 V.  Written to DIR: the CAN logs identify-NAME-probe.asc and
identify-NAME.asc, the identified scenario identified-NAME.toml, the report
identify-NAME.json and the plot identify-NAME.png (docs/identification.md).
Example: ppaftc hil identify --scenario motor.toml --voltage-limit 24 --encoder-cpr 4096
--delay-samples 1 --duration 20 --out ident.
"""
