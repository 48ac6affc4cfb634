"""A model's experiment: every case for every design (in one process, or in worker processes
with `workers`), the checks and verdicts of each run, the figures and summary.json.

Output under `<out>/experiment/`:

    <design>_<case>/trajectory.csv   time, the reference(s), disturbance(s), the plant's outputs
                                     (measured outputs, states), the controller's (u, raw rho)
    <design>_<case>/report.json      metrics, deviations from both references, checks, verdicts
    tracking_<case>.png              one panel per measured output and per control input
    summary.json

The checks of a run (they decide the exit status): the co-simulation agrees with the
sampled-data reference within `SAMPLED_DATA_RTOL` of the output's scale (and, at h <= 1e-4,
with the continuous one within `CONTINUOUS_RTOL_AT_1E4`), unless rho left P: outside P the loop
has no guarantee and may amplify the last bits, so its deviations are reported only. The
verdicts (reported): `tracks`, max |e| over the last quarter of the run <= `TRACK_TOL` of the
reference's span, for every output; `rho_inside_P`, no communication step with rho outside P.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import SimulationError
from ..files import write_json
from ..model.names import reference_input_name
from ..model.plant import Plant
from ..sim.results import CoSimResult
from ..sim.signals import Signal
from ..synthesis.realization import RealizedController
from .cases import ExperimentPlan, RunCase
from .plots import plot_case
from .runs import run_closed_loop
from .saturation import saturation_warnings
from .scenario import (
    CONTINUOUS_RTOL_AT_1E4,
    SAMPLED_DATA_RTOL,
    TRACK_TOL,
    WINDOW_FRACTION,
)

#: the reference simulations are single-threaded: more processes than cores only add overhead
MAX_WORKERS = 8
#: runs in one process unless asked: on the 2-core project machine (shared with other jobs, load
#: 4 to 8) two worker processes did not help, bench/bench_experiment.py measured the Duffing's
#: four runs at 30.9 s serial vs 35.5 s with 2 workers (medians of 3; 24.7 vs 27.6 s CPU)
DEFAULT_WORKERS = 1


@dataclass(frozen=True, eq=False)
class RunTask:
    """One run of the experiment (picklable: it is sent to a worker process)."""

    design: str
    case: str
    plant_fmu: Path
    controller_fmu: Path
    out_dir: Path
    reference: tuple[Signal, ...]
    disturbance: tuple[Signal, ...]
    stop_time: float
    step_size: float
    mode: str
    continuous: bool
    window: float
    extra: Mapping


@dataclass(frozen=True, eq=False)
class RunOutcome:
    """What a run gave back: its report and recorded trajectories, or the error."""

    task: RunTask
    report: dict | None
    result: CoSimResult | None
    error: str | None


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _run_task(task: RunTask, plant: Plant, controller: RealizedController,
              progress: bool | None) -> RunOutcome:
    try:
        report, result = run_closed_loop(
            task.plant_fmu, task.controller_fmu, task.out_dir, reference=list(task.reference),
            disturbance=list(task.disturbance), stop_time=task.stop_time,
            step_size=task.step_size, mode=task.mode, plant=plant, controller=controller,
            progress=progress, continuous=task.continuous, extra=task.extra, window=task.window)
    except SimulationError as exc:
        return RunOutcome(task, None, None, str(exc))
    return RunOutcome(task, report, result, None)


def run_cases(plant: Plant, fmus: Mapping[str, Path], controllers: Mapping[str, RealizedController],
              exp_dir: Path, plan: ExperimentPlan, *, mode: str = "gauss-seidel",
              progress: bool | None = None, continuous: bool = True,
              workers: int | None = DEFAULT_WORKERS, window: float | None = None,
              extra=None) -> list[RunOutcome]:
    """Every case of `plan` for every design of `controllers` into exp_dir/<design>_<case>/.

    The runs are independent: with `workers` > 1 (None: one per available core, at most one
    per run) they run in that many processes; each run's numbers do not depend on where it
    ran (tests/test_experiment.py compares the trajectories byte for byte). `extra(design, case)`: fields added to each report. Returns the outcomes in the order
    designs x cases."""
    window = plan.stop_time * WINDOW_FRACTION if window is None else window
    tasks = [RunTask(design, case.name, Path(fmus["plant"]), Path(fmus[design]),
                     Path(exp_dir) / f"{design}_{case.name}", case.reference, case.disturbance,
                     plan.stop_time, plan.step_size, mode, continuous, window,
                     dict(extra(design, case) if extra else {"design": design, "case": case.name}))
             for design in controllers for case in plan.cases]
    if workers is None:
        workers = min(len(tasks), available_cores(), MAX_WORKERS)
    if workers <= 1 or len(tasks) <= 1:
        return [_run_task(t, plant, controllers[t.design], progress) for t in tasks]
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
        futures = [pool.submit(_run_task, t, plant, controllers[t.design], False) for t in tasks]
        return [f.result() for f in futures]


# ------------------------------------------------------------------------------------------
# any model's experiment
# ------------------------------------------------------------------------------------------

def run_experiment(plant: Plant, fmus: Mapping[str, Path],
                   controllers: Mapping[str, RealizedController], out_dir: Path,
                   plan: ExperimentPlan, *, mode: str = "gauss-seidel",
                   progress: bool | None = None, continuous: bool = True,
                   workers: int | None = DEFAULT_WORKERS) -> dict:
    """Run `plan` (see `generator.experiment.cases.experiment_plan`) for every design, check
    and judge each run, draw one figure per case, write out_dir/experiment/summary.json and
    return the summary (`format_experiment_table` prints it)."""
    exp_dir = Path(out_dir) / "experiment"
    for message in saturation_warnings(plant, plan):    # before the run: it cannot settle
        warnings.warn(message, stacklevel=2)
    outcomes = run_cases(plant, fmus, controllers, exp_dir, plan, mode=mode, progress=progress,
                         continuous=continuous, workers=workers)
    runs, errors = [], []
    for o in outcomes:
        if o.report is None:
            errors.append(f"{o.task.design}_{o.task.case}: {o.error}")
            runs.append({"design": o.task.design, "case": o.task.case, "complete": False,
                         "error": o.error})
            continue
        add_checks(o.report, o.result, plant, plan.step_size)
        write_json(o.task.out_dir / "report.json", o.report)
        runs.append(o.report)
    figures = _figures(plant, plan, outcomes, exp_dir)
    passed = all(r.get("complete") for r in runs) and all(
        c is not False for r in runs for c in r.get("checks", {}).values())
    summary = {
        "kind": "model", "model": plant.name, "source": plant.source_name,
        "experiment": {"declared": plan.declared, "note": plan.note,
                       "stop_time": plan.stop_time, "step_size": plan.step_size,
                       "cases": {c.name: {"reference": [s.description for s in c.reference],
                                          "disturbance": [s.description for s in c.disturbance]}
                                 for c in plan.cases}},
        "gamma": {d: float(c.incremental.gamma) for d, c in controllers.items()},
        "runs": runs, "figures": [str(f) for f in figures], "passed": bool(passed),
        "errors": errors, "step_size": plan.step_size, "stop_time": plan.stop_time,
        "mode": mode, "out_dir": str(exp_dir)}
    write_json(exp_dir / "summary.json", summary)
    return summary


def output_scale(result: CoSimResult, outputs: Sequence[str], references: Sequence[str]) -> float:
    """The size of a run's signals, the scale of its relative tolerances: max |r|, |y|."""
    keys = [f"plant.{y}" for y in outputs] + [f"controller.{r}" for r in references]
    return max((float(np.max(np.abs(result[k]))) for k in keys if k in result.values),
               default=0.0)


