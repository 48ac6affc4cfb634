"""`run_campaign`: the whole verification campaign, from the inputs to the outputs in DIR.

Order: every input is checked first (options, model/FMU/JSON consistency, parameter ranges, the
scheduler's reachability), so a bad input writes nothing; then the random pairs, the optional
worst-case search and parameter Monte Carlo run on the engine; then campaign.csv, search.csv,
montecarlo.csv, summary.json, the figures and worst_case.csv are written (each atomically;
DIR/tasks/ holds one result per task key so that a rerun resumes).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..designs import DEFAULT_DESIGN, Design
from ..errors import BuildError, CampaignError, LpvFmuError
from ..files import check_output_folder, write_json
from ..interop.engine_c import ENGINES
from .engine import (
    TASKS_DIR,
    Engine,
    ResultCache,
    Task,
    check_scheduler_address,
    environment_note,
    task_key,
)
from .inputs import CampaignInputs, load_inputs
from .montecarlo import ParameterRange, parse_parameter_ranges, sample_parameters, scenarios, verdicts
from .options import (
    DEFAULT_SAMPLES,
    DEFAULT_SEARCH_BUDGET,
    DEFAULT_STEP_SIZE,
    DEFAULT_STOP_TIME,
    MAX_PAIRS,
    MAX_SAMPLES,
    MAX_SEARCH_BUDGET,
    MAX_SEED,
    MAX_WORKERS,
    MIN_SEARCH_BUDGET,
)
from .report import (
    KINDS,
    METRIC_COLUMNS,
    applies,
    plot_ratio_distribution,
    plot_worst_case,
    summarize_kind,
    trajectory_table,
    velocity_verdict,
    verdict,
    write_csv,
    write_table,
)
from .search import SearchResult, probe_vectors, search_bounds, worst_case_search
from .signals import PairSpec, random_pair
from .tasks import (
    VELOCITY_SHIFTS,
    compare_engines,
    evaluate_pair,
    evaluate_path_point,
    evaluate_sample,
    evaluate_single,
    evaluate_velocity,
    trajectories,
)


@dataclass(frozen=True, eq=False)
class CampaignResult:
    """What `run_campaign` wrote and measured; `summary` is summary.json's content."""

    out_dir: Path
    summary: dict
    rows: list
    files: tuple[Path, ...]

    @property
    def verdict(self) -> str:
        return self.summary["verdict"]["text"]

    @property
    def passed(self) -> bool | None:
        """True/False where the guarantee is tested (any or bounded rate), None otherwise."""
        return self.summary["verdict"]["passed"]


