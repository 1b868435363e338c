"""``ppaftc hil ...``: the two HIL processes, their launcher, and the log tools."""
from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

import can

from ppaftc.discrete.cliargs import (EXIT_CODES, EXIT_INTERRUPTED, EXIT_OK, EXIT_RUNTIME,
                                     add_arith_argument, add_command, add_drive_arguments,
                                     add_duration_argument,
                                     add_fs_argument, add_json_argument,
                                     add_no_progress_argument, add_out_dir_argument,
                                     add_plot_argument, add_scenario_arguments,
                                     add_seed_argument, checked_duration, input_file,
                                     load_selected_scenario, make_output_dir, nonnegative_float,
                                     float_pair, output_file, percentage, positive_float,
                                     positive_int,
                                     whole_number_in)
from ppaftc.discrete.controller import LAWS
from ppaftc.discrete.drive import DriveConfig

from .bus import close_bus, socket_drops
from .emulator import MODES



def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bus (as python-can's tools; else CAN_INTERFACE/CAN_CHANNEL, "
                             "~/.canrc, then vcan0 or the loopback hub)")
    g.add_argument("-i", "--interface", choices=sorted(can.VALID_INTERFACES), metavar="IFACE",
                   help="python-can interface, e.g. socketcan, remote, udp_multicast, virtual")
    g.add_argument("-c", "--channel", help="channel, e.g. vcan0, ws://127.0.0.1:54701/, 239.74.163.2")


def add_priority_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rt-priority", type=whole_number_in(1, 99), metavar="N",
                   help="run at SCHED_FIFO priority N (1-99; root or CAP_SYS_NICE), "
                        "for real time on a busy machine")


def _apply_priority(priority: int | None) -> None:
    if priority:
        from .nodes import set_realtime_priority
        set_realtime_priority(priority)


def add_fault_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bus faults (applied to the frames each node sends)")
    g.add_argument("--drop", type=percentage, default=0.0, metavar="PCT",
                   help="drop this percentage of frames at random")
    g.add_argument("--delay-ms", type=nonnegative_float, default=0.0, metavar="MS",
                   help="delay every frame by this many milliseconds")
    g.add_argument("--duplicate", type=percentage, default=0.0, metavar="PCT",
                   help="send this percentage of frames twice")
    g.add_argument("--corrupt", type=percentage, default=0.0, metavar="PCT",
                   help="flip bits in one byte of this percentage of frames")
    add_seed_argument(g, "--fault-seed", "seed of the fault generator (default 0)")


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """What the launcher and both nodes share: rate, watchdog, priority, bus, faults, drive."""
    add_fs_argument(p, "sample rate in Hz (default 1000)")
    p.add_argument("--watchdog", type=positive_int, default=20, metavar="N",
                   help="periods without a valid command before the emulator drives zero "
                        "(default 20)")
    add_priority_argument(p)
    add_bus_arguments(p)
    add_fault_arguments(p)
    add_drive_arguments(p)


def add_mode_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=MODES, default="lockstep",
                   help="lockstep: one period per command, as fast as the bus allows "
                        "(default); realtime: paced by the wall clock at fs")
    add_duration_argument(p, "plant time in seconds (default: the scenario's)")


def add_controller_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--law", choices=LAWS, default="discrete", help="controller law")
    add_arith_argument(p, "the controller's arithmetic")


def add_node_command(sub, name: str, handler, help: str, description: str):
    """A node's subcommand with what every node takes: scenario, run, DBC, bus."""
    p = add_command(sub, name, handler, help, description)
    add_scenario_arguments(p)
    p.add_argument("--run", type=positive_int, default=1, metavar="I",
                   help="which run of the scenario (1-based, default 1)")
    add_dbc_argument(p)
    add_common_arguments(p)
    return p


def add_dbc_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dbc", type=input_file,
                   help="the DBC file (default: the bundled hil/ppaftc.dbc)")


