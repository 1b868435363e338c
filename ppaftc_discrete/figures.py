"""Reproduce the paper's Figures 3-10 from the bundled case files.

Each figure is one function of the results of one case; ``make_figures`` runs
the cases (with a progress bar) and writes ``figN_*.png`` into a directory.
Error panels are drawn on a log scale, |e| against the funnel bound 1/mu, so
that the start-up transient and the steady-state error of 1e-4 both show.
"""
from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .plotting import funnel_bound, save_figure  # noqa: E402
from .runner import RunResult, run_scenario  # noqa: E402
from .scenario import load_case  # noqa: E402


def _log_error_panel(ax, results: list[RunResult], title: str) -> None:
    for r in results:
        line, = ax.semilogy(r.trace.t, np.maximum(np.abs(r.trace.error), 1e-7), lw=0.9,
                            label=r.spec.label)
        ax.semilogy(r.trace.t, funnel_bound(r.trace.mu, 10.0), ls="--", lw=0.8,
                    color=line.get_color(), alpha=0.7)
    ax.axhline(results[0].spec.funnel.epsilon, color="k", lw=0.6, ls=":")
    ax.set_ylim(1e-6, 2.0)
    ax.set_ylabel("|e| [rad]  (dashed: 1/mu)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper right")


def _output_panel(ax, results: list[RunResult], t_max: float | None = None) -> None:
    for r in results:
        ax.plot(r.trace.t, r.trace.y, lw=0.9, label=r.spec.label)
    ax.plot(results[0].trace.t, results[0].trace.yd, "k--", lw=0.8, label="y_d = sin t")
    ax.set_ylabel("y [rad]")
    if t_max:
        ax.set_xlim(0, t_max)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")


def _save(fig, out: Path, name: str) -> Path:
    return save_figure(fig, out / name)


def fig3_observer(results, out, fs):
    r = results[0]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6))
    for col, t_max in ((0, None), (1, 0.5)):
        axes[0, col].plot(r.trace.t, r.trace.y, label="x1")
        axes[0, col].plot(r.trace.t, r.trace.x1_hat, "--", label="x1_hat")
        axes[1, col].plot(r.trace.t, r.trace.x2, label="x2")
        axes[1, col].plot(r.trace.t, r.trace.x2_hat, "--", label="x2_hat")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            if t_max:
                ax.set_xlim(0, t_max)
    axes[0, 1].set_title("first 0.5 s", fontsize=9)
    axes[1, 0].set_xlabel("t [s]")
    axes[1, 1].set_xlabel("t [s]")
    fig.suptitle(f"Fig. 3: states and observer estimates (case 1, {fs:g} Hz)", fontsize=10)
    return _save(fig, out, "fig3_observer.png")


def _two_panel(results, out, name, title, fs):
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    _output_panel(axes[0], results)
    _log_error_panel(axes[1], results, "tracking error against the funnel bound")
    axes[1].set_xlabel("t [s]")
    fig.suptitle(f"{title} ({fs:g} Hz)", fontsize=10)
    return _save(fig, out, name)


def _error_only(results, out, name, title, fs):
    fig, ax = plt.subplots(1, 1, figsize=(9, 4.5))
    _log_error_panel(ax, results, f"{title} ({fs:g} Hz)")
    ax.set_xlabel("t [s]")
    return _save(fig, out, name)


# figure number -> (case, drawing function); Figure 5 (case 2) needs the baselines.
FIGURES = {
    3: (1, fig3_observer),
    4: (1, lambda r, o, fs: _two_panel(r, o, "fig4_initial_conditions.png",
                                       "Fig. 4: two initial conditions", fs)),
    6: (3, lambda r, o, fs: _two_panel(r, o, "fig6_disturbance.png",
                                       "Fig. 6: without and with the composite disturbance", fs)),
    7: (4, lambda r, o, fs: _error_only(r, o, "fig7_dead_zone.png",
                                        "Fig. 7: dead-zone widths and inaccuracies", fs)),
    8: (5, lambda r, o, fs: _two_panel(r, o, "fig8_step_bias.png",
                                       "Fig. 8: step-bias faults", fs)),
    9: (6, lambda r, o, fs: _error_only(r, o, "fig9_gains.png",
                                        "Fig. 9: controller gains c1, c2", fs)),
    10: (7, lambda r, o, fs: _error_only(r, o, "fig10_funnels.png",
                                         "Fig. 10: polynomial and rational funnels", fs)),
}


def make_figures(out: str | Path, fs_hz: float = 1000.0, show_progress: bool = True,
                 duration_s: float | None = None) -> list[Path]:
    """Run the cases behind Figures 3-10 and write the PNG files; returns their paths.

    ``duration_s`` shortens every case (None: each case file's own duration).
    """
    from tqdm import tqdm
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cases = sorted({case for case, _ in FIGURES.values()})
    scenarios = {c: load_case(c) for c in cases}
    total = sum(len(s.runs) for s in scenarios.values())
    bar = tqdm(total=total, desc="figures", unit="run", file=sys.stderr, mininterval=0.5,
               disable=not show_progress)
    results = {}
    for c in cases:
        bar.set_postfix_str(f"case {c}")
        done = bar.n
        results[c] = run_scenario(
            scenarios[c], fs_hz, duration_s=duration_s,
            progress=lambda f, done=done, n=len(scenarios[c].runs): bar.update(
                max(0, int(done + f * n) - bar.n)))
        bar.update(done + len(scenarios[c].runs) - bar.n)
    bar.close()
    paths = [draw(results[case], out, fs_hz) for _, (case, draw) in sorted(FIGURES.items())]
    comparison = _comparison_figure(out, fs_hz, duration_s)
    if comparison is not None:
        paths.insert(2, comparison)
    return paths


def _comparison_figure(out: Path, fs_hz: float, duration_s: float | None) -> Path | None:
    """Figure 5 needs the baseline controllers; drawn only where they are installed."""
    try:
        from .compare import comparison_figure
    except ImportError:
        print("figures: Figure 5 (case 2) needs the baseline controllers, which this "
              "installation lacks; skipped", file=sys.stderr)
        return None
    return comparison_figure(out / "fig5_comparison.png", fs_hz, duration_s)