def run_campaign(*, model: str | Path | None = None, fmus_dir: str | Path = "fmus",
                 design: str | Design = DEFAULT_DESIGN, pairs: int, workers: int | None = None,
                 scheduler: str | None = None, search: bool = False,
                 search_kind: str | None = None,
                 search_budget: int = DEFAULT_SEARCH_BUDGET, parameters: str | None = None,
                 samples: int = DEFAULT_SAMPLES, seed: int = 0,
                 stop_time: float = DEFAULT_STOP_TIME, step_size: float = DEFAULT_STEP_SIZE,
                 reference_max: float | Sequence[float] | None = None,
                 disturbance_max: float | Sequence[float] | None = None,
                 out_dir: str | Path, progress: bool = True, engine: str = "c") -> CampaignResult:
    """Measure the closed loop's gains through the FMUs in `fmus_dir`.

    Parameters
    ----------
    model : model file (TOML), or None for the built-in Duffing oscillator; the FMUs and the
        controller JSON in `fmus_dir` must have been generated from it.
    design : 'l2' or 'li2'.
    pairs : number of random signal pairs (each: two runs from rest, two 'gain' rows and one
        'incremental' row of campaign.csv).
    workers : local worker processes (default: the CPU count); with `scheduler`, the number
        of the cluster's workers to wait for (default: at least one).
    scheduler : address of an existing Dask scheduler (tcp://HOST:PORT); None: a LocalCluster.
    search : also run the worst-case search (differential evolution, at most `search_budget`
        evaluations) on the kind of ratio the guarantee is about.
    search_kind : 'gain', 'velocity' or 'incremental': the search's kind, which must be one the
        design's guarantee record bounds (CampaignError otherwise); None: the guaranteed kind.
    parameters : Monte Carlo ranges of the plant parameters, e.g. "m=±20%,k2=4:6"; `samples`
        samples, each running the paper's experiment with and without disturbance.
    seed : the campaign's seed (pairs, search and samples are deterministic functions of it).
    stop_time, step_size : horizon and communication step of every run.
    reference_max, disturbance_max : bounds of the signal class (default: see signals.py).
    out_dir : output folder DIR.
    progress : a progress bar on stderr.
    engine : 'c' (the compiled co-simulation engine, interop/engine_c.py) or 'fmpy' (the
        master of sim/master.py); the worst case is re-run through both and their difference
        recorded (summary.json "engine_check").

    Returns
    -------
    CampaignResult

    Examples
    --------
    >>> res = run_campaign(fmus_dir="fmus", design="li2", pairs=200, search=True,
    ...                    out_dir="campaign_li2")                       # doctest: +SKIP
    >>> print(res.verdict)                                               # doctest: +SKIP
    """
    t_start = time.perf_counter()
    _check_counts(pairs=pairs, workers=workers, search_budget=search_budget, samples=samples,
                  seed=seed)
    if engine not in ENGINES:
        raise CampaignError(f"--engine: unknown engine '{engine}' (use {' or '.join(ENGINES)})")
    if scheduler:
        check_scheduler_address(scheduler)
    inputs = load_inputs(model=model, fmus_dir=fmus_dir, design=design, stop_time=stop_time,
                         step_size=step_size, reference_max=reference_max,
                         disturbance_max=disturbance_max)
    if search_kind is not None and search_kind not in inputs.guarantee_kinds:
        raise CampaignError(
            f"--search {search_kind}: design '{inputs.design.name}' guarantees "
            f"{inputs.record.kind if inputs.record else inputs.guarantee_kinds} "
            f"({', '.join(inputs.guarantee_kinds)} ratio), not the {search_kind} ratio: that "
            f"one is not guaranteed by this realization (use --search alone)")
    inputs = dataclasses.replace(inputs, config=dataclasses.replace(inputs.config, engine=engine))
    ranges = parse_parameter_ranges(parameters, inputs.plant.parameters,
                                    bounds=inputs.plant.parameter_bounds)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CampaignError(f"--out: '{out}' exists and is not a folder")
    try:
        check_output_folder(out)      # writable (a full disk, a read-only file system) before the runs
    except LpvFmuError as exc:
        raise CampaignError(f"--out {exc}") from None
    engine = Engine.start(workers=workers, scheduler=scheduler, files=inputs.files)
    try:
        return _campaign(engine, inputs, ranges, out, pairs=pairs, search=search,
                         search_kind=search_kind,
                         search_budget=search_budget, samples=samples, seed=seed,
                         progress=progress, t_start=t_start)
    finally:
        engine.close()


def _velocity_bounds(inputs: CampaignInputs) -> tuple[float, float]:
    """(gamma, the sampled-data norm at the campaign's step): the velocity search's scales."""
    sd = (inputs.sampled or {}).get("max")
    return float(inputs.gamma), float(sd if sd else inputs.gamma)


def _check_counts(**values) -> None:
    limits = {"pairs": (1, MAX_PAIRS), "workers": (1, MAX_WORKERS),
              "search_budget": (MIN_SEARCH_BUDGET, MAX_SEARCH_BUDGET),
              "samples": (1, MAX_SAMPLES), "seed": (0, MAX_SEED)}
    for name, v in values.items():
        if v is None and name == "workers":
            continue
        low, high = limits[name]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise CampaignError(f"--{name.replace('_', '-')}: must be an integer >= "
                                f"{low}, got {v!r}")
        if v > high:
            raise CampaignError(f"--{name.replace('_', '-')}: {v} is more than the limit {high} "
                                f"(docs/campaign.md, Limits)")


def config_fingerprint(inputs: CampaignInputs) -> str:
    """What a task's result depends on besides its spec (part of every task key)."""
    cfg = inputs.config
    tf = lambda tfs: [[list(t.num), list(t.den)] for t in tfs]   # noqa: E731
    return task_key("config", cfg.plant_fmu, cfg.controller_fmu, list(cfg.connections),
                    cfg.signals.describe(), list(cfg.rho_lower), list(cfg.rho_upper),
                    tf(inputs.plant.wiring.W1), tf(inputs.plant.wiring.W2),
                    cfg.norms.disturbance_map)


