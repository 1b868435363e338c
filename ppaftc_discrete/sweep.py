"""Monte-Carlo robustness campaign: N random scenarios through the PPAFTC loop.

Each scenario is drawn from its own generator ``default_rng([seed, index])``,
so scenario i is the same whatever N is, and is kept as explicit data (a
``SweepScenario``) that can be written as a scenario file
(``ppaftc_discrete/scenario.py`` schema) and replayed with
``ppaftc simulate --scenario FILE --fs FS``.  Every arithmetic with a batch
step (the float law over numpy arrays, the compiled fixed-point kernel over an
array of states) runs all scenarios at once (``vectorized.py``); any other runs
them one by one through ``runner.run_scenario``.  The bounds of every random parameter are
the fields of ``SweepBounds`` (docs/robustness.md).  Every scenario of a campaign
has the same drive (``drive.DriveConfig``: voltage limit, encoder, delay, PWM; the
ideal one by default), written into its scenario file as a ``[drive]`` table.
"""
from __future__ import annotations

import dataclasses
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .arithmetic import FLOAT, Arithmetic
from .controller import ControllerConfig
from .drive import DriveConfig, controller_fields
from .errors import ParameterError
from .plant import DeadZoneConfig, DisturbanceConfig, FaultConfig, MotorConfig, PlantConfig
from .runner import run_scenario
from .scenario import Scenario, parse_scenario, plant_tables, scenario_text
from .vectorized import simulate as simulate_vectorized


@dataclass(frozen=True)
class SweepBounds:
    """Uniform ranges (lo, hi) of every random parameter; the rest keep the paper's values."""

    x1_0: tuple[float, float] = (-0.8, 0.8)            # rad
    x2_0: tuple[float, float] = (-1.0, 1.0)            # rad/s
    torque_constant: tuple[float, float] = (0.24, 0.36)  # k, nominal 0.3 (+-20 %)
    inertia: tuple[float, float] = (0.8, 1.2)          # J, nominal 1
    viscous_friction: tuple[float, float] = (1.6, 2.4)  # D, nominal 2
    coulomb_friction: tuple[float, float] = (0.8, 1.2)  # f_c, nominal 1
    dz_slope: tuple[float, float] = (0.9, 1.5)         # psi, nominal 1.2
    dz_b_left: tuple[float, float] = (0.05, 0.5)       # b_l, nominal 0.2
    dz_b_right: tuple[float, float] = (-0.5, -0.05)    # b_r, nominal -0.2 (drawn independently)
    fault_onset_s: tuple[float, float] = (0.0, 10.0)
    gain_offset: tuple[float, float] = (0.5, 1.0)      # B(t) offset, nominal 0.8
    gain_amplitude: tuple[float, float] = (0.0, 0.2)   # so B(t) >= 0.3 > 0
    gain_omega: tuple[float, float] = (0.1, 2.0)
    bias_offset: tuple[float, float] = (-0.3, 0.3)     # Jb(t), nominal 0.15
    bias_amplitude: tuple[float, float] = (0.0, 0.8)   # nominal 0.5
    bias_omega: tuple[float, float] = (0.5, 3.0)       # nominal 1.5
    bias_step_count: tuple[int, int] = (0, 2)          # integer, inclusive
    bias_step_time_s: tuple[float, float] = (2.0, 18.0)
    bias_step_height: tuple[float, float] = (-3.0, 3.0)  # case 5 uses +2 and -4
    pulse_amplitude: tuple[float, float] = (0.0, 2.0)  # case 3 uses 2
    pulse_period_s: tuple[float, float] = (1.0, 4.0)
    pulse_width_s: tuple[float, float] = (0.01, 0.2)
    pulse_start_s: tuple[float, float] = (0.0, 2.0)
    cos_amplitude: tuple[float, float] = (0.0, 0.05)   # case 3 uses 0.02
    cos_omega: tuple[float, float] = (0.5, 3.0)
    noise_std: tuple[float, float] = (0.0, 0.02)       # case 3 uses 0.02

    def describe(self) -> list[tuple[str, float, float]]:
        return [(name, lo, hi) for name, (lo, hi) in self.__dict__.items()]


@dataclass(frozen=True)
class SweepScenario:
    """One random scenario: the index it was drawn as, its initial state, its plant and
    the drive (not drawn: the campaign's)."""

    index: int
    seed: int
    x0: tuple[float, float]
    plant: PlantConfig = field(default_factory=PlantConfig)
    drive: DriveConfig = DriveConfig()


