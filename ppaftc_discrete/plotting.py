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
    """Tracking error of each run inside its funnel +-1/mu."""
    for r in results:
        line, = ax.plot(r.trace.t, r.trace.error, lw=1.0, label=r.spec.label)
        bound = funnel_bound(r.trace.mu, cap)
        ax.plot(r.trace.t, bound, ls="--", lw=0.8, color=line.get_color(), alpha=0.6)
        ax.plot(r.trace.t, -bound, ls="--", lw=0.8, color=line.get_color(), alpha=0.6)
    ax.set_ylabel("e = y - y_d [rad]")
    ax.set_ylim(-(zoom or cap), zoom or cap)
    ax.grid(alpha=0.3)


def plot_runs(results, path: str | Path, title: str) -> Path:
    """Three panels: output against reference, error in its funnel, command."""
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
    peak = max(float(np.nanmax(np.abs(r.trace.v[r.trace.t >= 0.1]))) for r in results
               if (r.trace.t >= 0.1).any()) if any((r.trace.t >= 0.1).any() for r in results) else 1.0
    axes[2].set_ylim(-1.1 * peak, 1.1 * peak)
    axes[2].set_xlabel("t [s]")
    axes[2].grid(alpha=0.3)
    axes[2].text(0.01, 0.95, "axis scaled to t >= 0.1 s; the start-up transient is larger",
                 transform=axes[2].transAxes, fontsize=7, va="top")
    return save_figure(fig, path, title)