def _campaign(engine: Engine, inputs: CampaignInputs, ranges: Sequence[ParameterRange],
              out: Path, *, pairs: int, search: bool, search_budget: int, samples: int,
              search_kind: str | None = None,
              seed: int, progress: bool, t_start: float) -> CampaignResult:
    cfg = inputs.config
    cache = ResultCache(out / TASKS_DIR)
    fingerprint = config_fingerprint(inputs)
    specs = [random_pair(cfg.signals, seed, i) for i in range(pairs)]
    tasks = [Task(task_key("pair", fingerprint, s.to_json()), evaluate_pair, (cfg, s))
             for s in specs]
    # the velocity ratio: the smooth version of each pair's first signal, one run, its
    # time-shift pairs (tasks.velocity_metrics)
    vtasks = [Task(task_key("velocity", fingerprint, s.to_json(), list(VELOCITY_SHIFTS)),
                   evaluate_velocity, (cfg, s.base, s.base_seed)) for s in specs]
    t0 = time.perf_counter()
    results = engine.run(tasks + vtasks, cache, progress=progress, label="campaign")
    campaign_time = time.perf_counter() - t0
    rows = campaign_rows(inputs, specs, tasks, results, seed)
    rows += velocity_rows(inputs, specs, vtasks, results, seed)
    kinds = {k: summarize_kind(rows, k, inputs.gamma) for k in KINDS}
    files: list[Path] = []

    search_summary, search_res = None, None
    if search:
        kind = search_kind or inputs.guarantee_kinds[0]
        t1 = time.perf_counter()
        search_res = worst_case_search(engine, cfg, fingerprint, kind, budget=search_budget,
                                       velocity_bounds=_velocity_bounds(inputs),
                                       seed=seed, seeds=search_seeds(cfg, rows, specs, kind),
                                       probes=probe_vectors(cfg, kind, inputs.frozen),
                                       cache=cache, progress=progress)
        search_summary = summarize_search(inputs, search_res, time.perf_counter() - t1)
        files.append(write_csv(out / "search.csv", *search_rows(inputs, search_res)))

    mc_summary = None
    if ranges:
        t2 = time.perf_counter()
        mc_rows, mc_summary = run_montecarlo(engine, inputs, fingerprint, ranges, samples=samples,
                                             seed=seed, cache=cache, progress=progress)
        mc_summary["wall_time"] = time.perf_counter() - t2
        files.append(write_csv(out / "montecarlo.csv", _mc_columns(mc_rows), mc_rows))

    worst = worst_case(inputs, specs, kinds, search_res, search_summary)
    finer = None
    if worst is not None and worst["rho_in_P"] and worst["kind"] != "velocity":
        finer = finer_step_check(engine, inputs, fingerprint, worst, cache, progress)
        worst["summary"]["finer_step"] = finer
    path = None
    if worst is not None and worst["rho_in_P"] and worst["kind"] == "incremental":
        path = path_check(engine, inputs, fingerprint, worst, cache, progress)
        worst["summary"]["path"] = path
    engine_check = None
    if worst is not None:
        engine_check = engine_difference(engine, cfg, worst)
        worst["summary"]["engine_check"] = engine_check
    if inputs.guarantee_kinds == ("velocity",):
        decision = velocity_verdict(inputs.design.name, inputs.gamma, rows, search_summary,
                                    inputs.rate_scope, inputs.sampled, inputs.config)
    elif inputs.guarantee_kinds == ("gain",) and inputs.sampled:
        # an L2 gain: interpolated against gamma, held at frozen rho against the sampled-data
        # norm (issue 16 item 4), the worst case at h / 10 beside it
        decision = velocity_verdict(inputs.design.name, inputs.gamma, rows, search_summary,
                                    inputs.rate_scope, inputs.sampled, inputs.config, kind="gain",
                                    label="L2 gain")
        if finer and finer.get("ratio") is not None:
            decision["text"] += (f"; the worst case at h = {finer['step_size']:g}: "
                                 f"{finer['ratio_over_gamma']:.3f} gamma (at the campaign's step "
                                 f"{finer['ratio_at_step_size'] / inputs.gamma:.3f})")
    elif inputs.design.structure == "injection" and inputs.sampled:
        # li2x (issue 17): each kind against the bound that applies to it, as for velocity
        parts = [velocity_verdict(inputs.design.name, inputs.gamma, rows, search_summary,
                                  inputs.rate_scope, inputs.sampled, inputs.config, kind=k)
                 for k in inputs.guarantee_kinds]
        decision = dict(parts[0], passed=None if parts[0]["passed"] is None
                        else all(p["passed"] for p in parts),
                        respects_gamma=all(p["respects_gamma"] for p in parts),
                        exceeded=[e for p in parts for e in p["exceeded"]],
                        text=" | ".join(p["text"] for p in parts), by_kind=parts)
    else:
        decision = verdict(inputs.design, inputs.gamma, kinds, search_summary,
                           inputs.guarantee_kinds, inputs.rate_scope, finer, path)
    decision["not_guaranteed"] = {
        k: f"{k} ratio: not guaranteed by this realization ({inputs.record.kind})"
        for k in KINDS if k not in inputs.guarantee_kinds} if inputs.record else {}
    files += figures(engine, inputs, rows, worst, search_summary, out)
    per_run = [r["sim_time"] for r in rows if r["kind"] == "gain" and r.get("complete")]
    summary = {
        "model": inputs.plant.name, "model_source": inputs.plant.source_name,
        "design": inputs.design.name, "preset": inputs.preset, "options": dict(inputs.options),
        "gamma": inputs.gamma, "guarantee": inputs.guarantee,
        "guarantee_record": inputs.record.to_json() if inputs.record else None,
        "sampled_data_norm": inputs.sampled,
        "velocity_shifts": list(VELOCITY_SHIFTS),
        "guarantee_kinds": list(inputs.guarantee_kinds),
        "guarantee_rate_scope": inputs.rate_scope[0], "rate_bound": inputs.rate_scope[1],
        "fmus": {"plant": str(inputs.plant_fmu), "controller": str(inputs.controller_fmu),
                 "controller_json": str(inputs.controller_json)},
        "seed": seed, "pairs": pairs, "runs": 2 * pairs,
        "horizon": cfg.signals.stop_time, "step_size": cfg.signals.step_size,
        "signal_class": cfg.signals.describe(),
        "norms": ("z = [W1 e; W2 u] (model's weights, at rest at t = 0), w = [r; d_i], "
                  "d_i = d_in / W3; exact L2 norms of the held samples over [0, T], y "
                  "interpolated linearly between samples (campaign/norms.py)"),
        "gain_tolerance": "verdict: ratio <= gamma (1 + 0.01)",
        "frozen_rho": {"max_hinf": inputs.frozen["max_peak"],
                       "at_rho": inputs.frozen["max_peak_rho"],
                       "at_rad_s": inputs.frozen["max_peak_rad_s"],
                       "note": "sigma_max of the frozen closed loops w -> z on the controller "
                               "JSON's verification points (1e-4..1e4 rad/s)"},
        "kinds": kinds,
        "worst_case": worst["summary"] if worst else None,
        "search": search_summary,
        "montecarlo": mc_summary,
        "verdict": decision,
        "engine": engine.describe() | environment_note() | {"cosimulation": cfg.engine,
                                                             "engine_check": engine_check},
        "wall_time": {"total": time.perf_counter() - t_start, "campaign": campaign_time,
                      "median_cosimulation_per_run":
                          float(np.median(per_run)) if per_run else None},
    }
    files.append(write_csv(out / "campaign.csv", campaign_columns(inputs), rows))
    names = [p.name for p in files] + ["summary.json"]
    files.append(write_json(out / "summary.json", summary | {"files": names}))
    return CampaignResult(out_dir=out, summary=summary, rows=rows, files=tuple(files))