def draw_scenario(seed: int, index: int, bounds: SweepBounds = SweepBounds(),
                  drive: DriveConfig = DriveConfig()) -> SweepScenario:
    rng = np.random.default_rng([seed, index])

    def u(name: str) -> float:
        lo, hi = getattr(bounds, name)
        return float(rng.uniform(lo, hi))

    x0 = (u("x1_0"), u("x2_0"))
    motor = MotorConfig(torque_constant=u("torque_constant"), inertia=u("inertia"),
                        viscous_friction=u("viscous_friction"),
                        coulomb_friction=u("coulomb_friction"))
    dz = DeadZoneConfig(slope=u("dz_slope"), b_left=u("dz_b_left"), b_right=u("dz_b_right"))
    lo, hi = bounds.bias_step_count
    steps = tuple(sorted((u("bias_step_time_s"), u("bias_step_height"))
                         for _ in range(int(rng.integers(lo, hi + 1)))))
    fault = FaultConfig(onset_s=u("fault_onset_s"), gain_offset=u("gain_offset"),
                        gain_amplitude=u("gain_amplitude"), gain_omega=u("gain_omega"),
                        bias_offset=u("bias_offset"), bias_amplitude=u("bias_amplitude"),
                        bias_omega=u("bias_omega"), bias_steps=steps)
    dist = DisturbanceConfig(pulse_amplitude=u("pulse_amplitude"),
                             pulse_period_s=u("pulse_period_s"), pulse_width_s=u("pulse_width_s"),
                             pulse_start_s=u("pulse_start_s"), cos_amplitude=u("cos_amplitude"),
                             cos_omega=u("cos_omega"), noise_std=u("noise_std"),
                             seed=int(rng.integers(0, 2**31 - 1)))
    return SweepScenario(index, seed, x0, PlantConfig(motor, dz, fault, dist), drive)


def draw_scenarios(n: int, seed: int, bounds: SweepBounds = SweepBounds(),
                   drive: DriveConfig = DriveConfig()) -> list[SweepScenario]:
    return [draw_scenario(seed, i, bounds, drive) for i in range(n)]


# ------------------------------------------------------- scenario files


def scenario_toml(s: SweepScenario, duration_s: float, fs_hz: float, note: str = "") -> str:
    """The scenario as a TOML file of the ``scenario.py`` schema."""
    run = {"label": f"sweep {s.seed}/{s.index}", "x0": list(s.x0), **plant_tables(s.plant, s.drive)}
    header = (f"Sweep scenario {s.index} of seed {s.seed}.{(' ' + note) if note else ''}\n"
              f"Replay: ppaftc simulate --scenario THIS_FILE --fs {fs_hz:g}")
    return scenario_text(f"sweep-{s.seed}-{s.index}",
                         f"Random scenario {s.index} of the robustness sweep (seed {s.seed})",
                         duration_s, [run], header)


def scenario_of(s: SweepScenario, duration_s: float, fs_hz: float) -> Scenario:
    """The ``Scenario`` that replaying the written file gives (parsed from the same text)."""
    return parse_scenario(tomllib.loads(scenario_toml(s, duration_s, fs_hz)),
                          source=f"sweep-{s.seed}-{s.index}")


# ------------------------------------------------------------- running


def campaign_drive(scenarios: list[SweepScenario]) -> DriveConfig:
    """The one drive of a campaign (the vectorised loop shares one drive between all loops)."""
    drives = {s.drive for s in scenarios}
    if len(drives) != 1:
        raise ParameterError("the scenarios of one vectorised run must share one drive")
    return drives.pop()


def sweep_controller(fs_hz: float, drive: DriveConfig = DriveConfig()) -> ControllerConfig:
    """The controller of every sweep scenario: the defaults, knowing the drive."""
    return ControllerConfig(fs_hz=fs_hz, **controller_fields(drive))


def run_vectorized(scenarios: list[SweepScenario], ctrl: ControllerConfig, duration_s: float,
                   progress=None, record_y: bool = False, arithmetic: Arithmetic = FLOAT):
    """All scenarios at once (the arithmetic's batch step), through their drive; a
    ``vectorized.VectorResult``.  ``ctrl`` knows the drive (``sweep_controller``)."""
    from .reference import ReferenceConfig
    plants = [s.plant for s in scenarios]
    x0 = np.array([s.x0 for s in scenarios], dtype=float)
    drive = campaign_drive(scenarios)
    return simulate_vectorized(ctrl, plants, ReferenceConfig(), x0, duration_s,
                               record_y=record_y, progress=progress, arithmetic=arithmetic,
                               drive=drive)


def run_one_by_one(scenarios: list[SweepScenario], fs_hz: float, duration_s: float,
                   arithmetic: Arithmetic = FLOAT, progress=None) -> list[dict]:
    """Each scenario through ``run_scenario`` (the replay path); metrics per scenario."""
    out = []
    for i, s in enumerate(scenarios):
        sub = None if progress is None else (lambda f, i=i: progress((i + f) / len(scenarios)))
        result = run_scenario(scenario_of(s, duration_s, fs_hz), fs_hz, progress=sub,
                              arithmetic=arithmetic)[0]
        out.append(result.metrics)
    return out


