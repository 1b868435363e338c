"""Before any run: can this drive keep this funnel for this plant and fault envelope?

The test, per run of a scenario (docs/drive.md, "Feasibility"):

1. **Authority.** With the weakest actuator of the envelope, a voltage V gives
   the motor at least the acceleration

       a_max(V) = (k/J) * (B_min * psi * (V - b) - |Jb|_max)

   (b the wider dead-zone break point, B_min the weakest gain fault, |Jb|_max
   the largest bias, steps included).
2. **Demand of the reference.** Following y_d costs at most

       a_ref = max_t |yd'' + (D/J) yd'| + f_c/J + |Delta|_max/J

   (|Delta|_max: pulses + cosine + 3 sigma of the noise).  The prescribed
   steady state needs a_max > a_ref (Hopfe, Ilchmann and Ryan's feasibility
   condition on the saturation level, in this plant's terms).
3. **Demand of the funnel.** The error starts at e0 = y(0) - yd(0) with
   velocity x2(0) - yd'(0) and must stay below 1/mu(t).  With the margin
   a = authority_fraction * (a_max - a_ref) the fastest way back is
   bang-bang on e'' = w - (D/J) e', |w| <= a (brake, then coast back to 0
   at full margin).  The run is feasible when that profile stays inside the
   funnel at every instant.  ``authority_fraction`` < 1 accounts for the
   controller not being time-optimal (calibrated against simulation).

The smallest feasible voltage is found by bisection; when the drive is too
weak, ``least_change`` reports the smallest settling time Ts and the smallest
initial width (a funnel that starts at a finite width) that this drive can keep.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .funnel import FunnelConfig, funnel
from .plant import PlantConfig
from .reference import ReferenceConfig, reference
from .scenario import RunSpec, Scenario

# the controller reaches about this fraction of the time-optimal deceleration
# (calibrated on case 1, docs/drive.md)
AUTHORITY_FRACTION = 0.8
PROFILE_STEP_S = 1e-3
V_SEARCH_MAX = 1e6


def envelope_bounds(plant: PlantConfig) -> dict:
    """Worst-case plant numbers of the fault envelope."""
    m, dz, f, d = plant.motor, plant.dead_zone, plant.fault, plant.disturbance
    gain_min = f.gain_offset - abs(f.gain_amplitude)
    if f.onset_s > 0.0:
        gain_min = min(gain_min, 1.0)
    bias = abs(f.bias_offset)
    level = f.bias_offset
    for _, height in sorted(f.bias_steps):
        level += height
        bias = max(bias, abs(level))
    bias += abs(f.bias_amplitude)
    dist = abs(d.pulse_amplitude) + abs(d.cos_amplitude) + 3.0 * d.noise_std
    return {"input_gain": m.torque_constant / m.inertia * gain_min * dz.slope,
            "dead_zone": max(dz.b_left, -dz.b_right, 0.0),
            "bias_accel": m.torque_constant / m.inertia * bias,
            "damping": m.viscous_friction / m.inertia,
            "friction_accel": m.coulomb_friction / m.inertia,
            "disturbance_accel": dist / m.inertia}


@functools.lru_cache(maxsize=256)
def reference_demand(ref: ReferenceConfig, plant: PlantConfig, duration_s: float) -> float:
    """a_ref of the module docstring (pure, so cached: the bisections ask for it often)."""
    env = envelope_bounds(plant)
    ts = np.linspace(0.0, duration_s, max(2, int(duration_s / PROFILE_STEP_S) + 1))
    worst = max(abs(r[2] + env["damping"] * r[1]) for r in (reference(ref, float(t)) for t in ts))
    return worst + env["friction_accel"] + env["disturbance_accel"]


def acceleration_authority(plant: PlantConfig, voltage_limit: float) -> float:
    env = envelope_bounds(plant)
    usable = max(voltage_limit - env["dead_zone"], 0.0)
    return env["input_gain"] * usable - env["bias_accel"]


def funnel_margin(fcfg: FunnelConfig, e0: float, de0: float, accel: float, damping: float,
                  duration_s: float) -> float:
    """max_t mu(t)|e(t)| along the bang-bang return of the error with margin ``accel``.

    Below 1: the profile stays inside the funnel."""
    if accel <= 0.0:
        return math.inf
    sign = 1.0 if e0 > 0 or (e0 == 0 and de0 > 0) else -1.0
    e, de = sign * e0, sign * de0          # now e >= 0: drive it down
    h = PROFILE_STEP_S
    worst = 0.0
    n = int(duration_s / h) + 1
    for k in range(n):
        t = k * h
        worst = max(worst, funnel(fcfg, t)[0] * abs(e))
        # brake if the error still moves away or can just stop at 0 from here
        stop_dist = de * de / (2.0 * accel) if de < 0 else 0.0
        if abs(e) < 1e-12 and abs(de) < accel * h:
            e, de = 0.0, 0.0
            continue
        w = -accel if (de >= 0 or e > stop_dist) else accel
        de += h * (w - damping * de)
        e += h * de
    return worst


def run_feasible(spec: RunSpec, voltage_limit: float | None, duration_s: float,
                 funnel_cfg: FunnelConfig | None = None,
                 fraction: float = AUTHORITY_FRACTION) -> tuple[bool, float]:
    """(feasible, margin max mu|e| of the profile) for one run at this voltage limit."""
    if voltage_limit is None:
        return True, 0.0
    fcfg = funnel_cfg or spec.funnel
    env = envelope_bounds(spec.plant)
    spare = acceleration_authority(spec.plant, voltage_limit) - reference_demand(
        spec.reference, spec.plant, duration_s)
    if spare <= 0.0:
        return False, math.inf
    yd, dyd, _ = reference(spec.reference, 0.0)
    margin = funnel_margin(fcfg, spec.x0[0] - yd, spec.x0[1] - dyd, fraction * spare,
                           env["damping"], min(duration_s, 2.0 * fcfg.settling_time_s))
    return margin < 1.0, margin


def min_voltage_limit(spec: RunSpec, duration_s: float, funnel_cfg: FunnelConfig | None = None,
                      fraction: float = AUTHORITY_FRACTION) -> float | None:
    """The smallest voltage limit for which the run is feasible (bisection, 0.1 %)."""
    hi = 1.0
    while not run_feasible(spec, hi, duration_s, funnel_cfg, fraction)[0]:
        hi *= 2.0
        if hi > V_SEARCH_MAX:
            return None
    lo = hi / 2.0
    while hi - lo > 1e-3 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if run_feasible(spec, mid, duration_s, funnel_cfg, fraction)[0] else (mid, hi)
    return hi


def least_change(spec: RunSpec, voltage_limit: float, duration_s: float) -> dict:
    """The least demanding funnel this drive can keep: the smallest settling time
    Ts (the funnel's shape otherwise unchanged), or None if no Ts helps because
    the steady state itself is out of reach."""
    f = spec.funnel
    ts = f.settling_time_s
    for _ in range(40):
        trial = dataclasses.replace(f, settling_time_s=ts)
        if run_feasible(spec, voltage_limit, max(duration_s, 2 * ts), trial)[0]:
            break
        ts *= 1.25
    else:
        return {"settling_time_s": None}
    lo, hi = ts / 1.25, ts
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        ok = run_feasible(spec, voltage_limit, max(duration_s, 2 * mid),
                          dataclasses.replace(f, settling_time_s=mid))[0]
        lo, hi = (lo, mid) if ok else (mid, hi)
    return {"settling_time_s": hi}


def feasibility_report(scenario: Scenario, duration_s: float | None = None,
                       drive_overrides: dict | None = None) -> dict:
    """The JSON object of ``ppaftc feasibility``."""
    duration = duration_s or scenario.duration_s
    runs = []
    for spec in scenario.runs:
        drive = spec.with_drive(drive_overrides).drive
        limit = drive.voltage_limit
        ok, margin = run_feasible(spec, limit, duration)
        need = min_voltage_limit(spec, duration)
        row = {"label": spec.label, "feasible": ok, "voltage_limit": limit,
               "min_voltage_limit": need,
               "profile_max_funnel_ratio": None if not math.isfinite(margin) else margin}
        if not ok:
            row["least_change"] = least_change(spec, limit, duration)
        runs.append(row)
    needs = [r["min_voltage_limit"] for r in runs]
    return {"scenario": scenario.name, "feasible": all(r["feasible"] for r in runs),
            "min_voltage_limit": None if any(n is None for n in needs) else max(needs),
            "authority_fraction": AUTHORITY_FRACTION, "runs": runs}