# ------------------------------------------------------------------------------------------
# campaign.csv
# ------------------------------------------------------------------------------------------

def campaign_columns(inputs: CampaignInputs) -> list[str]:
    names = list(inputs.config.signals.parameter_names)
    saturation = ["time_saturated"] if inputs.config.unsaturated else []    # actuator limits
    return (["kind", "pair", "member", "mode", "eps", *METRIC_COLUMNS, *saturation, "seed", "noise_seed",
             "pert_noise_seed"] + names + [f"pert_{n}" for n in names] + ["key"])


def campaign_rows(inputs: CampaignInputs, specs: Sequence[PairSpec], tasks: Sequence[Task],
                  results: Mapping[str, dict], seed: int) -> list[dict]:
    """Per pair: a 'gain' row per run (a, b) and one 'incremental' row. The signal parameters
    are those of w_a (`<name>`) and of the second signal w_p (`pert_<name>`): run b is
    w_a + eps w_p ('near') or w_p ('independent'). In 'incremental' rows norm_z and norm_w are
    ||z_a - z_b|| and ||w_a - w_b||, the rho columns cover both runs."""
    names = inputs.config.signals.parameter_names
    gk, scope = inputs.guarantee_kinds, inputs.rate_scope
    rows = []
    for spec, task in zip(specs, tasks):
        res = results[task.key]
        common = {"pair": spec.index, "mode": spec.mode, "eps": spec.eps, "key": task.key,
                  "seed": seed, "noise_seed": spec.base_seed, "pert_noise_seed": spec.pert_seed}
        base = dict(zip(names, spec.base))
        pert = {f"pert_{n}": v for n, v in zip(names, spec.pert)}
        described = _described(inputs, spec)
        for member in ("a", "b"):
            m = res[member]
            row = {"kind": "gain", "member": member, **common, **m, **base,
                   **(pert if member == "b" else {}),
                   "parameters": described if member == "b" else
                   {k: described[k] for k in ("base", "base_noise_seed")}}
            row["guarantee_applies"] = applies("gain", m, gk, scope)
            rows.append(row)
        a, b, p = res["a"], res["b"], res["pair"]
        row = {"kind": "incremental", "member": "", **common, **base, **pert,
               "ratio": p["ratio"], "ratio_u_interpolated": p["ratio_u_interpolated"],
               "norm_z": p["norm_dz"], "norm_w": p["norm_dw"],
               "rho_in_P": p["rho_in_P"], "rho_excess": p["rho_excess"],
               "complete": p["complete"], "error": a.get("error") or b.get("error"),
               "parameters": described}
        for k, f in (("max_rho", max), ("min_rho", min), ("max_rho_rate", max),
                     ("max_abs_y", max), ("max_abs_u", max), ("max_abs_e", max)):
            vals = [v for v in (a.get(k), b.get(k)) if v is not None and math.isfinite(v)]
            row[k] = f(vals) if vals else None
        row["sim_time"] = a["sim_time"] + b["sim_time"]
        row["rho_clipped_steps"] = max((v for v in (a.get("rho_clipped_steps"),
                                                    b.get("rho_clipped_steps")) if v is not None),
                                       default=None)
        if "time_saturated" in a:       # a model with actuator limits: both runs' time
            row["time_saturated"] = (a["time_saturated"] or 0.0) + (b.get("time_saturated") or 0.0)
        row["guarantee_applies"] = applies("incremental", row, gk, scope)
        rows.append(row)
    return rows


