"""The goals of ``ppaftc identify`` on emulator-like records.

    python -m benchmarks.identify [--n 100] [--seed 0] [--duration 20]
                                  [--experiment pd|voltage|hil] [--angle-range RAD]

Each trial draws a motor (``random_plant``: k/J 0.3-30 (rad/s^2)/V and D/J 0.2-20 1/s,
log-uniform; f_c/J 2-15 % of the limit's acceleration, at most 20 rad/s^2, the
stiffest friction the plant's RK4 integrates at 1 kHz; break points up to 30 % of
the limit on each side, asymmetric; a bias up to 1 % of the limit), records an
excitation experiment (``--experiment pd``: ``excitation.excitation_for``, a weak PD
loop around a multisine, sized from the known motor; ``voltage``: the probe of
``ppaftc hil identify`` with its defaults for the whole record; ``hil``: what ``hil
identify`` does, that probe for 8 s, then the PD loop sized from its fit) in process behind 24 V, a 4096-count encoder and a one-sample delay, with
1 mrad of sensor noise, 20 s at 1 kHz, and fits it.  Printed: the fraction within
tolerance (k/J, D/J within 2 %; f_c/J and the break points within 10 % or 0.05 V
(f_c/J: 0.05 V times k/J); the bias within 0.05 V), the fraction of 95 % intervals
that cover the truth, per parameter and for all six at once, and the time per
identify (wall clock and this process's CPU time; the machine may be shared).

A benchmark prints; it asserts nothing (tests/test_identify.py checks correctness).
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from ppaftc.discrete.drive import DriveConfig
from ppaftc.discrete.excitation import (RangeGuard, VoltageExcitation, excitation_for,
                                        simulated_record)
from ppaftc.discrete.identify import (PHYSICAL, IdentificationError, _simulate_sensitivity,
                                      healthy_fault, identified_plant, identify,
                                      simulate_angle, true_parameters)
from ppaftc.discrete.plant import DeadZoneConfig, MotorConfig, PlantConfig

DRIVE = DriveConfig(voltage_limit=24.0, encoder_cpr=4096, delay_samples=1)
SENSOR_NOISE_RAD = 1e-3
RELATIVE = {"input_gain": 0.02, "damping": 0.02, "coulomb": 0.10, "b_left": 0.10,
            "b_right": 0.10, "bias": 0.0}
ABSOLUTE_VOLTS = 0.05
MAX_COULOMB = 20.0       # rad/s^2: c f_s h <= 1.4 with h = 0.1 ms


def random_plant(rng: np.random.Generator, voltage_limit: float) -> PlantConfig:
    a = 10 ** rng.uniform(math.log10(0.3), math.log10(30.0))
    d = 10 ** rng.uniform(math.log10(0.2), math.log10(20.0))
    c = min(rng.uniform(0.02, 0.15) * a * voltage_limit, MAX_COULOMB)
    return PlantConfig(
        motor=MotorConfig(torque_constant=a, inertia=1.0, viscous_friction=d,
                          coulomb_friction=c),
        dead_zone=DeadZoneConfig(slope=1.0, b_left=rng.uniform(0.0, 0.3) * voltage_limit,
                                 b_right=-rng.uniform(0.0, 0.3) * voltage_limit),
        fault=healthy_fault(rng.uniform(-0.01, 0.01) * voltage_limit))


def within(name: str, estimate: float, truth: dict) -> bool:
    """The benchmark's tolerance (the issue's goals) on one parameter."""
    slack = ABSOLUTE_VOLTS * (truth["input_gain"] if name == "coulomb" else 1.0)
    if name in ("input_gain", "damping"):
        slack = 0.0
    return abs(estimate - truth[name]) <= max(RELATIVE[name] * abs(truth[name]), slack)


PROBE_S = 8.0            # hil identify's default probe


def voltage_experiment(seed: int, duration_s: float, angle_range: float) -> RangeGuard:
    """``hil identify``'s probe with its defaults, which know nothing of the plant (half
    the limit, PRBS up to 5 Hz), inside its range guard."""
    return RangeGuard(VoltageExcitation(0.5 * DRIVE.voltage_limit, duration_s, angle_range,
                                        "prbs", 5.0, seed=seed + 1), angle_range)


def record_for(experiment: str, plant: PlantConfig, seed: int, duration_s: float,
               angle_range: float):
    """pd: the PD loop sized from the known plant; voltage: the probe alone for the whole
    record; hil: what ``hil identify`` does, the probe (PROBE_S), then the PD loop
    sized from the probe's fit (``duration_s``)."""
    def record(exp, seconds, offset=0):
        return simulated_record(plant, DRIVE, exp, seconds, 1000.0, SENSOR_NOISE_RAD,
                                seed=seed + offset)
    if experiment == "pd":
        return record(excitation_for(plant, DRIVE, seed=seed), duration_s)
    if experiment == "voltage":
        return record(voltage_experiment(seed, duration_s, angle_range), duration_s)
    probe = identify(record(voltage_experiment(seed, PROBE_S, angle_range), PROBE_S), DRIVE)
    designed = excitation_for(identified_plant(probe), DRIVE, angle_rad=angle_range,
                              seed=seed + 1)
    return record(RangeGuard(designed, angle_range), duration_s, 1000)


