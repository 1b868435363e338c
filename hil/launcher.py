"""``ppaftc hil run``: a bus, the controller and the emulator as separate
processes, a recorder of every frame, and the report.

The launcher makes a fresh session key (a 0600 file in its private run
directory, never on a command line), and per run of the scenario writes one
run configuration (``runconfig.py``) that both children read.  It starts the
controller node, then the emulator (it waits for the controller's heartbeat
and configuration hash), records the bus to a python-can log (up to a size
cap), fills the controller's internals from its telemetry frames, shows
progress from the sensor frames, applies the process faults (kill / restart
the controller), and collects the emulator's record and both nodes' counters
when the run ends.

Ctrl-C, SIGTERM and SIGHUP all stop the children, close the log and write the
results of what ran, marked ``"interrupted": true``; the exit code is then 128
+ the signal.  A child that ends abnormally is a runtime failure (exit 3).  A
controller that fails by itself (not killed by --kill-controller-at) before the
first period stops the session at once; one that fails during the run (e.g. its
emulated processor died) leaves the emulator to its watchdog, and the results
of the run are written, with the failure, before the launcher exits with 3.
"""
from __future__ import annotations

import dataclasses
import json
import math
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from ppaftc.discrete.cliargs import EXIT_OK, EXIT_RUNTIME, EXIT_USAGE, EXIT_VIOLATION, progress_bar
from ppaftc.discrete.arithmetic import get_arithmetic
from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.metrics import run_metrics
from ppaftc.discrete.runner import RunResult, effective_funnel_line, scenario_report, target_line
from ppaftc.discrete.loop import check_run_size, default_substeps, sample_count

from . import protocol as P
from .bus import (BusSpec, close_bus, hub_channel, open_bus, python_module, resolve_bus,
                  socket_drops, spawn_child, start_hub, stop_process)
from .faults import faults_from_args
from .nodes import emulator_trace, empty_telemetry, load_emulator_result, node_link
from .runconfig import RunConfig, run_config_from_args, write_run_config
from .secoc import SessionKey, write_key_file