def velocity_rows(inputs: CampaignInputs, specs: Sequence[PairSpec], tasks: Sequence[Task],
                  results: Mapping[str, dict], seed: int) -> list[dict]:
    """Per pair: one 'velocity' row per shift k (member 'k<k>') of the smooth version of w_a:
    ratio (u held) and ratio_u_interpolated of ||z - z(. - k h)|| / ||w - w(. - k h)||; norm_z
    and norm_w those differences' norms; the rho columns those of the smooth run."""
    names = inputs.config.signals.parameter_names
    gk, scope = inputs.guarantee_kinds, inputs.rate_scope
    rows = []
    for spec, task in zip(specs, tasks):
        res = results[task.key]
        m = res["a"]
        for k, v in res["velocity"].items():
            row = {"kind": "velocity", "member": f"k{k}", "pair": spec.index, "mode": "smooth",
                   "eps": None, "key": task.key, "seed": seed, "noise_seed": spec.base_seed,
                   **dict(zip(names, spec.base)),
                   **{c: m.get(c) for c in ("rho_in_P", "rho_excess", "max_rho", "min_rho",
                                            "max_rho_rate", "max_abs_y", "max_abs_u",
                                            "max_abs_e", "rho_clipped_steps", "error",
                                            "sim_time")},
                   "complete": bool(m["complete"] and v["complete"]), "ratio": v["ratio"],
                   "ratio_u_interpolated": v["ratio_u_interpolated"], "norm_z": v["norm_dz"],
                   "norm_w": v["norm_dw"],
                   "parameters": {"class": "smooth", "shift_steps": int(k),
                                  "base": dict(zip(names, spec.base)),
                                  "base_noise_seed": spec.base_seed}}
            row["guarantee_applies"] = applies("velocity", m, gk, scope)
            rows.append(row)
    return rows


