"""The worst case of a campaign and its re-runs: the worst of the guarantee's kind (campaign or
search), again at h / 10 (how much of it is the sampled-data implementation), along the worst
pair's segment (rho in P between the ends, the local incremental gain), and its figures."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..errors import BuildError
from .engine import Engine, Task, task_key
from .inputs import CampaignInputs
from .report import plot_ratio_distribution, plot_worst_case, trajectory_table, write_table
from .tasks import compare_engines, evaluate_pair, evaluate_path_point, evaluate_single, trajectories


def worst_case(inputs: CampaignInputs, specs, kinds, search_res,
               search_summary) -> dict | None:
    """The worst case of the guarantee's kind with rho in P (campaign or search); without any
    run inside P, the worst over all runs."""
    kind = inputs.guarantee_kinds[0]
    s = kinds[kind]
    w = s["worst_rho_in_P"] or s["worst_all"]
    cand = None
    if w is not None:
        spec = next(p for p in specs if p.index == w["pair"])
        cand = {"source": "campaign", "kind": kind, "ratio": w["ratio"], "pair": spec,
                "member": w["member"], "rho_in_P": s["worst_rho_in_P"] is not None,
                "summary": {"source": "campaign", "kind": kind, **w}}
        if kind == "velocity":        # one smooth run: its figure is the run of w_a, smooth
            cand.update(pair=None, vector=np.asarray(spec.base), noise_seed=spec.base_seed,
                        smooth=True)
    if search_summary and search_summary.get("best_ratio") is not None and \
            (cand is None or not cand["rho_in_P"] or search_summary["best_ratio"] > cand["ratio"]):
        v = search_res.best_vector
        cand = {"source": "search", "kind": kind, "ratio": search_summary["best_ratio"],
                "pair": search_res.spec(inputs.config, v), "vector": v,
                "noise_seed": search_res.noise_seeds[0], "member": "", "rho_in_P": True,
                "summary": {"source": "search", "kind": kind, "ratio": search_summary["best_ratio"],
                            "parameters": search_summary["best_parameters"]},
                "smooth": kind == "velocity"}
    return cand


def start_worst_runs(engine: Engine, cfg, worst: dict) -> dict:
    """The worst case's last runs started on the workers, so that they run while the client
    draws the ratio distribution: the engine check (`engine_difference`) and the trajectories
    of its figure (`figures`)."""
    if worst["pair"] is not None:
        check = engine.submit(compare_engines, cfg, worst["pair"])
        traj = engine.submit(trajectories, cfg, worst["pair"])
    else:
        check = engine.submit(compare_engines, cfg, None, worst["vector"], worst["noise_seed"])
        traj = engine.submit(trajectories, cfg, None, worst["vector"], worst["noise_seed"],
                             4000, bool(worst.get("smooth")))
    return {"check": check, "trajectories": traj}


def engine_difference(engine: Engine, cfg, worst: dict, started: dict | None = None) -> dict:
    """The worst case's runs again through the compiled engine and the fmpy master (whichever
    ran the campaign): identical bits, else their largest difference."""
    try:
        if started is not None:
            return engine.result(started["check"])
        if worst["pair"] is not None:
            return engine.compute(compare_engines, cfg, worst["pair"])
        return engine.compute(compare_engines, cfg, None, worst["vector"], worst["noise_seed"])
    except BuildError as exc:          # no C compiler on the workers: the fmpy campaign stands
        return {"skipped": str(exc)}


FINER_STEP_FACTOR = 10


def finer_step_check(engine: Engine, inputs: CampaignInputs, fingerprint: str, worst: dict,
                     cache, progress: bool) -> dict:
    """The worst case again with the communication step h / 10 (the same continuous-time
    signals sampled finer): how much of its ratio is the sampled-data implementation."""
    cfg = inputs.config
    h = cfg.signals.step_size / FINER_STEP_FACTOR
    fine = dataclasses.replace(cfg, signals=dataclasses.replace(cfg.signals, step_size=h),
                               norms=cfg.norms.with_step(h))
    if worst["pair"] is not None:
        task = Task(task_key("finer-pair", fingerprint, h, worst["pair"].to_json()),
                    evaluate_pair, (fine, worst["pair"]))
        member = "pair" if worst["kind"] == "incremental" else worst["member"]
    else:
        task = Task(task_key("finer-run", fingerprint, h, worst["vector"], worst["noise_seed"]),
                    evaluate_single, (fine, worst["vector"], worst["noise_seed"]))
        member = "a"
    r = engine.run([task], cache, progress=progress, label=f"worst case at h = {h:g}")[task.key]
    m = r[member]
    return {"step_size": h, "ratio": m["ratio"], "ratio_over_gamma": m["ratio"] / inputs.gamma,
            "ratio_u_interpolated": m["ratio_u_interpolated"], "rho_in_P": m["rho_in_P"],
            "ratio_at_step_size": worst["ratio"]}


PATH_LAMBDAS = (0.0, 0.25, 0.5, 0.75, 1.0)
PATH_DELTA = 1e-3


def path_check(engine: Engine, inputs: CampaignInputs, fingerprint: str, worst: dict, cache,
               progress: bool) -> dict:
    """Along the worst pair's segment w_a -> w_b: is rho in P at every lambda (the incremental
    bound needs it between the two ends too), and the deployed loop's local incremental gain
    (its Gateaux derivative in the pair's direction), which the LPV analysis bounds by gamma."""
    cfg = inputs.config
    pair = worst["pair"]
    tasks = [Task(task_key("path", fingerprint, pair.to_json(), lam, PATH_DELTA),
                  evaluate_path_point, (cfg, pair, lam, PATH_DELTA)) for lam in PATH_LAMBDAS]
    res = engine.run(tasks, cache, progress=progress, label="worst pair's path")
    points = [res[t.key] for t in tasks]
    gains = [p["local_gain"] for p in points if p["complete"]]
    return {"lambdas": list(PATH_LAMBDAS), "delta": PATH_DELTA,
            "rho_in_P_along_path": all(p["rho_in_P"] for p in points),
            "max_rho_along_path": max(p["max_rho"] for p in points),
            "max_local_gain": max(gains) if gains else None,
            "max_local_gain_over_gamma": max(gains) / inputs.gamma if gains else None,
            "points": [{k: p[k] for k in ("lambda", "local_gain", "local_gain_u_interpolated",
                                          "rho_in_P", "max_rho")} for p in points]}


def figures(engine: Engine, inputs: CampaignInputs, rows, worst, search_summary,
            out: Path, started: dict | None = None) -> list[Path]:
    cfg = inputs.config
    title = (f"{inputs.plant.name} {inputs.design.name} ({inputs.preset}, lyapunov "
             f"{inputs.options.get('lyapunov')}, points {inputs.options.get('points')}): "
             f"{sum(1 for r in rows if r['kind'] == 'incremental')} pairs")
    files = [plot_ratio_distribution(rows, inputs.gamma, out / "ratio_distribution.png",
                                     title=title, search=search_summary,
                                     frozen_max=inputs.frozen.get("max_peak"))]
    if worst is None:
        return files
    if started is not None:
        traj = engine.result(started["trajectories"])
    elif worst["pair"] is not None:
        traj = engine.compute(trajectories, cfg, worst["pair"])
    else:
        traj = engine.compute(trajectories, cfg, None, worst["vector"], worst["noise_seed"],
                              4000, bool(worst.get("smooth")))
    what = (f"worst {worst['kind']} ratio {worst['ratio']:.4g} = "
            f"{worst['ratio'] / inputs.gamma:.3f} gamma ({worst['source']}"
            f"{', run ' + worst['member'] if worst['member'] else ''}"
            f"{'' if worst['rho_in_P'] else ', rho leaves P'})")
    onames = [k.split(".", 1)[1] for k in cfg.outputs]
    unames = [k.split(".", 1)[1] for k in cfg.controls]
    rnames = list(inputs.scheduling_names)
    files.append(plot_worst_case(traj, cfg.rho_lower, cfg.rho_upper, out / "worst_case.png",
                                 title=what, output_names=onames, control_names=unames,
                                 scheduling_names=rnames, units=_units(inputs.plant),
                                 scheduling_maps=_maps(inputs)))
    cols, data = trajectory_table(traj, onames, unames, rnames,
                                  [k.split(".", 1)[1] for k in cfg.reference_inputs],
                                  [k.split(".", 1)[1] for k in cfg.disturbance_inputs])
    files.append(write_table(out / "worst_case.csv", cols, data))
    return files


def _units(plant) -> dict[str, str]:
    """The model's unit of each measured output and control input, by name."""
    return {v.name: v.unit or "" for v in (*plant.outputs, *plant.inputs)}


def _maps(inputs: CampaignInputs) -> list[str] | None:
    """rho_k = map(y) as text, for the axis label (rho's unit is its map's)."""
    from ..model.expressions import expression_to_text

    spec = inputs.plant.designs.get(inputs.design.name)
    return [expression_to_text(s.map) for s in spec.scheduling] if spec else None
