"""Scenario files: the paper's seven cases and user scenarios, in TOML.

Schema (docs/scenarios.md has the full reference)::

    name = "case1"                # short identifier
    title = "Two initial conditions"
    duration_s = 20.0
    [defaults]                    # applies to every run; same tables as a run
    x0 = [0.5, 0.1]
    [defaults.fault]              # any field of FaultConfig
    onset_s = 0.0
    [[run]]                       # one or more runs, each overriding defaults
    label = "x0 = (0.5, 0.1)"
    x0 = [0.5, 0.1]
    [run.controller]              # any field of ControllerConfig except fs_hz/law
    c1 = 15.0

Tables a run (or ``defaults``) may hold: ``motor``, ``dead_zone``, ``fault``,
``disturbance``, ``funnel``, ``reference``, ``drive``, ``controller``; keys: ``label``,
``x0``, ``sensor_noise_std``.  Unknown keys are errors, so a typo never
silently falls back to a default.  ``reference`` has a ``kind`` (default
"sine"); ``reference.reference_from_table`` reads it, with CSV files relative
to the scenario file's folder.
"""
from __future__ import annotations

import copy
import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from .controller import ControllerConfig
from .drive import DRIVE_FACTS, DriveConfig, controller_fields
from .errors import ParameterError, ScenarioError
from .funnel import FunnelConfig
from .plant import DeadZoneConfig, DisturbanceConfig, FaultConfig, MotorConfig, PlantConfig
from .reference import Reference, reference_from_table
from .validation import (MAX_NESTING, MAX_SCENARIO_BYTES, decode_utf8, nesting_depth,
                         read_regular_file, require_finite, require_pair)