def add_log_arguments(p: argparse.ArgumentParser) -> None:
    """LOG and --dbc of the log tools."""
    p.add_argument("log", type=input_file, metavar="LOG",
                   help="a python-can log: .asc, .blf, .csv, .log, .trc, ...")
    add_dbc_argument(p)


KEY_FILE_HELP = ("the session key (mode 0600; `ppaftc hil keygen FILE` makes one); both "
                 "nodes need the same")
RUN_KEY_FILE_HELP = ("use this key (mode 0600, `ppaftc hil keygen FILE`) instead of a fresh "
                     "session key, so that `hil decode --key-file FILE` can check the log's "
                     "MACs later; a recording then stays valid under the key, and only the "
                     "freshness window refuses its replay")


def freshness_window(text: str) -> tuple[float, float]:
    """AGE,AHEAD in seconds: the receiver's freshness window (secoc.FreshnessWindow)."""
    from ppaftc.discrete.errors import ParameterError
    from .secoc import FreshnessWindow
    age, ahead = float_pair(text)
    try:
        FreshnessWindow.of_seconds(age, ahead)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return age, ahead


def add_freshness_argument(p) -> None:
    from .secoc import MAX_AGE_US, MAX_AHEAD_US, WINDOW_LIMIT_US
    p.add_argument("--freshness-window", type=freshness_window, metavar="AGE,AHEAD",
                   help=f"accept a frame whose freshness (the sender's clock) is at most AGE "
                        f"seconds older and AHEAD seconds newer than this node's clock "
                        f"(default {MAX_AGE_US / 1e6:g},{MAX_AHEAD_US / 1e6:g}; each at most "
                        f"{WINDOW_LIMIT_US / 1e6:.3f}); nodes on different hosts need clocks "
                        f"that agree within AHEAD (docs/protocol.md, \"Clocks\")")


def add_auth_arguments(p: argparse.ArgumentParser, key_file_help: str | None) -> None:
    g = p.add_argument_group("authentication (SecOC-style, docs/protocol.md)")
    if key_file_help:
        g.add_argument("--key-file", type=input_file, metavar="FILE", help=key_file_help)
    add_freshness_argument(g)
    g.add_argument("--no-auth", action="store_true",
                   help="classic frames with E2E protection only, no MAC: for tools that "
                        "cannot sign; no protection against a client of the bus")


def _stderr_log(prefix: str):
    return lambda text: print(f"{prefix}: {text}", file=sys.stderr, flush=True)


