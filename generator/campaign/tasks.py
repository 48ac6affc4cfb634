"""What runs on a worker: co-simulations of the FMUs and their small results.

A task gets a `RunConfig` (the FMUs by content hash, the wiring, the weights, P) and a small
spec (a pair of signals, a search point, a Monte Carlo sample); it returns a dict of numbers.
The FMUs reach every worker once, through a worker plugin (engine.FmuFiles) that writes them
into the worker's local directory (`install_fmus`): a cluster need not share a file system with
the client. One
co-simulation runs at a time per worker process (the FMI 2 logger of the master is
process-global), so workers should have one thread each and parallelism comes from processes.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import SimulationError
from ..interop.engine_c import check_engine, cosimulate_batch
from ..sim.master import cosimulate
from ..sim.signals import Signal
from .faults import RunGuard, RunJournal, name_fmus, run_id
from .norms import PerformanceNorms
from .signals import PairSpec, SignalClass

_RUN_LOCK = threading.Lock()
#: sha256 -> local path of an FMU on this process (filled by the plugin or `install_fmus`)
_LOCAL_FMUS: dict[str, Path] = {}


def fmu_digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def install_fmus(files: Mapping[str, tuple[str, bytes]], root: str | Path | None = None) -> None:
    """Write FMUs (sha -> (file name, bytes)) below `root` once per process and register them."""
    root = Path(root or tempfile.gettempdir()) / "lpvfmu-campaign-fmus"
    for sha, (name, data) in files.items():
        if sha in _LOCAL_FMUS and _LOCAL_FMUS[sha].is_file():
            continue
        folder = root / sha[:32]
        path = folder / name
        if not (path.is_file() and fmu_digest(path.read_bytes()) == sha):
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".{name}.{os.getpid()}.tmp"
            tmp.write_bytes(data)
            os.replace(tmp, path)
        _LOCAL_FMUS[sha] = path


def local_fmu(sha: str) -> Path:
    try:
        return _LOCAL_FMUS[sha]
    except KeyError:
        raise SimulationError(f"FMU {sha[:12]} is not installed on this worker "
                              f"(the campaign's worker plugin did not run here)") from None


@dataclass(frozen=True, eq=False)
class RunConfig:
    """Everything a task needs besides its spec (pickled once per task; small)."""

    plant_fmu: str                      # sha256 of the plant FMU
    controller_fmu: str                 # sha256 of the controller FMU
    connections: tuple[tuple[str, str], ...]
    reference_inputs: tuple[str, ...]   # "controller.r", one per reference channel
    disturbance_inputs: tuple[str, ...] # "plant.d_in", one per disturbance channel
    outputs: tuple[str, ...]            # "plant.y" (measured outputs, in the order of W1)
    controls: tuple[str, ...]           # "controller.u" (control inputs, in the order of W2)
    scheduling: tuple[str, ...]         # "controller.rho" (raw scheduling outputs)
    rho_lower: tuple[float, ...]
    rho_upper: tuple[float, ...]
    signals: SignalClass
    norms: PerformanceNorms
    parameters: Mapping[str, float] = field(default_factory=dict)   # nominal plant parameters
    engine: str = "c"                   # "c": the compiled engine (batches); "fmpy": the master
    unsaturated: tuple[str, ...] = ()   # "controller.u_unsat" of a model with actuator limits
    guard: RunGuard = RunGuard()        # the watchdog and the fmpy engine's run journal


@dataclass
class Run:
    """One recorded closed-loop run (arrays at t_0..t_N)."""

    r: np.ndarray
    d: np.ndarray
    y: np.ndarray | None = None
    u: np.ndarray | None = None
    rho: np.ndarray | None = None
    complete: bool = False
    error: str | None = None
    clipped: float | None = None
    sim_time: float = 0.0
    saturated_time: float | None = None    # s with some control input at its actuator limit


def _table(t: np.ndarray, values: np.ndarray, what: str) -> Signal:
    # samples on the communication grid, held over each step: exactly what the master feeds
    return Signal("table", (), np.asarray(t, float), np.asarray(values, float), "hold",
                  description=f"campaign {what}")


def simulate(cfg: RunConfig, r: np.ndarray, d: np.ndarray,
             parameters: Mapping[str, float] | None = None, stop_time: float | None = None) -> Run:
    """Co-simulate the loop for held samples r (N+1, n_r), d (N+1, n_d); never raises for an
    FMU failure mid-run (the run is marked incomplete)."""
    return simulate_runs(cfg, [(r, d)], parameters, stop_time)[0]


def simulate_runs(cfg: RunConfig, samples: Sequence[tuple[np.ndarray, np.ndarray]],
                  parameters: Mapping[str, float] | None = None, stop_time: float | None = None,
                  engine: str | None = None) -> list[Run]:
    """`simulate` for several (r, d) of the same length: one batch of the compiled engine (one
    instance per FMU, reset between runs) or one fmpy master run each (`engine`, default the
    config's). sim_time of a run is the batch's time divided by its runs."""
    engine = check_engine(engine or cfg.engine)
    h = cfg.signals.step_size
    fmus = {"plant": str(local_fmu(cfg.plant_fmu)),
            "controller": str(local_fmu(cfg.controller_fmu))}
    record = list(cfg.outputs + cfg.controls + cfg.scheduling + cfg.unsaturated)
    params = {f"plant.{k}": v for k, v in (parameters or {}).items()}
    if len({len(r) for r, _ in samples}) > 1:
        raise ValueError("simulate_runs: the runs of a batch have the same length")
    t = h * np.arange(len(samples[0][0]))
    stop = float(t[-1]) if stop_time is None else stop_time
    inputs = []
    for r, d in samples:
        signals = {k: _table(t, r[:, i], k) for i, k in enumerate(cfg.reference_inputs)}
        signals.update({k: _table(t, d[:, i], k) for i, k in enumerate(cfg.disturbance_inputs)})
        inputs.append(signals)
    guard = cfg.guard
    t0 = time.perf_counter()
    if engine == "c":          # thread-safe: a session per thread (interop/engine_c.py)
        results = cosimulate_batch(fmus, list(cfg.connections), [(s, params) for s in inputs],
                                   stop_time=stop, step_size=h, record=record,
                                   timeout=guard.timeout)
    else:
        journal = RunJournal(guard.journal) if guard.journal else None
        with _RUN_LOCK:        # the master's FMI 2 logger is process-global: one run at a time
            results = []
            for (r, d), signals in zip(samples, inputs):
                ident = run_id(cfg.plant_fmu, cfg.controller_fmu, r, d, sorted(params.items()),
                               stop, h, sorted(record))
                died = journal.previous_death(ident) if journal else None
                if died:              # an earlier attempt of this run killed its worker
                    results.append(_RunDied(died))
                    continue
                try:
                    if journal is None:
                        results.append(_fmpy_run(fmus, cfg, stop, h, signals, params, record))
                    else:
                        with journal.running(ident, guard.timeout):
                            results.append(_fmpy_run(fmus, cfg, stop, h, signals, params,
                                                     record))
                except SimulationError as exc:
                    results.append(exc)
    elapsed = (time.perf_counter() - t0) / len(samples)
    names = {"plant": Path(fmus["plant"]).name, "controller": Path(fmus["controller"]).name}
    runs = []
    for (r, d), res in zip(samples, results):
        run = Run(r=r, d=d, sim_time=elapsed)
        if isinstance(res, _RunDied):        # nothing recorded: the process that ran it died
            run.error = f"the run of {names['plant']} and {names['controller']} {res.message}"
            run.y, run.u, run.rho = (np.zeros((0, len(k))) for k in
                                     (cfg.outputs, cfg.controls, cfg.scheduling))
            runs.append(run)
            continue
        if isinstance(res, Exception):
            partial = getattr(res, "partial", None)
            if partial is None:           # bad wiring or FMU: not a property of this signal
                raise SimulationError(name_fmus(str(res), names)) from None
            res, run.error = partial, name_fmus(str(res), names)
        else:
            run.complete = True

        def col(keys, res=res):
            return (np.column_stack([res[k] for k in keys]) if keys
                    else np.zeros((len(res.time), 0)))

        run.y, run.u, run.rho = col(cfg.outputs), col(cfg.controls), col(cfg.scheduling)
        if cfg.unsaturated:     # the time some control input sat at its actuator limit
            saturated = np.any(run.u != col(cfg.unsaturated), axis=1)[:-1]
            run.saturated_time = float(h * np.count_nonzero(saturated))
        clipped = [v for k, v in res.final.items() if k.endswith("rho_clipped")]
        run.clipped = float(max(clipped)) if clipped else None
        runs.append(run)
    return runs


@dataclass(frozen=True)
class _RunDied:
    """A run whose earlier attempt killed its worker process (the fmpy engine's journal)."""

    message: str


def _fmpy_run(fmus, cfg: RunConfig, stop: float, h: float, signals, params, record):
    return cosimulate(fmus, list(cfg.connections), stop_time=stop, step_size=h, signals=signals,
                      parameters=params, record=record, progress=False)


def compare_engines(cfg: RunConfig, pair: PairSpec | None, x=None, noise_seed: int = 0) -> dict:
    """The runs of a pair (or of one signal x) through the compiled engine and the fmpy master:
    whether the recorded y, u and rho are the same bits, and their largest difference."""
    if pair is not None:
        samples = list(pair.signals(cfg.signals))
    else:
        samples = [cfg.signals.samples(x, noise_seed)]
    fast = simulate_runs(cfg, samples, engine="c")
    ref = simulate_runs(cfg, samples, engine="fmpy")
    identical, max_abs, scale = True, 0.0, 0.0
    for a, b in zip(fast, ref):
        for k in ("y", "u", "rho"):
            va, vb = getattr(a, k), getattr(b, k)
            if va.shape != vb.shape:
                identical, max_abs = False, float("inf")
                continue
            identical = identical and bool(np.array_equal(va, vb))
            if va.size:
                max_abs = max(max_abs, float(np.max(np.abs(va - vb))))
                scale = max(scale, float(np.max(np.abs(vb))))
    return {"runs": len(samples), "identical": identical, "max_abs_difference": max_abs,
            "max_rel_difference": max_abs / scale if scale > 0 else max_abs,
            "complete": all(r.complete for r in fast + ref),
            "sim_time_c": sum(r.sim_time for r in fast),
            "sim_time_fmpy": sum(r.sim_time for r in ref)}


def run_metrics(cfg: RunConfig, run: Run) -> dict:
    """Norms, ratio and rho-in-P of one run (from the raw scheduling output)."""
    lo, hi = np.asarray(cfg.rho_lower), np.asarray(cfg.rho_upper)
    out = {"complete": run.complete, "error": run.error, "sim_time": run.sim_time,
           "rho_clipped_steps": run.clipped}
    if cfg.unsaturated:         # the bound does not hold while saturated (report.applies)
        out["time_saturated"] = run.saturated_time
    if not run.complete:
        out.update(ratio=float("nan"), ratio_u_interpolated=float("nan"), norm_z=float("nan"),
                   norm_w=float("nan"), rho_in_P=False,
                   rho_excess=float("inf"), max_rho=float("nan"), min_rho=float("nan"),
                   max_rho_rate=float("nan"), max_abs_y=float("nan"), max_abs_u=float("nan"),
                   max_abs_e=float("nan"))
        return out
    nz, nz_smooth = np.sqrt(cfg.norms.z_squared_both(run.r, run.y, run.u))
    nw = np.sqrt(cfg.norms.w_squared(run.r, run.d))
    excess = float(np.max(np.maximum(run.rho - hi, lo - run.rho))) if run.rho.size else -np.inf
    rate = np.abs(np.diff(run.rho, axis=0)) / cfg.signals.step_size
    out.update(ratio=float(nz / nw) if nw > 0 else float("nan"), norm_z=float(nz),
               ratio_u_interpolated=float(nz_smooth / nw) if nw > 0 else float("nan"),
               norm_w=float(nw), rho_in_P=bool(excess <= 0.0), rho_excess=excess,
               max_rho=float(np.max(run.rho)), min_rho=float(np.min(run.rho)),
               max_rho_rate=float(np.max(rate)) if rate.size else 0.0,
               max_abs_y=float(np.max(np.abs(run.y))), max_abs_u=float(np.max(np.abs(run.u))),
               max_abs_e=float(np.max(np.abs(run.r - run.y))))
    return out


def pair_metrics(cfg: RunConfig, a: Run, b: Run) -> dict:
    """||z_a - z_b|| / ||w_a - w_b|| (the weights are linear: z_a - z_b = W(e_a - e_b) etc.)."""
    ok = a.complete and b.complete
    out = {"complete": ok}
    if not ok:
        out.update(ratio=float("nan"), ratio_u_interpolated=float("nan"), norm_dz=float("nan"),
                   norm_dw=float("nan"))
        return out
    dr, dy, du = a.r - b.r, a.y - b.y, a.u - b.u
    ndz, ndz_smooth = np.sqrt(cfg.norms.z_squared_both(dr, dy, du))
    ndw = np.sqrt(cfg.norms.w_squared(dr, a.d - b.d))
    out.update(ratio=float(ndz / ndw) if ndw > 0 else float("nan"),
               ratio_u_interpolated=float(ndz_smooth / ndw) if ndw > 0 else float("nan"),
               norm_dz=float(ndz), norm_dw=float(ndw))
    return out


#: the time-shift pairs of the velocity ratio: w and w delayed by k steps (k = 1: ||z'|| / ||w'||
#: to first order in h; a larger k: a pair further apart)
VELOCITY_SHIFTS = (1, 20)


def delayed(a: np.ndarray, k: int) -> np.ndarray:
    """The samples delayed by k steps, at rest (zero) before: the run of the delayed signal, since
    the loop is h-periodic and starts at rest (tests/campaign/test_velocity.py checks it bit
    for bit through the FMUs)."""
    out = np.zeros_like(a)
    out[k:] = a[:len(a) - k]
    return out


def velocity_metrics(cfg: RunConfig, run: Run, shifts=VELOCITY_SHIFTS) -> dict:
    """Per shift k: ||z - z(. - k h)|| / ||w - w(. - k h)||, u held (ratio) and u interpolated."""
    out = {}
    for k in shifts:
        if not run.complete:
            out[k] = {"ratio": float("nan"), "ratio_u_interpolated": float("nan"),
                      "norm_dz": float("nan"), "norm_dw": float("nan"), "complete": False}
            continue
        dr, dd = run.r - delayed(run.r, k), run.d - delayed(run.d, k)
        dy, du = run.y - delayed(run.y, k), run.u - delayed(run.u, k)
        ndz, ndz_i = np.sqrt(cfg.norms.z_squared_both(dr, dy, du))
        ndw = np.sqrt(cfg.norms.w_squared(dr, dd))
        out[k] = {"ratio": float(ndz / ndw) if ndw > 0 else float("nan"),
                  "ratio_u_interpolated": float(ndz_i / ndw) if ndw > 0 else float("nan"),
                  "norm_dz": float(ndz), "norm_dw": float(ndw), "complete": True}
    return out


def velocity_objective(metrics: Mapping, bounds: tuple[float, float]) -> float:
    """What the search maximizes for a velocity guarantee: the larger of the interpolated ratio
    over gamma and the held ratio over the sampled-data norm, over the shifts."""
    gamma, sampled = bounds
    vals = [v for m in metrics.values() for v in
            (m["ratio_u_interpolated"] / gamma, m["ratio"] / sampled) if np.isfinite(v)]
    return max(vals) if vals else float("nan")


# ------------------------------------------------------------------------------------------
# Tasks (module-level functions: what dask ships to the workers)
# ------------------------------------------------------------------------------------------

def evaluate_pair(cfg: RunConfig, pair: PairSpec) -> dict:
    """Both runs of a pair: their gain ratios and the pair's incremental ratio."""
    t0 = time.perf_counter()
    (ra, da), (rb, db) = pair.signals(cfg.signals)
    a, b = simulate_runs(cfg, [(ra, da), (rb, db)])
    ma, mb = run_metrics(cfg, a), run_metrics(cfg, b)
    inc = pair_metrics(cfg, a, b)
    inc["rho_in_P"] = bool(ma["rho_in_P"] and mb["rho_in_P"])
    inc["rho_excess"] = max(ma["rho_excess"], mb["rho_excess"])
    inc["max_rho_rate"] = max(ma["max_rho_rate"], mb["max_rho_rate"])
    return {"a": ma, "b": mb, "pair": inc, "task_time": time.perf_counter() - t0,
            "worker": worker_name()}


def evaluate_path_point(cfg: RunConfig, pair: PairSpec, lam: float, delta: float) -> dict:
    """On the segment w_lam = w_a + lam (w_b - w_a) of a pair: rho of w_lam and the local
    incremental gain of the deployed loop there, ||z(w_lam + delta dw) - z(w_lam)|| / ||delta dw||
    with dw = w_b - w_a (a finite-difference Gateaux derivative in the pair's direction)."""
    t0 = time.perf_counter()
    (ra, da), (rb, db) = pair.signals(cfg.signals)
    r, d = ra + lam * (rb - ra), da + lam * (db - da)
    base, moved = simulate_runs(cfg, [(r, d), (r + delta * (rb - ra), d + delta * (db - da))])
    m = run_metrics(cfg, base)
    local = pair_metrics(cfg, base, moved)
    return {"lambda": lam, "delta": delta, "local_gain": local["ratio"],
            "local_gain_u_interpolated": local["ratio_u_interpolated"],
            "rho_in_P": m["rho_in_P"], "max_rho": m["max_rho"], "min_rho": m["min_rho"],
            "complete": bool(m["complete"] and local["complete"]),
            "task_time": time.perf_counter() - t0, "worker": worker_name()}


def evaluate_single(cfg: RunConfig, x, noise_seed: int) -> dict:
    """One run of the signal with parameters x (the gain search)."""
    t0 = time.perf_counter()
    r, d = cfg.signals.samples(x, noise_seed)
    m = run_metrics(cfg, simulate(cfg, r, d))
    return {"a": m, "task_time": time.perf_counter() - t0, "worker": worker_name()}


def evaluate_velocity(cfg: RunConfig, x, noise_seed: int, shifts=VELOCITY_SHIFTS,
                      bounds: tuple[float, float] | None = None) -> dict:
    """One run of the smooth member x (signals.smooth_samples) and its time-shift pairs."""
    t0 = time.perf_counter()
    r, d = cfg.signals.smooth_samples(x, noise_seed)
    run = simulate(cfg, r, d)
    m = run_metrics(cfg, run)
    v = velocity_metrics(cfg, run, shifts)
    out = {"a": m, "velocity": {str(k): val for k, val in v.items()},
           "task_time": time.perf_counter() - t0, "worker": worker_name()}
    if bounds is not None:
        # the search's view: one result with `ratio` = the objective, rho of the run
        out["objective"] = {**{k: m[k] for k in ("complete", "rho_in_P", "rho_excess",
                                                 "max_rho", "min_rho", "max_rho_rate")},
                            "ratio": velocity_objective(v, bounds),
                            "ratio_u_interpolated": max(val["ratio_u_interpolated"]
                                                        for val in v.values()),
                            "ratio_held": max(val["ratio"] for val in v.values())}
    return out


def trajectories(cfg: RunConfig, pair: PairSpec | None, x=None, noise_seed: int = 0,
                 max_points: int = 4000, smooth: bool = False) -> dict:
    """The recorded signals of a pair (or of one signal x, of the smooth class with smooth=True)
    for the figures, decimated."""
    if pair is not None:
        (ra, da), (rb, db) = pair.signals(cfg.signals)
        runs = dict(zip("ab", simulate_runs(cfg, [(ra, da), (rb, db)])))
    else:
        r, d = (cfg.signals.smooth_samples if smooth else cfg.signals.samples)(x, noise_seed)
        runs = {"a": simulate(cfg, r, d)}
    n = min(len(run.y) for run in runs.values())          # an incomplete run is shorter
    stride = max(1, int(np.ceil(n / max_points)))
    idx = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    t = cfg.signals.step_size * idx
    return {"time": t, **{m: {k: getattr(run, k)[idx] for k in ("r", "d", "y", "u", "rho")}
                          for m, run in runs.items()}}


def worker_name() -> str:
    try:
        from distributed import get_worker
        return str(get_worker().address)
    except (ImportError, ValueError):
        return "local"
