"""Benchmark of the verification campaign's engines (generator/campaign/, interop/engine_c.py).

Sections (``--sections``, default all but ``budget``), each printing medians over repeats:

  steps       µs per communication step of one closed-loop run (Duffing li2, a random campaign
              pair's signals: both FMUs and rho change every step), the compiled engine
              (``--engine c``) against the fmpy master, in the same process, interleaved;
              targets <= 1.5 µs and >= 5x. The stepping loop only (loop_time), the whole
              call per run (with the signal sampling and, for fmpy, unpack/instantiate/free),
              and the whole call's CPU time (the loop runs in the calling thread; on a shared
              machine the wall time also holds the waits for a core).
  workers     runs per second of the campaign's pair tasks on a LocalCluster with 1 and with 2
              workers as run_campaign starts them (threads for c, processes for fmpy; cluster
              start and a warm-up round excluded), per engine, and the 2-worker speed-up.
  campaign12  `run_campaign` of 12 pairs on 1 worker with --engine c and --engine fmpy: the
              whole call's wall time (cluster start, inputs, worst-case checks, figures
              included) and its pair tasks'; target c >= 4x faster.
  campaign200 `run_campaign` of 200 pairs with a 300-evaluation search on 2 workers, --engine c;
              target <= 30 s.
  budget      the search of a campaign (--budget-pairs, default 100) with the old budget (300)
              and with --budget-new (1200) evaluations, --engine c: wall time and the worst case
              each finds.

    PYTHONPATH=. python bench/bench_campaign.py [--fmus DIR] [--sections steps,campaign12]
                                                [--repeats 7] [--pairs 6] [--budget-new 1200]
Without --fmus the Duffing FMUs are generated into a temporary folder first. The machine (CPU
count, load average before and after) is printed: on a shared machine, compare the ratios.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")     # tiny matrices: threads only hurt

import numpy as np  # noqa: E402

SECTIONS = ("steps", "workers", "campaign12", "campaign200", "budget")


def generate_fmus(out: Path) -> Path:
    subprocess.run([sys.executable, "-m", "generator", "generate", "--design", "li2",
                    "--no-check", "--out", str(out)], check=True, stdout=subprocess.DEVNULL)
    return out


def _signals(cfg, r, d):
    from generator.sim.signals import Signal
    t = cfg.signals.step_size * np.arange(len(r))
    signals = {k: Signal("table", (), t, r[:, i], "hold") for i, k in enumerate(cfg.reference_inputs)}
    signals.update({k: Signal("table", (), t, d[:, i], "hold")
                    for i, k in enumerate(cfg.disturbance_inputs)})
    return signals, float(t[-1])


def bench_steps(inputs, specs, root: Path, repeats: int) -> None:
    from generator.campaign.tasks import install_fmus, local_fmu
    from generator.interop.engine_c import cosimulate as c_cosimulate
    from generator.sim.master import cosimulate as fmpy_cosimulate

    cfg = inputs.config
    install_fmus(inputs.files, root)
    fmus = {"plant": str(local_fmu(cfg.plant_fmu)), "controller": str(local_fmu(cfg.controller_fmu))}
    (r, d), _ = specs[0].signals(cfg.signals)
    signals, stop = _signals(cfg, r, d)
    record = list(cfg.outputs + cfg.controls + cfg.scheduling)
    kw = dict(stop_time=stop, step_size=cfg.signals.step_size, signals=signals, record=record,
              progress=False)
    c_cosimulate(fmus, list(cfg.connections), **kw)         # compile/load, first session
    loop, wall, cpu = ({"c": [], "fmpy": []} for _ in range(3))
    for _ in range(repeats):
        for name, run in (("fmpy", fmpy_cosimulate), ("c", c_cosimulate)):
            t0, c0 = time.perf_counter(), time.thread_time()
            res = run(fmus, list(cfg.connections), **kw)
            wall[name].append(time.perf_counter() - t0)
            cpu[name].append(time.thread_time() - c0)
            loop[name].append(res.loop_time / res.steps_done)
    rho = res[cfg.scheduling[0]]
    moving = float(np.mean(np.diff(rho[:, None] if rho.ndim == 1 else rho, axis=0) != 0))
    lc, lf = statistics.median(loop["c"]), statistics.median(loop["fmpy"])
    wc, wf = statistics.median(wall["c"]), statistics.median(wall["fmpy"])
    n = res.steps_done
    print(f"steps: one run of {n} steps (rho changes on {100 * moving:.0f} % of the steps), "
          f"medians over {repeats} repeats")
    print(f"  stepping loop: c {lc * 1e6:6.2f} us/step (target <= 1.5), fmpy {lf * 1e6:6.2f} "
          f"us/step: {lf / lc:5.1f}x (target >= 5x)")
    print(f"  whole call:    c {wc / n * 1e6:6.2f} us/step ({wc * 1e3:.1f} ms/run), fmpy "
          f"{wf / n * 1e6:6.2f} us/step ({wf * 1e3:.1f} ms/run): {wf / wc:5.1f}x")
    # CPU time of this thread (the C loop runs in it): what the run costs without the waits
    # for a core of a shared machine
    cc, cf = statistics.median(cpu["c"]), statistics.median(cpu["fmpy"])
    print(f"  whole call, CPU time of the thread: c {cc / n * 1e6:6.2f} us/step, fmpy "
          f"{cf / n * 1e6:6.2f} us/step: {cf / cc:5.1f}x")


def start_engine(inputs, specs, workers: int, eng: str):
    """A local cluster as run_campaign starts it for `eng`: threads for c, processes for fmpy."""
    from generator.campaign.engine import Engine, Task, task_key
    from generator.campaign.tasks import evaluate_pair

    engine = Engine.start(workers=workers, scheduler=None, files=inputs.files,
                          processes=eng != "c")
    cfg = dataclasses.replace(inputs.config, engine=eng)
    warm = [Task(task_key("bench-warm", eng, i, time.time()), evaluate_pair, (cfg, specs[i]))
            for i in range(workers)]                 # every worker imports, installs, compiles
    engine.run(warm, None, progress=False, label="warm-up")
    return engine


def campaign_round(engine, inputs, specs, rep: int, eng: str) -> float:
    from generator.campaign.engine import Task, task_key
    from generator.campaign.tasks import evaluate_pair

    cfg = dataclasses.replace(inputs.config, engine=eng)
    tasks = [Task(task_key("bench", eng, rep, time.time(), s.to_json()), evaluate_pair, (cfg, s))
             for s in specs]
    t0 = time.perf_counter()
    engine.run(tasks, None, progress=False, label="bench")
    return time.perf_counter() - t0


def bench_workers(inputs, specs, repeats: int) -> None:
    walls = {(w, e): [] for w in (1, 2) for e in ("c", "fmpy")}
    engines = {key: start_engine(inputs, specs, *key) for key in walls}
    try:
        for rep in range(repeats):
            for (w, e) in walls:
                walls[(w, e)].append(campaign_round(engines[(w, e)], inputs, specs, rep, e))
    finally:
        for engine in engines.values():
            engine.close()
    runs = 2 * len(specs)
    print(f"workers: {len(specs)} pair tasks = {runs} runs per round, medians over {repeats}")
    for e in ("c", "fmpy"):
        t1, t2 = statistics.median(walls[(1, e)]), statistics.median(walls[(2, e)])
        print(f"  --engine {e:<4}: 1 worker {t1 / runs * 1e3:7.1f} ms/run ({runs / t1:6.1f} runs/s), "
              f"2 workers {t2 / runs * 1e3:7.1f} ms/run: speed-up {t1 / t2:.2f}x")
    c1, f1 = statistics.median(walls[(1, "c")]), statistics.median(walls[(1, "fmpy")])
    print(f"  pair tasks on 1 worker: c {f1 / c1:.1f}x faster than fmpy")


def _campaign(fmus: Path, out: Path, **kw) -> tuple[float, dict]:
    """Wall time and summary; summary["bench_cpu_time"]: CPU time of this process (with
    --engine c the workers are its threads, so that is the campaign's whole CPU time)."""
    from generator.campaign.run import run_campaign
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_campaign(fmus_dir=fmus, design="li2", out_dir=out, progress=False, **kw)
    return time.perf_counter() - t0, res.summary | {"bench_cpu_time": time.process_time() - c0}


def bench_campaign12(fmus: Path, root: Path) -> None:
    walls = {}
    for eng in ("fmpy", "c"):
        wall, s = _campaign(fmus, root / f"c12_{eng}", pairs=12, workers=1, engine=eng)
        walls[eng] = (wall, s["wall_time"]["campaign"])
        check = s["engine"]["engine_check"]
        cpu = (f", CPU {s['bench_cpu_time']:.1f} s" if s["engine"].get("workers_are") == "threads"
               else "")
        print(f"campaign12 --engine {eng:<4}: {wall:6.1f} s wall (pair tasks {walls[eng][1]:5.1f} s"
              f"{cpu}); worst case through both engines identical: {check.get('identical')}")
    print(f"  c is {walls['fmpy'][0] / walls['c'][0]:.1f}x faster in wall time (target >= 4x); "
          f"pair tasks {walls['fmpy'][1] / walls['c'][1]:.1f}x")


def bench_campaign200(fmus: Path, root: Path) -> None:
    wall, s = _campaign(fmus, root / "c200", pairs=200, workers=2, search=True,
                        search_budget=300, engine="c")
    sr = s["search"]
    cpu = s["bench_cpu_time"]
    print(f"campaign200: 200 pairs + a {sr['evaluations']}-evaluation search on 2 workers, "
          f"--engine c: {wall:.1f} s wall (target <= 30 s; pair tasks "
          f"{s['wall_time']['campaign']:.1f} s, search {sr.get('wall_time', float('nan')):.1f} s); "
          f"CPU time {cpu:.1f} s = {cpu / wall:.2f} cores busy of 2 (the rest went to the "
          f"machine's other load; on 2 free cores: about {cpu / 2:.0f} s)")


def bench_budget(fmus: Path, root: Path, new: int, pairs: int) -> None:
    for budget in (300, new):
        wall, s = _campaign(fmus, root / f"budget{budget}", pairs=pairs, workers=2, search=True,
                            search_budget=budget, engine="c")
        sr = s["search"]
        print(f"budget {budget:5d}: {wall:6.1f} s wall (search {sr.get('wall_time', float('nan')):.1f} s), "
              f"best {sr['kind']} ratio {sr['best_ratio']:.4g} = {sr['best_over_gamma']:.3f} gamma "
              f"({sr['evaluations']} evaluations, {pairs} pairs)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fmus", type=Path)
    ap.add_argument("--sections", default="steps,workers,campaign12,campaign200")
    ap.add_argument("--pairs", type=int, default=6, help="pair tasks per round (workers)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--budget-new", type=int, default=1200)
    ap.add_argument("--budget-pairs", type=int, default=100, help="campaign pairs (budget)")
    args = ap.parse_args()
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        ap.error(f"unknown section {unknown[0]!r} (sections: {', '.join(SECTIONS)})")
    # closing one of two LocalClusters restores dask's INFO logging for the other
    logging.disable(logging.WARNING)

    from generator.campaign.inputs import load_inputs
    from generator.campaign.signals import random_pair

    load0 = os.getloadavg()[0]
    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}, load average {load0:.2f}")
    with tempfile.TemporaryDirectory(prefix="lpvfmu_bench_campaign_") as tmp:
        root = Path(tmp)
        fmus = args.fmus or generate_fmus(root / "fmus")
        inputs = load_inputs(model=None, fmus_dir=fmus, design="li2", stop_time=20.0,
                             step_size=1e-3)
        specs = [random_pair(inputs.config.signals, 0, i) for i in range(args.pairs)]
        for section in sections:
            if section == "steps":
                bench_steps(inputs, specs, root, args.repeats)
            elif section == "workers":
                bench_workers(inputs, specs, args.repeats)
            elif section == "campaign12":
                bench_campaign12(fmus, root)
            elif section == "campaign200":
                bench_campaign200(fmus, root)
            elif section == "budget":
                bench_budget(fmus, root, args.budget_new, args.budget_pairs)
    print(f"load average {load0:.2f} -> {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