def add_checks(rep: dict, result: CoSimResult, plant: Plant, step_size: float) -> None:
    """The checks (True/False; they decide the exit status) and verdicts (reported) of a
    completed run of any model's experiment, into rep["checks"] and rep["verdicts"]."""
    m = rep["metrics"]
    checks: dict = {}
    dev = rep.get("deviation") or {}
    y_names = [o.name for o in plant.outputs]
    scale = output_scale(result, y_names, [reference_input_name(y, len(y_names)) for y in y_names])
    for name, lim in plant.input_limits.items():     # u within [min, max] at every sample
        key = f"controller.{name}"
        if key in result.values and len(result.time):
            checks[f"{name}_within_limits"] = bool(np.min(result[key]) >= lim.min
                                                   and np.max(result[key]) <= lim.max)
    inside = m["time_rho_outside"] == 0
    if inside:
        sd = dev.get("sampled_data")
        if sd is not None:
            tol = SAMPLED_DATA_RTOL * scale
            checks[f"sampled_data_max_dy<={tol:.3g}"] = bool(sd["max_abs_dy"] <= tol)
        ct = dev.get("continuous")
        if ct is not None and step_size <= 1e-4 * (1 + 1e-9):
            tol = CONTINUOUS_RTOL_AT_1E4 * scale
            checks[f"continuous_max_dy<={tol:.3g}"] = bool(ct["max_abs_dy"] <= tol)
    else:
        rep["checks_note"] = ("rho left P: the loop has no guarantee there, its deviations from "
                              "the references are reported, not checked")
    rep["checks"] = checks
    rep["verdicts"] = {"tracks": tracks(m), "rho_inside_P": bool(inside)}


def tracks(m: dict) -> bool | None:
    """max |e| over the last quarter <= TRACK_TOL of the reference's span, for every output
    (an output with a constant reference: of the largest span); None if no reference moves."""
    per = list((m.get("per_output") or {"": m}).values())
    largest = max((p["reference_span"] for p in per), default=0.0)
    if largest <= 0.0:
        return None
    return all(p["max_abs_e_last"] <= TRACK_TOL * (p["reference_span"] or largest) for p in per)


