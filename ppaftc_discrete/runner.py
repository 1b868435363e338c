"""Run every run of a scenario through the sampled-data loop and collect metrics."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, replace

from .arithmetic import FLOAT, Arithmetic
from .drive import physical_drive
from .metrics import aggregate, run_metrics
from .scenario import RunSpec, Scenario
from .simulate import Trace, simulate


@dataclass(frozen=True)
class RunResult:
    spec: RunSpec
    trace: Trace
    metrics: dict


def run_scenario(scenario: Scenario, fs_hz: float, law: str = "discrete",
                 x0: tuple[float, float] | None = None, duration_s: float | None = None,
                 controller_extra: dict | None = None, progress=None,
                 arithmetic: Arithmetic = FLOAT,
                 drive_overrides: dict | None = None) -> list[RunResult]:
    """Simulate each run; ``progress(fraction)`` is called over the whole scenario.

    ``drive_overrides`` (fields of DriveConfig, e.g. from the command line)
    replace those of each run's own [drive] table."""
    duration = duration_s or scenario.duration_s
    results = []
    n = len(scenario.runs)
    for i, spec in enumerate(scenario.runs):
        if x0 is not None:
            spec = replace(spec, x0=x0)
        spec = spec.with_drive(drive_overrides)
        ctrl = spec.controller(fs_hz, law, **(controller_extra or {}))
        sub = None if progress is None else (lambda f, i=i: progress((i + f) / n))
        trace = simulate(ctrl, spec.plant, spec.reference, spec.x0, duration,
                         sensor_noise_std=spec.sensor_noise_std, progress=sub,
                         arithmetic=arithmetic,
                         drive=physical_drive(spec.drive))
        limited = ctrl.voltage_limit is not None
        results.append(RunResult(spec, trace, run_metrics(trace, spec.funnel.epsilon, duration,
                                                          voltage_limited=limited)))
    return results


def effective_funnel_line(run: dict) -> str | None:
    """The summary line of a voltage-limited run of a report (None for any other run):
    the funnel it promised, and when it was back inside the prescribed one."""
    if run.get("promised_funnel") != "effective" or run.get("max_effective_funnel_ratio") is None:
        return None
    kept = "kept" if run["inside_effective_funnel"] else "LEFT"
    recovered = run["funnel_recovered_s"]       # None: the run diverged
    back = (f"inside from t = {recovered:.3f} s" if recovered is not None
            else "the run diverged")
    return (f"voltage-limited: effective funnel {kept} (max mu_eff|e| "
            f"{run['max_effective_funnel_ratio']:.3f}); outside the prescribed funnel for "
            f"{run['prescribed_violation_s']:.3f} s, {back}")


def scenario_report(scenario: Scenario, results: list[RunResult], fs_hz: float, law: str,
                    case: int | None, arith: str = "float") -> dict:
    """The JSON object of ``ppaftc simulate --json``: worst case first, then each run."""
    report = {"case": case, "scenario": scenario.name, "fs_hz": fs_hz, "law": law, "arith": arith}
    report.update(aggregate([r.metrics for r in results]))
    report["runs"] = [{"label": r.spec.label, "x0": list(r.spec.x0),
                       "drive": dataclasses.asdict(r.spec.drive), **r.metrics,
                       **({"target": r.trace.target} if r.trace.target else {})}
                      for r in results]
    return report


def target_line(run: dict) -> str | None:
    """The summary line of what a run's arithmetic measured on its target, if anything."""
    t = run.get("target")
    if not t:
        return None
    ins = t["instructions_per_step"]
    return (f"on {t['target']} (QEMU {t['qemu_machine']}, -icount shift={t['icount_shift']}, "
            f"{t['optimisation']}): {ins['mean']} instructions per step (min {ins['min']}, "
            f"max {ins['max']}) over {t['steps']} steps")
