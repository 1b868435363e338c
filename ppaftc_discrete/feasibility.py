"""Before a run is trusted: can this drive keep this funnel, and does this controller?

Three verdicts per run (docs/drive.md, "Feasibility"):

* ``impossible``: a necessary condition fails for the run as written or a vertex
  of its envelope, so no controller with this voltage limit keeps the prescribed
  funnel for that plant: the closed form (``necessary_check``) or, where the
  simulation did not verify, the LP test (``lp_check``).
* ``verified``: the closed loop of this controller, behind this drive and in the
  arithmetic that ships, keeps the prescribed funnel for every sample of the
  run's fault envelope (``envelope_samples``), simulated all at once through the
  vectorised loop (``verify``).  It verifies the sampled faults only.
* ``unknown``: neither.

**The necessary condition.**  With z = y' + (D/J) y the plant is
z' = (k/J)(B H(v) + Jb) - F_f/J + Delta/J, so z' lies in [-a_minus, a_plus]
(``acceleration_interval``: the gain and bias at their extremes over time, the
dead zone's break points, friction and disturbance helping either way, the
noise at ``NOISE_SIGMAS`` sigma).  Integrating that bound exactly (c = D/J):

* from the start: y(tau) - e^{-c tau} x1(0) - z(0) F(tau) lies in
  [-a_minus G(tau), a_plus G(tau)], with F = (1 - e^{-c tau})/c and
  G = int_0^tau (tau - u) e^{-c u} du;
* over any window: y(t+tau) - (1 + e^{-c tau}) y(t) + e^{-c tau} y(t-tau) lies
  in [-a_minus tau F(tau), a_plus tau F(tau)].

With y = y_d + e and |e| < W = 1/mu at every sample, each is a test on y_d and the
funnel alone: if y_d violates it by more than the funnel's width allows, no input
keeps |e| < W.  The start test is the funnel's decay against the best possible
deceleration, the window test the reference's demand against the authority.
Both are checked for the run as written and each vertex of its envelope, on the
sample grid (at most ``MAX_GRID`` points, window lengths doubling from one
sample), so the cost is bounded whatever the horizon.

**The LP test** (``lp_check``, ``feasibility_lp``) is the tighter one, run only where
it can change the verdict: after the closed form holds and the simulation did not
verify (a verified run costs nothing more).  For the run as written and each vertex
(the worst simulated sample first, stopping at the first failure) a linear programme
over every input sequence within the limit (held per control period, friction and
noise free within their bounds, no delay, encoder or PWM) finds the smallest max
mu|e| any of them reaches; a lower bound certified from its duals above
1 + LP_TOLERANCE makes the run impossible.  It is one problem over the whole
horizon, where the closed form bounds each window apart.  At most LP_MAX_BLOCKS
funnel-checked blocks per problem (2 state variables each); the closed form stays
the cheap first test.  The settling-time bounds of ``design`` and the necessary
voltage (``necessary_voltage``) are the closed form's, except where the LP fails at
the limit: then the necessary voltage is the LP's for the plant it names
(``lp_voltage``, LP_SEARCH_STEPS problems at most).

**The searches** are capped: the necessary voltage and settling time by
``BISECTION_STEPS`` evaluations of that closed form; everything that simulates by
a count of simulations the caller gives (``search_sims``), each one vectorised
loop over every envelope sample at once.  A run costs (1 + search_sims)
simulations of the run's horizon and, when not verified, at most one LP per vertex.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from .arithmetic import FLOAT, Arithmetic
from .drive import physical_drive
from .errors import ParameterError
from .feasibility_lp import LP_TOLERANCE, best_ratio
from .funnel import FunnelConfig, funnel
from .loop import sample_count
from .ops import ARRAY
from .plant import DeadZoneConfig, FaultConfig, PlantConfig
from .reference import reference
from .scenario import RunSpec, Scenario

NOISE_SIGMAS = 6.0            # the white noise's share of the best acceleration
MAX_GRID = 20000              # points of the necessary test, whatever the horizon
BISECTION_STEPS = 40          # of the closed-form searches (voltage, Ts, epsilon)
LP_SEARCH_STEPS = 16          # LPs of the necessary-voltage search after an LP failure
V_SEARCH_MAX = 1e6            # no answer above this voltage
TOLERANCE = 1e-6              # relative slack of the necessary test (round-off, RK4)
# verified needs max mu|e| <= 1 - this: the vectorised loop's float ulps (numpy's tanh,
# sin) differ from the scalar one's, so a sample right at the edge is not called kept
VERIFY_MARGIN = 1e-3
DEFAULT_INTERIOR = 8          # random interior points of the envelope per run
DEFAULT_SEARCH_SIMS = 3       # simulations of the verified-voltage search per run
VERDICTS = ("verified", "unknown", "impossible")


# ------------------------------------------------------------ the envelope


def envelope_bounds(plant: PlantConfig) -> dict:
    """Extreme numbers of the fault envelope: gain B over time (1 before a late onset),
    bias level Jb (its steps and sine included), widest dead-zone break point, and the
    accelerations of friction and disturbance."""
    m, dz, f, d = plant.motor, plant.dead_zone, plant.fault, plant.disturbance
    gains = [f.gain_offset - abs(f.gain_amplitude), f.gain_offset + abs(f.gain_amplitude)]
    levels, level = [f.bias_offset], f.bias_offset
    for _, height in sorted(f.bias_steps):
        level += height
        levels.append(level)
    bias_lo, bias_hi = min(levels) - abs(f.bias_amplitude), max(levels) + abs(f.bias_amplitude)
    if f.onset_s > 0.0:               # before the onset: B = 1, Jb = 0
        gains.append(1.0)
        bias_lo, bias_hi = min(bias_lo, 0.0), max(bias_hi, 0.0)
    return {"gain_min": min(gains), "gain_max": max(gains), "bias_min": bias_lo,
            "bias_max": bias_hi, "dead_zone": max(dz.b_left, -dz.b_right, 0.0),
            "damping": m.viscous_friction / m.inertia,
            "friction_accel": m.coulomb_friction / m.inertia,
            "disturbance_accel": (abs(d.pulse_amplitude) + abs(d.cos_amplitude)
                                  + NOISE_SIGMAS * d.noise_std) / m.inertia}


def dead_zone_range(dz: DeadZoneConfig, voltage_limit: float) -> tuple[float, float]:
    """[H(-V), H(V)]: every dead-zone output a command within +-V gives (H is continuous
    and monotone, so each value in between is reached)."""
    return (-dz.slope * max(voltage_limit + dz.b_right, 0.0),
            dz.slope * max(voltage_limit - dz.b_left, 0.0))


def acceleration_interval(plant: PlantConfig, voltage_limit: float) -> tuple[float, float]:
    """(a_minus, a_plus): no input within +-V gives z' = (k/J) u - F_f/J + Delta/J outside
    [-a_minus, a_plus] for this plant (its gain and bias at their extremes over time,
    friction and disturbance helping either way)."""
    env, m = envelope_bounds(plant), plant.motor
    kj = m.torque_constant / m.inertia
    low, push = dead_zone_range(plant.dead_zone, voltage_limit)
    pull = -low
    free = env["friction_accel"] + env["disturbance_accel"]
    return (kj * (env["gain_max"] * pull - env["bias_min"]) + free,
            kj * (env["gain_max"] * push + env["bias_max"]) + free)


def envelope_samples(spec: RunSpec, interior: int = DEFAULT_INTERIOR,
                     seed: int = 0) -> list[tuple[str, PlantConfig]]:
    """The plants ``verify`` simulates for a run, as (label, plant):

    * the run as written;
    * the vertices: gain held at its weakest and at its strongest value, times the
      bias held at its largest level of each sign (steps and sine folded in), all
      with the widest dead zone on both sides (max(b_l, -b_r)) and the fault's own
      onset; each with the disturbance as written, negated, and (with pulses)
      shifted by half a pulse period;
    * ``interior`` points drawn from ``default_rng([seed, interior])``: a constant
      gain and bias uniform between those extremes, the given dead zone, the
      pulses at a uniform phase and a random sign.

    Duplicates (a vertex equal to another) are dropped."""
    plant, env = spec.plant, envelope_bounds(spec.plant)
    f, d = plant.fault, plant.disturbance
    wide = env["dead_zone"]
    wide_dz = DeadZoneConfig(slope=plant.dead_zone.slope, b_left=wide, b_right=-wide)

    def held(gain: float, bias: float) -> FaultConfig:
        return FaultConfig(onset_s=f.onset_s, gain_offset=gain, gain_amplitude=0.0,
                           gain_omega=f.gain_omega, bias_offset=bias, bias_amplitude=0.0,
                           bias_omega=f.bias_omega)

    negated = dataclasses.replace(d, pulse_amplitude=-d.pulse_amplitude,
                                  cos_amplitude=-d.cos_amplitude)
    phases = [("", d), (", disturbance negated", negated)]
    if d.pulse_amplitude:
        phases.append((", pulses half a period later",
                       dataclasses.replace(d, pulse_start_s=d.pulse_start_s
                                           + 0.5 * d.pulse_period_s)))
    samples = [("as written", plant)]
    for gname, gain in (("weakest", env["gain_min"]), ("strongest", env["gain_max"])):
        for bname, bias in (("+", env["bias_max"]), ("-", env["bias_min"])):
            for pname, dist in phases:
                samples.append((f"{gname} gain {gain:.3g}, bias {bname}{abs(bias):.3g}, "
                                f"dead zone +-{wide:.3g}{pname}",
                                PlantConfig(plant.motor, wide_dz, held(gain, bias), dist)))
    rng = np.random.default_rng([seed, interior])
    for i in range(interior):
        gain = float(rng.uniform(env["gain_min"], env["gain_max"]))
        bias = float(rng.uniform(env["bias_min"], env["bias_max"]))
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        dist = dataclasses.replace(d, pulse_amplitude=sign * d.pulse_amplitude,
                                   cos_amplitude=sign * d.cos_amplitude,
                                   pulse_start_s=d.pulse_start_s
                                   + float(rng.uniform(0.0, d.pulse_period_s)))
        samples.append((f"interior {i + 1}: gain {gain:.3g}, bias {bias:+.3g}",
                        PlantConfig(plant.motor, plant.dead_zone, held(gain, bias), dist)))
    seen, unique = set(), []
    for label, p in samples:
        if p not in seen:
            seen.add(p)
            unique.append((label, p))
    return unique


# ----------------------------------------------------- the necessary condition


@dataclass(frozen=True)
class Grid:
    """The sample times the necessary test looks at, and the reference there."""

    t: np.ndarray
    yd: np.ndarray


def sample_grid(spec: RunSpec, duration_s: float, fs_hz: float) -> Grid:
    """Sample times k/fs up to the horizon, every ``stride``-th so at most MAX_GRID
    (a subset of the samples the loop checks the funnel at)."""
    n = int(math.floor(duration_s * fs_hz + 1e-9)) + 1
    stride = max(1, math.ceil(n / MAX_GRID))
    t = np.arange(0, n, stride) / fs_hz
    return Grid(t, _reference_at(spec, t))


def _kernels(c: float, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """F(tau) = int_0^tau e^{-c u} du and G(tau) = int_0^tau (tau - u) e^{-c u} du."""
    if c * float(np.max(tau, initial=0.0)) < 1e-6:
        return tau, 0.5 * tau * tau
    decay = -np.expm1(-c * tau)
    return decay / c, (tau - decay / c) / c


def _widths(fcfg: FunnelConfig, t: np.ndarray) -> np.ndarray:
    mu = funnel(fcfg, t, ARRAY)[0]
    with np.errstate(divide="ignore"):
        return np.where(mu > 0.0, 1.0 / mu, math.inf)


def necessary_check(spec: RunSpec, voltage_limit: float | None, grid: Grid,
                    fcfg: FunnelConfig | None = None) -> dict:
    """The necessary condition of the module docstring at this voltage limit, for the run
    as written and for each vertex of its envelope (``envelope_samples`` without interior
    points): failing for one of them, no controller keeps the funnel over the envelope.

    ``demand_ratio``: the largest (what y_d asks) / (what the best input and the funnel's
    width allow); above 1 (+ TOLERANCE) it fails.  ``sample`` names the plant, ``condition``
    and ``at_s`` where ("start": the decay from x0; "reference": the reference's demand
    over a window); ``infeasible_intervals`` the times where that plant cannot follow the
    reference."""
    fcfg = fcfg or spec.funnel
    if voltage_limit is None:
        return {"holds": True, "test": "closed form", "demand_ratio": 0.0, "sample": None,
                "condition": None, "at_s": None, "infeasible_intervals": []}
    w = _widths(fcfg, grid.t)
    worst = None
    for label, plant in envelope_samples(spec, interior=0):
        one = _necessary_one(plant, spec.x0, voltage_limit, grid, w)
        if worst is None or one["demand_ratio"] > worst["demand_ratio"]:
            worst = {**one, "sample": label}
    ref_ratio = worst.pop("reference_ratio")
    return {**worst, "holds": worst["demand_ratio"] <= 1.0 + TOLERANCE, "test": "closed form",
            "infeasible_intervals": _intervals(grid.t, ref_ratio > 1.0 + TOLERANCE)}


def _necessary_one(plant: PlantConfig, x0, voltage_limit: float, grid: Grid,
                   w: np.ndarray) -> dict:
    """The two tests for one plant, with z' in [-a_minus, a_plus]."""
    a_minus, a_plus = acceleration_interval(plant, voltage_limit)
    c = envelope_bounds(plant)["damping"]
    t, yd = grid.t, grid.yd
    x1, x2 = x0
    F, G = _kernels(c, t)
    # y(tau) - e^{-c tau} x1 - z(0) F lies in [-a_minus G, a_plus G]; y = y_d + e, |e| < W
    free = yd - np.exp(-c * t) * x1 - (x2 + c * x1) * F
    start_ratio = np.maximum(_ratio(free, a_plus * G + w), _ratio(-free, a_minus * G + w))
    worst = {"demand_ratio": float(np.max(start_ratio)), "condition": "start",
             "at_s": float(t[int(np.argmax(start_ratio))])}
    ref_ratio = np.zeros(len(t))
    j = 1
    while 2 * j < len(t):           # windows of j grid steps, j doubling
        tau = t[j] - t[0]
        Fj = _kernels(c, np.array([tau]))[0][0]
        q = math.exp(-c * tau)
        # y(t+tau) - (1 + q) y(t) + q y(t-tau) lies in [-a_minus tau F, a_plus tau F]
        second = yd[2 * j:] - (1.0 + q) * yd[j:-j] + q * yd[:-2 * j]
        slack = w[2 * j:] + (1.0 + q) * w[j:-j] + q * w[:-2 * j]
        ratio = np.maximum(_ratio(second, a_plus * tau * Fj + slack),
                           _ratio(-second, a_minus * tau * Fj + slack))
        ref_ratio[j:-j] = np.maximum(ref_ratio[j:-j], ratio)
        j *= 2
    if ref_ratio.size and float(np.max(ref_ratio)) > worst["demand_ratio"]:
        worst = {"demand_ratio": float(np.max(ref_ratio)), "condition": "reference",
                 "at_s": float(t[int(np.argmax(ref_ratio))])}
    return {**worst, "reference_ratio": ref_ratio}