def severity(m: dict) -> tuple:
    """Sort key, worst first: diverged, left the funnel it promised, then the largest
    mu|e|, then the largest IAE.  Under a voltage limit (the effective funnel promised)
    the widening holds mu_eff|e| near its cap in every saturated start, so what tells
    scenarios apart is how long they were outside the prescribed funnel; that comes
    before mu|e| there."""
    ratio = m["max_funnel_ratio"] if m["max_funnel_ratio"] is not None else math.inf
    outside = m["prescribed_violation_s"] if m["promised_funnel"] == "effective" else 0.0
    return (m["diverged_at_s"] is None, m["inside_promised_funnel"], -outside, -ratio,
            -(m["iae"] or 0.0))


def summarise(metrics: list[dict], worst: int) -> dict:
    """``violations``: scenarios that left the funnel they promised (the prescribed one, or
    the effective one under a voltage limit), as ``ppaftc simulate``'s exit code 1;
    ``prescribed_violations``: those that left the prescribed one."""
    n = len(metrics)
    violations = [i for i, m in enumerate(metrics) if not m["inside_promised_funnel"]]
    settle = np.array([m["settling_time_s"] for m in metrics if m["settling_time_s"] is not None])
    order = sorted(range(n), key=lambda i: severity(metrics[i]))
    quantiles = {}
    if settle.size:
        for q in (0, 50, 90, 99, 100):
            quantiles[f"p{q}"] = float(np.percentile(settle, q))
        quantiles["mean"] = float(settle.mean())
    edges = [0.0, 0.05, 0.1, 0.2, 0.5, 0.8, 1.0, 2.0, 5.0, math.inf]
    counts = np.histogram(settle, bins=edges)[0].tolist() if settle.size else [0] * (len(edges) - 1)
    return {
        "n": n,
        "violations": len(violations),
        "violation_rate": len(violations) / n if n else 0.0,
        "prescribed_violations": sum(not m["inside_funnel"] for m in metrics),
        "diverged": sum(m["diverged_at_s"] is not None for m in metrics),
        "settling_time_s": quantiles,
        "settling_histogram": [{"from_s": a, "to_s": b if math.isfinite(b) else None, "count": c}
                               for a, b, c in zip(edges[:-1], edges[1:], counts)],
        "worst_indices": order[:worst],
    }


# the metrics two runs of one scenario are compared on (vectorised against one by one)
NUMERIC_METRICS = ("max_funnel_ratio", "max_effective_funnel_ratio", "funnel_recovered_s",
                   "prescribed_violation_s", "settling_time_s", "steady_max_abs_error", "iae",
                   "peak_command", "rms_command", "steady_peak_command", "steady_rms_command",
                   "steady_saturated_fraction")
VERDICT_METRICS = ("inside_funnel", "inside_effective_funnel", "inside_promised_funnel")


def max_relative_deviation(a: dict, b: dict) -> float:
    """The largest relative difference between the numeric metrics of two runs;
    inf when one has a metric the other lacks, or they disagree on the funnel."""
    worst = 0.0
    for key in NUMERIC_METRICS:
        x, y = a[key], b[key]
        if x is None or y is None:
            if x is not y:
                return math.inf
            continue
        scale = max(abs(x), abs(y))
        if scale > 0:
            worst = max(worst, abs(x - y) / scale)
    if any(a[key] != b[key] for key in VERDICT_METRICS):
        return math.inf
    return worst


