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
reference's span and the peak |e| after the reference changes <= `MAX_EXCURSION_FACTOR` times
the span (or the model's `[experiment] max_excursion`), for every output (`transient`: the
verdict in words, "settles after an excursion of ..." when only the bound fails);
`rho_inside_P`, no communication step with rho outside P.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..cores import WorkerPool, idle_cores
from ..designs import Design
from ..errors import SimulationError
from ..files import write_json
from ..model.names import reference_input_name
from ..model.plant import Plant
from ..sim.options import RunOptions
from ..sim.results import CoSimResult
from ..sim.signals import Signal
from ..synthesis.realization import RealizedController
from .cases import ExperimentPlan, RunCase
from .metrics import transient
from .plots import plot_case
from .runs import run_closed_loop
from .saturation import saturation_warnings
from .scenario import (
    CONTINUOUS_RTOL_AT_1E4,
    MAX_EXCURSION_FACTOR,
    SAMPLED_DATA_RTOL,
    TRACK_TOL,
    WINDOW_FRACTION,
    continuous_check_applies,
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
    options: RunOptions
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


def _run_task(task: RunTask, plant: Plant, controller: RealizedController,
              progress: bool | None) -> RunOutcome:
    try:
        report, result = run_closed_loop(
            task.plant_fmu, task.controller_fmu, task.out_dir, reference=list(task.reference),
            disturbance=list(task.disturbance), options=task.options, plant=plant, controller=controller,
            progress=progress, continuous=task.continuous, extra=task.extra, window=task.window)
    except SimulationError as exc:
        return RunOutcome(task, None, None, str(exc))
    return RunOutcome(task, report, result, None)


def run_cases(plant: Plant, fmus: Mapping[str, Path], controllers: Mapping[str, RealizedController],
              exp_dir: Path, plan: ExperimentPlan, *,
              progress: bool | None = None, continuous: bool = True,
              workers: int | None = DEFAULT_WORKERS, window: float | None = None,
              extra=None) -> list[RunOutcome]:
    """Every case of `plan` for every design of `controllers` into exp_dir/<design>_<case>/.

    The runs are independent: with `workers` > 1 (None: one per idle core, cores.idle_cores,
    at most one per run) they run in that many processes; each run's numbers do not depend on where it
    ran (tests/test_experiment.py compares the trajectories byte for byte). `extra(design, case)`: fields added to each report. Returns the outcomes in the order
    designs x cases."""
    window = plan.stop_time * WINDOW_FRACTION if window is None else window
    tasks = [RunTask(design, case.name, Path(fmus["plant"]), Path(fmus[design]),
                     Path(exp_dir) / f"{design}_{case.name}", case.reference, case.disturbance,
                     plan.options, continuous, window,
                     dict(extra(design, case) if extra else {"design": design, "case": case.name}))
             for design in controllers for case in plan.cases]
    if workers is None:
        workers = min(len(tasks), idle_cores(), MAX_WORKERS)
    if workers <= 1 or len(tasks) <= 1:
        return [_run_task(t, plant, controllers[t.design], progress) for t in tasks]
    with WorkerPool(min(workers, len(tasks))) as pool:   # an interrupt kills the workers
        futures = [pool.submit(_run_task, t, plant, controllers[t.design], False) for t in tasks]
        return [f.result() for f in futures]


# ------------------------------------------------------------------------------------------
# any model's experiment
# ------------------------------------------------------------------------------------------

class Judge:
    """How the runs of an experiment are checked, drawn and summarized: any model's (this
    class: relative tolerances, the last quarter of the run, one figure per case) or the
    paper's (`paper.PaperJudge`). The run, collect, check and summary steps are
    `run_experiment`'s, the same for both."""

    kind = "model"

    def window(self, plan: ExperimentPlan) -> float:
        """The last seconds of max |e| and peak-to-peak e."""
        return plan.stop_time * WINDOW_FRACTION

    def run_fields(self, design: Design, case: RunCase) -> dict:
        """What names a run in its report and in the summary."""
        return {"design": design.name, "case": case.name}

    def check(self, report: dict, result: CoSimResult, plant: Plant, plan: ExperimentPlan,
              design: Design, case: RunCase) -> None:  # noqa: ARG002
        add_checks(report, result, plant, plan.step_size, max_excursion=plan.max_excursion)

    def figures(self, plant: Plant, plan: ExperimentPlan,
                controllers: Mapping[str, RealizedController], outcomes: Sequence[RunOutcome],  # noqa: ARG002
                exp_dir: Path) -> list[Path]:
        return _figures(plant, plan, outcomes, exp_dir)

    def summary(self, plant: Plant, plan: ExperimentPlan, runs: list[dict]) -> dict:  # noqa: ARG002
        """The summary's fields of this kind of experiment."""
        bound = (f"{plan.max_excursion:g} (the model's max_excursion)" if plan.max_excursion is not None
                 else f"{MAX_EXCURSION_FACTOR:g} x the span")
        return {"model": plant.name, "source": plant.source_name,
                "tracks_rule": f"max|e| over the last quarter <= {TRACK_TOL * 100:g} % of the "
                               f"reference's span and peak |e| after the reference change <= {bound}",
                "experiment": {"declared": plan.declared, "note": plan.note,
                               "max_excursion": plan.max_excursion,
                               "stop_time": plan.stop_time, "step_size": plan.step_size,
                               "cases": {c.name: {"reference": [s.description for s in c.reference],
                                                  "disturbance": [s.description for s in c.disturbance]}
                                         for c in plan.cases}}}


MODEL_JUDGE = Judge()


def run_experiment(plant: Plant, fmus: Mapping[str, Path],
                   controllers: Mapping[str, RealizedController], out_dir: Path,
                   plan: ExperimentPlan, *,
                   progress: bool | None = None, continuous: bool = True,
                   workers: int | None = DEFAULT_WORKERS, judge: Judge = MODEL_JUDGE) -> dict:
    """Run `plan` (see `generator.experiment.cases.experiment_plan`) for every design, check
    and judge each run (`judge`: any model's, or the paper's), draw the figures, write
    out_dir/experiment/summary.json and return the summary."""
    exp_dir = Path(out_dir) / "experiment"
    for message in saturation_warnings(plant, plan):    # before the run: it cannot settle
        warnings.warn(message, stacklevel=2)
    cases = {c.name: c for c in plan.cases}
    outcomes = run_cases(plant, fmus, controllers, exp_dir, plan, progress=progress,
                         continuous=continuous, workers=workers, window=judge.window(plan),
                         extra=lambda design, case: judge.run_fields(controllers[design].design, case))
    runs, errors = [], []
    for o in outcomes:
        design, case = controllers[o.task.design].design, cases[o.task.case]
        if o.report is None:
            errors.append(f"{o.task.design}_{o.task.case}: {o.error}")
            runs.append({**judge.run_fields(design, case), "complete": False, "error": o.error})
            continue
        judge.check(o.report, o.result, plant, plan, design, case)
        write_json(o.task.out_dir / "report.json", o.report)
        runs.append(o.report)
    figures = judge.figures(plant, plan, controllers, outcomes, exp_dir)
    passed = all(r.get("complete") for r in runs) and all(
        c is not False for r in runs for c in r.get("checks", {}).values())
    summary = {
        "kind": judge.kind, **judge.summary(plant, plan, runs),
        "gamma": {d: float(c.incremental.gamma) for d, c in controllers.items()},
        "runs": runs, "figures": [str(f) for f in figures], "passed": bool(passed),
        "errors": errors, "step_size": plan.step_size, "stop_time": plan.stop_time,
        "mode": plan.options.mode, "out_dir": str(exp_dir)}
    write_json(exp_dir / "summary.json", summary)
    return summary


def output_scale(result: CoSimResult, outputs: Sequence[str], references: Sequence[str], *,
                 until: float | None = None) -> float:
    """The size of a run's signals, the scale of its relative tolerances: max |r|, |y| (over
    t <= until when given)."""
    keys = [f"plant.{y}" for y in outputs] + [f"controller.{r}" for r in references]
    n = len(result.time) if until is None else int(np.count_nonzero(result.time <= until))
    return max((float(np.max(np.abs(result[k][:n]))) for k in keys if k in result.values and n),
               default=0.0)


def add_checks(rep: dict, result: CoSimResult, plant: Plant, step_size: float, *,
               max_excursion: float | None = None) -> None:
    """The checks (True/False; they decide the exit status) and verdicts (reported) of a
    completed run of any model's experiment, into rep["checks"] and rep["verdicts"]."""
    m = rep["metrics"]
    checks: dict = {}
    dev = rep.get("deviation") or {}
    wound = rep.get("wound_up")
    if wound is not None:       # compared where two correct implementations can agree
        dev = rep.get("deviation_checked_until") or {}
        rep["checks_window_note"] = (
            f"the controller wound up at t = {wound['time']:.4g} s ({wound['input']}_unsat = "
            f"{wound['u_unsat']:.3g}): beyond that u is decided by the rounding of its state, so "
            f"the comparisons are checked on [0, {wound['time']:.4g}] s and reported after")
    y_names = [o.name for o in plant.outputs]
    scale = output_scale(result, y_names, [reference_input_name(y, len(y_names)) for y in y_names],
                         until=None if wound is None else wound["time"])
    for name, lim in plant.input_limits.items():     # u within [min, max] at every sample
        key = f"controller.{name}"
        if key in result.values and len(result.time):
            checks[f"{name}_within_limits"] = bool(np.min(result[key]) >= lim.min
                                                   and np.max(result[key]) <= lim.max)
    inside = rho_inside(m)
    if inside:
        sd = dev.get("sampled_data")
        if sd is not None:
            tol = SAMPLED_DATA_RTOL * scale
            checks[f"sampled_data_max_dy<={tol:.3g}"] = bool(sd["max_abs_dy"] <= tol)
        ct = dev.get("continuous")
        if ct is not None and continuous_check_applies(step_size):
            tol = CONTINUOUS_RTOL_AT_1E4 * scale
            checks[f"continuous_max_dy<={tol:.3g}"] = bool(ct["max_abs_dy"] <= tol)
        unchecked = unchecked_references(rep, step_size)
        if unchecked:
            rep["unchecked"] = unchecked
    else:
        rep["checks_note"] = ("rho left P: the loop has no guarantee there, its deviations from "
                              "the references are reported, not checked")
    rep["checks"] = checks
    judged = transient(m, max_excursion)
    if wound is not None:
        judged["text"] += (f"; the controller wound up ({wound['input']}_unsat up to "
                           f"{m.get('max_abs_u_unsat', abs(wound['u_unsat'])):.3g})")
    rep["transient"] = judged
    rep["verdicts"] = {"tracks": judged["tracks"], "rho_inside_P": bool(inside)}


def tracks(m: dict, max_excursion: float | None = None) -> bool | None:
    """Settles within TRACK_TOL of the reference's span over the final window and the peak
    |e| after the reference change stays within its bound, for every output (`transient`)."""
    return transient(m, max_excursion)["tracks"]


def settles(m: dict, max_excursion: float | None = None) -> bool | None:
    """Settled (2 % band after the step, until the end) and tracking."""
    t = tracks(m, max_excursion)
    return None if t is None else bool(t and m.get("settling_time") is not None)


def rho_inside(m: dict) -> bool:
    """rho never left P during the run."""
    return m["time_rho_outside"] == 0


def _figures(plant: Plant, plan: ExperimentPlan, outcomes: Sequence[RunOutcome],
             exp_dir: Path) -> list[Path]:
    y_names = [o.name for o in plant.outputs]
    outputs = [(f"plant.{o.name}", _label(o),
                f"controller.{reference_input_name(o.name, len(y_names))}" if o.tracked else None)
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


def unchecked_references(rep: dict, step_size: float) -> list[str]:
    """The references a run would be checked against that failed (their notes): the run's
    comparison with them is not made, so its checks cannot read 'pass'."""
    out = []
    if rep.get("sampled_data_reference_note"):
        out.append(f"sampled-data reference {rep['sampled_data_reference_note']}")
    if rep.get("continuous_reference_note", "").startswith("failed") and continuous_check_applies(step_size):
        out.append(f"continuous reference {rep['continuous_reference_note']}")
    return out


def checks_state(report: dict) -> str:
    """'FAIL' if a check of the run fails; 'info' when no check applies (deviations reported
    only) or a reference it would be checked against failed (`unchecked`); else 'pass'."""
    checks = report.get("checks", {})
    if checks and not all(checks.values()):
        return "FAIL"
    return "info" if not checks or report.get("unchecked") else "pass"


def deviations(report: dict) -> tuple[float | None, float | None]:
    """max |dy| of a run against the sampled-data and the continuous reference (None if absent)."""
    dev = report.get("deviation") or {}
    return ((dev.get("sampled_data") or {}).get("max_abs_dy"),
            (dev.get("continuous") or {}).get("max_abs_dy"))
