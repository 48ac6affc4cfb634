"""The paper's experiment: its checks, figures and claim, on the one experiment path of runner.py.

Experiment (paper, section "Simulation Results", declared in the built-in Duffing's
[experiment]): reference step 0 -> 0.3 at t = 5 s, horizon 20 s, physical input disturbance
d_in = 0 and a constant 6 N from t = 0, for the L2 and the Li2 controller. Each run is
co-simulated from the generated FMUs (runner.py, runs.py) and compared with the two reference
simulations of reference.py. Output under `<out>/experiment/`:

    <design>_d<0|6>/trajectory.csv   time, r, d_in, y, u, rho, x1, x2 (the model's names)
    <design>_d<0|6>/report.json      metrics, deviations from both references, FMI versions, ...
    tracking_no_disturbance.png, tracking_disturbance.png, control_input_disturbance.png,
    process_sensitivity_l2.png, summary.json

What differs from any model's experiment (`PaperJudge`, the hook of `runner.run_experiment`):
the paper's absolute tolerances, a 5 s window, the paper's figures and its claim. The claim
is keyed on the designs' `Design.incremental` and on the cases' disturbances (undisturbed:
both track; disturbed: the non-incremental loop oscillates with rho leaving P, the incremental
one settles with rho inside P), not on design names or the 6 N.

Metrics (of the co-simulation): overshoot and undershoot (the wrong-way excursion) in % of the
step, the peak |e| after the step, 2 % settling time after the step
(time after which |y - r| stays within 2 % of the step height until the end), max |e| and
peak-to-peak e over the last 5 s, min and max raw rho and the time rho spent outside P (a step counts
when rho at its start is outside P: the controller holds rho over the step), range of u.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..designs import Design, class_of, design_of
from ..files import write_json
from ..model.loader import builtin_model
from ..model.plant import Plant
from ..sim.plan import DEFAULT_MODE
from ..synthesis.realization import RealizedController
from .cases import ExperimentPlan, RunCase, experiment_plan
from .plots import plot_sensitivity, plot_time
from .runner import (
    DEFAULT_WORKERS,
    Judge,
    RunOutcome,
    fmt_optional,
    rho_inside,
    run_experiment,
    transient,
    unchecked_references,
)
from .scenario import (
    CONTINUOUS_TOL_AT_1E4,
    OSCILLATION_P2P,
    PAPER,
    SAMPLED_DATA_TOL,
    TRACK_TOL,
    WINDOW,
    continuous_check_applies,
)
from .sensitivity import process_sensitivity


def is_paper_experiment(plant: Plant) -> bool:
    """Whether `plant` is the paper's Duffing with the paper's experiment: the built-in model,
    or a file that says the same (examples/duffing.toml); its runs are then judged by the
    paper's claim."""
    return plant.experiment is not None and plant.to_dict() == builtin_model().to_dict()


def disturbance_of(case: RunCase) -> float:
    """The constant input disturbance of a case of the paper's experiment (N)."""
    return float(case.disturbance[0](0.0)) if case.disturbance else 0.0


class PaperJudge(Judge):
    """The paper's checks (absolute tolerances), window, figures and claim."""

    kind = "paper"

    def window(self, plan: ExperimentPlan) -> float:  # noqa: ARG002
        return WINDOW

    def run_fields(self, design: Design, case: RunCase) -> dict:
        return {"design": design.name, "disturbance_N": disturbance_of(case)}

    def check(self, report: dict, result, plant: Plant, plan: ExperimentPlan, design: Design,  # noqa: ARG002
              case: RunCase) -> None:
        """The acceptance checks of a run (True/False), or absent where only reported."""
        checks = {}
        dev = report.get("deviation") or {}
        # a non-incremental design under a disturbance offset (the L2 run with 6 N oscillates
        # with rho far outside P) is sensitive to the last bits: its deviations are reported only
        sensitive = not design.incremental and disturbance_of(case) != 0
        sd = dev.get("sampled_data")
        if sd is not None and not sensitive:
            checks[f"sampled_data_max_dy<={SAMPLED_DATA_TOL:g}"] = bool(sd["max_abs_dy"] <= SAMPLED_DATA_TOL)
        ct = dev.get("continuous")
        if ct is not None and continuous_check_applies(plan.step_size) and not sensitive:
            checks[f"continuous_max_dy<={CONTINUOUS_TOL_AT_1E4:g}"] = \
                bool(ct["max_abs_dy"] <= CONTINUOUS_TOL_AT_1E4)
        report["checks"] = checks
        unchecked = unchecked_references(report, plan.step_size)
        if unchecked and not sensitive:
            report["unchecked"] = unchecked
        report["transient"] = transient(report["metrics"])    # the figures the claim reads

    def figures(self, plant: Plant, plan: ExperimentPlan,
                controllers: Mapping[str, RealizedController], outcomes: Sequence[RunOutcome],
                exp_dir: Path) -> list[Path]:
        return paper_figures(plant, plan, controllers, outcomes, exp_dir)

    def summary(self, plant: Plant, plan: ExperimentPlan, runs: list[dict]) -> dict:  # noqa: ARG002
        return {"claim": assess_claim({(r["design"], r["disturbance_N"]): r for r in runs}),
                "reference_signal": PAPER.reference}


