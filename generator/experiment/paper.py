"""The paper's experiment through fmpy, its checks, figures and claim.

Experiment (paper, section "Simulation Results", declared in the built-in Duffing's
[experiment]): reference step 0 -> 0.3 at t = 5 s, horizon 20 s, physical input disturbance
d_in = 0 and a constant 6 N from t = 0, for the L2 and the Li2 controller. Each run is
co-simulated from the generated FMUs (runner.py, runs.py) and compared with the two reference
simulations of reference.py. Output under `<out>/experiment/`:

    <design>_d<0|6>/trajectory.csv   time, r, d_in, y, u, rho, x1, x2 (the model's names)
    <design>_d<0|6>/report.json      metrics, deviations from both references, FMI versions, ...
    tracking_no_disturbance.png, tracking_disturbance.png, control_input_disturbance.png,
    process_sensitivity_l2.png, summary.json

Metrics (of the co-simulation): overshoot in % of the step, 2 % settling time after the step
(time after which |y - r| stays within 2 % of the step height until the end), max |e| and
peak-to-peak e over the last 5 s, max raw rho and the time rho spent outside P (a step counts
when rho at its start is outside P: the controller holds rho over the step), range of u.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from ..designs import Design
from ..files import write_json
from ..model.loader import builtin_model
from ..model.plant import Plant
from .cases import ExperimentPlan, experiment_plan
from .plots import plot_sensitivity, plot_time
from .runner import DEFAULT_WORKERS, checks_state, deviations, fmt_optional, run_cases
from .scenario import (
    CONTINUOUS_TOL_AT_1E4,
    OSCILLATION_P2P,
    PAPER,
    SAMPLED_DATA_TOL,
    TRACK_TOL,
    WINDOW,
)
from .sensitivity import process_sensitivity


def is_paper_experiment(plant: Plant) -> bool:
    """Whether `plant` is the paper's Duffing with the paper's experiment: the built-in model,
    or a file that says the same (examples/duffing.toml); its runs are then judged by the
    paper's claim."""
    return plant.experiment is not None and plant.to_dict() == builtin_model().to_dict()


def run_paper_experiment(plant: Plant, fmus: dict, controllers: dict, out_dir: Path, *,
                         step_size: float | None = None, stop_time: float | None = None,
                         mode: str = "gauss-seidel", progress: bool | None = None,
                         continuous: bool = True, workers: int | None = DEFAULT_WORKERS,
                         plan: ExperimentPlan | None = None) -> dict:
    """The paper's experiment through fmpy: for each design in `controllers` ('l2', 'li2') and
    each case of the built-in Duffing's [experiment] (0 and 6 N), co-simulate fmus['plant']
    with fmus[design], compare with the references, write trajectories, reports, figures and
    summary.json under out_dir/experiment/; returns the summary (see `format_summary_table`).
    `step_size` / `stop_time` override the experiment's; `workers`: see `runner.run_cases`."""
    exp_dir = Path(out_dir) / "experiment"
    if plan is None:
        plan = experiment_plan(plant if plant.experiment is not None else builtin_model(),
                               stop_time=stop_time, step_size=step_size, mode=mode)
    dist_of = {c.name: float(c.disturbance[0](0.0)) for c in plan.cases}
    outcomes = run_cases(plant, fmus, controllers, exp_dir, plan, mode=mode, progress=progress,
                         continuous=continuous, workers=workers, window=WINDOW,
                         extra=lambda design, case: {"design": design,
                                                     "disturbance_N": dist_of[case.name]})
    runs: dict[tuple[str, float], dict] = {}
    results = {}
    errors = []
    for o in outcomes:
        design, dist = o.task.design, dist_of[o.task.case]
        if o.report is None:
            errors.append(f"{design}_{o.task.case}: {o.error}")
            runs[(design, dist)] = {"design": design, "disturbance_N": dist,
                                    "complete": False, "error": o.error}
            continue
        results[(design, dist)] = o.result
        _add_checks(o.report, controllers[design].design, dist, plan.step_size)
        write_json(o.task.out_dir / "report.json", o.report)
        runs[(design, dist)] = o.report

    figures = _figures(plant, controllers, results, exp_dir)
    claim = assess_claim(runs)
    passed = all(r.get("complete") for r in runs.values()) and all(
        c is not False for r in runs.values() for c in r.get("checks", {}).values())
    summary = {"kind": "paper", "runs": list(runs.values()), "claim": claim, "figures": [str(f) for f in figures],
               "passed": bool(passed), "errors": errors, "step_size": plan.step_size,
               "stop_time": plan.stop_time, "mode": mode, "reference_signal": PAPER.reference,
               "gamma": {d: float(c.incremental.gamma) for d, c in controllers.items()},
               "out_dir": str(exp_dir)}
    write_json(exp_dir / "summary.json", summary)
    return summary


