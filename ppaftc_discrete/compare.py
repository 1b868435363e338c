"""PPAFTC against the baselines on one scenario (the paper's case 2).

Every controller runs at the same sample rate through the same plant, actuator
chain (dead zone, gain and bias faults) and disturbances; only the controller
step differs (``baselines.controller_arithmetic``).  The metrics are those of
``ppaftc simulate`` (``metrics.run_metrics``), worst run first.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .baselines import CONTROLLERS, controller_arithmetic
from .runner import RunResult, run_scenario, scenario_report
from .scenario import Scenario


@dataclass(frozen=True)
class Comparison:
    controller: str
    results: list[RunResult]
    report: dict          # the keys of ``ppaftc simulate --json`` plus "controller"


def compare_controllers(scenario: Scenario, fs_hz: float, case: int | None = None,
                        duration_s: float | None = None,
                        controllers: tuple[str, ...] = CONTROLLERS,
                        progress=None) -> list[Comparison]:
    """Run ``scenario`` once per controller; ``progress(fraction)`` over all of them."""
    out = []
    for i, name in enumerate(controllers):
        sub = None if progress is None else (
            lambda f, i=i: progress((i + f) / len(controllers)))
        results = run_scenario(scenario, fs_hz, duration_s=duration_s, progress=sub,
                               arithmetic=controller_arithmetic(name))
        law = "discrete" if name == "ppaftc" else None
        report = {"controller": name,
                  **scenario_report(scenario, results, fs_hz, law, case, "float")}
        out.append(Comparison(name, results, report))
    return out


def comparison_figure(path: str | Path, fs_hz: float = 1000.0,
                      duration_s: float | None = None) -> Path:
    """Figure 5 of the paper (case 2), as ``ppaftc figures`` draws it."""
    from .scenario import load_case
    rows = compare_controllers(load_case(2), fs_hz, case=2, duration_s=duration_s)
    return plot_comparison(rows, path, f"Fig. 5: PPAFTC and the baselines, case 2 ({fs_hz:g} Hz)")


def format_table(rows: list[Comparison]) -> str:
    def fmt(x, spec):
        width = int(spec.split(".")[0])
        return "-".rjust(width) if x is None else format(x, spec)
    first = rows[0].report
    lines = [f"{first['scenario']}  fs={first['fs_hz']:g} Hz  (worst run of each controller)",
             f"{'controller':<10} {'inside':>6} {'max mu|e|':>10} {'settle s':>9} {'IAE':>9} "
             f"{'steady|e|':>10} {'peak |v|':>10} {'rms v':>8} {'us/step':>8}"]
    for row in rows:
        r = row.report
        lines.append(
            f"{row.controller:<10} {'yes' if r['inside_funnel'] else 'NO':>6} "
            f"{fmt(r['max_funnel_ratio'], '10.4f')} {fmt(r['settling_time_s'], '9.3f')} "
            f"{fmt(r['iae'], '9.4f')} {fmt(r['steady_max_abs_error'], '10.2e')} "
            f"{fmt(r['peak_command'], '10.3g')} {fmt(r['rms_command'], '8.3g')} "
            f"{r['step_us']:8.1f}")
    lines.append("settle s: last time |e| > epsilon; steady |e|: max over t >= 5 s; "
                 "inside: mu|e| < 1 at every sample")
    return "\n".join(lines)


def worst_run(row: Comparison) -> RunResult:
    """The run of ``row`` with the largest mu|e| (a diverged run counts as worst)."""
    def badness(r: RunResult) -> tuple:
        ratio = r.metrics["max_funnel_ratio"]
        return (r.metrics["diverged_at_s"] is not None, ratio if ratio is not None else float("inf"))
    return max(row.results, key=badness)


def plot_comparison(rows: list[Comparison], path: str | Path, title: str) -> Path:
    """Output, error in the funnel (linear and log |e|) and command of each
    controller, each in its worst run when the scenario has several."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .plotting import funnel_bound, save_figure

    fig, axes = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    several = len(rows[0].results) > 1
    shown = [(row, worst_run(row)) for row in rows]
    trace0 = shown[0][1].trace
    axes[0].plot(trace0.t, trace0.yd, "k--", lw=0.8, label="y_d")
    bound = funnel_bound(trace0.mu, 1.0)
    for ax in axes[1:3]:
        ax.plot(trace0.t, bound, "k:", lw=0.9, label="funnel 1/mu")
    axes[1].plot(trace0.t, -bound, "k:", lw=0.9)
    for row, run in shown:
        tr = run.trace
        label = f"{row.controller} ({run.spec.label})" if several else row.controller
        axes[0].plot(tr.t, tr.y, lw=1.0, label=label)
        axes[1].plot(tr.t, tr.error, lw=0.9, label=label)
        axes[2].semilogy(tr.t, np.maximum(np.abs(tr.error), 1e-7), lw=0.8, label=label)
        axes[3].plot(tr.t, tr.v, lw=0.7, label=label)
    axes[0].set_ylabel("y [rad]")
    axes[1].set_ylabel("e [rad]")
    axes[1].set_ylim(-0.6, 0.6)
    axes[2].set_ylabel("|e| [rad]")
    axes[2].set_ylim(1e-6, 2.0)
    axes[3].set_ylabel("v [V]")
    late = trace0.t >= 0.1
    peak = max(float(np.nanmax(np.abs(run.trace.v[run.trace.t >= 0.1])))
               for _, run in shown) if late.any() else 1.0
    axes[3].set_ylim(-1.1 * peak, 1.1 * peak)
    axes[3].text(0.01, 0.95, "axis scaled to t >= 0.1 s; PPAFTC's start-up transient is larger",
                 transform=axes[3].transAxes, fontsize=7, va="top")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    return save_figure(fig, path, title)