# A controller that hears nothing this long ends by itself (e.g. its launcher
# was killed); far longer than any start-up of the emulator.
CONTROLLER_IDLE_S = 15.0
LOG_CHECK_EVERY = 1000          # frames between two looks at the log's size, far from the cap
# The cap is kept: the recorder stops while the file plus what its writer may
# still hold (Python's file buffer of 8 KiB for ASC; a BLF container of 128 KiB
# before compression) plus one more frame fits under it.
LOG_FRAME_BYTES = 400           # an ASC line of a 64-byte CAN FD frame is about 330
LOG_HELD_BYTES = {".asc": 16 << 10, ".blf": 192 << 10}
AUTH_LAYOUT = "CAN FD 16 bytes: payload 8, freshness 24 bits, AES-128-CMAC 32 bits, version"
NO_AUTH_LAYOUT = "classic CAN 8 bytes, E2E CRC-8 and alive counter only (no MAC)"


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP, handled like Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def _ignore_signals() -> None:
    """Once stopping has begun, a second signal must not cut the clean-up short."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)


class _Recorder(can.Listener):
    """Writes every frame to the log until the log reaches its cap, and reads
    the frames through the launcher's own link: the newest sensor step for the
    progress, the controller's telemetry for the trace, the rejections by reason."""

    def __init__(self, writer, path: Path, limit_bytes: int, link: P.Link, n: int):
        self.writer, self.path, self.limit_bytes = writer, path, limit_bytes
        self.link, self.n = link, n
        self.frames = self.written = self.not_written = 0
        self.capped = False
        self._held = LOG_HELD_BYTES.get(path.suffix.lower(), max(LOG_HELD_BYTES.values()))
        self._until_check = 1
        self.socket_drops: int | None = None   # what a full SocketCAN buffer dropped
        self.rejected = dict.fromkeys(P.REJECT_REASONS, 0)
        self.steps = 0                # unwrapped step of the newest sensor frame
        self.telemetry = empty_telemetry(n)
        self._telem_k: int | None = None    # the period of the telemetry burst being read

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        self._write(msg)
        frame = self.link.decode(msg)
        if isinstance(frame, str):
            self.rejected[frame] += 1
            return
        s = frame.signals
        if frame.frame_id == P.SENSOR_ID:
            self.steps = P.unwrap_seq(int(s["Sensor_Seq"]), self.steps)
        elif frame.name == "TelemError":
            k = P.unwrap_seq(int(s["TelemError_Seq"]), self.steps)
            self._telem_k = k if 0 <= k < self.n else None
            self._store(z1=s["TelemError_Z1"])
        elif frame.name == "TelemTheta":
            self._store(theta1_hat=s["TelemTheta_Theta1"], theta2_hat=s["TelemTheta_Theta2"],
                        D1_hat=s["TelemTheta_D1"], Xi_hat=s["TelemTheta_XiBias"])
        elif frame.name == "TelemGain":
            self._store(xi_hat=s["TelemGain_Xi"], z2=s["TelemGain_Z2"])
            self._telem_k = None      # the burst is complete

    def _store(self, **values) -> None:
        if self._telem_k is not None:
            for name, value in values.items():
                self.telemetry[name][self._telem_k] = value

    def _write(self, msg: can.Message) -> None:
        if self.capped:
            self.not_written += 1
            return
        self.writer.on_message_received(msg)
        self.written += 1
        self._until_check -= 1
        if self._until_check > 0:
            return
        room = self.limit_bytes - self._held - self.path.stat().st_size
        # near the cap the checks come closer: at most room / LOG_FRAME_BYTES frames apart
        self._until_check = min(LOG_CHECK_EVERY, room // LOG_FRAME_BYTES)
        if self._until_check < 1:
            self.capped = True
            print(f"hil run: WARNING: the CAN log {self.path} reached its cap of "
                  f"{self.limit_bytes / 2**20:g} MiB (--log-limit); further frames are counted, "
                  f"not written", file=sys.stderr, flush=True)

    def log_report(self) -> dict:
        return {"path": str(self.path), "frames_written": self.written,
                "frames_not_written": self.not_written, "capped": self.capped,
                "limit_mib": round(self.limit_bytes / 2**20, 3)}


@dataclass(frozen=True)
class RunFiles:
    config: Path
    log: Path
    trace: Path
    controller_stats: tuple[Path, ...]


def _log_path(args, scenario, run_index: int) -> Path:
    base = args.log or args.out / f"hil-{scenario.name}.asc"
    if len(scenario.runs) == 1:
        return base
    return base.with_name(f"{base.stem}-run{run_index + 1}{base.suffix}")


def _percentiles_us(latency_s: np.ndarray) -> dict:
    lat = latency_s[np.isfinite(latency_s)] * 1e6
    if lat.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": round(float(np.percentile(lat, 50)), 1),
            "p99": round(float(np.percentile(lat, 99)), 1), "max": round(float(lat.max()), 1)}


def _sum_known(values) -> int | None:
    known = [v for v in values if v is not None]
    return sum(known) if known else None


def bus_statistics(emu, controller_stats: list[dict], recorder: _Recorder) -> dict:
    """The bus figures of one run: frames, rejections, losses, latency, deadlines."""
    c = emu.counts
    rejected_ctrl = {k: sum(s["rejected"].get(k, 0) for s in controller_stats)
                     for k in P.REJECT_REASONS}
    return {
        "frames": recorder.frames,
        "frames_sent": {"emulator": c.sent, "controller": sum(s["sent"] for s in controller_stats)},
        "rejected": {"emulator": c.rejected, "controller": rejected_ctrl,
                     "recorder": recorder.rejected,
                     "total": sum(c.rejected.values()) + sum(rejected_ctrl.values())},
        "foreign_frames": {"emulator": c.foreign_ids,
                           "controller": sum(s.get("foreign_ids", 0) for s in controller_stats),
                           "recorder": recorder.rejected["foreign_id"]},
        # from the alive-counter gaps each receiver saw
        "lost": {"sensor_frames": sum(s["counter_lost"] for s in controller_stats),
                 "commands": c.counter_lost},
        # sensor frames the controller never stepped on: lost, or passed over for a newer one
        "sequence_gaps": sum(s["lost"] for s in controller_stats),
        "skipped_sensor_frames": sum(s["skipped"] for s in controller_stats),
        "periods_without_command": int(np.count_nonzero(~np.isfinite(emu.latency_s))),
        "retries": c.retries,
        "stale": {"commands": c.stale_commands,
                  "sensor_frames": sum(s["stale"] for s in controller_stats)},
        "latency_us": _percentiles_us(emu.latency_s),
        "deadline_misses": c.deadline_misses,
        "watchdog_trips": c.watchdog_trips,
        # frames a full SocketCAN receive buffer dropped (null on other buses)
        "socket_drops": {"emulator": c.socket_drops, "recorder": recorder.socket_drops,
                         "controller": _sum_known(s.get("socket_drops") for s in controller_stats)},
        "safe_state_periods": int(np.count_nonzero(emu.safe)),
        "periods": len(emu.t),
        "wall_s": round(emu.wall_s, 3),
        "periods_per_s": round(len(emu.t) / emu.wall_s, 1) if emu.wall_s > 0 else None,
        "events": emu.events,
        # RuntimeFailures that ended a controller (e.g. its emulated processor died)
        "controller_failures": [s["failure"] for s in controller_stats if s.get("failure")],
        "log": recorder.log_report(),
    }