def _interrupt_on_sigterm() -> None:
    """SIGTERM and SIGHUP end a node like Ctrl-C does: its data is written first."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGHUP, handler)


def _node_config(args):
    """The run configuration of a node started by hand, checked before any work."""
    from .bus import resolve_bus
    from .runconfig import run_config_from_args
    cfg = run_config_from_args(args, resolve_bus(args.interface, args.channel), args.run)
    checked_duration(getattr(args, "duration", None), cfg.scenario(), cfg.fs_hz)
    return cfg


def serve_emulator(cfg, trace: Path | None) -> int:
    from .emulator import EmulatorConfig, run_emulator
    from .nodes import config_hash, node_bus, node_link, save_emulator_result
    from .protocol import EMULATOR_READS
    spec = cfg.spec()
    link = node_link(cfg)
    emu = EmulatorConfig(mode=cfg.mode, fs_hz=cfg.fs_hz, duration_s=cfg.duration(),
                         watchdog_periods=cfg.watchdog_periods,
                         start_timeout_s=cfg.start_timeout_s, config_hash=config_hash(cfg, link))
    _apply_priority(cfg.rt_priority)
    _interrupt_on_sigterm()
    bus = node_bus(cfg, 1, EMULATOR_READS)
    log = _stderr_log("emulator")
    try:
        result = run_emulator(emu, spec, bus, link, log)
        result.counts.socket_drops = socket_drops(bus)
    except TimeoutError as exc:
        print(f"ppaftc hil emulator: error: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    finally:
        close_bus(bus)
    if trace:
        save_emulator_result(result, trace)
    c = result.counts
    reasons = ", ".join(f"{k} {v}" for k, v in c.rejected.items() if v)
    log(f"{len(result.t)} periods in {result.wall_s:.2f} s; rejected {sum(c.rejected.values())}"
        f"{f' ({reasons})' if reasons else ''}, watchdog trips {c.watchdog_trips}, "
        f"deadline misses {c.deadline_misses}")
    return EXIT_INTERRUPTED if result.interrupted else EXIT_OK


def serve_controller(cfg, stats: Path | None) -> int:
    import dataclasses
    import math as _math
    from ppaftc.discrete.arithmetic import get_arithmetic
    from .controller_node import ControllerNodeConfig, controller_law, run_law
    from .identify import experiment_law
    from .nodes import config_hash, node_bus, node_link
    from .protocol import CONTROLLER_READS, MAX_SEQ_JUMP_S
    spec = cfg.spec()
    ctrl = spec.controller(cfg.fs_hz, cfg.law)
    law = (experiment_law(cfg.excitation, ctrl, spec.drive.voltage_limit)
           if cfg.excitation is not None else
           controller_law(ctrl, spec.reference, get_arithmetic(cfg.arith)))
    link = node_link(cfg)
    node = ControllerNodeConfig(watchdog_periods=cfg.watchdog_periods,
                                idle_timeout_s=cfg.idle_timeout_s,
                                config_hash=config_hash(cfg, link),
                                max_seq_jump=_math.ceil(MAX_SEQ_JUMP_S * cfg.fs_hz))
    _apply_priority(cfg.rt_priority)
    _interrupt_on_sigterm()
    bus = node_bus(cfg, 2, CONTROLLER_READS)
    try:
        counts = run_law(node, law, bus, link, _stderr_log("controller"))
        drops = socket_drops(bus)
    finally:
        close_bus(bus)
    if stats:
        stats.write_text(json.dumps(dataclasses.asdict(counts)
                                    | {"step_us": counts.step_us, "socket_drops": drops}))
    return EXIT_OK if counts.failure is None else EXIT_RUNTIME


def cmd_emulator(args) -> int:
    return serve_emulator(_node_config(args), args.trace)


def cmd_controller(args) -> int:
    return serve_controller(_node_config(args), args.stats)


def cmd_node(args) -> int:
    from .runconfig import read_run_config
    cfg = read_run_config(args.config)
    if args.role == "emulator":
        return serve_emulator(cfg, args.trace)
    return serve_controller(cfg, args.stats)


def cmd_keygen(args) -> int:
    from .secoc import SessionKey, write_key_file
    write_key_file(args.file, SessionKey.fresh(), overwrite=args.force)
    print(f"wrote a new key to {args.file} (mode 0600)", file=sys.stderr)
    return EXIT_OK


def _checked_key_file(args) -> None:
    """hil run --key-file: a key of the right form (secoc.read_key_file), with
    authentication on."""
    from ppaftc.discrete.errors import ParameterError
    from .secoc import read_key_file
    if args.key_file is not None:
        if args.no_auth:
            raise ParameterError("--key-file and --no-auth exclude each other")
        read_key_file(args.key_file)


def cmd_run(args) -> int:
    from .launcher import run_launcher
    checked_duration(args.duration, load_selected_scenario(args), args.fs)
    _checked_key_file(args)
    make_output_dir(args.out)           # before the hub and the nodes start
    return run_launcher(args)


def cmd_decode(args) -> int:
    from ppaftc.discrete.errors import ParameterError
    from .logtools import print_decoded
    from .secoc import read_key_file
    if args.unverified == "drop" and args.key_file is None:
        raise ParameterError("--unverified drop needs --key-file (without the key no frame "
                             "is verified)")
    from .secoc import FreshnessWindow
    key = read_key_file(args.key_file) if args.key_file is not None else None
    window = FreshnessWindow.of_seconds(*args.freshness_window) if args.freshness_window else None
    return print_decoded(args.log, args.dbc, limit=args.limit, key=key,
                         drop_unverified=args.unverified == "drop", window=window)


def cmd_plot(args) -> int:
    from .logtools import plot_log
    out = args.out or args.log.with_suffix(".png")
    count_rad = DriveConfig(encoder_cpr=args.encoder_cpr or 0).count_rad
    print(plot_log(args.log, out, args.dbc, fs_hz=args.fs, count_rad=count_rad))
    return EXIT_OK


HIL_DESCRIPTION = """
The motor emulator and the controller as two processes on a CAN bus
(python-can).  `ppaftc hil run` starts both; docs/hil.md explains the bus
choices and docs/protocol.md the frames.
"""
RUN_DESCRIPTION = """
Start a CAN bus (unless one is configured), the controller node and the
emulator as separate processes, record every frame, and report the funnel
metrics of `ppaftc simulate --json` plus the bus statistics.  Each run of a
multi-run scenario is one session, one after the other.
"""
RECORD_SUFFIXES = (".asc", ".blf")


def record_file(text: str) -> Path:
    """The CAN log ``hil run`` writes: a writable .asc or .blf file."""
    path = output_file(text)
    if path.suffix.lower() not in RECORD_SUFFIXES:
        raise argparse.ArgumentTypeError(f"must end in .asc or .blf, got {path.name}")
    return path


def add_identify_command(sub) -> None:
    """``ppaftc hil identify`` (hil/identify.py does the work)."""
    from ppaftc.discrete.excitation import SIGNALS
    from .identify import (DEFAULT_AMPLITUDE_SHARE, HIL_IDENTIFY_DESCRIPTION, add_fit_arguments,
                           cmd_hil_identify)
    p = add_command(sub, "identify", cmd_hil_identify,
                    "run the identification experiment over the bus and fit it",
                    HIL_IDENTIFY_DESCRIPTION,
                    "Exit 2 for bad input or a record that identifies nothing (one line), 3 "
                    "when a node fails, 128 + the signal when interrupted (the logs are kept).")
    add_scenario_arguments(p)
    p.add_argument("--run", type=positive_int, default=1, metavar="I",
                   help="which run of the scenario the emulator plays (1-based, default 1)")
    g = p.add_argument_group("the experiment: a probe (the signal around a P loop), then a PD "
                             "loop sized from the probe's fit")
    g.add_argument("--signal", choices=SIGNALS, default="prbs",
                   help="prbs: a maximal-length binary sequence (default); chirp: a log "
                        "sweep over two decades up to the bandwidth; multisine: 12 "
                        "log-spaced sines with Schroeder phases")
    g.add_argument("--amplitude", type=positive_float, metavar="V",
                   help=f"the probe signal's peak, volts (default {DEFAULT_AMPLITUDE_SHARE:g} "
                        "of the voltage limit): above the dead zone, at most the limit")
    g.add_argument("--bandwidth", type=positive_float, default=5.0, metavar="HZ",
                   help="the signal's highest frequency (default 5); above the motor's "
                        "mechanical pole D/(2 pi J) for a good D/J")
    g.add_argument("--probe-duration", type=positive_float, default=8.0, metavar="S",
                   help="length of the probe in plant time (default 8)")
    g.add_argument("--duration", type=positive_float, default=20.0, metavar="S",
                   help="length of the designed experiment (or, with --probe-only, of the "
                        "probe) in plant time (default 20)")
    g.add_argument("--probe-only", action="store_true",
                   help="fit the probe, without the designed experiment")
    g.add_argument("--angle-range", type=positive_float, default=1.0, metavar="RAD",
                   help="how far from its start the angle may go (default 1 rad); past it "
                        "the drive brakes, past twice it the experiment ends at 0 V")
    g.add_argument("--kp", type=positive_float, metavar="V_PER_RAD",
                   help="gain of the P loop (default 2 A / range: a held signal moves the "
                        "angle by half the range)")
    add_seed_argument(g, "--excitation-seed", "seed of the PRBS register and of the designed "
                      "multisine's phases (default 1)", default=1)
    p.add_argument("--mode", choices=MODES, default="lockstep",
                   help="lockstep: one period per command (default); realtime: paced at fs")
    add_fit_arguments(p)
    add_out_dir_argument(p, "directory of the log, the scenario, the report and the plot "
                            "(default out/)", default=Path("out"))
    p.add_argument("--log", type=record_file, metavar="FILE",
                   help="the designed experiment's CAN log, .asc or .blf (default "
                        "DIR/identify-NAME.asc; the probe's gets -probe before the suffix)")
    p.add_argument("--log-limit", type=positive_float, default=64.0, metavar="MIB",
                   help="stop writing the CAN log at this size (default 64 MiB)")
    p.add_argument("--start-timeout", type=positive_float, default=30.0, metavar="S",
                   help="how long the emulator waits for the node's heartbeat (default 30)")
    p.add_argument("--no-plot", action="store_true", help="write no plot")
    add_dbc_argument(p)
    add_common_arguments(p)
    add_auth_arguments(p, RUN_KEY_FILE_HELP)
    add_json_argument(p, "print the report JSON instead of a table")
    add_no_progress_argument(p)
    # what the launcher's session reads and this experiment does not offer
    p.set_defaults(arith="float", law="discrete", kill_controller_at=None,
                   restart_controller_after=None)


def register(subparsers) -> None:
    hil = subparsers.add_parser("hil", description=HIL_DESCRIPTION, epilog=EXIT_CODES,
                                help="hardware-in-the-loop over CAN: emulator, controller "
                                     "node, launcher, logs")
    sub = hil.add_subparsers(dest="hil_command", metavar="HILCOMMAND", parser_class=type(hil))
    sub.required = True

    p = add_command(sub, "run", cmd_run, "start the emulator and the controller as two "
                                         "processes and report", RUN_DESCRIPTION,
                    "Example: ppaftc hil run --case 1 --mode lockstep --out out.  "
                    "An interrupted run keeps its log and writes its results marked "
                    "interrupted: 130 Ctrl-C, 143 SIGTERM, 129 SIGHUP.")
    add_scenario_arguments(p)
    add_mode_arguments(p)
    add_controller_arguments(p)
    add_out_dir_argument(p, "directory of the log, results and plot (default out/)",
                         default=Path("out"))
    p.add_argument("--log", type=record_file, metavar="FILE",
                   help="CAN log file, .asc or .blf (default DIR/hil-NAME.asc; a multi-run "
                        "scenario gets one file per run, -runI before the suffix)")
    add_json_argument(p, "print the results JSON instead of a table")
    p.add_argument("--kill-controller-at", type=positive_float, metavar="S",
                   help="process fault: SIGKILL the controller at this plant time")
    p.add_argument("--restart-controller-after", type=positive_float, metavar="S",
                   help="with --kill-controller-at: start a new controller S seconds "
                        "(wall clock) after the kill")
    p.add_argument("--log-limit", type=positive_float, default=64.0, metavar="MIB",
                   help="stop writing the CAN log at this size, with a warning; frames past "
                        "it are counted (default 64 MiB)")
    add_no_progress_argument(p)
    p.add_argument("--no-plot", action="store_true",
                   help="write no plot, only the log and the results (e.g. in CI)")
    p.add_argument("--start-timeout", type=positive_float, default=30.0, metavar="S",
                   help="how long the emulator waits for the controller's heartbeat (default 30)")
    add_common_arguments(p)
    add_auth_arguments(p, RUN_KEY_FILE_HELP)

    add_identify_command(sub)

    p = add_node_command(sub, "emulator", cmd_emulator, "the plant emulator node (one run of a "
                                                        "scenario)",
                         "Emulate one run of a scenario on the bus: send the sensor frames, "
                         "apply the commands, watchdog to v = 0.")
    add_mode_arguments(p)
    p.add_argument("--start-timeout", type=positive_float, default=30.0, metavar="S",
                   help="how long to wait for a controller heartbeat (default 30)")
    p.add_argument("--trace", type=output_file, metavar="FILE.npz",
                   help="write the period-by-period record here")
    add_auth_arguments(p, KEY_FILE_HELP)

    p = add_node_command(sub, "controller", cmd_controller, "the controller node",
                         "Answer every sensor frame with a command; report lost and stale "
                         "frames in the heartbeat.  Ends when the emulator reports the end of "
                         "the run.")
    add_controller_arguments(p)
    p.add_argument("--stats", type=output_file, metavar="FILE.json",
                   help="write the node's counters here on exit")
    p.add_argument("--idle-timeout", type=nonnegative_float, default=0.0, metavar="S",
                   help="end after S seconds without any frame (default 0: never)")
    add_auth_arguments(p, KEY_FILE_HELP)

    p = add_command(sub, "node", cmd_node, "a node of `hil run`, from the run configuration "
                                           "it wrote",
                    "Run the emulator or the controller from a run configuration file "
                    "(JSON, written by `hil run`).")
    p.add_argument("role", choices=("emulator", "controller"))
    p.add_argument("--config", type=input_file, required=True, metavar="FILE.json")
    p.add_argument("--trace", type=output_file, metavar="FILE.npz",
                   help="emulator: write the period-by-period record here")
    p.add_argument("--stats", type=output_file, metavar="FILE.json",
                   help="controller: write the node's counters here on exit")

    p = add_command(sub, "keygen", cmd_keygen, "write a new random key file (mode 0600)",
                    "Write 16 random bytes (AES-128) as hex into a new file of mode 0600, "
                    "for nodes started by hand (--key-file).")
    p.add_argument("file", type=output_file, metavar="FILE")
    p.add_argument("--force", action="store_true", help="replace an existing file")

    p = add_command(sub, "decode", cmd_decode, "print the decoded signals of a CAN log",
                    "Decode every frame of a python-can log (.asc, .blf, ...) with the "
                    "project's DBC; bad frames are marked.  With --key-file the MAC of every "
                    "authenticated frame is checked (the log needs absolute timestamps: ASC, "
                    "BLF, candump -L, CSV do).")
    add_log_arguments(p)
    p.add_argument("--limit", type=positive_int, metavar="N", help="print at most N frames")
    p.add_argument("--key-file", type=input_file, metavar="FILE",
                   help="the session key of the recording (mode 0600, as `hil keygen` writes "
                        "and `hil run --key-file` uses): check every MAC and mark each frame "
                        "MAC-ok, MAC-BAD, MAC-STALE (a replay) or NO-MAC, with the counts on "
                        "stderr; without it the MACs are not checked (MAC-unchecked)")
    p.add_argument("--unverified", choices=("mark", "drop"), default="mark",
                   help="with --key-file: mark the frames whose MAC is not ok (default) or "
                        "drop them from the output (they are still counted)")
    add_freshness_argument(p)

    p = add_command(sub, "plot", cmd_plot, "plot y, v and z1 from a CAN log",
                    "Plot the position, the command and the telemetry of a log.")
    add_log_arguments(p)
    add_plot_argument(p, "image (default LOG.png)", flag="--out")
    add_fs_argument(p, "sample rate, to put the sequence numbers on a time axis")
    p.add_argument("--encoder-cpr", type=positive_int, metavar="N",
                   help="counts per revolution of the run's encoder: plot its counts as an "
                        "angle in rad (without it a log of encoder counts is plotted in counts)")