def _add_checks(rep: dict, design: Design, dist: float, step_size: float) -> None:
    """The acceptance checks of a run (True/False), or absent where only reported."""
    checks = {}
    dev = rep.get("deviation") or {}
    sd = dev.get("sampled_data")
    # a non-incremental design under a disturbance offset (the L2 run with 6 N oscillates with
    # rho far outside P) is sensitive to the last bits: its deviations are reported only
    sensitive = not design.incremental and dist != 0
    if sd is not None and not sensitive:
        checks[f"sampled_data_max_dy<={SAMPLED_DATA_TOL:g}"] = bool(sd["max_abs_dy"] <= SAMPLED_DATA_TOL)
    ct = dev.get("continuous")
    if ct is not None and step_size <= 1e-4 * (1 + 1e-9) and not sensitive:
        checks[f"continuous_max_dy<={CONTINUOUS_TOL_AT_1E4:g}"] = \
            bool(ct["max_abs_dy"] <= CONTINUOUS_TOL_AT_1E4)
    rep["checks"] = checks


def _figures(plant, controllers, results, exp_dir: Path) -> list[Path]:
    figs = []
    for dist, fname, title in ((0.0, "tracking_no_disturbance.png",
                                "Tracking without input disturbance"),
                               (6.0, "tracking_disturbance.png",
                                "Tracking with a constant 6 N input disturbance")):
        runs = {d: results[(d, dist)] for d in controllers if (d, dist) in results}
        if runs:
            figs.append(plot_time(runs, "plant.y", exp_dir / fname, title=title,
                                  ylabel="position $y$ [m]", reference="controller.r"))
    runs = {d: results[(d, 6.0)] for d in controllers if (d, 6.0) in results}
    if runs:
        figs.append(plot_time(runs, "controller.u", exp_dir / "control_input_disturbance.png",
                              title="Control input with a constant 6 N input disturbance",
                              ylabel="control input $u$ [N]"))
    if "l2" in controllers:
        inc = controllers["l2"].incremental
        rhos = np.linspace(inc.lower[0], inc.upper[0], 5)
        sens = process_sensitivity(plant, controllers["l2"], rhos, np.logspace(-4, 4, 400))
        figs.append(plot_sensitivity(sens, exp_dir / "process_sensitivity_l2.png"))
        write_json(exp_dir / "process_sensitivity_l2.json",
                   {"rho": sens["rho"], "stable": sens["stable"],
                    "dc_gain_m_per_N": sens["dc_gain"],
                    "dc_bound_m_per_N": float(sens["bound"][0]),
                    "predicted_steady_error_6N_m": [6.0 * g for g in sens["dc_gain"]],
                    "gamma": sens["gamma"]})
    return figs


