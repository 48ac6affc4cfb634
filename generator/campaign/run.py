"""`run_campaign`: the whole verification campaign, from the inputs to the outputs in DIR.

Order: every input is checked first (options, model/FMU/JSON consistency, parameter ranges, the
scheduler's reachability), so a bad input writes nothing; then the random pairs, the optional
worst-case search and parameter Monte Carlo run on the engine; then campaign.csv, search.csv,
montecarlo.csv, summary.json, the figures and worst_case.csv are written (each atomically;
DIR/tasks/ holds one result per task key so that a rerun resumes).
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..cores import deferred_interrupts
from ..designs import DEFAULT_DESIGN, Design, class_for
from ..errors import CampaignOptionError, LpvFmuError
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
from .faults import RunGuard, check_fmus, check_run_timeout, default_run_timeout, evidence_gap
from .inputs import CampaignInputs, load_inputs
from .montecarlo import ParameterRange, montecarlo_columns, parse_parameter_ranges, run_montecarlo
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
    CampaignSummary,
    campaign_columns,
    campaign_rows,
    sampled_design_verdict,
    summarize_kind,
    velocity_rows,
    velocity_verdict,
    verdict,
    warm_up_figures,
    write_csv,
)
from .search import (
    probe_vectors,
    search_rows,
    search_seeds,
    summarize_search,
    velocity_bounds,
    worst_case_search,
)
from .signals import random_pair
from .tasks import VELOCITY_SHIFTS, evaluate_pair, evaluate_velocity, install_fmus, local_fmu
from .worst import (
    engine_difference,
    figures,
    finer_step_check,
    path_check,
    start_worst_runs,
    worst_case,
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
                 out_dir: str | Path, progress: bool = True, engine: str = "c",
                 run_timeout: float | None = None) -> CampaignResult:
    """Measure the closed loop's gains through the FMUs in `fmus_dir`.

    Parameters
    ----------
    model : model file (TOML), or None for the built-in Duffing oscillator; the FMUs and the
        controller JSON in `fmus_dir` must have been generated from it.
    design : 'l2' or 'li2'.
    pairs : number of random signal pairs (each: two runs from rest, two 'gain' rows and one
        'incremental' row of campaign.csv).
    workers : local workers (default: the CPU count): threads of this process with engine 'c'
        (its loop runs without the GIL), processes with 'fmpy'; with `scheduler`, the number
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
    run_timeout : the watchdog: wall-clock seconds a run may take before it is stopped and
        recorded as failed; None: derived from the run's length and the step cost measured in
        the check before the campaign (faults.default_run_timeout).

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
        raise CampaignOptionError("engine", f"unknown engine '{engine}' (use {' or '.join(ENGINES)})")
    if scheduler:
        check_scheduler_address(scheduler)
    inputs = load_inputs(model=model, fmus_dir=fmus_dir, design=design, stop_time=stop_time,
                         step_size=step_size, reference_max=reference_max,
                         disturbance_max=disturbance_max)
    if search_kind is not None and search_kind not in inputs.guarantee_kinds:
        raise CampaignOptionError(
            "search", f"design '{inputs.design.name}' guarantees "
                      f"{inputs.record.kind if inputs.record else inputs.guarantee_kinds} "
                      f"({', '.join(inputs.guarantee_kinds)} ratio), not the {search_kind} ratio: "
                      f"that one is not guaranteed by this realization (search without a kind)",
            search_kind)
    run_timeout = check_run_timeout(run_timeout)
    inputs = dataclasses.replace(inputs, config=dataclasses.replace(inputs.config, engine=engine))
    ranges = parse_parameter_ranges(parameters, inputs.plant.parameters,
                                    bounds=inputs.plant.parameter_bounds)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CampaignOptionError("out_dir", f"'{out}' exists and is not a folder")
    _refuse_generate_folder(out)
    try:
        check_output_folder(out)      # writable (a full disk, a read-only file system) before the runs
    except LpvFmuError as exc:
        raise CampaignOptionError("out_dir", str(exc)) from None
    # every FMU loaded, instantiated and run at rest once here (a broken binary: one error
    # naming it, before any worker starts); the step cost it measures sizes the watchdog
    cfg = inputs.config
    step_cost = check_fmus(_local_fmus(inputs), list(cfg.connections),
                           list(cfg.reference_inputs + cfg.disturbance_inputs),
                           step_size=cfg.signals.step_size, engine=cfg.engine)
    n_steps = int(round(cfg.signals.stop_time / cfg.signals.step_size))
    timeout = run_timeout or default_run_timeout(n_steps, step_cost)
    journal = tempfile.mkdtemp(prefix="lpvfmu-runs-") if cfg.engine == "fmpy" else None
    inputs = dataclasses.replace(inputs, config=dataclasses.replace(
        cfg, guard=RunGuard(timeout=timeout, journal=journal)))
    engine = None
    try:
        # the compiled engine runs its loops without the GIL: worker threads (Engine.start);
        # a Ctrl-C while the cluster starts waits for it to be up (a half-started cluster
        # cannot be closed cleanly), then stops the campaign
        with deferred_interrupts():
            engine = Engine.start(workers=workers, scheduler=scheduler, files=inputs.files,
                                  processes=inputs.config.engine != "c")
        return _campaign(engine, inputs, ranges, out, pairs=pairs, search=search,
                         search_kind=search_kind,
                         search_budget=search_budget, samples=samples, seed=seed,
                         progress=progress, t_start=t_start)
    finally:
        if engine is not None:
            engine.close()
        if journal:
            shutil.rmtree(journal, ignore_errors=True)