PAPER_JUDGE = PaperJudge()


def run_paper_experiment(plant: Plant, fmus: dict, controllers: dict, out_dir: Path, *,
                         step_size: float | None = None, stop_time: float | None = None,
                         mode: str = DEFAULT_MODE, progress: bool | None = None,
                         continuous: bool = True, workers: int | None = DEFAULT_WORKERS,
                         plan: ExperimentPlan | None = None) -> dict:
    """The paper's experiment through fmpy: for each design in `controllers` ('l2', 'li2') and
    each case of the built-in Duffing's [experiment] (0 and 6 N), co-simulate fmus['plant']
    with fmus[design], compare with the references, write trajectories, reports, figures and
    summary.json under out_dir/experiment/; returns the summary. Without `plan`,
    `step_size` / `stop_time` / `mode` override the experiment's; `workers`: see
    `runner.run_cases`."""
    if plan is None:
        plan = experiment_plan(plant if plant.experiment is not None else builtin_model(),
                               stop_time=stop_time, step_size=step_size, mode=mode)
    return run_experiment(plant, fmus, controllers, out_dir, plan, progress=progress,
                          continuous=continuous, workers=workers, judge=PAPER_JUDGE)


def paper_figures(plant: Plant, plan: ExperimentPlan, controllers: Mapping[str, RealizedController],
                  outcomes: Sequence[RunOutcome], exp_dir: Path) -> list[Path]:
    """The paper's figures: y without and with the disturbance, u with it, and the process
    sensitivity of the non-incremental design (frozen rho)."""
    cases = {c.name: c for c in plan.cases}
    results = {(o.task.design, disturbance_of(cases[o.task.case])): o.result
               for o in outcomes if o.result is not None}
    quiet = sorted({d for d in map(disturbance_of, plan.cases) if d == 0})
    loud = sorted({d for d in map(disturbance_of, plan.cases) if d != 0})
    figs = []
    for dists, fname, title in ((quiet, "tracking_no_disturbance.png",
                                 "Tracking without input disturbance"),
                                (loud, "tracking_disturbance.png",
                                 "Tracking with a constant {d:g} N input disturbance")):
        for dist in dists[:1]:
            runs = {d: results[(d, dist)] for d in controllers if (d, dist) in results}
            if runs:
                figs.append(plot_time(runs, "plant.y", exp_dir / fname,
                                      title=title.format(d=dist), ylabel="position y [m]",
                                      reference="controller.r"))
    for dist in loud[:1]:
        runs = {d: results[(d, dist)] for d in controllers if (d, dist) in results}
        if runs:
            figs.append(plot_time(runs, "controller.u", exp_dir / "control_input_disturbance.png",
                                  title=f"Control input with a constant {dist:g} N input "
                                        f"disturbance", ylabel="control input u [N]"))
    for name, ctrl in controllers.items():
        # (a --sampled controller has no continuous frozen-rho counterpart)
        if ctrl.design.incremental or not class_of(ctrl).continuous:
            continue
        inc = ctrl.incremental
        rhos = np.linspace(inc.lower[0], inc.upper[0], 5)
        sens = process_sensitivity(plant, ctrl, rhos, np.logspace(-4, 4, 400))
        figs.append(plot_sensitivity(sens, exp_dir / f"process_sensitivity_{name}.png",
                                     color=ctrl.design.color))
        write_json(exp_dir / f"process_sensitivity_{name}.json",
                   {"rho": sens["rho"], "stable": sens["stable"],
                    "dc_gain_m_per_N": sens["dc_gain"],
                    "dc_bound_m_per_N": float(sens["bound"][0]),
                    **{f"predicted_steady_error_{d:g}N_m": [d * g for g in sens["dc_gain"]]
                       for d in loud},
                    "gamma": sens["gamma"]})
    return figs


def _excursion(judged: dict) -> str:
    """'peak |e| after the step 0.3 m (<= 0.6 m)' of a run's transient verdict."""
    row = next(iter(judged["per_output"].values()), None)
    if row is None or row["peak_abs_e_after_change"] is None:
        return "peak |e| after the step n/a"
    return (f"peak |e| after the step {row['peak_abs_e_after_change']:.3g} m "
            f"({'<=' if row['within_bound'] else '>'} {row['bound']:.3g} m)")