def _aggregate_bus(per_run: list[dict]) -> dict:
    def total(key):
        return sum(r[key] for r in per_run)
    return {
        "frames": total("frames"),
        "rejected": sum(r["rejected"]["total"] for r in per_run),
        "rejected_by_reason": {k: sum(r["rejected"][node][k] for r in per_run
                                      for node in ("emulator", "controller"))
                               for k in P.REJECT_REASONS},
        "foreign_frames": sum(r["foreign_frames"]["recorder"] for r in per_run),
        "lost": {"sensor_frames": sum(r["lost"]["sensor_frames"] for r in per_run),
                 "commands": sum(r["lost"]["commands"] for r in per_run)},
        "periods_without_command": total("periods_without_command"),
        "retries": total("retries"),
        "latency_us": {k: (max(r["latency_us"][k] for r in per_run)
                           if all(r["latency_us"][k] is not None for r in per_run) else None)
                       for k in ("p50", "p99", "max")},
        "deadline_misses": total("deadline_misses"),
        "watchdog_trips": total("watchdog_trips"),
        "periods_per_s": min(r["periods_per_s"] or 0 for r in per_run),
        "log_capped": any(r["log"]["capped"] for r in per_run),
    }


@dataclass
class SessionOutcome:
    signum: int | None = None            # the signal that interrupted it, if any
    emulator_code: int | None = None
    controller_code: int | None = None   # of a controller that failed by itself
    recorder: _Recorder | None = None
    notes: list = field(default_factory=list)


def _child_argv(role: str, config: Path, output_flag: str, output: Path) -> list[str]:
    return python_module("ppaftc.discrete.cli", "hil", "node", role, "--config", str(config),
                         output_flag, str(output))


class _Session:
    """One run: the two node processes, the recorder, and the process faults."""

    def __init__(self, args, scenario, cfg: RunConfig, run_index: int, workdir: Path, progress):
        self.args, self.scenario, self.cfg, self.i = args, scenario, cfg, run_index
        self.progress = progress
        self.files = RunFiles(workdir / f"run{run_index + 1}.json",
                              _log_path(args, scenario, run_index), workdir / f"emu{run_index}.npz",
                              (workdir / f"ctrl{run_index}a.json", workdir / f"ctrl{run_index}b.json"))
        self.duration = cfg.duration()
        self.n = sample_count(self.duration, cfg.fs_hz)
        self.procs: list[subprocess.Popen] = []

    def _spawn(self, argv: list[str]) -> subprocess.Popen:
        proc = spawn_child(argv)
        self.procs.append(proc)
        return proc

    def start_controller(self, stats: Path) -> subprocess.Popen:
        return self._spawn(_child_argv("controller", self.files.config, "--stats", stats))

    def run(self) -> SessionOutcome:
        args, out = self.args, SessionOutcome()
        write_run_config(self.files.config, self.cfg)
        writer = can.Logger(str(self.files.log))
        recorder = out.recorder = _Recorder(writer, self.files.log, int(args.log_limit * 2**20),
                                            node_link(self.cfg), self.n)
        listen_bus = open_bus(self.cfg.bus, fd=self.cfg.auth, fs_hz=args.fs)
        notifier = can.Notifier(listen_bus, [recorder], timeout=0.05)
        emulator = None
        try:
            controller = self.start_controller(self.files.controller_stats[0])
            emulator = self._spawn(_child_argv("emulator", self.files.config, "--trace",
                                               self.files.trace))
            killed_at = None
            while emulator.poll() is None:
                if out.controller_code is None and killed_at is None and \
                        controller.poll() not in (None, EXIT_OK):
                    out.controller_code = controller.returncode
                    if recorder.steps == 0:       # it never served: nothing to wait for
                        stop_process(emulator)    # SIGTERM: silent even while it starts up
                time.sleep(0.05)
                k = recorder.steps
                if self.progress:
                    self.progress((self.i + k / self.n) / len(self.scenario.runs))
                if (args.kill_controller_at is not None and killed_at is None
                        and k >= args.kill_controller_at * self.cfg.fs_hz):
                    controller.send_signal(signal.SIGKILL)
                    controller.wait()
                    killed_at = time.monotonic()
                    print(f"hil run: controller killed (SIGKILL) at step {k}", file=sys.stderr)
                if (killed_at is not None and args.restart_controller_after is not None
                        and controller.returncode is not None
                        and time.monotonic() - killed_at >= args.restart_controller_after):
                    controller = self.start_controller(self.files.controller_stats[1])
                    print(f"hil run: controller restarted at step {recorder.steps}", file=sys.stderr)
            try:
                if controller.wait(3.0) != EXIT_OK and killed_at is None:
                    out.controller_code = controller.returncode
            except subprocess.TimeoutExpired:
                stop_process(controller)
        except KeyboardInterrupt as exc:
            _ignore_signals()
            out.signum = getattr(exc, "signum", signal.SIGINT)
            for proc in self.procs:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)   # each writes what it has, then ends
        finally:
            for proc in self.procs:
                try:
                    proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    stop_process(proc)
            time.sleep(0.1)             # the last frames still in flight
            notifier.stop()
            recorder.socket_drops = socket_drops(listen_bus)
            close_bus(listen_bus)
            writer.stop()
        out.emulator_code = emulator.returncode if emulator is not None else None
        return out