def _described(inputs: CampaignInputs, spec: PairSpec) -> dict:
    names = inputs.config.signals.parameter_names
    return {"mode": spec.mode, "eps": spec.eps, "base": dict(zip(names, spec.base)),
            "base_noise_seed": spec.base_seed, "pert": dict(zip(names, spec.pert)),
            "pert_noise_seed": spec.pert_seed}


# ------------------------------------------------------------------------------------------
# search
# ------------------------------------------------------------------------------------------

def search_seeds(cfg, rows, specs, kind: str) -> list[tuple[np.ndarray, int, int]]:
    """Campaign points to seed DE with, best first: near pairs (incremental) or runs that are
    single class members (gain: run a, or run b of an independent pair), rho in P."""
    by_index = {s.index: s for s in specs}
    lo_eps, hi_eps = search_bounds(cfg, "incremental")[-1]
    out = []
    for r in sorted((r for r in rows if r["kind"] == kind and r["rho_in_P"] and r.get("complete")
                     and math.isfinite(r["ratio"])), key=lambda r: -r["ratio"]):
        s = by_index[r["pair"]]
        if kind == "incremental":
            if s.mode != "near":
                continue
            v = np.r_[s.base, s.pert, np.clip(np.log10(s.eps), lo_eps, hi_eps)]
            out.append((v, s.base_seed, s.pert_seed))
        elif kind == "velocity" or r["member"] == "a":
            out.append((np.asarray(s.base), s.base_seed, s.pert_seed))
        elif s.mode == "independent":
            out.append((np.asarray(s.pert), s.pert_seed, s.base_seed))
    return out


def summarize_search(inputs: CampaignInputs, res: SearchResult, wall: float) -> dict:
    names = list(inputs.config.signals.parameter_names)
    best = res.best
    params = None
    if res.best_vector is not None:
        v = res.best_vector
        if res.kind == "incremental":
            n = len(names)
            params = {"mode": "near", "eps": float(10 ** v[-1]), "base": dict(zip(names, v[:n])),
                      "pert": dict(zip(names, v[n:2 * n])), "base_noise_seed": res.noise_seeds[0],
                      "pert_noise_seed": res.noise_seeds[1]}
        else:
            params = {"base": dict(zip(names, v)), "base_noise_seed": res.noise_seeds[0]}
    if res.kind == "velocity" and best:
        # DE maximized the velocity objective (units of the bound); report the kind's ratios
        best = {**best, "objective": best["ratio"], "ratio": best["ratio_held"]}
    return {"kind": res.kind, "method": "scipy differential_evolution (best1bin, deferred "
            "updating), evaluations mapped onto the Dask workers",
            "budget": res.budget, "population": res.population, "generations": res.generations,
            "evaluations": len(res.evaluations), "evaluations_rho_in_P": res.n_inside,
            "seeded_population": res.seeded,
            "seeded_from": "sines at the frozen r -> z peak frequencies, then the campaign's worst",
            "best_ratio": best["ratio"] if best else None,
            "best_ratio_u_interpolated": best.get("ratio_u_interpolated") if best else None,
            "best_ratio_held": best.get("ratio_held", best.get("ratio")) if best else None,
            "best_objective": best.get("objective") if best else None,
            "best_max_rho_rate": best.get("max_rho_rate") if best else None,
            "best_over_gamma": best["ratio"] / inputs.gamma if best else None,
            "best_rho_in_P": bool(best) and best["rho_in_P"],
            "best_max_rho": best.get("max_rho") if best else None,
            "best_parameters": params, "wall_time": wall,
            "note": ("a lower bound on the true gain: the largest ratio found among the "
                     "evaluated signals with rho in P, not the supremum")}