def assess_claim(runs: Mapping[tuple[str, float], dict]) -> dict:
    """The paper's claim, decided from the measured metrics of the runs (design name,
    disturbance in N) -> report: without disturbance every design tracks; with a disturbance
    the non-incremental loop (`Design.incremental` false) oscillates strongly with rho leaving
    P while the incremental loop settles with rho inside P. Not assessed unless every design
    ran every case and both kinds of design and of case are there."""
    designs = {name: design_of(name) for name, _ in runs}
    dists = sorted({d for _, d in runs})

    def m(name, dist):
        r = runs.get((name, dist))
        return (r or {}).get("metrics") if r and r.get("complete") else None

    parts, verdicts, expected = [], {}, 0
    for name in designs:
        for dist in (d for d in dists if d == 0):
            expected += 1
            mm = m(name, dist)
            if mm is None:
                continue
            tol = TRACK_TOL * abs(mm["step_height"] or 1.0)
            judged = transient(mm)
            ok = bool(judged["tracks"])
            verdicts[f"{name}_tracks_without_disturbance"] = ok
            parts.append(f"{name}, 0 N: max|e| over the last {WINDOW:g} s = "
                         f"{mm['max_abs_e_last']:.3g} m ({'<=' if judged['settles'] else '>'} "
                         f"{tol:.3g} m), overshoot {fmt_optional(mm['overshoot_percent'], '.1f')} %, "
                         f"undershoot {fmt_optional(mm.get('undershoot_percent'), '.1f')} %, "
                         f"{_excursion(judged)}, settling time "
                         f"{fmt_optional(mm['settling_time'], '.2f')} s")
    for dist in (d for d in dists if d != 0):
        for name, design in designs.items():
            expected += 2
            mm = m(name, dist)
            if mm is None:
                continue
            inside = rho_inside(mm)
            if not design.incremental:
                p2p_tol = OSCILLATION_P2P * abs(mm["step_height"] or 1.0)
                osc = (mm.get("peak_to_peak_e_after_step") or 0.0) >= p2p_tol
                verdicts[f"{name}_oscillates_with_{dist:g}N"] = osc
                verdicts[f"{name}_rho_leaves_P_with_{dist:g}N"] = not inside
                parts.append(f"{name}, {dist:g} N: peak-to-peak e after the step = "
                             f"{mm.get('peak_to_peak_e_after_step') or 0.0:.3g} m "
                             f"({'>=' if osc else '<'} {p2p_tol:.3g} m), over the last "
                             f"{WINDOW:g} s {mm['peak_to_peak_e_last']:.3g} m, max rho = "
                             f"{mm['max_rho']:.3g}, rho outside P for {mm['time_rho_outside']:.3g} s, "
                             f"u in [{mm['u_min']:.3g}, {mm['u_max']:.3g}] N")
            else:
                judged = transient(mm)
                settles = mm["settling_time"] is not None and bool(judged["tracks"])
                verdicts[f"{name}_settles_with_{dist:g}N"] = settles
                verdicts[f"{name}_rho_inside_P_with_{dist:g}N"] = inside
                parts.append(f"{name}, {dist:g} N: settling time "
                             f"{fmt_optional(mm['settling_time'], '.2f')} s, max|e| over the last "
                             f"{WINDOW:g} s = {mm['max_abs_e_last']:.3g} m, {_excursion(judged)}, "
                             f"rho in [{fmt_optional(mm.get('min_rho'), '.3g')}, {mm['max_rho']:.3g}] "
                             f"({'inside' if inside else 'outside'} P), u in "
                             f"[{mm['u_min']:.3g}, {mm['u_max']:.3g}] N")
    kinds = {d.incremental for d in designs.values()}
    complete = (len(verdicts) == expected and kinds == {True, False}
                and any(d == 0 for d in dists) and any(d != 0 for d in dists))
    reproduced = complete and all(verdicts.values())
    if reproduced:
        loud = " and ".join(f"{d:g} N" for d in dists if d != 0)
        head = ("The paper's claim is reproduced: without disturbance both controllers track; "
                f"with {loud} the L2 loop oscillates with rho leaving P, the Li2 loop settles "
                "with rho inside P.")
    elif not complete:
        head = "The paper's claim could not be assessed (runs missing or incomplete)."
    else:
        failed = ", ".join(k for k, v in verdicts.items() if not v)
        head = f"The measured numbers disagree with the paper's claim on: {failed}."
    return {"reproduced": reproduced, "verdicts": verdicts, "statement": head,
            "evidence": parts}
