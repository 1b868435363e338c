"""The run configuration of one HIL session: everything the emulator and the
controller need, in one JSON file that ``hil run`` writes once and both
children read (``hil node ROLE --config FILE``); a node started by hand builds
the same record from its command line.

Both nodes put ``config_hash`` (the first 64 bits of a SHA-256 over what they
must agree on) on the bus and refuse to run with a node whose hash differs.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.scenario import RunSpec, Scenario, case_path, parse_scenario
from ppaftc.discrete.validation import MAX_NESTING, MAX_SCENARIO_BYTES, read_text_file

from .bus import BusSpec
from .faults import BusFaults

FORMAT = 1
# A run configuration holds one scenario's text (JSON-escaped) and a few fields.
MAX_RUN_CONFIG_BYTES = 8 * MAX_SCENARIO_BYTES


@dataclass(frozen=True)
class RunConfig:
    scenario_text: str            # the scenario file's TOML: both nodes parse these bytes
    scenario_source: str          # where it came from (messages only)
    run: int                      # 1-based run of the scenario
    fs_hz: float
    watchdog_periods: int
    bus: BusSpec
    mode: str = "lockstep"
    duration_s: float | None = None   # None: the scenario's
    law: str = "discrete"
    arith: str = "float"
    faults: BusFaults = field(default_factory=BusFaults)
    dbc: str | None = None
    auth: bool = True
    key_file: str | None = None   # the key itself is never in this file
    # the receiver's freshness window (age, ahead) in seconds; None: secoc's default
    freshness_window_s: tuple[float, float] | None = None
    rt_priority: int | None = None
    start_timeout_s: float = 30.0
    idle_timeout_s: float = 0.0
    drive: dict = field(default_factory=dict)   # DriveConfig fields over the run's [drive]
    # VoltageExcitation fields: the controller node runs this identification experiment
    # instead of the controller (``hil identify``); the emulator does not read it
    excitation: dict | None = None

    def scenario(self) -> Scenario:
        return parse_scenario_text(self.scenario_text, self.scenario_source)

    def spec(self) -> RunSpec:
        scenario = self.scenario()
        if not 1 <= self.run <= len(scenario.runs):
            raise ParameterError(f"{scenario.name} has {len(scenario.runs)} run(s), not {self.run}")
        return scenario.runs[self.run - 1].with_drive(self.drive)

    def window(self):
        from .secoc import FreshnessWindow
        if self.freshness_window_s is None:
            return FreshnessWindow()
        return FreshnessWindow.of_seconds(*self.freshness_window_s)

    def duration(self) -> float:
        return self.duration_s if self.duration_s is not None else self.scenario().duration_s

    def config_hash(self, dbc_bytes: bytes) -> int:
        """What the two nodes must agree on: the scenario run and its drive, the rate,
        the watchdog, the DBC and whether frames are authenticated."""
        shared = {"scenario": self.scenario_text, "run": self.run, "drive": self.drive,
                  "fs_hz": self.fs_hz.hex(),
                  "watchdog_periods": self.watchdog_periods, "auth": self.auth,
                  "dbc": hashlib.sha256(dbc_bytes).hexdigest()}
        digest = hashlib.sha256(json.dumps(shared, sort_keys=True).encode()).digest()
        return int.from_bytes(digest[:8], "little")

    def describe_shared(self) -> str:
        return (f"{self.scenario_source} run {self.run}, fs {self.fs_hz:g} Hz, watchdog "
                f"{self.watchdog_periods}, {'authenticated' if self.auth else 'unauthenticated'} "
                f"frames, DBC {self.dbc or 'bundled'}")

    def to_json(self) -> str:
        data = dataclasses.asdict(self)
        data["format"] = FORMAT
        return json.dumps(data, indent=1)

    @classmethod
    def from_json(cls, text: str, source: str) -> "RunConfig":
        try:
            data = json.loads(text)
            if data.pop("format", None) != FORMAT:
                raise ValueError(f"not a run configuration of format {FORMAT}")
            data["bus"] = BusSpec(**data["bus"])
            data["faults"] = BusFaults(**data["faults"])
            if data.get("freshness_window_s") is not None:
                data["freshness_window_s"] = tuple(data["freshness_window_s"])
            cfg = cls(**data)
            cfg.window()
            return cfg
        except (ValueError, TypeError, KeyError) as exc:
            raise ParameterError(f"{source}: not a valid run configuration: {exc}") from None


def write_run_config(path: Path, cfg: RunConfig) -> None:
    """Written once (a file that exists is an error), readable by its owner only."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(cfg.to_json())


def read_run_config(path: Path) -> RunConfig:
    """Checked like every input file (validation.read_text_file): a regular file,
    of bounded size, UTF-8."""
    text = read_text_file(path, "run configuration", MAX_RUN_CONFIG_BYTES)
    return RunConfig.from_json(text, str(path))


def parse_scenario_text(text: str, source: str) -> Scenario:
    """A scenario from its TOML text; its nesting is bounded (parse_scenario)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:              # tomllib recurses into nested arrays and tables
        raise ParameterError(f"{source}: arrays or tables nested deeper than "
                             f"{MAX_NESTING}") from None
    return parse_scenario(data, source=source)


def read_scenario(args) -> tuple[str, str]:
    """The text and the name of the scenario file of --case N / --scenario FILE,
    read once and checked: the file checks of every command (validation: a
    regular file, at most MAX_SCENARIO_BYTES, UTF-8), then the schema."""
    path = case_path(args.case) if args.case is not None else Path(args.scenario)
    text = read_text_file(path, "scenario file", MAX_SCENARIO_BYTES)
    parse_scenario_text(text, str(path))
    return text, str(path)


def run_config_from_args(args, bus: BusSpec, run: int, scenario: tuple[str, str] | None = None,
                         **overrides) -> RunConfig:
    """The run configuration of a command line (``hil run`` and the nodes by
    hand); ``scenario``: its (text, name) when already read."""
    from ppaftc.discrete.cliargs import drive_overrides
    from .faults import faults_from_args
    text, source = scenario or read_scenario(args)
    duration = getattr(args, "duration", None)
    if duration is not None and not math.isfinite(duration):
        raise ParameterError(f"--duration must be finite, got {duration}")
    fields = dict(
        scenario_text=text, scenario_source=source, run=run,
        fs_hz=args.fs, watchdog_periods=args.watchdog, bus=bus,
        mode=getattr(args, "mode", "lockstep"), duration_s=duration,
        law=getattr(args, "law", "discrete"), arith=getattr(args, "arith", "float"),
        faults=faults_from_args(args), dbc=str(args.dbc) if getattr(args, "dbc", None) else None,
        auth=not args.no_auth,
        key_file=str(args.key_file) if getattr(args, "key_file", None) else None,
        freshness_window_s=getattr(args, "freshness_window", None),
        rt_priority=args.rt_priority,
        start_timeout_s=getattr(args, "start_timeout", 30.0),
        idle_timeout_s=getattr(args, "idle_timeout", 0.0), drive=drive_overrides(args))
    cfg = RunConfig(**(fields | overrides))
    cfg.spec()                  # the run exists and its drive is valid, before any work
    cfg.window()
    return cfg