def save_worst(scenarios: list[SweepScenario], metrics: list[dict], indices: list[int],
               out_dir: Path, duration_s: float, fs_hz: float) -> list[Path]:
    """Write each worst case as a replayable scenario file."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for rank, i in enumerate(indices, 1):
        s = scenarios[i]
        path = out_dir / f"worst{rank:02d}-seed{s.seed}-index{s.index}.toml"
        m = metrics[i]
        note = (f"Sweep result: inside_funnel={m['inside_funnel']}, "
                f"max_funnel_ratio={m['max_funnel_ratio']}, "
                f"inside_promised_funnel={m['inside_promised_funnel']}.")
        tmp = path.with_suffix(".toml.tmp")
        tmp.write_text(scenario_toml(s, duration_s, fs_hz, note), encoding="utf-8")
        tmp.replace(path)        # a killed run never leaves half a file
        paths.append(path)
    return paths


def runs_vectorized(arithmetic: Arithmetic, drive: DriveConfig) -> bool:
    """Whether a campaign runs all scenarios at once: the arithmetic has a batch step and,
    under a voltage limit, reports the funnel widening of its batch (without it the
    effective funnel of each loop is unknown; one by one, its telemetry has it)."""
    return arithmetic.batch_step is not None and (drive.voltage_limit is None
                                                  or arithmetic.batch_widening is not None)


def sweep(n: int, fs_hz: float, seed: int, duration_s: float, arithmetic: Arithmetic = FLOAT,
          worst: int = 5, out_dir: Path | None = None, progress=None,
          bounds: SweepBounds = SweepBounds(),
          drive: DriveConfig = DriveConfig()) -> tuple[dict, list[dict]]:
    """The whole campaign: (the JSON object of ``ppaftc sweep --json``, per-scenario metrics).

    With an arithmetic that has a batch step (float, fixed; see ``runs_vectorized``)
    all scenarios run vectorised; the worst cases are
    then run again, one by one, through the scalar loop that ``ppaftc simulate
    --scenario FILE`` uses, and reported with the metrics of that run (so a
    replay gives exactly them) next to the vectorised ones and the largest
    relative difference between the two.
    """
    c0 = time.perf_counter()
    scenarios = draw_scenarios(n, seed, bounds, drive)
    vectorized = runs_vectorized(arithmetic, drive)
    share = 0.85 if vectorized else 1.0
    main_progress = None if progress is None else (lambda f: progress(share * f))
    if vectorized:
        metrics = run_vectorized(scenarios, sweep_controller(fs_hz, drive), duration_s,
                                 main_progress, arithmetic=arithmetic).metrics
    else:
        metrics = run_one_by_one(scenarios, fs_hz, duration_s, arithmetic, main_progress)
    sweep_wall = time.perf_counter() - c0
    report = {"n": n, "fs_hz": fs_hz, "arith": arithmetic.name,
              "mode": "vectorized" if vectorized else "one by one", "seed": seed,
              "duration_s": duration_s, "drive": dataclasses.asdict(drive),
              **summarise(metrics, worst)}
    indices = report.pop("worst_indices")
    rerun_progress = None if progress is None else (lambda f: progress(share + (1 - share) * f))
    report["worst"] = worst_entries([scenarios[i] for i in indices], [metrics[i] for i in indices],
                                    out_dir, duration_s, fs_hz, arithmetic, vectorized,
                                    rerun_progress)
    report["wall_s"] = round(time.perf_counter() - c0, 2)
    report["sweep_wall_s"] = round(sweep_wall, 2)
    report["scenario_steps_per_s"] = round(n * (round(duration_s * fs_hz) + 1) / sweep_wall)
    return report, metrics


def worst_entries(scenarios: list[SweepScenario], metrics: list[dict], out_dir: Path | None,
                  duration_s: float, fs_hz: float, arithmetic: Arithmetic, rerun: bool,
                  progress=None) -> list[dict]:
    """The report's entries of the worst cases (worst first, with their metrics), each
    saved as a scenario file in ``out_dir`` (None: not saved).  With ``rerun`` (the
    metrics came from a vectorised run) each is run again one by one, through the
    scalar loop a replay runs, and reported with those metrics and the largest
    relative difference from the vectorised ones."""
    k = len(scenarios)
    paths = (save_worst(scenarios, metrics, list(range(k)), out_dir, duration_s, fs_hz)
             if out_dir is not None else [None] * k)
    entries = []
    for rank, (s, m, path) in enumerate(zip(scenarios, metrics, paths), 1):
        entry = {"rank": rank, "index": s.index, "file": None if path is None else str(path)}
        if rerun:
            sub = None if progress is None else (lambda f, r=rank: progress((r - 1 + f) / k))
            scalar = run_one_by_one([s], fs_hz, duration_s, arithmetic, sub)[0]
            deviation = max_relative_deviation(scalar, m)
            entry.update(metrics=scalar, vectorized_metrics=m,
                         max_rel_deviation=deviation if math.isfinite(deviation) else None)
        else:
            entry["metrics"] = m
        entries.append(entry)
    return entries


def plot_sweep(metrics: list[dict], path: str | Path, title: str) -> Path:
    """Histograms of the settling time and of max mu|e| (1 = the funnel's edge)."""
    from .plotting import save_figure  # selects the non-interactive backend

    import matplotlib.pyplot as plt
    settle = [m["settling_time_s"] for m in metrics if m["settling_time_s"] is not None]
    ratio = [m["max_funnel_ratio"] for m in metrics if m["max_funnel_ratio"] is not None]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].hist(settle, bins=40)
    axes[0].set_xlabel("settling time [s] (last |e| > epsilon)")
    axes[0].set_ylabel("scenarios")
    axes[1].hist(ratio, bins=40)
    axes[1].axvline(1.0, color="r", ls="--", lw=1, label="funnel edge")
    axes[1].set_xlabel("max over t of mu(t)|e(t)|")
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    return save_figure(fig, path, title)
