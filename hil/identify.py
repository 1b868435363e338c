"""``ppaftc identify LOG``: the motor's model from a recorded run (a CAN log of the
project's frames, or a CSV of t, v, y), fitted by ``ppaftc_discrete.identify``.

Registered here, not in the core package, because a CAN log is read with the
HIL's DBC and log tools (the core imports none of the other parts)."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ppaftc_discrete.cliargs import (EXIT_OK, add_command, add_drive_arguments,
                                     add_json_argument, add_no_progress_argument,
                                     add_plot_argument, drive_overrides, input_file,
                                     output_file, positive_float, print_report, sample_rate,
                                     with_progress)
from ppaftc_discrete.errors import InputFileError, UsageError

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
    from ppaftc_discrete.identify import Record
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
    from ppaftc_discrete.drive import DriveConfig
    from ppaftc_discrete.identify import fit_report, identify, read_csv_record, scenario_of
    fmt = log_format(args.log, args.format)
    drive = DriveConfig(**drive_overrides(args))
    if fmt == "csv":
        record = read_csv_record(args.log, args.fs, drive.count_rad, args.y_unit)
        skipped = 0
    else:
        record, skipped = can_record(args.log, args.fs or 1000.0, drive.count_rad, args.dbc,
                                     args.key_file)
    fit = with_progress(args, f"identify {args.log.name}",
                        lambda update: identify(record, drive, args.coulomb_slope))
    report = fit_report(fit, record, args.inertia, args.dead_zone_slope)
    report["steps_left_out"] = skipped
    if args.out:
        duration = round(min(max((record.n - 1) / record.fs_hz, 1.0), 60.0), 6)
        args.out.write_text(scenario_of(fit, args.out.stem, args.inertia, args.dead_zone_slope,
                                        duration_s=duration, source=args.log.name))
        report["scenario"] = str(args.out)
    if args.plot:
        plot_fit(fit, record, args.plot)
    print_report(args, report, _print_fit)
    return EXIT_OK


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


def plot_fit(fit, record, out: Path) -> Path:
    """Measured against simulated y, and the residuals."""
    from ppaftc_discrete.plotting import save_figure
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


def register(sub) -> None:
    from ppaftc_discrete.identify import DEFAULT_COULOMB_SLOPE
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
    p.add_argument("--inertia", type=positive_float, default=1.0, metavar="J",
                   help="J of the written scenario, kg m^2 (default 1; the data fix only k/J)")
    p.add_argument("--dead-zone-slope", type=positive_float, default=1.0, metavar="PSI",
                   help="psi of the written scenario (default 1; the data fix only k psi)")
    p.add_argument("--coulomb-slope", type=positive_float, default=DEFAULT_COULOMB_SLOPE,
                   metavar="FS", help="f_s of the friction term tanh(f_s x2), s/rad, fixed "
                                      f"(default {DEFAULT_COULOMB_SLOPE:g}, the plant's)")
    p.add_argument("--dbc", type=input_file, help="the DBC file (default: the bundled one)")
    p.add_argument("--key-file", type=input_file, metavar="FILE",
                   help="check every Sensor and Command frame's MAC under this session key")
    p.add_argument("--out", type=output_file, metavar="FILE",
                   help="write the identified scenario (TOML) here")
    add_drive_arguments(p, "default: ideal; give the drive the run was recorded behind")
    add_json_argument(p)
    add_plot_argument(p, "save a plot of measured and simulated y and the residuals")
    add_no_progress_argument(p)