def _figures(plant: Plant, plan: ExperimentPlan, outcomes: Sequence[RunOutcome],
             exp_dir: Path) -> list[Path]:
    y_names = [o.name for o in plant.outputs]
    outputs = [(f"plant.{o.name}", _label(o), f"controller.{reference_input_name(o.name, len(y_names))}")
               for o in plant.outputs]
    inputs = [(f"controller.{u.name}", _label(u)) for u in plant.inputs]
    figs = []
    for case in plan.cases:
        runs = {o.task.design: o.result for o in outcomes
                if o.task.case == case.name and o.result is not None}
        if runs:
            figs.append(plot_case(runs, outputs, inputs, exp_dir / f"tracking_{case.name}.png",
                                  title=_case_title(plant, case)))
    return figs


def _label(v) -> str:
    return f"{v.name} [{v.unit}]" if v.unit else v.name


def _case_title(plant: Plant, case: RunCase) -> str:
    refs = ", ".join(s.description for s in case.reference)
    dists = ", ".join(s.description for s in case.disturbance) or "none"
    return f"{plant.name}, case {case.name}: reference {refs}; disturbance {dists}"


def fmt_optional(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def checks_state(report: dict) -> str:
    """'pass' / 'FAIL' for a run's checks; 'info' when no check applies (deviations reported only)."""
    checks = report.get("checks", {})
    return "info" if not checks else "pass" if all(checks.values()) else "FAIL"


def deviations(report: dict) -> tuple[float | None, float | None]:
    """max |dy| of a run against the sampled-data and the continuous reference (None if absent)."""
    dev = report.get("deviation") or {}
    return ((dev.get("sampled_data") or {}).get("max_abs_dy"),
            (dev.get("continuous") or {}).get("max_abs_dy"))


_VERDICT = {True: "yes", False: "NO", None: "n/a"}


def format_experiment_table(summary: dict) -> str:
    """One line per run, then the verdicts (the `generate` command prints it)."""
    exp = summary["experiment"]
    head = (f"{'run':<{_run_width(summary)}} {'checks':<6} {'tracks':<6} {'rho in P':<8} "
            f"{'overshoot':>9} {'t_settle':>8} {'max|e| q4':>9} {'max rho':>8} {'t out P':>7} "
            f"{'u range':>17} {'|dy| (b)':>9} {'|dy| (a)':>9}")
    gammas = ", ".join(f"{d} {g:.4g}" for d, g in summary.get("gamma", {}).items())
    lines = [f"experiment of {summary.get('model')} ({'declared' if exp['declared'] else 'default'}"
             f"): {len(exp['cases'])} case(s), {exp['stop_time']:g} s, h = {exp['step_size']:g} s, "
             f"{summary.get('mode')}; gamma: {gammas}", head, "-" * len(head)]
    for r in summary["runs"]:
        name = f"{r['design']}_{r['case']}"
        if not r.get("complete"):
            lines.append(f"{name:<{_run_width(summary)}} FAIL {r.get('error')}")
            continue
        m = r["metrics"]
        db, da = deviations(r)
        ok = checks_state(r)
        v = r.get("verdicts", {})
        u_range = f"[{m['u_min']:.3g}, {m['u_max']:.3g}]"
        lines.append(
            f"{name:<{_run_width(summary)}} {ok:<6} {_VERDICT[v.get('tracks')]:<6} "
            f"{_VERDICT[v.get('rho_inside_P')]:<8} "
            f"{fmt_optional(m['overshoot_percent'], '8.1f') + '%':>9} "
            f"{fmt_optional(m['settling_time'], '7.2f') + ('s' if m['settling_time'] is not None else ''):>8} "
            f"{m['max_abs_e_last']:9.2e} {fmt_optional(m['max_rho'], '8.3g'):>8} "
            f"{m['time_rho_outside']:6.2f}s {u_range:>17} {fmt_optional(db, '9.1e'):>9} {fmt_optional(da, '9.1e'):>9}")
    saturated = [f"{r['design']}_{r['case']} {r['metrics']['time_saturated']:.3g} s" for r in summary["runs"]
                 if r.get("complete") and "time_saturated" in r.get("metrics", {})]
    if saturated:       # a model with actuator limits
        lines.append("time saturated (the guarantee's bound does not hold then): " + ", ".join(saturated))
    lines.append("ok: the co-simulation agrees with the references (info: rho left P, deviations "
                 "only reported); tracks: max|e| over the last quarter <= "
                 f"{TRACK_TOL * 100:g} % of the reference's span")
    lines.append(f"figures: {summary.get('out_dir')}")
    lines.append("comparisons: " + ("passed" if summary.get("passed") else "FAILED"))
    return "\n".join(lines)


def _run_width(summary: dict) -> int:
    return max([9] + [len(f"{r['design']}_{r['case']}") for r in summary["runs"]])
