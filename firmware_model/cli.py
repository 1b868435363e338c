"""``ppaftc export``: coefficients, C kernel and golden vectors for a port."""
from __future__ import annotations

import argparse
from pathlib import Path

from ppaftc_discrete.cliargs import (EXIT_OK, UsageError, add_command, add_drive_arguments,
                                     add_duration_argument, add_fs_argument,
                                     add_no_progress_argument, drive_overrides,
                                     add_out_dir_argument, add_scenario_arguments,
                                     checked_duration, load_selected_scenario, make_output_dir,
                                     progress_bar, show_progress)
from ppaftc_discrete.controller import ControllerConfig
from ppaftc_discrete.drive import DriveConfig, controller_fields


DESCRIPTION = """
Write, for a microcontroller port: the C header of integer coefficients
(ppaftc_coefficients.h, each constant with its real value and format), the
same as JSON, the C99 reference kernel (ppaftc_kernel.h/.c: ppaftc_init /
ppaftc_step, int32/int64 only) and, with --case or --scenario, golden vectors
(every step's integer inputs, output and state) for each run, one
sub-directory per run; with --target, a bare-metal harness that replays them
in QEMU.  The drive flags (or the scenario's [drive] table) build the
kernel's drive law: the voltage limit, the encoder's half-count centring and
gain bounds, and the delay line; the golden vectors then run with that drive.
See docs/porting.md.
"""


def register(subparsers) -> None:
    p = add_command(subparsers, "export", cmd_export, "write the fixed-point coefficients, C "
                                                     "kernel and golden vectors", DESCRIPTION,
                    "Example: ppaftc export --out build/fw --fs 1000 --case 1 --target "
                    "cortex-m4 && build/fw/run1/run_qemu.sh")
    add_out_dir_argument(p, "output directory (created if missing)", required=True)
    add_fs_argument(p)
    add_scenario_arguments(p, required=False, case_help="one of the paper's cases 1-7: its "
                                                        "controller and golden vectors")
    add_duration_argument(p, "seconds of golden vectors per run (default: the scenario's "
                             "duration)", flag="--golden-duration")
    add_no_progress_argument(p)
    p.add_argument("--target", choices=("cortex-m4", "cortex-m3"),
                   help="also write a bare-metal harness for this core and run_qemu.sh, which "
                        "builds it with arm-none-eabi-gcc and replays the golden vectors in "
                        "qemu-system-arm (mps2-an386 / mps2-an385)")
    add_drive_arguments(p)


def write_run_files(run_dir: Path, cfg: ControllerConfig, target: str | None) -> list[Path]:
    """The controller files and, with a target, its harness files."""
    from .export import write_controller_files
    written = write_controller_files(run_dir, cfg)
    if target is not None:
        from .qemu import write_target_files
        written += write_target_files(run_dir, target)
    return written


def cmd_export(args: argparse.Namespace) -> int:
    from .export import GOLDEN_NAME, golden_rows, write_golden
    overrides = drive_overrides(args)
    if args.case is None and args.scenario is None:
        cfg = checked_coefficients(ControllerConfig(
            fs_hz=args.fs, **controller_fields(DriveConfig(**overrides))))
        make_output_dir(args.out)
        for path in write_run_files(args.out, cfg, args.target):
            print(path)
        return EXIT_OK
    scenario = load_selected_scenario(args)
    duration = checked_duration(args.golden_duration, scenario, args.fs, "--golden-duration")
    specs = [spec.with_drive(overrides) for spec in scenario.runs]
    configs = [checked_coefficients(spec.drive_controller(args.fs)) for spec in specs]
    make_output_dir(args.out)
    show = show_progress(args)
    n = len(specs)
    for i, (spec, cfg) in enumerate(zip(specs, configs), start=1):
        run_dir = args.out / f"run{i}"
        for path in write_run_files(run_dir, cfg, args.target):
            print(path)
        update, close = progress_bar(show, f"golden vectors {scenario.name} run {i}/{n}")
        try:
            rows = golden_rows(cfg, spec, duration, progress=update)
        finally:
            close()
        write_golden(run_dir / GOLDEN_NAME, rows)
        (run_dir / "run.txt").write_text(
            f"scenario {scenario.name}, run {i}: {spec.label}\nfs_hz {args.fs:g}\n"
            f"steps {len(rows)}\nduration_s {duration:g}\n", encoding="utf-8")
        print(run_dir / GOLDEN_NAME)
    return EXIT_OK


def checked_coefficients(cfg: ControllerConfig) -> ControllerConfig:
    """``cfg``, refused when one of its non-zero constants (h = 1/fs, fs, ...)
    would be written to the header as 0: a kernel built from it would be wrong
    without any warning."""
    from .coefficients import derive_coefficients
    for c in derive_coefficients(cfg).coefs:
        if c.q == 0 and c.real != 0:
            raise UsageError(f"--fs {cfg.fs_hz:g}: the fixed-point constant {c.name} = "
                             f"{c.real:g} rounds to 0 (resolution 2**-{c.frac}), so the "
                             "kernel would compute with 0; choose another sample rate or "
                             "other controller parameters")
    return cfg
