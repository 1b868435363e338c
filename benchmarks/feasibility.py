"""How far ``ppaftc feasibility``'s verdicts can be trusted, against the scalar loop.

    python -m benchmarks.feasibility [--n 300] [--seed 0] [--first 0] [--duration 2] [--interior 2]
                                     [--no-case1] [--design]

Over N random (plant, reference, drive) triples (each from ``default_rng([seed, i])``:
k/J and D/J log-uniform over two decades, dead zones, gain and bias faults with late
onsets, sines of 0.3-20 rad/s, sums of sines, S-curve moves, far starts (30 %), 12-100 V,
0-65,536 counts, delay 0-1), each checked as ``check_run`` does at 1 kHz over
``--duration`` s, prints:

- false verified: called ``verified`` but ``simulate`` (the scalar loop) of some
  sampled fault of its envelope leaves the prescribed funnel;
- false impossible: called ``impossible`` but the closed loop keeps the funnel with the
  plant of the envelope the verdict names (the run as written or a vertex); and, apart,
  how many of those impossible for a vertex the run as written keeps;
- wherever the LP test ran (impossible by it or unknown): whether ``simulate`` with the
  plant it names reaches a max mu|e| below the LP's certified bound, which no controller
  may (the LP would not be a relaxation);
- the share called ``unknown``, and the time per check (mean, max); per triple, where
  the LP test ran, the best max mu|e| any input reaches for its worst plant (above 1:
  impossible; below: the drive could, this controller did not verify);
- case 1 at 24 V (3 s): the verified voltage ``feasibility`` finds (3 search
  simulations) over the lowest voltage at which a bisection of 8 simulations
  keeps every sampled fault;
- with ``--design``: case 1's first run at 24 V, 4096 counts, 10 s: the Ts ``design``
  returns over the smallest Ts a finer bisection of verifications finds, and whether
  ``simulate`` keeps the designed funnel.

A benchmark prints; it asserts nothing (the tests check correctness).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from ppaftc.discrete.design import design_run
from ppaftc.discrete.drive import DriveConfig
from ppaftc.discrete.feasibility import LP_TOLERANCE, check_run, envelope_samples, verify
from ppaftc.discrete.funnel import FunnelConfig
from ppaftc.discrete.plant import (DeadZoneConfig, DisturbanceConfig, FaultConfig, MotorConfig,
                                   PlantConfig)
from ppaftc.discrete.reference import MoveReference, ReferenceConfig, SinesReference
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import RunSpec, Scenario, load_case

FS = 1000.0


def draw_triple(seed: int, index: int) -> RunSpec:
    rng = np.random.default_rng([seed, index])
    u = lambda lo, hi: float(rng.uniform(lo, hi))
    logu = lambda lo, hi: float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    j = u(0.5, 2.0)
    motor = MotorConfig(torque_constant=logu(0.1, 10.0) * j, inertia=j,
                        viscous_friction=logu(0.2, 20.0) * j, coulomb_friction=u(0.0, 1.0) * j)
    b = u(0.0, 1.0)
    dz = DeadZoneConfig(slope=u(0.8, 1.5), b_left=b, b_right=-b * u(0.5, 1.5))
    g = u(0.4, 1.0)
    fault = FaultConfig(onset_s=float(rng.choice([0.0, u(0.2, 1.5)])), gain_offset=g,
                        gain_amplitude=u(0.0, 0.5) * g, gain_omega=u(0.1, 3.0),
                        bias_offset=u(-0.5, 0.5), bias_amplitude=u(0.0, 0.5),
                        bias_steps=((u(0.5, 1.5), u(-1.0, 1.0)),) if rng.uniform() < 0.3 else ())
    dist = DisturbanceConfig(pulse_amplitude=u(0.0, 1.0) if rng.uniform() < 0.3 else 0.0,
                             cos_amplitude=u(0.0, 0.05))
    kind = int(rng.integers(0, 3))
    if kind == 0:
        ref = ReferenceConfig(amplitude=u(0.1, 1.0), omega_rad_s=logu(0.3, 20.0))
    elif kind == 1:
        ref = SinesReference((ReferenceConfig(u(0.1, 0.8), u(0.5, 2.0)),
                              ReferenceConfig(u(0.05, 0.3), logu(2.0, 15.0))))
    else:
        ref = MoveReference(target=u(-1.5, 1.5), max_velocity=u(0.5, 3.0),
                            max_acceleration=u(1.0, 10.0), max_jerk=u(10.0, 100.0))
    drive = DriveConfig(voltage_limit=u(12.0, 100.0),
                        encoder_cpr=int(rng.choice([0, 1024, 4096, 65536])),
                        delay_samples=int(rng.integers(0, 2)))
    far = rng.uniform() < 0.3           # a far start, else near the reference's start
    x0 = (u(-1.5, 1.5), u(-2.0, 2.0)) if far else (u(-0.2, 0.2), u(-0.5, 0.5))
    return RunSpec(f"triple {seed}/{index}", x0,
                   PlantConfig(motor, dz, fault, dist),
                   FunnelConfig(settling_time_s=u(0.5, 2.0), epsilon=u(0.03, 0.1)), ref, {},
                   drive=drive)


def scalar_metrics(spec: RunSpec, plants: list[PlantConfig], duration: float) -> list[dict]:
    runs = tuple(dataclasses.replace(spec, plant=p, label=str(i)) for i, p in enumerate(plants))
    return [r.metrics for r in run_scenario(Scenario("b", "", duration, runs, "b"), FS)]


def kept_by_scalar_loop(spec: RunSpec, plants: list[PlantConfig], duration: float) -> list[bool]:
    return [m["inside_funnel"] for m in scalar_metrics(spec, plants, duration)]


def below_lp_bound(spec: RunSpec, lp: dict, duration: float) -> bool:
    """The scalar loop with the plant the LP names reaches a max mu|e| below the LP's
    certified bound for it (beyond LP_TOLERANCE): the LP would not be a relaxation."""
    m = scalar_metrics(spec, [dict(envelope_samples(spec, 0))[lp["sample"]]], duration)[0]
    if m["diverged_at_s"] is not None or m["max_funnel_ratio"] is None:
        return False
    return m["max_funnel_ratio"] < lp["lower_bound"] / (1.0 + LP_TOLERANCE)


def triples(n: int, seed: int, duration: float, interior: int, first: int = 0) -> dict:
    counts = {"verified": 0, "impossible": 0, "unknown": 0}
    false_verified, false_impossible, written_kept, times = [], [], [], []
    lp_checked, lp_unsound = 0, []
    for i in range(first, first + n):
        spec = draw_triple(seed, i)
        c0 = time.perf_counter()
        row = check_run(spec, FS, duration, interior=interior, search_sims=0, seed=seed)
        times.append(time.perf_counter() - c0)
        counts[row["verdict"]] += 1
        if row["verdict"] == "verified":
            plants = [p for _, p in envelope_samples(spec, interior, seed)]
            if not all(kept_by_scalar_loop(spec, plants, duration)):
                false_verified.append(i)
        elif row["verdict"] == "impossible":
            named = dict(envelope_samples(spec, 0))[row["necessary"]["sample"]]
            kept = kept_by_scalar_loop(spec, [named, spec.plant], duration)
            if kept[0]:
                false_impossible.append(i)
            if kept[1]:
                written_kept.append(i)
        lp = row["lp"]            # the LP's best max mu|e| for its worst plant, when it ran
        if lp is not None and lp["lower_bound"] is not None:
            lp_checked += 1
            if below_lp_bound(spec, lp, duration):
                lp_unsound.append(i)
        lp_text = "" if lp is None or lp["ratio"] is None else f"  LP best {lp['ratio']:.3f}"
        print(f"  {i:4d} {row['verdict']:<10} {times[-1]:6.2f} s{lp_text}", flush=True)
    return {"counts": counts, "false_verified": false_verified,
            "false_impossible": false_impossible, "written_kept": written_kept,
            "lp_checked": lp_checked, "lp_unsound": lp_unsound, "times": times}


def case1_ratio(duration: float, interior: int) -> dict:
    """Case 1's worst run at 24 V: feasibility's verified voltage over the lowest one a
    finer bisection of simulations keeps."""
    spec = load_case(1).runs[1].with_drive({"voltage_limit": 24.0})
    row = check_run(spec, FS, duration, interior=interior, search_sims=3)
    found = row["min_voltage_limit"]["verified"]
    need = row["min_voltage_limit"]["necessary"]
    if found is None:
        return {"necessary": need, "verified": None, "lowest_kept": None}
    lo, hi = need, found
    for _ in range(8):
        mid = 0.5 * (lo + hi)
        ok = verify(spec.with_drive({"voltage_limit": mid}), FS, duration,
                    interior=interior)["kept"]
        lo, hi = (lo, mid) if ok else (mid, hi)
    return {"necessary": need, "verified": found, "lowest_kept": hi}


def case1_design(duration: float, interior: int, sims: int = 6) -> dict:
    """Case 1's first run at 24 V with 4096 counts: design's Ts over the smallest Ts a
    finer bisection (in log Ts) of ``sims`` verifications finds, and whether ``simulate``
    of the designed run keeps the prescribed funnel."""
    spec = load_case(1).runs[0].with_drive({"voltage_limit": 24.0, "encoder_cpr": 4096})
    row = design_run(spec, FS, duration, interior=interior)
    if row["verdict"] != "verified":
        return {"design": row["traded"], "ts": None, "lowest_ts": None, "kept": None}
    designed = FunnelConfig(**row["funnel"])
    lo, hi = row["necessary"]["settling_time_s"], designed.settling_time_s
    for _ in range(sims):
        mid = math.sqrt(lo * hi)
        ok = verify(spec, FS, duration, fcfg=dataclasses.replace(designed, settling_time_s=mid),
                    interior=interior)["kept"]
        lo, hi = (lo, mid) if ok else (mid, hi)
    kept = kept_by_scalar_loop(dataclasses.replace(spec, funnel=designed), [spec.plant],
                               duration)[0]
    return {"design": row["traded"], "ts": designed.settling_time_s, "lowest_ts": hi,
            "kept": kept}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.feasibility")
    p.add_argument("--n", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--first", type=int, default=0,
                   help="index of the first triple (triple i is the same whatever N)")
    p.add_argument("--duration", type=float, default=2.0)
    p.add_argument("--interior", type=int, default=2)
    p.add_argument("--no-case1", action="store_true", help="skip the case 1 voltage ratio")
    p.add_argument("--design", action="store_true",
                   help="also case 1 run 1 at 24 V, 4096 counts, 10 s: design's Ts against a "
                        "finer bisection")
    args = p.parse_args(argv)
    res = triples(args.n, args.seed, args.duration, args.interior, args.first)
    t = np.array(res["times"])
    c = res["counts"]
    print(f"\n{args.n} triples from {args.first}, seed {args.seed}, {args.duration:g} s at {FS:g} Hz, "
          f"{args.interior} interior points")
    print(f"verified {c['verified']}, impossible {c['impossible']}, unknown {c['unknown']} "
          f"({100.0 * c['unknown'] / max(args.n, 1):.1f} %)")
    print(f"false verified: {len(res['false_verified'])} {res['false_verified']}")
    print(f"false impossible: {len(res['false_impossible'])} {res['false_impossible']}")
    print(f"impossible for a vertex, but the run as written kept: {len(res['written_kept'])} "
          f"{res['written_kept']}")
    print(f"LP bound above simulate's max mu|e| for the plant it names: "
          f"{len(res['lp_unsound'])} of {res['lp_checked']} {res['lp_unsound']}")
    print(f"time per check: mean {t.mean():.2f} s, max {t.max():.2f} s")
    if not args.no_case1:
        r = case1_ratio(3.0, args.interior)
        ratio = (r["verified"] / r["lowest_kept"]) if r["verified"] and r["lowest_kept"] else None
        print(f"case 1 run 2 at 24 V (3 s): necessary {r['necessary']:.1f} V, verified "
              f"{r['verified']} V, lowest kept {r['lowest_kept']} V, ratio "
              f"{'-' if ratio is None else format(ratio, '.3f')}")
    if args.design:
        r = case1_design(10.0, args.interior)
        ratio = r["ts"] / r["lowest_ts"] if r["ts"] and r["lowest_ts"] else None
        print(f"case 1 run 1 design at 24 V, 4096 counts (10 s): {r['design']}; lowest verified "
              f"Ts of a finer bisection {r['lowest_ts']}; ratio "
              f"{'-' if ratio is None else format(ratio, '.3f')}; simulate keeps it: {r['kept']}")


if __name__ == "__main__":
    main()