def search_rows(inputs: CampaignInputs, res: SearchResult) -> tuple[list[str], list[dict]]:
    names = list(inputs.config.signals.parameter_names)
    n = len(names)
    if res.kind == "incremental":
        pcols = names + [f"pert_{x}" for x in names] + ["eps"]
    else:
        pcols = names
    cols = ["evaluation", "kind", "ratio", "rho_in_P", "rho_excess", "complete"] + pcols
    rows = []
    for i, (v, r) in enumerate(res.evaluations):
        row = {"evaluation": i, "kind": res.kind, "ratio": r.get("ratio"),
               "rho_in_P": r.get("rho_in_P"), "rho_excess": r.get("rho_excess"),
               "complete": r.get("complete")}
        vals = list(v[:2 * n]) + [float(10 ** v[-1])] if res.kind == "incremental" else list(v)
        row.update(zip(pcols, map(float, vals)))
        rows.append(row)
    return cols, rows


# ------------------------------------------------------------------------------------------
# Monte Carlo
# ------------------------------------------------------------------------------------------

def run_montecarlo(engine: Engine, inputs: CampaignInputs, fingerprint: str, ranges, *,
                   samples: int, seed: int, cache, progress: bool) -> tuple[list[dict], dict]:
    cfg = inputs.config
    scen = scenarios()
    draws = [sample_parameters(ranges, seed, i) for i in range(samples)]
    tasks = [Task(task_key("montecarlo", fingerprint, scen, p), evaluate_sample, (cfg, scen, p))
             for p in draws]
    results = engine.run(tasks, cache, progress=progress, label="monte carlo")
    rows = []
    for i, (p, t) in enumerate(zip(draws, tasks)):
        res = results[t.key]
        row = {"sample": i, **p}
        for name, m in res["scenarios"].items():
            row.update({f"{name}_{k}": v for k, v in m.items()})
        row.update(verdicts(res))
        row["key"] = t.key
        rows.append(row)
    names = ("tracks_without_disturbance", "settles_with_disturbance", "rho_inside_P", "meets_all")
    fractions = {k: sum(r[k] for r in rows) / len(rows) for k in names}
    return rows, {"ranges": [r.to_json() for r in ranges], "samples": samples,
                  "scenarios": {k: {"reference_step": v[0], "disturbance": v[1], "stop_time": v[2]}
                                for k, v in scen.items()},
                  "fractions": fractions, "fraction_meets_verdicts": fractions["meets_all"],
                  "verdicts": ("tracks without disturbance (max |e| over the last 5 s <= 2 % "
                               "of the step), settles with the disturbance, rho inside P")}


def _mc_columns(rows: list[dict]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


# ------------------------------------------------------------------------------------------
# the worst case and the figures
# ------------------------------------------------------------------------------------------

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


def engine_difference(engine: Engine, cfg, worst: dict) -> dict:
    """The worst case's runs again through the compiled engine and the fmpy master (whichever
    ran the campaign): identical bits, else their largest difference."""
    try:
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
            out: Path) -> list[Path]:
    cfg = inputs.config
    title = (f"{inputs.plant.name} {inputs.design.name} ({inputs.preset}, lyapunov "
             f"{inputs.options.get('lyapunov')}, points {inputs.options.get('points')}): "
             f"{sum(1 for r in rows if r['kind'] == 'incremental')} pairs")
    files = [plot_ratio_distribution(rows, inputs.gamma, out / "ratio_distribution.png",
                                     title=title, search=search_summary,
                                     frozen_max=inputs.frozen.get("max_peak"))]
    if worst is None:
        return files
    if worst["pair"] is not None:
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
                                 scheduling_names=rnames))
    cols, data = trajectory_table(traj, onames, unames, rnames,
                                  [k.split(".", 1)[1] for k in cfg.reference_inputs],
                                  [k.split(".", 1)[1] for k in cfg.disturbance_inputs])
    files.append(write_table(out / "worst_case.csv", cols, data))
    return files