def assess_claim(runs: Mapping[tuple[str, float], dict]) -> dict:
    """The paper's claim, decided from the measured metrics: without disturbance both track;
    with 6 N the L2 loop oscillates strongly with rho leaving P while the Li2 loop settles with
    rho inside P."""
    def m(design, dist):
        r = runs.get((design, dist))
        return (r or {}).get("metrics") if r and r.get("complete") else None

    parts, verdicts = [], {}
    for design in ("l2", "li2"):
        mm = m(design, 0.0)
        if mm is None:
            continue
        tol = TRACK_TOL * abs(mm["step_height"] or 1.0)
        ok = mm["max_abs_e_last"] <= tol
        verdicts[f"{design}_tracks_without_disturbance"] = ok
        parts.append(f"{design}, 0 N: max|e| over the last {WINDOW:g} s = "
                     f"{mm['max_abs_e_last']:.3g} m ({'<=' if ok else '>'} {tol:.3g} m), "
                     f"overshoot {fmt_optional(mm['overshoot_percent'], '.1f')} %, settling time "
                     f"{fmt_optional(mm['settling_time'], '.2f')} s")
    mm = m("l2", 6.0)
    if mm is not None:
        p2p_tol = OSCILLATION_P2P * abs(mm["step_height"] or 1.0)
        osc = (mm.get("peak_to_peak_e_after_step") or 0.0) >= p2p_tol
        leaves = mm["time_rho_outside"] > 0
        verdicts["l2_oscillates_with_6N"] = osc
        verdicts["l2_rho_leaves_P_with_6N"] = leaves
        parts.append(f"l2, 6 N: peak-to-peak e after the step = "
                     f"{mm.get('peak_to_peak_e_after_step') or 0.0:.3g} m ({'>=' if osc else '<'} "
                     f"{p2p_tol:.3g} m), over the last {WINDOW:g} s {mm['peak_to_peak_e_last']:.3g} m, "
                     f"max rho = {mm['max_rho']:.3g}, rho outside P for "
                     f"{mm['time_rho_outside']:.3g} s, u in [{mm['u_min']:.3g}, {mm['u_max']:.3g}] N")
    mm = m("li2", 6.0)
    if mm is not None:
        tol = TRACK_TOL * abs(mm["step_height"] or 1.0)
        settles = mm["settling_time"] is not None and mm["max_abs_e_last"] <= tol
        inside = mm["time_rho_outside"] == 0
        verdicts["li2_settles_with_6N"] = settles
        verdicts["li2_rho_inside_P_with_6N"] = inside
        parts.append(f"li2, 6 N: settling time {fmt_optional(mm['settling_time'], '.2f')} s, max|e| over "
                     f"the last {WINDOW:g} s = {mm['max_abs_e_last']:.3g} m, max rho = "
                     f"{mm['max_rho']:.3g} ({'inside' if inside else 'outside'} P), u in "
                     f"[{mm['u_min']:.3g}, {mm['u_max']:.3g}] N")
    reproduced = len(verdicts) == 6 and all(verdicts.values())
    if reproduced:
        head = ("The paper's claim is reproduced: without disturbance both controllers track; "
                "with 6 N the L2 loop oscillates with rho leaving P, the Li2 loop settles with "
                "rho inside P.")
    elif len(verdicts) < 6:
        head = "The paper's claim could not be assessed (runs missing or incomplete)."
    else:
        failed = ", ".join(k for k, v in verdicts.items() if not v)
        head = f"The measured numbers disagree with the paper's claim on: {failed}."
    return {"reproduced": reproduced, "verdicts": verdicts, "statement": head,
            "evidence": parts}


def format_summary_table(summary: dict) -> str:
    """One line per run (the `generate` command prints it)."""
    head = (f"{'run':<9} {'checks':<6} {'overshoot':>9} {'t_settle':>8} {'max|e|5s':>9} "
            f"{'p2p e 5s':>9} {'max rho':>8} {'t out P':>7} {'u range [N]':>17} "
            f"{'|dy| (b)':>9} {'|dy| (a)':>9}")
    lines = [f"paper's experiment: reference {summary.get('reference_signal')}, "
             f"{summary.get('stop_time'):g} s, h = {summary.get('step_size'):g} s, "
             f"{summary.get('mode')}", head, "-" * len(head)]
    for r in summary["runs"]:
        name = f"{r['design']}_d{r['disturbance_N']:g}"
        if not r.get("complete"):
            lines.append(f"{name:<9} FAIL {r.get('error')}")
            continue
        m = r["metrics"]
        db, da = deviations(r)
        ok = checks_state(r)
        lines.append(
            f"{name:<9} {ok:<6} {fmt_optional(m['overshoot_percent'], '8.1f') + '%':>9} "
            f"{fmt_optional(m['settling_time'], '7.2f') + ('s' if m['settling_time'] is not None else ''):>8} "
            f"{m['max_abs_e_last']:9.2e} {m['peak_to_peak_e_last']:9.2e} {m['max_rho']:8.3g} "
            f"{m['time_rho_outside']:6.2f}s {'[' + format(m['u_min'], '.3g') + ', ' + format(m['u_max'], '.3g') + ']':>17} "
            f"{fmt_optional(db, '9.1e'):>9} {fmt_optional(da, '9.1e'):>9}")
    claim = summary.get("claim") or {}
    if claim:
        lines.append(claim["statement"])
        lines += [f"  {e}" for e in claim.get("evidence", [])]
    lines.append(f"figures: {summary.get('out_dir')}")
    lines.append("comparisons: " + ("passed" if summary.get("passed") else "FAILED"))
    return "\n".join(lines)
