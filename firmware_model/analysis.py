"""Range analysis and error budget behind docs/fixed-point.md.

    python -m ppaftc.firmware.analysis ranges --fs 1000 [--mc 20]
    python -m ppaftc.firmware.analysis budget --fs 1000

``ranges`` instruments the float64 law (the core's own functions) over every
run of the seven cases and a Monte-Carlo sweep of the property-test box, and
prints min/max per signal next to the range of its fixed-point format.
``budget`` prints, per case, max |y_fixed - y_float| and the saturation events
of the fixed-point model.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from ppaftc.discrete.arithmetic import Arithmetic, float_telemetry
from ppaftc.discrete.controller import ControllerConfig, controller_init, controller_update
from ppaftc.discrete.plant import DeadZoneConfig, FaultConfig, PlantConfig
from ppaftc.discrete.reference import ReferenceConfig
from ppaftc.discrete.runner import run_scenario
from ppaftc.discrete.scenario import CASE_NUMBERS, load_case
from ppaftc.discrete.simulate import simulate

from .coefficients import real_range

# signal -> format name of SIGNAL_FORMATS
SIGNAL_FORMAT_OF = {
    "y": "y", "e": "y", "x1_hat": "y", "innovation": "y", "mu": "mu", "mu'/mu (capped)": "mu",
    "tanh width": "mu", "chi": "mu", "D1_hat mu^2": "mu2", "s": "s", "s / width": "targ",
    "d alpha1/d x1": "s", "Delta1": "s", "alpha1": "alpha", "x2_hat": "x2", "z2": "x2",
    "theta1_hat": "theta", "theta2_hat": "theta", "D1_hat": "theta", "Xi_hat": "theta",
    "xi_hat": "xi", "beta": "beta", "abs(xi_hat beta)": "beta", "v": "beta", "z2 beta": "z2beta",
}


def instrumented_float() -> tuple[Arithmetic, dict[str, list[float]]]:
    """The float64 step, recording min/max of each signal of SIGNAL_FORMAT_OF.

    The signals are the law's own named intermediates (``controller_update``)
    and the state before the step: nothing of the law is restated here."""
    ranges: dict[str, list[float]] = {}

    def rec(name: str, x: float) -> None:
        r = ranges.setdefault(name, [math.inf, -math.inf])
        r[0], r[1] = min(r[0], x), max(r[1], x)

    def step(cfg: ControllerConfig, st, y, ref):
        out, nxt = controller_update(cfg, st, y, ref)
        z1 = min(max(out.z1, cfg.barrier_guard - 1.0), 1.0 - cfg.barrier_guard)
        signals = [("y", y), ("e", y - ref[0]), ("x1_hat", st.x1_hat),
                   ("innovation", y - st.x1_hat), ("mu", out.mu), ("mu'/mu (capped)", out.rate),
                   ("tanh width", out.width), ("chi", 1.0 / (1.0 - z1 * z1)),
                   ("D1_hat mu^2", st.D1_hat * out.mu * out.mu), ("s", out.s),
                   ("s / width", out.s / out.width), ("d alpha1/d x1", out.dalpha_dx1),
                   ("alpha1", out.alpha1), ("x2_hat", st.x2_hat), ("z2", out.z2),
                   ("theta1_hat", st.theta1_hat), ("theta2_hat", st.theta2_hat),
                   ("D1_hat", st.D1_hat), ("Xi_hat", st.Xi_hat), ("xi_hat", st.xi_hat),
                   ("beta", out.beta), ("abs(xi_hat beta)", abs(st.xi_hat * out.beta)),
                   ("v", out.v_applied), ("z2 beta", out.z2 * out.beta)]
        if st.k > 0:
            signals.append(("Delta1", out.delta1))
        for name, x in signals:
            rec(name, x)
        return out.v_applied, nxt

    return Arithmetic("float-instrumented", controller_init, step, float_telemetry), ranges


def monte_carlo_plants(n: int, seed: int = 1):
    """(x0, plant) pairs from the box of tests/test_closed_loop_properties.py."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        b_mean = rng.uniform(0.5, 1.0)
        b_amp = rng.uniform(0.0, min(b_mean - 0.5, 1.0 - b_mean))
        bias_amp = rng.uniform(0.0, 1.0)
        plant = PlantConfig(
            dead_zone=DeadZoneConfig(slope=rng.uniform(0.8, 1.5), b_left=rng.uniform(0.0, 0.5),
                                     b_right=-rng.uniform(0.0, 0.5)),
            fault=FaultConfig(gain_offset=b_mean, gain_amplitude=b_amp,
                              bias_offset=rng.uniform(-1.0 + bias_amp, 1.0 - bias_amp),
                              bias_amplitude=bias_amp))
        yield (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1))), plant


def ranges_table(fs: float, mc: int, mc_duration: float) -> str:
    arith, ranges = instrumented_float()
    for case in CASE_NUMBERS:
        run_scenario(load_case(case), fs, arithmetic=arith)
    cases_only = {k: list(v) for k, v in ranges.items()}
    for x0, plant in monte_carlo_plants(mc):
        simulate(ControllerConfig(fs_hz=fs), plant, ReferenceConfig(), x0, mc_duration,
                 arithmetic=arith)
    lines = [f"| signal | format | format range | min (7 cases) | max (7 cases) | "
             f"min (with {mc} MC runs) | max (with MC) | headroom |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, fmt in SIGNAL_FORMAT_OF.items():
        lo, hi = real_range(fmt)
        c_lo, c_hi = cases_only[name]
        a_lo, a_hi = ranges[name]
        peak = max(abs(a_lo), abs(a_hi))
        head = f"{hi / peak:.3g}x" if peak > 0 else "-"
        lines.append(f"| {name} | {fmt} | ±{hi:.4g} | {c_lo:.4g} | {c_hi:.4g} | {a_lo:.4g} | "
                     f"{a_hi:.4g} | {head} |")
    return "\n".join(lines)


def budget_table(fs: float) -> str:
    from .ckernel import recording_fixed
    from .layout import STATE_FIELDS, names
    sat_index = 6 + names(STATE_FIELDS).index("sat_events")
    lines = ["| case | runs | max abs(y_fixed - y_float) | max abs(v_fixed - v_float) | "
             "saturation events |", "| --- | --- | --- | --- | --- |"]
    for case in CASE_NUMBERS:
        scenario = load_case(case)
        recorder, rows = recording_fixed()
        fixed = run_scenario(scenario, fs, arithmetic=recorder)
        flt = run_scenario(scenario, fs)
        dy = max(float(np.abs(a.trace.y - b.trace.y).max()) for a, b in zip(fixed, flt))
        dv = max(float(np.abs(a.trace.v - b.trace.v).max()) for a, b in zip(fixed, flt))
        # the counter is cumulative: sum its value at the last step of each run
        ends = [i - 1 for i, row in enumerate(rows) if row[0] == 0 and i > 0] + [len(rows) - 1]
        sat = sum(rows[i][sat_index] for i in ends)
        lines.append(f"| {case} | {len(scenario.runs)} | {dy:.3g} | {dv:.3g} | {sat} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ppaftc.firmware.analysis", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("ranges")
    r.add_argument("--fs", type=float, default=1000.0)
    r.add_argument("--mc", type=int, default=20)
    r.add_argument("--mc-duration", type=float, default=6.0)
    b = sub.add_parser("budget")
    b.add_argument("--fs", type=float, default=1000.0)
    args = p.parse_args(argv)
    if args.what == "ranges":
        print(ranges_table(args.fs, args.mc, args.mc_duration))
    else:
        print(budget_table(args.fs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