def _ratio(lhs: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """lhs / bound where lhs > 0 (0 elsewhere, and where the bound is infinite)."""
    lhs = np.maximum(lhs, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(np.isinf(bound), 0.0, lhs / bound)
    return np.where(np.isnan(r), np.where(lhs > 0, math.inf, 0.0), r)


def _intervals(t: np.ndarray, mask: np.ndarray) -> list[list[float]]:
    """[from_s, to_s] of each stretch where mask holds."""
    out, start = [], None
    for ti, m in zip(t, mask):
        if m and start is None:
            start = float(ti)
        if not m and start is not None:
            out.append([start, float(ti)])
            start = None
    if start is not None:
        out.append([start, float(t[-1])])
    return out


def smallest_holding(holds, lo: float, hi: float) -> float | None:
    """The smallest x in [lo, hi] with holds(x), for a condition that holds from some x on
    (None: not even at hi); bisection in log x to 0.1 %, BISECTION_STEPS evaluations at most."""
    if not holds(hi):
        return None
    if holds(lo):
        return lo
    for _ in range(BISECTION_STEPS):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if holds(mid) else (mid, hi)
        if hi <= lo * 1.001:
            break
    return hi


def necessary_voltage(spec: RunSpec, grid: Grid, fcfg: FunnelConfig | None = None) -> float | None:
    """The smallest voltage limit at which the necessary condition holds (None: none up
    to V_SEARCH_MAX)."""
    return smallest_holding(lambda v: necessary_check(spec, v, grid, fcfg)["holds"], 1e-3,
                            V_SEARCH_MAX)


# ------------------------------------------------------------------ the LP test


def lp_check(spec: RunSpec, voltage_limit: float, fs_hz: float, duration_s: float,
             fcfg: FunnelConfig | None = None, first: str | None = None) -> dict:
    """The LP test (``feasibility_lp``) for the run as written and each vertex of its
    envelope (the plants of ``necessary_check``), ``first`` (a label) first, stopping at
    the first plant no input keeps in the funnel.

    Per plant the relaxation's best max mu|e| (``ratio``) and its certified lower bound;
    ``holds`` fails when a bound exceeds 1 + LP_TOLERANCE, and ``sample`` / ``at_s`` name
    that plant (else the plant with the largest ratio) and where it is tight."""
    plants = envelope_samples(spec, interior=0)
    plants.sort(key=lambda s: s[0] != first)           # stable: the rest in order
    c0 = time.perf_counter()
    worst, solved = None, 0
    for label, plant in plants:
        one = _lp_plant(spec, plant, voltage_limit, fs_hz, duration_s, fcfg)
        solved += 1
        if worst is None or _lp_fails(one) or (one["ratio"] or 0.0) > (worst["ratio"] or 0.0):
            worst = {**one, "sample": label}
        if _lp_fails(one):
            break
    return {"holds": not _lp_fails(worst), "ratio": worst["ratio"],
            "lower_bound": worst["lower_bound"], "sample": worst["sample"],
            "at_s": worst["at_s"], "plants_solved": solved, "blocks": worst["blocks"],
            "periods_per_block": worst["periods_per_block"], "variables": worst["variables"],
            "wall_s": round(time.perf_counter() - c0, 2)}


def lp_voltage(spec: RunSpec, label: str, failing_v: float, fs_hz: float, duration_s: float,
               fcfg: FunnelConfig | None = None) -> float | None:
    """The smallest voltage limit at which the LP test holds for the plant of the envelope
    named ``label``, above ``failing_v`` where it fails (its optimum falls as V grows):
    doubling, then bisection in log V to 0.1 %, LP_SEARCH_STEPS problems at most (None:
    none held within them)."""
    plant = dict(envelope_samples(spec, interior=0))[label]
    holds = lambda v: not _lp_fails(_lp_plant(spec, plant, v, fs_hz, duration_s, fcfg))
    lo, hi = failing_v, None
    for _ in range(LP_SEARCH_STEPS):
        if hi is not None and hi <= lo * 1.001:
            break
        v = 2.0 * lo if hi is None else math.sqrt(lo * hi)
        lo, hi = (lo, v) if holds(v) else (v, hi)
    return hi


def _lp_plant(spec: RunSpec, plant: PlantConfig, voltage_limit: float, fs_hz: float,
              duration_s: float, fcfg: FunnelConfig | None) -> dict:
    """``feasibility_lp.best_ratio`` for one plant of the run's envelope: its dead zone's
    range at this limit, friction and noise (at NOISE_SIGMAS sigma) as the free bound."""
    fcfg = fcfg or spec.funnel
    m, d = plant.motor, plant.disturbance
    return best_ratio(plant, spec.x0, dead_zone_range(plant.dead_zone, voltage_limit),
                      (m.coulomb_friction + NOISE_SIGMAS * d.noise_std) / m.inertia, fs_hz,
                      sample_count(duration_s, fs_hz) - 1, lambda t: _reference_at(spec, t),
                      lambda t: _widths(fcfg, t))


def _lp_fails(one: dict) -> bool:
    """The certified bound says no input keeps the funnel (no verdict from a failed solve)."""
    return one["lower_bound"] is not None and one["lower_bound"] > 1.0 + LP_TOLERANCE


def _reference_at(spec: RunSpec, t: np.ndarray) -> np.ndarray:
    return np.array([reference(spec.reference, float(s))[0] for s in t])


# ----------------------------------------------------------- verification


def verify(spec: RunSpec, fs_hz: float, duration_s: float, arithmetic: Arithmetic = FLOAT,
           fcfg: FunnelConfig | None = None, interior: int = DEFAULT_INTERIOR, seed: int = 0,
           progress=None) -> dict:
    """Every envelope sample of the run through the vectorised loop at once, behind the
    run's drive, in ``arithmetic``; ``kept``: every one kept the prescribed funnel, with
    max mu|e| <= 1 - VERIFY_MARGIN.  The run's sensor noise is not simulated (the
    vectorised loop has none)."""
    from .sweep import runs_vectorized
    from .vectorized import simulate as simulate_vectorized
    if fcfg is not None:
        spec = dataclasses.replace(spec, funnel=fcfg)
    if not runs_vectorized(arithmetic, spec.drive):
        raise ParameterError(f"the {arithmetic.name} arithmetic has no batch step for this "
                             "drive; verify with --arith float or fixed")
    samples = envelope_samples(spec, interior, seed)
    ctrl = spec.controller(fs_hz)
    x0 = np.tile(np.asarray(spec.x0, float), (len(samples), 1))
    result = simulate_vectorized(ctrl, [p for _, p in samples], spec.reference, x0, duration_s,
                                 progress=progress, arithmetic=arithmetic,
                                 drive=physical_drive(spec.drive))
    ratios = [math.inf if m["max_funnel_ratio"] is None or m["diverged_at_s"] is not None
              else m["max_funnel_ratio"] for m in result.metrics]
    worst = int(np.argmax(ratios))
    m = result.metrics[worst]
    return {"kept": bool(math.isfinite(ratios[worst]) and ratios[worst] <= 1.0 - VERIFY_MARGIN
                         and all(r["inside_funnel"] for r in result.metrics)),
            "samples": len(samples), "interior": interior,
            "worst_sample": samples[worst][0],
            "max_funnel_ratio": None if not math.isfinite(ratios[worst]) else ratios[worst],
            "margin": None if not math.isfinite(ratios[worst]) else 1.0 - ratios[worst],
            "funnel_recovered_s": m["funnel_recovered_s"], "diverged_at_s": m["diverged_at_s"],
            "horizon_s": duration_s,
            # the vectorised loop has no sensor noise: a run's noise is left out
            "sensor_noise_std_left_out": spec.sensor_noise_std,
            # shorter than Ts: the settled funnel (width eps) was not simulated
            "horizon_covers_settling": duration_s >= spec.funnel.settling_time_s,
            "wall_s": round(result.wall_s, 2)}


def verified_voltage(spec: RunSpec, fs_hz: float, duration_s: float, arithmetic: Arithmetic,
                     necessary_v: float, at_limit: dict | None, sims: int, interior: int,
                     seed: int, progress=None) -> dict:
    """The lowest voltage limit found verified with at most ``sims`` simulations.

    A bracket [failing, verified] in V: verified at the drive's limit, it bisects
    down towards the necessary voltage; otherwise it doubles from the larger of
    the limit and the necessary voltage until one verifies, then bisects.  ``voltage``
    None: none verified within the budget."""
    at = lambda v: verify(dataclasses.replace(spec, drive=dataclasses.replace(
        spec.drive, voltage_limit=v)), fs_hz, duration_s, arithmetic, interior=interior, seed=seed)
    limit = spec.drive.voltage_limit
    if at_limit is not None and at_limit["kept"]:
        lo, hi, report = necessary_v, limit, at_limit
    else:
        lo, hi, report = max(limit, necessary_v), None, None
    used = 0
    while used < sims:
        if hi is None:
            v = 2.0 * lo if at_limit is not None or lo > necessary_v else lo * 1.25
        elif hi <= lo * 1.05:          # bracketed to 5 %
            break
        else:
            v = 0.5 * (lo + hi)
        res, used = at(v), used + 1
        if res["kept"]:
            hi, report = v, res
        else:
            lo = v
        if progress is not None:
            progress(used / sims)
    return {"voltage": hi, "worst_sample": None if report is None else report["worst_sample"],
            "max_funnel_ratio": None if report is None else report["max_funnel_ratio"],
            "simulations": used}


# ----------------------------------------------------------------- report


def run_verdict(necessary: dict, verification: dict | None) -> str:
    if not necessary["holds"]:
        return "impossible"
    return "verified" if verification is not None and verification["kept"] else "unknown"


def closest_to_failing(necessary: dict, verification: dict | None,
                       lp: dict | None = None) -> str:
    """One line: which condition is nearest its edge."""
    nec = (f"necessary condition ({necessary['condition']}, t = {necessary['at_s']:.3f} s, "
           f"'{necessary['sample']}') at {necessary['demand_ratio']:.3f} of its bound"
           if necessary["condition"] else "necessary condition: no voltage limit")
    if lp is not None and lp["ratio"] is not None:
        where = "" if lp["at_s"] is None else f" (t = {lp['at_s']:.3f} s)"
        nec += (f"; LP: the best input reaches max mu|e| {lp['ratio']:.3f} for "
                f"'{lp['sample']}'{where}")
    if verification is None:
        return nec
    ratio = verification["max_funnel_ratio"]
    sim = (f"simulation: '{verification['worst_sample']}' "
           + ("diverged" if ratio is None else f"reached max mu|e| {ratio:.3f}"))
    return f"{sim}; {nec}"


def overall_verdict(verdicts: list[str]) -> str:
    if "impossible" in verdicts:
        return "impossible"
    return "verified" if all(v == "verified" for v in verdicts) else "unknown"


def check_run(spec: RunSpec, fs_hz: float, duration_s: float, arithmetic: Arithmetic = FLOAT,
              interior: int = DEFAULT_INTERIOR, search_sims: int = DEFAULT_SEARCH_SIMS,
              seed: int = 0, progress=None) -> dict:
    """The verdict of one run (its drive already set) and the two voltage bounds."""
    grid = sample_grid(spec, duration_s, fs_hz)
    limit = spec.drive.voltage_limit
    necessary = necessary_check(spec, limit, grid)
    share = 1.0 / (1 + search_sims) if limit is not None else 1.0
    sub = None if progress is None else (lambda f: progress(share * f))
    verification = (verify(spec, fs_hz, duration_s, arithmetic, interior=interior, seed=seed,
                           progress=sub) if necessary["holds"] else None)
    # the LP only where it can change the verdict: passed the closed form, not verified
    lp = (lp_check(spec, limit, fs_hz, duration_s, first=verification["worst_sample"])
          if verification is not None and not verification["kept"] and limit is not None
          else None)
    if lp is not None and not lp["holds"]:
        necessary = {**necessary, "holds": False, "test": "lp", "demand_ratio": lp["lower_bound"],
                     "sample": lp["sample"], "condition": "lp", "at_s": lp["at_s"]}
    verdict = run_verdict(necessary, verification)
    need = necessary_voltage(spec, grid) if limit is not None else None
    if lp is not None and not lp["holds"]:       # the closed form's need lies below the limit
        need = lp_voltage(spec, lp["sample"], limit, fs_hz, duration_s)
    if limit is not None and need is not None and search_sims > 0:
        rest = None if progress is None else (lambda f: progress(share + (1 - share) * f))
        found = verified_voltage(spec, fs_hz, duration_s, arithmetic, need, verification,
                                 search_sims, interior, seed, rest)
    else:
        found = {"voltage": limit if verdict == "verified" else None,
                 "worst_sample": verification["worst_sample"] if verdict == "verified" else None,
                 "max_funnel_ratio": (verification["max_funnel_ratio"]
                                      if verdict == "verified" else None), "simulations": 0}
    if progress is not None:
        progress(1.0)
    row = {"label": spec.label, "verdict": verdict, "feasible": verdict == "verified",
           "voltage_limit": limit,
           "necessary": {k: necessary[k] for k in ("holds", "test", "demand_ratio", "sample",
                                                    "condition", "at_s")},
           "verification": verification, "lp": lp,
           "min_voltage_limit": {"necessary": need, "verified": found["voltage"],
                                 "verified_worst_sample": found["worst_sample"],
                                 "verified_max_funnel_ratio": found["max_funnel_ratio"],
                                 "search_simulations": found["simulations"]},
           "reference_infeasible_intervals": necessary["infeasible_intervals"]}
    if verdict == "unknown":
        row["closest_to_failing"] = closest_to_failing(necessary, verification, lp)
    return row


def scenario_report(per_run, scenario: Scenario, fs_hz: float = 1000.0,
                    duration_s: float | None = None, drive_overrides: dict | None = None,
                    arithmetic: Arithmetic = FLOAT, interior: int = DEFAULT_INTERIOR,
                    search_sims: int = DEFAULT_SEARCH_SIMS, seed: int = 0,
                    progress=None) -> dict:
    """``per_run`` (``check_run`` or ``design.design_run``) of every run, the drive
    overrides applied and the progress spread over the runs, with the overall verdict."""
    duration = duration_s or scenario.duration_s
    runs, n = [], len(scenario.runs)
    for i, spec in enumerate(scenario.runs):
        sub = None if progress is None else (lambda f, i=i: progress((i + f) / n))
        runs.append(per_run(spec.with_drive(drive_overrides), fs_hz, duration, arithmetic,
                            interior, search_sims, seed, sub))
    return {"scenario": scenario.name, "verdict": overall_verdict([r["verdict"] for r in runs]),
            "arith": arithmetic.name, "fs_hz": fs_hz, "duration_s": duration,
            "interior_samples": interior, "seed": seed, "runs": runs}


def feasibility_report(scenario: Scenario, *args, **kwargs) -> dict:
    """The JSON object of ``ppaftc feasibility`` (arguments: ``scenario_report``'s)."""
    report = scenario_report(check_run, scenario, *args, **kwargs)
    runs = report["runs"]

    def largest(key):
        vals = [r["min_voltage_limit"][key] for r in runs]
        return None if any(v is None for v in vals) else max(vals)
    worst = max(runs, key=lambda r: r["min_voltage_limit"]["verified"] or math.inf)
    report["feasible"] = report["verdict"] == "verified"
    report["min_voltage_limit"] = {"necessary": largest("necessary"),
                                   "verified": largest("verified"),
                                   "verified_worst_sample": worst["min_voltage_limit"]
                                   ["verified_worst_sample"],
                                   "verified_run": worst["label"]}
    return report