def trial(seed: int, duration_s: float, experiment: str = "pd", angle_range: float = 1.0) -> dict:
    rng = np.random.default_rng(seed)
    plant = random_plant(rng, DRIVE.voltage_limit)
    truth = true_parameters(plant)
    wall, cpu = time.perf_counter(), time.process_time()
    try:           # a probe or a record refused counts as a miss everywhere
        record = record_for(experiment, plant, seed, duration_s, angle_range)
        wall, cpu = time.perf_counter(), time.process_time()       # the last fit only
        fit = identify(record, DRIVE)
    except IdentificationError as exc:
        return {"seed": seed, "wall_s": time.perf_counter() - wall,
                "cpu_s": time.process_time() - cpu, "nrmse": float("nan"), "refused": str(exc),
                "within": dict.fromkeys(PHYSICAL, False), "covered": dict.fromkeys(PHYSICAL, False)}
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {"seed": seed, "wall_s": wall, "cpu_s": cpu, "nrmse": fit.nrmse,
            "within": {n: within(n, fit.value(n), truth) for n in PHYSICAL},
            "covered": {n: fit.estimates[n].low <= truth[n] <= fit.estimates[n].high
                        for n in PHYSICAL}}


def compile_fit() -> None:
    """Run the fit's compiled loops once (numba compiles, or loads its cache, on first use)."""
    u = np.zeros(10)
    _simulate_sensitivity(np.ones(8), u, 1e-3, 10, 700.0, np.empty(10), np.empty((10, 8)))
    simulate_angle(np.ones(8), u, 1000.0, 700.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.identify",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=100, help="random motors (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--duration", type=float, default=20.0, help="record length, s")
    parser.add_argument("--experiment", choices=("pd", "voltage", "hil"), default="pd",
                        help="pd: the PD loop sized from the known motor (default); voltage: "
                             "hil identify's probe for the whole record; hil: its probe, "
                             "then the PD loop sized from the probe's fit")
    parser.add_argument("--angle-range", type=float, default=1.0,
                        help="the guard's angle range of voltage and hil, rad (default 1)")
    args = parser.parse_args(argv)
    compile_fit()       # once, outside the timings
    rows = []
    for i in range(args.n):
        rows.append(trial(args.seed + i, args.duration, args.experiment, args.angle_range))
        print(f"  motor {i + 1}/{args.n}: NRMSE {rows[-1]['nrmse']:.4f}, "
              f"{rows[-1]['wall_s']:.2f} s", file=sys.stderr)
    n = len(rows)
    print(f"## identify: {n} random motors, {args.experiment} experiment"
          f"{f' (range {args.angle_range:g} rad)' if args.experiment != 'pd' else ''}, "
          f"{args.duration:g} s at 1 kHz behind 24 V, 4096 counts, 1-sample delay, "
          f"{SENSOR_NOISE_RAD * 1e3:g} mrad noise\n")
    print("| parameter | within tolerance | 95 % interval covers |")
    print("| --- | --- | --- |")
    for name in PHYSICAL:
        w = sum(r["within"][name] for r in rows)
        c = sum(r["covered"][name] for r in rows)
        print(f"| {name} | {w}/{n} | {c}/{n} |")
    all_w = sum(all(r["within"].values()) for r in rows)
    all_c = sum(all(r["covered"].values()) for r in rows)
    print(f"| all six | {all_w}/{n} | {all_c}/{n} |")
    wall = np.array([r["wall_s"] for r in rows])
    cpu = np.array([r["cpu_s"] for r in rows])
    print(f"\ntime per identify: wall median {np.median(wall):.2f} s, max {wall.max():.2f} s; "
          f"CPU median {np.median(cpu):.2f} s, max {cpu.max():.2f} s; "
          f"NRMSE median {np.median([r['nrmse'] for r in rows]):.4f}")
    misses = [r["seed"] for r in rows if not all(r["within"].values())]
    if misses:
        print(f"seeds outside a tolerance: {misses}")
    refused = [r["seed"] for r in rows if "refused" in r]
    if refused:
        print(f"seeds whose record was refused: {refused}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