def _refuse_generate_folder(out: Path) -> None:
    """A campaign never writes into a `generate` folder (its FMUs, controller JSON, experiment
    and report.html): its page and summary.json would take the place of the generate report."""
    if not out.is_dir():
        return
    generated = sorted(p.name for p in out.glob("*_controller.json")) + \
        (["experiment/summary.json"] if (out / "experiment" / "summary.json").exists() else [])
    if generated:
        raise CampaignOptionError(
            "out_dir", f"'{out}' holds the output of 'lpvfmu generate' ({generated[0]}): the "
                       f"campaign's report.html and summary.json would replace its report; "
                       f"write the campaign into a folder of its own", str(out))


def _local_fmus(inputs: CampaignInputs) -> dict[str, str]:
    """The campaign's FMUs as files of this process (the workers get them by the plugin)."""
    install_fmus(inputs.files)
    cfg = inputs.config
    return {"plant": str(local_fmu(cfg.plant_fmu)), "controller": str(local_fmu(cfg.controller_fmu))}


def _check_counts(**values) -> None:
    limits = {"pairs": (1, MAX_PAIRS), "workers": (1, MAX_WORKERS),
              "search_budget": (MIN_SEARCH_BUDGET, MAX_SEARCH_BUDGET),
              "samples": (1, MAX_SAMPLES), "seed": (0, MAX_SEED)}
    for name, v in values.items():
        if v is None and name == "workers":
            continue
        low, high = limits[name]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise CampaignOptionError(name, f"must be an integer >= {low}, got {v!r}")
        if v > high:
            raise CampaignOptionError(name, f"{v} is more than the limit {high} "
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
    warm_figures = warm_up_figures()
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
                                       velocity_bounds=velocity_bounds(inputs),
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
        files.append(write_csv(out / "montecarlo.csv", montecarlo_columns(mc_rows), mc_rows))

    worst = worst_case(inputs, specs, kinds, search_res, search_summary)
    finer = None
    if worst is not None and worst["rho_in_P"] and worst["kind"] != "velocity":
        finer = finer_step_check(engine, inputs, fingerprint, worst, cache, progress)
        worst["summary"]["finer_step"] = finer
    path = None
    if worst is not None and worst["rho_in_P"] and worst["kind"] == "incremental":
        path = path_check(engine, inputs, fingerprint, worst, cache, progress)
        worst["summary"]["path"] = path
    # the worst case's engine check and figure runs go on while the verdict is decided and
    # the ratio distribution drawn (figures); collected below
    started = start_worst_runs(engine, cfg, worst) if worst is not None else None
    if inputs.gamma_bounds_held_ratio:
        # --sampled (issue 17): gamma bounds the held ratios of the loop the FMU runs
        decision = sampled_design_verdict(inputs.design.name, inputs.gamma, rows, search_summary,
                                          inputs.sampled, kind=inputs.guarantee_kinds[0])
    elif inputs.guarantee_kinds == ("velocity",):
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
    elif class_for(inputs.design).verdict_by_kind() and inputs.sampled:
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
    gap = evidence_gap(rows, inputs.guarantee_kinds)
    if gap is not None:                  # too few completed runs: no verdict either way
        decision = gap | {"design": decision.get("design", inputs.design.name)}
    decision["not_guaranteed"] = {
        k: f"{k} ratio: not guaranteed by this realization ({inputs.record.kind})"
        for k in KINDS if k not in inputs.guarantee_kinds} if inputs.record else {}
    warm_figures.join()
    files += figures(engine, inputs, rows, worst, search_summary, out, started)
    engine_check = None
    if worst is not None:
        engine_check = engine_difference(engine, cfg, worst, started)
        worst["summary"]["engine_check"] = engine_check
    per_run = [r["sim_time"] for r in rows if r["kind"] == "gain" and r.get("complete")]
    record = CampaignSummary(
        inputs=inputs, seed=seed, pairs=pairs, kinds=kinds,
        worst_case=worst["summary"] if worst else None, search=search_summary,
        montecarlo=mc_summary, verdict=decision, velocity_shifts=VELOCITY_SHIFTS,
        engine=engine.describe() | environment_note() | {"cosimulation": cfg.engine,
                                                         "engine_check": engine_check},
        wall_time={"total": time.perf_counter() - t_start, "campaign": campaign_time,
                   "median_cosimulation_per_run": float(np.median(per_run)) if per_run else None})
    summary = record.to_json()
    files.append(write_csv(out / "campaign.csv", campaign_columns(inputs), rows))
    names = [p.name for p in files] + ["summary.json"]
    files.append(write_json(out / "summary.json", summary | {"files": names}))
    return CampaignResult(out_dir=out, summary=summary, rows=rows, files=tuple(files))
