"""``ppaftc design``: the tightest prescribed funnel a drive keeps, verified by simulation.

Per run, with the run's drive (docs/drive.md, "Choosing a funnel"):

1. the smallest settling time Ts at which the necessary condition holds
   (``feasibility.necessary_check``, closed form, bisection): no controller does better;
2. the smallest Ts found ``verified`` (``feasibility.verify``): from the scenario's Ts,
   doubled until verified (at most up to the horizon: the funnel must settle within
   what is simulated), then bisected in log Ts towards the bound of step 1, at most
   ``search_sims`` simulations besides the first;
3. at that Ts, the smallest epsilon found verified the same way, down towards the
   epsilon at which the necessary condition fails.

The funnel forms start infinitely wide (mu(0) = 0), so the initial width is no lever.
The controller keeps the gains the drive derives (``drive.controller_fields``): the
designed scenario's [drive] table derives them again wherever it is read, so
``simulate``, ``hil run`` and ``export`` take it as it is; the report lists them.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

from .arithmetic import FLOAT, Arithmetic
from .drive import DRIVE_FACTS, DriveConfig, controller_fields
from .feasibility import (DEFAULT_INTERIOR, necessary_check, sample_grid, scenario_report,
                          smallest_holding, verify)
from .funnel import MIN_EPSILON, SETTLING_TIME_RANGE_S, FunnelConfig
from .scenario import RunSpec, Scenario, _merge_run, plant_tables, scenario_text

DEFAULT_DESIGN_SIMS = 5
BRACKET = 1.05        # a search stops once its bracket is this narrow


def smallest_necessary(spec: RunSpec, grid, field: str, lo: float, hi: float) -> float | None:
    """The smallest value of the funnel field (settling_time_s or epsilon; the funnel
    widens as either grows) at which the necessary condition holds; None: not even at hi."""
    return smallest_holding(
        lambda x: necessary_check(spec, spec.drive.voltage_limit, grid,
                                  dataclasses.replace(spec.funnel, **{field: x}))["holds"], lo, hi)


def smallest_verified(spec: RunSpec, field: str, start: float, floor: float, ceiling: float,
                      sims: int, check, known: dict | None = None
                      ) -> tuple[float | None, dict | None, int]:
    """(value, its verification, simulations used): the smallest value of ``field`` found
    verified, from ``start`` (doubled while not verified, up to ``ceiling``) bisected in log
    towards ``floor`` (where the necessary condition holds), ``1 + sims`` simulations at most
    (``sims`` when ``known``, the verification at ``start``, is given)."""
    trial = lambda x: check(dataclasses.replace(spec.funnel, **{field: x}))
    res, used = (known, 0) if known is not None else (trial(start), 1)
    budget = sims if known is not None else 1 + sims
    lo, hi, best = floor, None, None
    if res["kept"]:
        hi, best = start, res
    else:
        lo = start
    while used < budget:
        if hi is None:
            x = min(2.0 * lo, ceiling)
            if x <= lo:
                break
        elif hi <= lo * BRACKET:
            break
        else:
            x = math.sqrt(lo * hi)
        res, used = trial(x), used + 1
        if res["kept"]:
            hi, best = x, res
        else:
            lo = x
    return hi, best, used


def design_run(spec: RunSpec, fs_hz: float, duration_s: float, arithmetic: Arithmetic = FLOAT,
               interior: int = DEFAULT_INTERIOR, search_sims: int = DEFAULT_DESIGN_SIMS,
               seed: int = 0, progress=None) -> dict:
    """The designed funnel of one run (its drive already set) and what was traded."""
    grid = sample_grid(spec, duration_s, fs_hz)
    f0 = spec.funnel
    ts_min, ts_max = SETTLING_TIME_RANGE_S
    ts_need = smallest_necessary(spec, grid, "settling_time_s", 1e-3, min(ts_max, 1e4))
    total = 2 * (1 + search_sims)
    done = [0]

    def check(fcfg: FunnelConfig) -> dict:
        res = verify(spec, fs_hz, duration_s, arithmetic, fcfg, interior, seed)
        done[0] += 1
        if progress is not None:
            progress(min(done[0] / total, 1.0))
        return res
    row = {"label": spec.label, "voltage_limit": spec.drive.voltage_limit,
           "controller_gains": drive_gains(spec.drive),
           "necessary": {"settling_time_s": ts_need}, "funnel_given": dataclasses.asdict(f0)}
    if ts_need is None:
        row.update(verdict="impossible", funnel=dataclasses.asdict(f0), verification=None,
                   traded=f"no Ts up to 1e4 s: the reference asks more than {_drive(spec)} gives "
                          f"(epsilon {f0.epsilon:g})")
        return row
    if ts_need > duration_s:
        row.update(verdict="unknown", funnel=dataclasses.asdict(f0), verification=None,
                   traded=f"necessary Ts >= {ts_need:.3g} s, beyond the {duration_s:g} s "
                          "horizon: lengthen --duration to verify such a funnel")
        return row
    # the funnel must settle within the horizon that is verified
    ts, res, used = smallest_verified(spec, "settling_time_s",
                                      min(max(f0.settling_time_s, ts_need), duration_s),
                                      ts_need, duration_s, search_sims, check)
    if ts is None:
        row.update(verdict="unknown", funnel=dataclasses.asdict(f0), verification=res,
                   traded=f"none verified with {used} simulations (Ts up to the "
                          f"{duration_s:g} s horizon; necessary Ts >= {ts_need:.3g} s)")
        return row
    spec_ts = dataclasses.replace(spec, funnel=dataclasses.replace(f0, settling_time_s=ts))
    eps_need = smallest_necessary(spec_ts, grid, "epsilon", MIN_EPSILON, f0.epsilon)
    # (the verification at this Ts and f0.epsilon is known: the search only goes lower)
    eps, res, _ = (smallest_verified(spec_ts, "epsilon", f0.epsilon, eps_need, f0.epsilon,
                                     search_sims, check, known=res)
                   if eps_need is not None and eps_need < f0.epsilon / BRACKET
                   else (f0.epsilon, res, 0))
    designed = dataclasses.replace(f0, settling_time_s=ts, epsilon=eps)
    row["necessary"]["epsilon"] = eps_need
    row.update(verdict="verified", funnel=dataclasses.asdict(designed), verification=res,
               # (verified: every sample finite, so max_funnel_ratio is a number)
               traded=(f"Ts {f0.settling_time_s:g} -> {ts:.3g} s, epsilon {f0.epsilon:g} -> "
                       f"{eps:.3g} for {_drive(spec)} (necessary: Ts >= {ts_need:.3g} s); "
                       f"worst '{res['worst_sample']}' at max mu|e| "
                       f"{res['max_funnel_ratio']:.3f}"))
    return row


def drive_gains(drive: DriveConfig) -> dict:
    """The gains and bounds the controller derives from the drive (not the drive's facts)."""
    return {k: v for k, v in controller_fields(drive).items() if k not in DRIVE_FACTS}


def _drive(spec: RunSpec) -> str:
    v = spec.drive.voltage_limit
    return "an unlimited drive" if v is None else f"+-{v:g} V"


def design_report(scenario: Scenario, *args, **kwargs) -> dict:
    """The JSON object of ``ppaftc design`` (arguments: ``feasibility.scenario_report``'s)."""
    return scenario_report(design_run, scenario, *args, **kwargs)


def design_scenario_text(scenario: Scenario, report: dict, drive_overrides: dict | None,
                         duration_s: float | None = None) -> str:
    """The scenario with each run's designed funnel, its drive and the drive-derived gains
    written out (the run's own controller fields win, as ``RunSpec.controller``)."""
    raw = _raw_runs(scenario)
    runs = []
    for spec, row, table in zip(scenario.runs, report["runs"], raw):
        spec = spec.with_drive(drive_overrides)
        run = {key: table[key] for key in ("label", "x0", "sensor_noise_std", "reference")
               if key in table}
        run.setdefault("label", spec.label)
        run["x0"] = list(spec.x0)
        run.update(plant_tables(spec.plant, spec.drive))
        run["funnel"] = row["funnel"]
        if spec.controller_overrides:
            run["controller"] = {k: list(v) if isinstance(v, tuple) else v
                                 for k, v in spec.controller_overrides.items()}
        runs.append(run)
    gains = ", ".join(f"{k} = {v:g}" for k, v in drive_gains(
        scenario.runs[0].with_drive(drive_overrides).drive).items())
    header = (f"Designed by ppaftc design from {scenario.source} ({report['arith']}, "
              f"{report['fs_hz']:g} Hz): {report['verdict']}.\n"
              + "\n".join(f"{r['label']}: {r['traded']}" for r in report["runs"])
              + f"\nThe [drive] table derives the controller's gains ({gains or 'none'});\n"
              "they follow the drive, so they are not pinned in a [controller] table.")
    return scenario_text(f"{scenario.name}-designed", f"{scenario.title} (designed funnel)",
                         duration_s or scenario.duration_s, runs, header)


def _raw_runs(scenario: Scenario) -> list[dict]:
    """Each run's table as written (defaults merged), for its reference table; a CSV
    reference's file made absolute, so the written scenario finds it from anywhere."""
    path = Path(scenario.source)
    data = tomllib.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    defaults = data.get("defaults", {})
    tables = [_merge_run(defaults, r) for r in data.get("run", [{}])]
    if len(tables) != len(scenario.runs):
        tables = [{} for _ in scenario.runs]
    for table in tables:
        ref = table.get("reference")
        if isinstance(ref, dict) and ref.get("kind") == "csv" and "file" in ref:
            ref["file"] = str((path.parent / Path(ref["file"]).expanduser()).resolve())
    return tables