CASE_NUMBERS = tuple(range(1, 8))
_TABLES = {
    "motor": MotorConfig, "dead_zone": DeadZoneConfig, "fault": FaultConfig,
    "disturbance": DisturbanceConfig, "funnel": FunnelConfig, "drive": DriveConfig,
}
_RUN_KEYS = {"label", "x0", "sensor_noise_std", "controller", "reference", *_TABLES}
# Set by the command line, not by a scenario.
_CONTROLLER_RESERVED = {"fs_hz", "law", "funnel", "p21"}


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run of a scenario, fully resolved."""

    label: str
    x0: tuple[float, float]
    plant: PlantConfig
    funnel: FunnelConfig
    reference: Reference
    controller_overrides: dict[str, Any]
    sensor_noise_std: float = 0.0
    drive: DriveConfig = DriveConfig()

    def controller(self, fs_hz: float, law: str = "discrete", **extra: Any) -> ControllerConfig:
        """The controller config of this run at sample rate fs_hz, knowing the run's
        drive (``drive.controller_fields``).  The run's own ``controller`` fields win
        over the gains and bounds that the drive derives (so that they can be tuned);
        the drive's facts (limit, PWM step, count, delay) are the drive's alone, and a
        ``controller`` field that states one is an error; ``extra`` wins over all."""
        stated = sorted(set(self.controller_overrides) & set(DRIVE_FACTS))
        if stated:
            raise ParameterError(f"{stated[0]} is a fact of the drive: set "
                                 f"{DRIVE_FACTS[stated[0]]} in the [drive] table instead")
        fields = {**controller_fields(self.drive), **self.controller_overrides, **extra}
        return ControllerConfig(fs_hz=fs_hz, law=law, funnel=self.funnel, **fields)

    def with_drive(self, overrides: dict | None) -> RunSpec:
        """This run with some fields of its drive replaced (e.g. from the command line)."""
        if not overrides:
            return self
        return dataclasses.replace(self, drive=dataclasses.replace(self.drive, **overrides))


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    duration_s: float
    runs: tuple[RunSpec, ...]
    source: str


def case_path(number: int) -> Path:
    if number not in CASE_NUMBERS:
        raise ScenarioError(f"there is no case {number}; the paper has cases 1 to 7")
    return Path(__file__).parent / "scenarios" / f"case{number}.toml"


def load_case(number: int) -> Scenario:
    return load_scenario(case_path(number))


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file: a regular file of at most
    ``MAX_SCENARIO_BYTES`` of UTF-8 TOML, nested at most ``MAX_NESTING`` deep."""
    path = Path(path)
    text = decode_utf8(read_regular_file(path, "scenario file", MAX_SCENARIO_BYTES), path,
                       "scenario file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:              # tomllib recurses into nested arrays and tables
        raise ScenarioError(f"{path}: arrays or tables nested deeper than {MAX_NESTING}") from None
    return parse_scenario(data, source=str(path), base_dir=path.parent)


def parse_scenario(data: dict[str, Any], source: str = "<scenario>",
                   base_dir: Path | None = None) -> Scenario:
    """base_dir: where relative file names (a CSV reference) resolve; default the
    current directory."""
    if nesting_depth(data) > MAX_NESTING:
        raise ScenarioError(f"{source}: arrays or tables nested deeper than {MAX_NESTING}")
    allowed = {"name", "title", "description", "duration_s", "defaults", "run", "notes"}
    _no_unknown(data, allowed, source)
    for key in ("name", "title", "description", "notes"):
        _require_text(data, key, source)
    if any(c in data.get("name", "") for c in "/\\\0"):   # it names output files
        raise ScenarioError(f"{source}: name must not contain / or \\, got {data['name']!r}")
    duration = _checked(require_finite, data.get("duration_s", 20.0), f"{source}: duration_s")
    if duration <= 0:
        raise ScenarioError(f"{source}: duration_s must be a positive number, got {duration!r}")
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ScenarioError(f"{source}: [defaults] must be a table")
    runs_raw = data.get("run", [{}])
    if not isinstance(runs_raw, list) or not runs_raw:
        raise ScenarioError(f"{source}: [[run]] must be a non-empty array of tables")
    runs = []
    for i, raw in enumerate(runs_raw):
        if not isinstance(raw, dict):
            raise ScenarioError(f"{source}: run {i + 1} must be a table")
        runs.append(_build_run(_merge_run(defaults, raw), f"{source}: run {i + 1}", i,
                               base_dir or Path()))
    return Scenario(name=str(data.get("name", Path(source).stem)), title=str(data.get("title", "")),
                    duration_s=float(duration), runs=tuple(runs), source=source)


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _merge_run(defaults: dict, run: dict) -> dict:
    """The defaults with the run's keys over them; a run's reference of another
    kind replaces the defaults' one (their fields belong to the other kind)."""
    merged = _merge(defaults, run)
    ref_defaults, ref_run = defaults.get("reference"), run.get("reference")
    if (isinstance(ref_defaults, dict) and isinstance(ref_run, dict) and "kind" in ref_run
            and ref_run["kind"] != ref_defaults.get("kind", "sine")):
        merged["reference"] = copy.deepcopy(ref_run)
    return merged


def _checked(check, value: Any, where: str):
    """``check(value, where)``, its ParameterError as a ScenarioError."""
    try:
        return check(value, where)
    except ParameterError as exc:
        raise ScenarioError(str(exc)) from None


def _require_text(table: dict, key: str, where: str) -> None:
    if key in table and not isinstance(table[key], str):
        raise ScenarioError(f"{where}: {key} must be a string, got {table[key]!r}")


def _no_unknown(table: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                            f"{', '.join(sorted(allowed))}")


def _make(cls, table: Any, where: str):
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: must be a table")
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    _no_unknown(table, names, where)
    kwargs = dict(table)
    if cls is FaultConfig and "bias_steps" in kwargs:
        steps = kwargs["bias_steps"]
        if not isinstance(steps, list):
            raise ScenarioError(f"{where}.bias_steps: must be a list of [time_s, height] pairs")
        kwargs["bias_steps"] = tuple(_checked(require_pair, step, f"{where}.bias_steps[{i}]")
                                     for i, step in enumerate(steps))
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    except TypeError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def _build_run(raw: dict, where: str, index: int, base_dir: Path) -> RunSpec:
    _no_unknown(raw, _RUN_KEYS, where)
    _require_text(raw, "label", where)
    x0 = parse_pair(raw.get("x0", [0.5, 0.1]), f"{where}.x0")
    tables = {name: _make(cls, raw.get(name, {}), f"{where}.{name}") for name, cls in _TABLES.items()}
    try:
        reference = reference_from_table(raw.get("reference", {}), base_dir)
    except ParameterError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    ctrl = raw.get("controller", {})
    if not isinstance(ctrl, dict):
        raise ScenarioError(f"{where}.controller: must be a table")
    reserved = sorted(set(ctrl) & _CONTROLLER_RESERVED)
    if reserved:
        raise ScenarioError(f"{where}.controller: {', '.join(reserved)} cannot be set here "
                            "(use the [funnel] table and the --fs/--law options)")
    ctrl = {k: tuple(v) if isinstance(v, list) else v for k, v in ctrl.items()}
    noise = _checked(require_finite, raw.get("sensor_noise_std", 0.0), f"{where}.sensor_noise_std")
    if noise < 0:
        raise ScenarioError(f"{where}.sensor_noise_std: must be a number >= 0")
    spec = RunSpec(
        label=str(raw.get("label", f"run {index + 1}")), x0=x0,
        plant=PlantConfig(motor=tables["motor"], dead_zone=tables["dead_zone"],
                          fault=tables["fault"], disturbance=tables["disturbance"]),
        funnel=tables["funnel"], reference=reference,
        controller_overrides=ctrl, sensor_noise_std=float(noise), drive=tables["drive"])
    try:  # validate the controller overrides now, so errors name the file
        spec.controller(fs_hz=1000.0)
    except ParameterError as exc:
        raise ScenarioError(f"{where}.controller: {exc}") from None
    except TypeError as exc:
        raise ScenarioError(f"{where}.controller: {exc}") from None
    return spec


def parse_pair(value: Any, where: str) -> tuple[float, float]:
    """Two finite numbers: a TOML array ``[x1, x2]`` or the text ``"x1,x2"``."""
    if isinstance(value, str):
        try:
            value = [float(v) for v in value.split(",")]
        except ValueError:
            raise ScenarioError(f"{where}: expected two numbers, got {value!r}") from None
    return _checked(require_pair, value, where)


# ------------------------------------------------------- writing scenario files


def plant_tables(plant: PlantConfig, drive: DriveConfig = DriveConfig()) -> dict[str, Any]:
    """The ``motor``, ``dead_zone``, ``fault``, ``disturbance`` (and, unless ideal,
    ``drive``) tables of a run, as ``parse_scenario`` reads them back."""
    tables: dict[str, Any] = {}
    for table, cfg in (("motor", plant.motor), ("dead_zone", plant.dead_zone),
                       ("fault", plant.fault), ("disturbance", plant.disturbance)):
        tables[table] = {name: [list(step) for step in value] if name == "bias_steps" else value
                         for name, value in dataclasses.asdict(cfg).items()}
    if not drive.is_ideal:       # TOML has no null: an unset field is left out
        tables["drive"] = {name: value for name, value in dataclasses.asdict(drive).items()
                           if value is not None}
    return tables


def scenario_text(name: str, title: str, duration_s: float, runs: list[dict[str, Any]],
                  header: str = "") -> str:
    """A scenario file of this module's schema (written by tomli-w, whose float output
    round-trips exactly); ``header`` lines become comments at the top."""
    data = {"name": name, "title": title, "duration_s": float(duration_s), "run": runs}
    comments = "".join(f"# {line}\n" for line in header.splitlines())
    return comments + tomli_w.dumps(data)

