"""Matplotlib plots of simulation results (non-interactive backend)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def save_figure(fig, path: str | Path, title: str | None = None, dpi: int = 110) -> Path:
    """Title, tight layout, write, close: every figure of the project ends here."""
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def funnel_bound(mu: np.ndarray, cap: float) -> np.ndarray:
    """1/mu, capped for display (it is infinite at t = 0)."""
    with np.errstate(divide="ignore"):
        bound = np.where(mu > 0, 1.0 / np.maximum(mu, 1e-300), np.inf)
    return np.minimum(bound, cap)


def plot_error_panel(ax, results, cap: float = 1.0, zoom: float | None = None) -> None:
    """Tracking error of each run inside its prescribed funnel +-1/mu (dashed) and, where
    the run had a voltage limit and the controller widened it, the effective funnel
    +-1/mu_eff that it enforced (dotted, docs/drive.md)."""
    for r in results:
        line, = ax.plot(r.trace.t, r.trace.error, lw=1.0, label=r.spec.label)
        for mu, style, name in ((r.trace.mu, "--", "prescribed funnel"),
                                (r.trace.enforced_mu, ":", "effective funnel")):
            if name == "effective funnel" and np.array_equal(mu, r.trace.mu):
                continue        # no limit, or never widened: the prescribed funnel is the one
            bound = funnel_bound(mu, cap)
            ax.plot(r.trace.t, bound, ls=style, lw=0.8, color=line.get_color(), alpha=0.7,
                    label=f"{name} ({r.spec.label})")
            ax.plot(r.trace.t, -bound, ls=style, lw=0.8, color=line.get_color(), alpha=0.7)
    ax.set_ylabel("e = y - y_d [rad]")
    ax.legend(fontsize=6, loc="upper right")
    ax.set_ylim(-(zoom or cap), zoom or cap)
    ax.grid(alpha=0.3)


def plot_runs(results, path: str | Path, title: str) -> Path:
    """Three panels: output against reference, error in its funnel, command."""
    return save_figure(build_runs_figure(results), path, title)


def build_runs_figure(results):
    """The figure of ``plot_runs``, not yet saved."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for r in results:
        axes[0].plot(r.trace.t, r.trace.y, lw=1.0, label=r.spec.label)
    axes[0].plot(results[0].trace.t, results[0].trace.yd, "k--", lw=0.8, label="y_d")
    axes[0].set_ylabel("y [rad]")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[0].grid(alpha=0.3)
    plot_error_panel(axes[1], results, cap=0.6)
    for r in results:
        axes[2].plot(r.trace.t, r.trace.v, lw=0.8)
    axes[2].set_ylabel("v [V]")
    scale_command_axis(axes[2], [r.trace for r in results])
    axes[2].set_xlabel("t [s]")
    axes[2].grid(alpha=0.3)
    return fig


COMMAND_AXIS_FROM_S = 0.1


def scale_command_axis(ax, traces) -> None:
    """Scale the command axis to t >= 0.1 s when the start-up transient would flatten
    the rest, and say so with the peak that is cut off; else show every sample."""
    peak = max(float(np.nanmax(np.abs(tr.v))) for tr in traces)
    late = [np.abs(tr.v[tr.t >= COMMAND_AXIS_FROM_S]) for tr in traces]
    late_peak = max((float(np.nanmax(v)) for v in late if v.size), default=0.0)
    if late_peak > 0.0 and peak > 2.0 * late_peak:
        ax.set_ylim(-1.1 * late_peak, 1.1 * late_peak)
        ax.text(0.01, 0.95, f"axis scaled to t >= {COMMAND_AXIS_FROM_S:g} s; before, |v| "
                            f"reaches {peak:.3g} V", transform=ax.transAxes, fontsize=7, va="top")
    else:
        ax.set_ylim(-1.1 * peak, 1.1 * peak)
