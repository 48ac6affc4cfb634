"""Worst-case search: scipy's differential evolution over the signal parameters, every
generation's evaluations mapped onto the Dask workers (DE's `workers=` accepts a map).

Maximized: the ratio of the kind the guarantee is about (an incremental gain: the incremental
ratio of a near pair w_b = w_a + eps w_p, parameters [w_a; w_p; log10 eps]; an L2 gain: the gain
of one signal; a velocity gain: of one smooth signal, the larger of its time-shift pairs'
interpolated ratio over gamma and held ratio over the sampled-data norm, in units of its bound),
subject to rho in P: a point whose rho leaves P scores 1 + (its largest excursion), worse than
every point inside P (which score -ratio). The noise seeds are those of the worst campaign
member, which also seeds the initial population with the campaign's best points and with
probes: sines at the frequencies where the frozen-rho closed loops' r -> z gain peaks (from the
controller JSON's verification points); the rest is a Latin hypercube. The result is the
largest ratio found, a lower bound on the true gain (the supremum over all signals), not the
gain itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy  # scipy.optimize, scipy.stats: loaded on first use (a search), 0.8 s of imports

from .engine import Engine, ResultCache, Task, task_key
from .signals import PairSpec
from .tasks import VELOCITY_SHIFTS, RunConfig, evaluate_pair, evaluate_single, evaluate_velocity

if TYPE_CHECKING:
    from .inputs import CampaignInputs

EPS_LOG10 = (-2.0, 0.0)              # near-pair scale in the search: 0.01..1
OUTSIDE_P_SCORE = 1.0                # + the excursion of rho beyond P
FAILED_SCORE = 1e6
SEEDED_SHARE = 1 / 3                 # at most this share of the population from the campaign


@dataclass
class SearchResult:
    kind: str
    budget: int
    population: int
    generations: int
    evaluations: list = field(default_factory=list)    # (vector, result) in evaluation order
    best_vector: np.ndarray | None = None
    best: dict | None = None
    noise_seeds: tuple[int, int] = (0, 0)
    seeded: int = 0

    def spec(self, cfg: RunConfig, v) -> PairSpec | None:
        return _pair(cfg, v, self.noise_seeds) if self.kind == "incremental" else None

    @property
    def n_inside(self) -> int:
        return sum(1 for _, r in self.evaluations if r["rho_in_P"])


def _pair(cfg: RunConfig, v, seeds) -> PairSpec:
    n = cfg.signals.size
    v = np.asarray(v, float)
    return PairSpec(index=-1, mode="near", base=tuple(map(float, v[:n])),
                    pert=tuple(map(float, v[n:2 * n])), eps=float(10 ** v[2 * n]),
                    base_seed=int(seeds[0]), pert_seed=int(seeds[1]))


def search_bounds(cfg: RunConfig, kind: str) -> list[tuple[float, float]]:
    b = cfg.signals.bounds()
    return b + b + [EPS_LOG10] if kind == "incremental" else b


def score(result: dict) -> float:
    """What DE minimizes: -ratio inside P; 1 + excursion outside; FAILED_SCORE if incomplete."""
    ratio = result.get("ratio")
    if not result.get("complete") or ratio is None or not np.isfinite(ratio):
        return FAILED_SCORE
    if result["rho_in_P"]:
        return -float(ratio)
    return OUTSIDE_P_SCORE + float(max(0.0, result.get("rho_excess", 0.0)))


def probe_vectors(cfg: RunConfig, kind: str, frozen: dict, count: int = 3) -> list[np.ndarray]:
    """Sines of the largest amplitude (and of half of it) on the reference at the frozen closed
    loops' r -> z peak frequencies, nothing else; for pairs: w_a = 0 and w_p = the sine
    (eps = 1), or w_a = the sine and a small sine w_p (eps = 0.1)."""
    from .signals import REF_FIELDS

    bounds = np.array(cfg.signals.bounds())
    lo, hi = bounds[:, 0], bounds[:, 1]
    quiet = np.clip(np.zeros(cfg.signals.size), lo, hi)          # no steps, noise, chirp
    freqs = []
    for p in sorted(frozen.get("points", []), key=lambda p: -p["peak_r_in_class"]):
        f = p["peak_r_hz"]
        if all(abs(np.log(f / g)) > 0.05 for g in freqs):
            freqs.append(f)
        if len(freqs) == count:
            break
    sines = []
    for f in freqs:
        for share in (1.0, 0.5):
            v = quiet.copy()
            for c in range(len(cfg.signals.reference_names)):
                i = c * len(REF_FIELDS)
                v[i + 6] = share * hi[i + 6]          # chirp amplitude
                v[i + 7] = v[i + 8] = f               # f0 = f1: a sine
            sines.append(v)
    if kind != "incremental":
        return sines
    out = []
    for v in sines[::2]:
        out.append(np.r_[quiet, v, 0.0])
        out.append(np.r_[v, v, -1.0])
    return out


def worst_case_search(engine: Engine, cfg: RunConfig, fingerprint: str, kind: str, *,
                      budget: int, seed: int, seeds: list[tuple[np.ndarray, int, int]],
                      probes: list[np.ndarray] = (), cache: ResultCache | None,
                      progress: bool, velocity_bounds: tuple[float, float] | None = None
                      ) -> SearchResult:
    """Run DE with at most `budget` evaluations. `seeds`: campaign points (vector, noise seeds)
    of this kind, best first (inside P); `probes`: vectors put into the initial population."""
    bounds = search_bounds(cfg, kind)
    dim = len(bounds)
    population = int(min(max(10, budget // 6), 15 * dim, budget))
    generations = max(0, budget // population - 1)
    noise = (int(seeds[0][1]), int(seeds[0][2])) if seeds else (int(seed), int(seed) + 1)
    res = SearchResult(kind=kind, budget=budget, population=population,
                       generations=generations, noise_seeds=noise)
    lo, hi = np.array(bounds).T
    sampler = scipy.stats.qmc.LatinHypercube(d=dim, seed=np.random.default_rng([int(seed), 7]))
    init = scipy.stats.qmc.scale(sampler.random(population), lo, hi)
    start = [np.asarray(p, float) for p in probes] + [s[0] for s in seeds]
    n_seeded = min(len(start), int(SEEDED_SHARE * population))
    for i in range(n_seeded):
        init[i] = np.clip(start[i], lo, hi)
    res.seeded = n_seeded
    generation = [0]

    def evaluate(_func, vectors):
        vectors = [np.asarray(v, float) for v in vectors]
        tasks = []
        for v in vectors:
            if kind == "incremental":
                spec = _pair(cfg, v, noise)
                tasks.append(Task(task_key("search-pair", fingerprint, spec.to_json()),
                                  evaluate_pair, (cfg, spec)))
            elif kind == "velocity":
                tasks.append(Task(task_key("search-velocity", fingerprint, v, noise[0],
                                           list(VELOCITY_SHIFTS), list(velocity_bounds)),
                                  evaluate_velocity,
                                  (cfg, v, noise[0], VELOCITY_SHIFTS, velocity_bounds)))
            else:
                tasks.append(Task(task_key("search-run", fingerprint, v, noise[0]),
                                  evaluate_single, (cfg, v, noise[0])))
        label = f"search {generation[0]}/{generations}"
        generation[0] += 1
        out = engine.run(tasks, cache, progress=progress, label=label)
        scores = []
        for v, t in zip(vectors, tasks):
            r = out[t.key][{"incremental": "pair", "velocity": "objective"}.get(kind, "a")]
            res.evaluations.append((v, r))
            scores.append(score(r))
        return scores

    def unused(_v):   # DE evaluates through `evaluate` only
        raise AssertionError("differential evolution must evaluate through the engine map")

    opt = scipy.optimize.differential_evolution(
        unused, bounds, init=init, maxiter=generations, workers=evaluate,
        updating="deferred", polish=False, tol=0.0, atol=0.0, seed=int(seed),
        mutation=(0.5, 1.0), recombination=0.7)
    inside = [(v, r) for v, r in res.evaluations if r["rho_in_P"] and np.isfinite(r["ratio"])]
    if inside:
        v, r = max(inside, key=lambda vr: vr[1]["ratio"])
        res.best_vector, res.best = v, r
    else:
        res.best_vector, res.best = np.asarray(opt.x), None
    return res


# ------------------------------------------------------------------------------------------
# the campaign's glue: seeds from the campaign's rows, search.csv, the summary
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


def velocity_bounds(inputs: CampaignInputs) -> tuple[float, float]:
    """(gamma, the sampled-data norm at the campaign's step): the velocity search's scales; a
    `--sampled` design guarantees the held ratio against gamma: (inf, gamma), the search then
    targets the held ratio alone."""
    sd = (inputs.sampled or {}).get("max")
    if inputs.gamma_bounds_held_ratio:
        return math.inf, float(inputs.gamma)
    return float(inputs.gamma), float(sd if sd else inputs.gamma)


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
