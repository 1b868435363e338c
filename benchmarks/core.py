"""The measurements of ``python -m benchmarks``, each a function that returns rows.

A row is (figure, value, unit); ``value`` is None when the figure is not
available here (for example the fixed-point model before it is installed).
Every timing is wall-clock on this machine, in this process, one after another,
so ratios between rows of one run compare like with like.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp

from ppaftc.discrete.arithmetic import get_arithmetic
from ppaftc.discrete.baselines import BASELINES, baseline_arithmetic
from ppaftc.discrete.controller import ControllerConfig, controller_init, controller_step
from ppaftc.discrete.errors import ParameterError
from ppaftc.discrete.plant import plant_derivative
from ppaftc.discrete.reference import ReferenceConfig, reference
from ppaftc.discrete.scenario import load_case
from ppaftc.discrete.simulate import simulate
from ppaftc.discrete.sweep import draw_scenarios, run_vectorized

Row = tuple[str, "float | None", str]


def controller_step_rows(fs_hz: float, duration_s: float) -> list[Row]:
    """Mean wall time of one controller step inside the case-1 closed loop."""
    spec = load_case(1).runs[0]
    ctrl = spec.controller(fs_hz)
    rows: list[Row] = []
    tr = simulate(ctrl, spec.plant, spec.reference, spec.x0, duration_s)
    rows.append(("PPAFTC float controller step", tr.step_us, "us"))
    try:
        fixed = get_arithmetic("fixed")
    except ParameterError:
        rows.append(("PPAFTC fixed-point controller step (the C kernel)", None, "us"))
    else:
        tr = simulate(ctrl, spec.plant, spec.reference, spec.x0, duration_s, arithmetic=fixed)
        rows.append(("PPAFTC fixed-point controller step (the C kernel)", tr.step_us, "us"))
    for name in BASELINES:
        tr = simulate(ctrl, spec.plant, spec.reference, spec.x0, duration_s,
                      arithmetic=baseline_arithmetic(name))
        what = " (one OSQP solve)" if name == "mpc" else ""
        rows.append((f"{name} baseline step{what}", tr.step_us, "us"))
    return rows


def solve_ivp_loop(ctrl: ControllerConfig, plant, x0, duration_s: float) -> np.ndarray:
    """The closed loop as a user would write it with scipy: at each sample the
    controller computes v, then ``solve_ivp`` (RK45, default tolerances)
    integrates the plant over that one period with v held.  Returns y per sample."""
    h = ctrl.period_s
    n = int(round(duration_s * ctrl.fs_hz)) + 1
    rng = np.random.default_rng(plant.disturbance.seed)
    std = plant.disturbance.noise_std
    noise = rng.normal(0.0, std, n) if std > 0 else np.zeros(n)
    st = controller_init(ctrl)
    x = np.array(x0, dtype=float)
    ys = np.empty(n)
    for k in range(n):
        t = k * h
        ys[k] = x[0]
        v, st = controller_step(ctrl, st, float(x[0]), reference(ReferenceConfig(), t))
        if k < n - 1:
            sol = solve_ivp(lambda tt, xx, v=v, d=noise[k]: plant_derivative(
                plant, tt, xx[0], xx[1], v, d), (t, t + h), x)
            x = sol.y[:, -1]
    return ys


def _timed(work) -> tuple[float, float]:
    """(wall s, CPU s of this process) of ``work()``; CPU time is what the other
    users of a shared machine do not take away."""
    w0, c0 = time.perf_counter(), time.process_time()
    work()
    return time.perf_counter() - w0, time.process_time() - c0


def sweep_rows(fs_hz: float, n_vectorized: int, vec_duration_s: float, n_ivp: int,
               ivp_duration_s: float) -> list[Row]:
    """Vectorised sweep throughput against the scalar loop and against solve_ivp,
    on the same random scenarios (seed 1), in wall and in CPU time."""
    ctrl = ControllerConfig(fs_hz=fs_hz)
    scenarios = draw_scenarios(n_vectorized, seed=1)
    few = scenarios[:n_ivp]
    vec = _timed(lambda: run_vectorized(scenarios, ctrl, vec_duration_s))
    try:            # the fixed arithmetic is the compiled kernel: needs a C compiler
        fixed_arith = get_arithmetic("fixed")
        fixed_arith.batch_init(ctrl, 1)   # compile (or load) before the clock starts
        fixed = _timed(lambda: run_vectorized(scenarios, ctrl, vec_duration_s,
                                              arithmetic=fixed_arith))
    except ParameterError:
        fixed = None
    scalar = _timed(lambda: [simulate(ctrl, s.plant, ReferenceConfig(), s.x0, ivp_duration_s)
                             for s in few])
    ivp = _timed(lambda: [solve_ivp_loop(ctrl, s.plant, s.x0, ivp_duration_s) for s in few])
    vec_steps = n_vectorized * (int(round(vec_duration_s * fs_hz)) + 1)
    few_steps = n_ivp * (int(round(ivp_duration_s * fs_hz)) + 1)
    per_scenario = 20.0 * fs_hz + 1          # samples of a 20 s scenario
    rows: list[Row] = []
    for j, clock in enumerate(("wall", "CPU")):
        vec_step, scalar_step, ivp_step = vec[j] / vec_steps, scalar[j] / few_steps, ivp[j] / few_steps
        rows += [
            (f"vectorised sweep, {n_vectorized} scenarios x {vec_duration_s:g} s ({clock})",
             1.0 / vec_step, "scenario-steps/s"),
            (f"  = per 20 s scenario ({clock})", vec_step * per_scenario, "s"),
            (f"scalar simulate(), {n_ivp} scenarios one at a time x {ivp_duration_s:g} s ({clock})",
             1.0 / scalar_step, "scenario-steps/s"),
            (f"solve_ivp per period, RK45 default tol, same {n_ivp} scenarios ({clock})",
             1.0 / ivp_step, "scenario-steps/s"),
            (f"  = per 20 s scenario ({clock})", ivp_step * per_scenario, "s"),
            (f"speed-up of the vectorised sweep over solve_ivp, per scenario ({clock})",
             ivp_step / vec_step, "x"),
            (f"speed-up of the vectorised sweep over scalar simulate(), per scenario ({clock})",
             scalar_step / vec_step, "x"),
            (f"vectorised sweep --arith fixed / float, same scenarios ({clock})",
             None if fixed is None else fixed[j] / vec[j], "ratio"),
        ]
    return rows


def optional_rows(quick: bool = False) -> list[Row]:
    """Rows of ``benchmarks.firmware`` and ``benchmarks.hil``: each exposes
    ``collect(quick) -> list[tuple[str, float | None, str]]``."""
    from . import firmware, hil
    return [*firmware.collect(quick), *hil.collect(quick)]


def machine() -> str:
    import os
    import platform
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
            f"numpy {np.__version__}")


def run_all(quick: bool = False, fs_hz: float = 1000.0, progress=None) -> list[Row]:
    """Every figure, measured one after another in this process."""
    plan = [
        lambda: controller_step_rows(fs_hz, 1.0 if quick else 5.0),
        lambda: sweep_rows(fs_hz, 100 if quick else 2000, 0.5 if quick else 1.0,
                           1 if quick else 3, 0.2 if quick else 1.0),
        lambda: optional_rows(quick),
    ]
    rows: list[Row] = []
    for i, part in enumerate(plan):
        rows.extend(part())
        if progress is not None:
            progress((i + 1) / len(plan))
    return rows


def format_rows(rows: list[Row]) -> str:
    width = max(len(r[0]) for r in rows)
    lines = [f"{'figure':<{width}}  {'value':>12}  unit", "-" * (width + 22)]
    for name, value, unit in rows:
        shown = "not available" if value is None else f"{value:12.4g}"
        lines.append(f"{name:<{width}}  {shown:>12}  {unit}")
    return "\n".join(lines)