def _controller_failure(code: int) -> str:
    how = f"was killed by {signal.Signals(-code).name}" if code < 0 else f"failed (exit code {code})"
    return f"the controller {how}; see its message above"


def _emulator_failure(code: int | None) -> str:
    if code is None:
        return "the emulator did not start"
    if code < 0:
        return f"the emulator was killed by {signal.Signals(-code).name}"
    return f"the emulator failed (exit code {code}); see its message above"


def _session_key_file(workdir: Path) -> Path:
    """A fresh key for this launcher's sessions, in its private (0700) run directory."""
    path = workdir / "session.key"
    write_key_file(path, SessionKey.fresh())
    return path


def interrupt_on_signals() -> None:
    """SIGTERM and SIGHUP stop a session as Ctrl-C does: the log is kept."""
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_interrupted)


def run_launcher(args) -> int:
    interrupt_on_signals()
    try:
        return _launch(args)
    except KeyboardInterrupt as exc:          # before or between the sessions
        _ignore_signals()
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"hil run: interrupted ({signal.Signals(signum).name})", file=sys.stderr)
        return 128 + signum


def _check_args(args, scenario) -> None:
    get_arithmetic(args.arith)          # fail here, not in the children, if it is missing
    faults_from_args(args)              # likewise for the fault options
    check_run_size(args.duration or scenario.duration_s, args.fs, default_substeps(args.fs))
    if args.rt_priority:                # likewise for the scheduling priority
        from .nodes import set_realtime_priority
        set_realtime_priority(args.rt_priority)
    if args.restart_controller_after is not None and args.kill_controller_at is None:
        raise ParameterError("--restart-controller-after needs --kill-controller-at")
    if args.log is not None and args.log.suffix.lower() not in (".asc", ".blf"):
        raise ParameterError(f"--log must end in .asc or .blf, got {args.log.name}")


@contextmanager
def session_bus(args, command: str = "hil run"):
    """The bus of the launcher's sessions (a hub started here unless one is
    configured), the session key file and a private run directory."""
    bus = resolve_bus(args.interface, args.channel)
    hub = None
    try:
        if bus.default_hub:
            hub, port = start_hub(rt_priority=args.rt_priority)
            bus = BusSpec("remote", hub_channel(port))
        print(f"{command}: bus {bus.describe()} (attach with: python -m can.logger "
              f"-i {bus.interface} -c {bus.channel})", file=sys.stderr, flush=True)
        with tempfile.TemporaryDirectory(prefix="ppaftc-hil-") as tmp:
            key_file = (None if args.no_auth else
                        args.key_file.resolve() if args.key_file else _session_key_file(Path(tmp)))
            yield bus, key_file, Path(tmp)
    finally:
        if hub is not None:
            stop_process(hub)


