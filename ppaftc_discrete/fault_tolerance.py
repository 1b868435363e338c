"""The fault-tolerance comparison (``ppaftc campaign``): every controller tuned once on
the nominal motor, then judged on the same random faults behind the same drive.

1. Tuning.  Each baseline (Nussbaum, PID, MPC, SMC) is tuned by the grid search of
   docs/baselines.md on case 2 with the nominal plant, no fault and no disturbance,
   behind the campaign's drive (``baselines.tune.tuned_nominal``).  PPAFTC keeps the
   paper's parameters (``sweep.sweep_controller``: they know the drive, not the faults).
2. The campaign.  Each controller runs the same N scenarios of one seed
   (``sweep.draw_scenario``, the envelope of docs/robustness.md) behind that drive,
   as a chunked campaign (``campaign.py``: in-process or on a Dask cluster, with a
   results folder per controller).  A controller without a batch step (the MPC,
   one OSQP solve per loop and sample) can be limited to the first M scenarios of
   the same N; the report says how many each ran.
3. The report per controller: the fractions that keep the prescribed funnel (and,
   for PPAFTC under a voltage limit, the effective one it promises), the worst max
   mu|e|, the distributions of IAE and settling time (median, p95, p99, worst), the
   divergences and the steady RMS command; ``plot_cdfs`` draws the empirical CDFs.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .baselines import BASELINES
from .campaign import CampaignSpec
from .drive import DriveConfig

# the drive of the comparison unless told otherwise: a 24 V bridge, a 4096-count
# encoder, one sample of delay (docs/drive.md)
DEFAULT_DRIVE = DriveConfig(voltage_limit=24.0, encoder_cpr=4096, delay_samples=1)
QUANTILES = (50, 95, 99, 100)
# a loop run one at a time costs about this many vectorised loops (the MPC: 0.58 s
# against 0.028 s per scenario-second here), so its chunks are this much smaller
ONE_BY_ONE_COST = 50


@dataclass(frozen=True)
class Tuning:
    controller: str
    params: dict            # the Config fields the grid search chose ({} for PPAFTC)
    cost: float | None
    grid_points: int


def tune_controllers(controllers: tuple[str, ...], fs_hz: float, drive: DriveConfig,
                     duration_s: float, progress=None, tune=None) -> list[Tuning]:
    """Each baseline tuned on the nominal plant (no fault, no disturbance) behind ``drive``;
    ``tune`` is ``baselines.tune.tuned_nominal`` (another one only for tests)."""
    if tune is None:
        from .baselines.tune import tuned_nominal as tune
    baselines = [c for c in controllers if c in BASELINES]
    out = []
    for name in controllers:
        if name not in BASELINES:
            out.append(Tuning(name, {}, None, 0))
            continue
        k = baselines.index(name)
        sub = None if progress is None else (
            lambda f, k=k: progress((k + f) / len(baselines)))
        _, ranked = tune(name, fs_hz, drive, sub, duration_s=duration_s)
        out.append(Tuning(name, dict(ranked[0]["params"]), ranked[0]["cost"], len(ranked)))
    return out


def campaign_specs(tunings: list[Tuning], n: int, seed: int, fs_hz: float, duration_s: float,
                   drive: DriveConfig, chunk: int, arith: str = "float",
                   one_by_one_n: int | None = None) -> list[CampaignSpec]:
    """One campaign per controller, all on scenarios 0..n-1 of ``seed``; a controller
    that runs one loop at a time (no batch step) on the first ``one_by_one_n`` only."""
    specs = []
    for t in tunings:
        spec = CampaignSpec(n=n, seed=seed, fs_hz=fs_hz, duration_s=duration_s,
                            arith=arith if t.controller == "ppaftc" else "float", drive=drive,
                            chunk=chunk, controller=t.controller,
                            params=tuple(sorted(t.params.items())))
        if one_by_one_n is not None and spec.arithmetic().batch_step is None:
            spec = dataclasses.replace(spec, n=min(n, one_by_one_n))
        if spec.arithmetic().batch_step is None:
            spec = dataclasses.replace(spec, chunk=max(1, chunk // ONE_BY_ONE_COST))
        specs.append(spec)
    return specs


def _quantiles(values: list[float]) -> dict:
    """p50, p95, p99 and the worst (p100), as values that occurred (no interpolation,
    so a divergence counted as +inf stays inf)."""
    x = np.asarray(values, dtype=float)
    return {f"p{q}": float(np.percentile(x, q, method="inverted_cdf")) for q in QUANTILES}


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def controller_summary(rows: list[dict], promises_effective: bool) -> dict:
    """The comparison's figures of one controller's rows.  A diverged run counts as +inf
    in max mu|e|, IAE and settling time (shown as null in JSON).  Only a controller that
    ``promises_effective`` (PPAFTC under a voltage limit) gets the effective fraction: a
    baseline widens no funnel, its effective funnel is the prescribed one."""
    n = len(rows)
    diverged = [r["diverged_at_s"] is not None for r in rows]

    def worst_first(key: str) -> list[float]:
        return [math.inf if d or r[key] is None else r[key] for r, d in zip(rows, diverged)]

    ratio = worst_first("max_funnel_ratio")
    steady = [r["steady_rms_command"] for r in rows if r["steady_rms_command"] is not None]
    return {
        "n": n,
        "inside_prescribed_fraction": sum(r["inside_funnel"] for r in rows) / n,
        "inside_effective_fraction": (sum(r["inside_effective_funnel"] for r in rows) / n
                                      if promises_effective else None),
        "worst_max_funnel_ratio": _finite_or_none(max(ratio)),
        "max_funnel_ratio": {k: _finite_or_none(v) for k, v in _quantiles(ratio).items()},
        "iae": {k: _finite_or_none(v) for k, v in _quantiles(worst_first("iae")).items()},
        "settling_time_s": {k: _finite_or_none(v)
                            for k, v in _quantiles(worst_first("settling_time_s")).items()},
        "diverged": sum(diverged),
        "steady_rms_command": ({k: v for k, v in _quantiles(steady).items()} if steady else None),
    }


def _cell(x, spec: str) -> str:
    return "inf" if x is None else format(x, spec)


def format_table(report: dict) -> str:
    d = report["drive"]
    lines = [f"fault-tolerance campaign: seed {report['seed']}, {report['fs_hz']:g} Hz, "
             f"{report['duration_s']:g} s per scenario, PPAFTC arith {report['arith']}, drive "
             + ", ".join(f"{k} = {v}" for k, v in d.items() if v not in (None, 0)),
             f"{'controller':<9} {'n':>6} {'presc.%':>7} {'eff.%':>6} {'worst mu|e|':>11} "
             f"{'IAE p50':>8} {'p95':>8} {'p99':>8} {'worst':>8} {'settle p50':>10} {'p95':>6} "
             f"{'p99':>6} {'worst':>6} {'div':>4} {'steady rms v p50':>16}"]
    for c in report["controllers"]:
        s = c["summary"]
        eff = "-" if s["inside_effective_fraction"] is None else \
            f"{100 * s['inside_effective_fraction']:.1f}"
        i, t = s["iae"], s["settling_time_s"]
        rms = "-" if s["steady_rms_command"] is None else f"{s['steady_rms_command']['p50']:.3g}"
        lines.append(
            f"{c['controller']:<9} {s['n']:>6} {100 * s['inside_prescribed_fraction']:>7.1f} "
            f"{eff:>6} {_cell(s['worst_max_funnel_ratio'], '11.4g')} "
            f"{_cell(i['p50'], '8.4f')} {_cell(i['p95'], '8.4f')} {_cell(i['p99'], '8.4f')} "
            f"{_cell(i['p100'], '8.4f')} {_cell(t['p50'], '10.3f')} {_cell(t['p95'], '6.2f')} "
            f"{_cell(t['p99'], '6.2f')} {_cell(t['p100'], '6.2f')} {s['diverged']:>4} {rms:>16}")
    lines.append("presc.%: kept mu|e| < 1 at every sample; eff.%: kept the effective "
                 "(input-constrained) funnel PPAFTC promises under a voltage limit; settle: "
                 "last time |e| > epsilon; a diverged run counts as inf")
    lines.append("tuned on the nominal plant, no fault: " + "; ".join(
        f"{c['controller']} {c['tuning']['params']}" for c in report["controllers"]
        if c["tuning"]["params"]))
    return "\n".join(lines)


def plot_cdfs(rows_by_controller: dict[str, list[dict]], path, title: str):
    """Empirical CDFs of max mu|e| and of IAE, one line per controller (a diverged run
    sits at the right edge: it never reaches the curve's top)."""
    from .plotting import save_figure  # selects the non-interactive backend

    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, rows in rows_by_controller.items():
        for ax, key in zip(axes, ("max_funnel_ratio", "iae")):
            x = np.sort([r[key] for r in rows
                         if r["diverged_at_s"] is None and r[key] is not None])
            if x.size:
                ax.step(x, np.arange(1, x.size + 1) / len(rows), where="post",
                        label=f"{name} (n={len(rows)})")
    axes[0].axvline(1.0, color="k", ls="--", lw=0.8, label="funnel edge")
    axes[0].set_xlabel("max over t of mu(t)|e(t)|")
    axes[1].set_xlabel("IAE [rad s]")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_ylabel("fraction of scenarios")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="lower right")
    return save_figure(fig, path, title)

