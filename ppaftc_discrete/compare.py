"""PPAFTC against the baselines on one scenario (the paper's case 2).

Every controller runs at the same sample rate through the same plant, actuator
chain (dead zone, gain and bias faults), disturbances and drive; only the
controller step differs (``baselines.baseline_arithmetic`` or the float PPAFTC).  The metrics are
those of ``ppaftc simulate`` (``metrics.run_metrics``), worst run first.

With a physical drive each baseline's command limit v_max is the voltage limit
(its anti-windup acts at the rail) and its gains are re-tuned for the drive by
the grid search of docs/baselines.md (``baselines.tune.tuned_config``); PPAFTC
learns the drive through ``drive.controller_fields``, as in ``ppaftc simulate``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .arithmetic import FLOAT
from .baselines import CONTROLLERS, baseline_arithmetic
from .baselines.tune import tuned_config
from .drive import DriveConfig
from .errors import ParameterError
from .runner import RunResult, run_scenario, scenario_report
from .scenario import Scenario


@dataclass(frozen=True)
class Comparison:
    controller: str
    results: list[RunResult]
    report: dict          # the keys of ``ppaftc simulate --json`` plus "controller"


def comparison_drive(scenario: Scenario, drive_overrides: dict | None = None) -> DriveConfig:
    """The one drive every run of the comparison has (the scenario's [drive] with the
    overrides); the baselines are tuned for it, so the runs must share it."""
    drives = {spec.with_drive(drive_overrides).drive for spec in scenario.runs}
    if len(drives) != 1:
        raise ParameterError(f"compare tunes the baselines for one drive, but the runs of "
                             f"{scenario.source} have different [drive] tables")
    return drives.pop()


# progress: re-tuning one baseline costs about as much as this many comparison runs
TUNING_WEIGHT = 30.0


def compare_controllers(scenario: Scenario, fs_hz: float, case: int | None = None,
                        duration_s: float | None = None,
                        controllers: tuple[str, ...] = CONTROLLERS,
                        progress=None, drive_overrides: dict | None = None,
                        tune=None) -> list[Comparison]:
    """Run ``scenario`` once per controller, every run through the same drive (the
    scenario's, with ``drive_overrides``); ``progress(fraction)`` over all of it.

    ``tune(name, fs_hz, drive, progress) -> (config, ranked grid)`` gives each
    baseline's config (default ``baselines.tune.tuned_config``: the tuned defaults
    under the ideal drive, re-tuned by the grid search for any other); a re-tuned
    baseline's report says so under "tuning"."""
    tune = tune or tuned_config
    drive = comparison_drive(scenario, drive_overrides)
    retuned = [name != "ppaftc" and not drive.is_ideal for name in controllers]
    total = sum(1.0 + TUNING_WEIGHT * r for r in retuned)
    done = 0.0
    out = []
    for name, retune in zip(controllers, retuned):
        arithmetic, tuning = FLOAT, None
        if name != "ppaftc":
            cfg, ranked = tune(name, fs_hz, drive, _part(progress, done, TUNING_WEIGHT, total))
            arithmetic = baseline_arithmetic(name, cfg)
            if ranked:
                tuning = {"params": ranked[0]["params"], "cost": ranked[0]["cost"],
                          "grid_points": len(ranked), "v_max": cfg.v_max}
        done += TUNING_WEIGHT * retune
        results = run_scenario(scenario, fs_hz, duration_s=duration_s,
                               progress=_part(progress, done, 1.0, total),
                               arithmetic=arithmetic, drive_overrides=drive_overrides)
        done += 1.0
        law = "discrete" if name == "ppaftc" else None
        report = {"controller": name,
                  **scenario_report(scenario, results, fs_hz, law, case, "float")}
        if tuning is not None:
            report["tuning"] = tuning
        out.append(Comparison(name, results, report))
    return out


def _part(progress, start: float, span: float, total: float):
    """The progress callback of one part of the work, [start, start + span) of total."""
    if progress is None:
        return None
    return lambda f: progress((start + span * f) / total)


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
                 "inside: mu|e| < 1 at every sample (the prescribed funnel)")
    drive = first["runs"][0]["drive"]
    if any(value not in (None, 0) for value in drive.values()):
        set_fields = ", ".join(f"{k} = {v}" for k, v in drive.items() if v not in (None, 0))
        lines.append(f"drive: {set_fields}; baselines re-tuned for it: " + "; ".join(
            f"{row.controller} {row.report['tuning']['params']}" for row in rows
            if "tuning" in row.report))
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
    from .plotting import save_figure
    return save_figure(build_comparison_figure(rows), path, title)


def build_comparison_figure(rows: list[Comparison]):
    """The figure of ``plot_comparison``, not yet saved."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .plotting import funnel_bound, scale_command_axis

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
        line, = axes[1].plot(tr.t, tr.error, lw=0.9, label=label)
        if not np.array_equal(tr.enforced_mu, tr.mu):     # a voltage limit widened it
            wide = funnel_bound(tr.enforced_mu, 1.0)
            axes[1].plot(tr.t, wide, ":", color=line.get_color(), lw=0.8,
                         label=f"{label}: effective funnel")
            axes[1].plot(tr.t, -wide, ":", color=line.get_color(), lw=0.8)
        axes[2].semilogy(tr.t, np.maximum(np.abs(tr.error), 1e-7), lw=0.8, label=label)
        axes[3].plot(tr.t, tr.v, lw=0.7, label=label)
    axes[0].set_ylabel("y [rad]")
    axes[1].set_ylabel("e [rad]")
    axes[1].set_ylim(-0.6, 0.6)
    axes[2].set_ylabel("|e| [rad]")
    axes[2].set_ylim(1e-6, 2.0)
    axes[3].set_ylabel("v [V]")
    scale_command_axis(axes[3], [run.trace for _, run in shown])
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    return fig