def session_failure(outcome: SessionOutcome) -> tuple[int, str] | None:
    """(exit code, message) of a session whose emulator or controller failed; None if
    neither did or it was interrupted."""
    if outcome.signum is not None:
        return None
    if outcome.controller_code is not None:
        return (EXIT_USAGE if outcome.controller_code == EXIT_USAGE else EXIT_RUNTIME,
                _controller_failure(outcome.controller_code))
    if outcome.emulator_code != EXIT_OK:
        code = outcome.emulator_code
        return (EXIT_USAGE if code == EXIT_USAGE else EXIT_RUNTIME, _emulator_failure(code))
    return None


def _launch(args) -> int:
    from .runconfig import parse_scenario_text, read_scenario
    scenario_source = read_scenario(args)
    scenario = parse_scenario_text(*scenario_source)
    _check_args(args, scenario)
    args.out.mkdir(parents=True, exist_ok=True)
    show = not args.no_progress and sys.stderr.isatty()
    update, close = progress_bar(show, f"hil {scenario.name} ({args.mode})")
    results, bus_stats = [], []
    signum, failure = None, None
    controller_failure = None        # during a run whose results are still reported
    try:
        with session_bus(args) as (bus, key_file, tmp):
            for i, spec in enumerate(scenario.runs):
                cfg = run_config_from_args(args, bus, i + 1, scenario_source,
                                           key_file=key_file and str(key_file),
                                           idle_timeout_s=CONTROLLER_IDLE_S)
                spec = cfg.spec()                       # with the command line's drive
                session = _Session(args, scenario, cfg, i, tmp, update)
                outcome = session.run()
                signum = outcome.signum
                code = outcome.emulator_code
                if signum is None and outcome.controller_code is not None:
                    controller_failure = session_failure(outcome)
                    if code != EXIT_OK:       # stopped before the first period
                        failure, controller_failure = controller_failure, None
                if failure is None and signum is None and code != EXIT_OK:
                    failure = session_failure(dataclasses.replace(outcome, controller_code=None))
                if failure is not None or not session.files.trace.exists():
                    failure = failure or (EXIT_RUNTIME, _emulator_failure(code))
                    break
                emu = load_emulator_result(session.files.trace)
                if len(emu.t) == 0:
                    break
                stats = [json.loads(p.read_text()) for p in session.files.controller_stats
                         if p.exists()]
                step_us = stats[0]["step_us"] if stats else float("nan")
                # the first controller's figures: it served from the first period on
                trace = emulator_trace(emu, spec, step_us, outcome.recorder.telemetry,
                                       stats[0].get("funnel_widening", ()) if stats else (),
                                       stats[0].get("target") if stats else None)
                ran_s = (len(emu.t) - 1) / cfg.fs_hz if emu.interrupted else session.duration
                metrics = run_metrics(trace, spec.funnel.epsilon, ran_s,
                                      voltage_limited=spec.drive.voltage_limit is not None)
                results.append(RunResult(spec, trace, metrics))
                bus_stats.append(bus_statistics(emu, stats, outcome.recorder))
                if signum is not None or controller_failure is not None:
                    break
    finally:
        close()
    if failure is not None and signum is None:
        print(f"ppaftc hil run: error: {failure[1]}", file=sys.stderr)
        return failure[0]
    report = _report(args, scenario, results, bus_stats, bus, signum)
    results_path = args.out / f"hil-{scenario.name}.json"
    results_path.write_text(json.dumps(report, indent=2))
    if signum is not None:
        logs = ", ".join(r["bus"]["log"]["path"] for r in report["runs"]) or "none"
        print(f"hil run: interrupted ({signal.Signals(signum).name}); the CAN log is kept "
              f"({logs}); results of what ran in {results_path}", file=sys.stderr)
        return 128 + signum          # 130 Ctrl-C, 129 SIGHUP, 143 SIGTERM
    plot_path = None if args.no_plot else args.out / f"hil-{scenario.name}.png"
    if plot_path is not None:
        from ppaftc.discrete.plotting import plot_runs
        plot_runs(results, plot_path, f"HIL {scenario.name}: {scenario.title} ({args.mode}, "
                                      f"{args.fs:g} Hz, {bus.interface})")
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_summary(report, results_path, plot_path)
    if controller_failure is not None:
        print(f"ppaftc hil run: error: {controller_failure[1]}", file=sys.stderr)
        return controller_failure[0]
    # the funnel promised: the prescribed one, or the effective one under a voltage limit
    return EXIT_OK if report["inside_promised_funnel"] else EXIT_VIOLATION


