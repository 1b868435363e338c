"""Fair tuning of the baselines: one cost, one small grid per controller.

    python -m ppaftc.discrete.baselines.tune [--duration 5] [--fs 1000]

Cost of a run, the same for every baseline:

    J = IAE + LAMBDA * RMS(v)     over the first ``duration`` seconds of case 2

(IAE = integral of |y - y_d|; a run that diverges costs +inf).  Every point of
``GRIDS[name]`` is simulated through the same plant, dead zone and faults as
PPAFTC, and the point of least J is printed; those values are the defaults of
the Config classes (docs/baselines.md records the grid and the result).  The
funnel is not part of the cost: staying inside it is what the comparison then
checks, not what the tuning was told to achieve.  PPAFTC is not tuned; its
parameters are the paper's.

With a physical drive (``--voltage-limit`` etc., docs/drive.md) the same grid is
searched with every run through that drive and each baseline's own command limit
v_max set to the voltage limit; ``ppaftc compare`` with drive flags does this
(``tuned_config``) before it compares.  The fault-tolerance comparison
(``ppaftc campaign``) searches the same grid on case 2 with the nominal plant, no
fault and no disturbance (``nominal_scenario``, ``tuned_nominal``): the faults are
what the designer does not know.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import math
import sys
from dataclasses import replace

from ..drive import DriveConfig
from ..errors import ParameterError
from ..plant import DisturbanceConfig, FaultConfig, PlantConfig
from ..runner import run_scenario
from ..scenario import Scenario, load_case
from . import BASELINES, baseline_arithmetic

LAMBDA = 1e-3
TUNING_DURATION_S = 5.0

GRIDS: dict[str, dict[str, tuple]] = {
    "pid": {"kp": (1000.0, 2000.0, 4000.0, 8000.0, 16000.0),
            "ki": (2500.0, 10000.0, 40000.0, 160000.0), "kd": (50.0, 100.0, 200.0, 400.0)},
    "smc": {"lam": (5.0, 10.0, 20.0, 40.0), "switching_gain": (10.0, 20.0, 40.0, 80.0, 160.0),
            "boundary_layer": (0.05, 0.1, 0.5)},
    "nussbaum": {"c1": (10.0, 20.0, 40.0), "c2": (20.0, 40.0, 80.0, 160.0, 320.0),
                 "gamma": (1e-4, 1e-3, 1e-2)},
    "mpc": {"q_position": (1e5, 1e6, 1e7), "q_speed": (0.0, 1e2, 1e4),
            "omega_obs": (100.0, 200.0, 400.0)},
}


# a healthy actuator: B(t) = 1, Jb(t) = 0, no bias steps
NO_FAULT = FaultConfig(gain_offset=1.0, gain_amplitude=0.0, bias_offset=0.0, bias_amplitude=0.0)


def nominal_scenario() -> Scenario:
    """Case 2 on the nominal plant (the paper's motor and dead zone) with no fault, no
    disturbance and no sensor noise: what a designer who does not know the faults tunes on."""
    case = load_case(2)
    plant = PlantConfig(fault=NO_FAULT, disturbance=DisturbanceConfig())
    runs = tuple(dataclasses.replace(r, plant=plant, sensor_noise_std=0.0) for r in case.runs)
    return dataclasses.replace(case, name="case2-nominal", runs=runs,
                               title="case 2 on the nominal plant, no fault, no disturbance",
                               source=f"{case.source} (nominal plant, no fault)")


def cost(metrics: dict) -> float:
    if metrics["diverged_at_s"] is not None or metrics["iae"] is None or metrics["rms_command"] is None:
        return math.inf
    return metrics["iae"] + LAMBDA * metrics["rms_command"]


def grid_points(name: str):
    grid = GRIDS[name]
    keys = list(grid)
    for values in itertools.product(*(grid[k] for k in keys)):
        yield dict(zip(keys, values))


def drive_fields(drive: DriveConfig) -> dict:
    """The set fields of ``drive``, as ``run_scenario``'s drive overrides."""
    return {k: v for k, v in dataclasses.asdict(drive).items() if v is not None}


def baseline_config(name: str, drive: DriveConfig = DriveConfig(), **params):
    """The Config of baseline ``name`` with ``params``; under a voltage limit its own
    command limit v_max is that limit (its anti-windup then acts at the bridge's rail)."""
    limit = {} if drive.voltage_limit is None else {"v_max": float(drive.voltage_limit)}
    return replace(BASELINES[name][0](), **params, **limit)


def tune(name: str, fs_hz: float, duration_s: float, progress=None,
         drive: DriveConfig = DriveConfig(), scenario: Scenario | None = None) -> list[dict]:
    """Every grid point of baseline ``name`` with its cost, best first, every run of
    ``scenario`` (default: case 2) through ``drive`` (default: the ideal drive of the paper)."""
    scenario = scenario or load_case(2)
    points = list(grid_points(name))
    out = []
    for i, point in enumerate(points):
        cfg = baseline_config(name, drive, **point)
        m = run_scenario(scenario, fs_hz, duration_s=duration_s,
                         arithmetic=baseline_arithmetic(name, cfg),
                         drive_overrides=drive_fields(drive))[0].metrics
        out.append({"params": point, "cost": cost(m), "iae": m["iae"],
                    "rms_command": m["rms_command"], "inside_funnel": m["inside_funnel"]})
        if progress is not None:
            progress((i + 1) / len(points))
    return sorted(out, key=lambda r: r["cost"])


def tuned_config(name: str, fs_hz: float, drive: DriveConfig, progress=None,
                 duration_s: float = TUNING_DURATION_S):
    """(the Config of baseline ``name`` re-tuned by the grid search for ``drive``, its
    ranked grid).  The ideal drive gives the Config defaults, which are that search's
    result for it (docs/baselines.md), and no grid."""
    if drive.is_ideal:
        return BASELINES[name][0](), []
    ranked = tune(name, fs_hz, duration_s, progress, drive)
    return baseline_config(name, drive, **ranked[0]["params"]), ranked


def tuned_nominal(name: str, fs_hz: float, drive: DriveConfig, progress=None,
                  duration_s: float = TUNING_DURATION_S):
    """(the Config of baseline ``name`` tuned by the grid search on ``nominal_scenario``
    behind ``drive``, its ranked grid)."""
    ranked = tune(name, fs_hz, duration_s, progress, drive, nominal_scenario())
    return baseline_config(name, drive, **ranked[0]["params"]), ranked


def main(argv: list[str] | None = None) -> int:
    from ..cliargs import (Parser, add_drive_arguments, add_duration_argument, add_fs_argument,
                           add_json_argument, drive_overrides, progress_bar)
    p = Parser(prog="python -m ppaftc.discrete.baselines.tune",
               description="Grid-tune the case-2 baselines on J = IAE + "
                           f"{LAMBDA:g} RMS(v) (docs/baselines.md).")
    add_fs_argument(p)
    add_duration_argument(p, f"simulated seconds of case 2 per grid point (default "
                             f"{TUNING_DURATION_S:g})", default=TUNING_DURATION_S)
    p.add_argument("--only", choices=tuple(GRIDS), help="tune one baseline only")
    add_drive_arguments(p, "default: ideal; a voltage limit is also each baseline's v_max")
    add_json_argument(p)
    args = p.parse_args(argv)
    try:
        drive = DriveConfig(**drive_overrides(args))
    except ParameterError as exc:
        p.error(str(exc))
    report = {}
    for name in ([args.only] if args.only else GRIDS):
        update, close = progress_bar(sys.stderr.isatty(), f"tune {name}")
        try:
            ranked = tune(name, args.fs, args.duration, update, drive)
        finally:
            close()
        report[name] = ranked
        if not args.json:
            print(f"{name}: {len(ranked)} grid points, best first (J = IAE + {LAMBDA:g} RMS v)")
            for r in ranked[:5]:
                print(f"  J={r['cost']:.5f}  IAE={r['iae']:.5f}  rms v={r['rms_command']:.3g}  "
                      f"inside={r['inside_funnel']}  {r['params']}")
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