def _report(args, scenario, results, bus_stats, bus: BusSpec, signum) -> dict:
    if results:
        report = scenario_report(scenario, results, args.fs, args.law, args.case, args.arith)
    else:
        report = {"case": args.case, "scenario": scenario.name, "fs_hz": args.fs, "runs": []}
    report["mode"] = args.mode
    report["transport"] = bus.describe()
    report["authenticated"] = not args.no_auth
    report["frame_layout"] = NO_AUTH_LAYOUT if args.no_auth else AUTH_LAYOUT
    report["interrupted"] = signum is not None
    if signum is not None:
        report["signal"] = signal.Signals(signum).name
    if bus_stats:
        report["bus"] = _aggregate_bus(bus_stats)
    for run, stats in zip(report["runs"], bus_stats):
        run["bus"] = stats
    return _json_safe(report)


def _json_safe(value):
    """NaN (e.g. the step time of a controller killed before it could report) -> null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def _print_summary(report: dict, results_path: Path, plot_path: Path | None) -> None:
    auth = "authenticated" if report["authenticated"] else "NOT authenticated (--no-auth)"
    print(f"HIL {report['scenario']}  mode={report['mode']}  bus={report['transport']}  "
          f"fs={report['fs_hz']:g} Hz  frames {auth}")
    for r in report["runs"]:
        b = r["bus"]
        inside = "yes" if r["inside_funnel"] else "NO"
        print(f"{r['label']}: inside funnel {inside}, max mu|e| {r['max_funnel_ratio']:.4f}, "
              f"{b['periods']} periods at {b['periods_per_s']} periods/s")
        for line in (effective_funnel_line(r), target_line(r)):
            if line is not None:
                print(f"  {line}")
        for failure in b["controller_failures"]:
            print(f"  controller failure: {failure}")
        reasons = {k: v for k, v in b["rejected"]["emulator"].items() if v}
        for k, v in b["rejected"]["controller"].items():
            if v:
                reasons[k] = reasons.get(k, 0) + v
        print(f"  frames {b['frames']}, rejected {b['rejected']['total']} {reasons or ''}, "
              f"foreign {b['foreign_frames']['recorder']}, lost sensor "
              f"{b['lost']['sensor_frames']}, lost commands {b['lost']['commands']}, "
              f"periods without command {b['periods_without_command']}, "
              f"retries {b['retries']}, deadline misses {b['deadline_misses']}, "
              f"watchdog trips {b['watchdog_trips']}")
        lat = b["latency_us"]
        capped = " (CAPPED: see --log-limit)" if b["log"]["capped"] else ""
        print(f"  latency p50 {lat['p50']} us, p99 {lat['p99']} us, max {lat['max']} us; "
              f"log {b['log']['path']}{capped}")
        for e in b["events"]:
            print(f"  event: {e}")
    print(f"results {results_path}" + (f", plot {plot_path}" if plot_path else ""))


def record_experiment(args, experiment: dict, bus: BusSpec, key_file: Path | None,
                      workdir: Path):
    """One session of ``hil identify`` on the bus of ``session_bus``: the controller
    node runs the identification experiment ``experiment`` (``guarded_experiment``'s
    arguments) against the emulator of run ``args.run``, and the bus is recorded.
    Returns the run (with the command line's drive), the log's path and the outcome."""
    from .runconfig import parse_scenario_text, read_scenario
    scenario_source = read_scenario(args)
    scenario = parse_scenario_text(*scenario_source)
    _check_args(args, scenario)
    args.out.mkdir(parents=True, exist_ok=True)
    update, close = progress_bar(not args.no_progress and sys.stderr.isatty(),
                                 f"hil identify {experiment['kind']}")
    runs = len(scenario.runs)
    try:
        cfg = run_config_from_args(args, bus, args.run, scenario_source,
                                   key_file=key_file and str(key_file),
                                   idle_timeout_s=CONTROLLER_IDLE_S, excitation=experiment)
        stage_dir = workdir / experiment["kind"]      # each session's files apart
        stage_dir.mkdir(mode=0o700)
        # the session reports its progress as a share of the scenario's runs
        session = _Session(args, scenario, cfg, args.run - 1, stage_dir, update and (
            lambda share: update(share * runs - (args.run - 1))))
        outcome = session.run()
    finally:
        close()
    return cfg.spec(), session.files.log, outcome
