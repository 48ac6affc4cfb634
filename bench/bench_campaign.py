"""Benchmark of the verification campaign's engine (generator/campaign/).

Prints, as medians over repeats:
  * runs per second of the campaign's pair tasks on a LocalCluster with 1 and with 2 worker
    processes (cluster start and a warm-up round excluded; no result cache), and the speed-up;
    target >= 1.6x with 2 workers;
  * the campaign's per-run overhead: wall time per run of those tasks on 1 worker against a
    bare co-simulation of the same runs (generator.sim.master.cosimulate with the same held signals,
    in this process, nothing else); target <= 20 %;
  * the machine: CPU count and load average (the speed-up needs two free cores).

    PYTHONPATH=. python bench/bench_campaign.py [--fmus DIR] [--pairs 6] [--repeats 7]
                                                [--stop-time 20]
The variants are interleaved (bare, 1 worker, 2 workers, bare, ...) so that the load of a shared
machine hits them alike; the overhead over the co-simulations inside the campaign's own tasks
(measured in the same process at the same time) is printed too.
Without --fmus the Duffing FMUs are generated into a temporary folder first.
"""

from __future__ import annotations

import argparse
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


def generate_fmus(out: Path) -> Path:
    subprocess.run([sys.executable, "-m", "generator", "generate", "--design", "li2",
                    "--no-check", "--out", str(out)], check=True, stdout=subprocess.DEVNULL)
    return out


def start_engine(inputs, specs, workers: int):
    """A LocalCluster of `workers` processes, warmed up (every worker has imported the package
    and installed the FMUs)."""
    from generator.campaign.engine import Engine, Task, task_key
    from generator.campaign.tasks import evaluate_pair

    engine = Engine.start(workers=workers, scheduler=None, files=inputs.files)
    warm = [Task(task_key("bench-warm", i, time.time()), evaluate_pair, (inputs.config, specs[i]))
            for i in range(workers)]
    engine.run(warm, None, progress=False, label="warm-up")
    return engine


def campaign_round(engine, inputs, specs, rep: int) -> tuple[float, float]:
    """Wall time of the pair tasks (no cache) and the co-simulation time inside them."""
    from generator.campaign.engine import Task, task_key
    from generator.campaign.tasks import evaluate_pair

    tasks = [Task(task_key("bench", rep, time.time(), s.to_json()), evaluate_pair,
                  (inputs.config, s)) for s in specs]
    t0 = time.perf_counter()
    out = engine.run(tasks, None, progress=False, label="bench")
    wall = time.perf_counter() - t0
    return wall, sum(r["a"]["sim_time"] + r["b"]["sim_time"] for r in out.values())


def bare_cosimulations(inputs, specs, root: Path) -> tuple[float, float]:
    """Wall time of the same runs as bare co-simulations in this process, and the part of it
    outside the stepping loop (unpack, instantiate, free: cosimulate does it every run)."""
    from generator.campaign.tasks import install_fmus, local_fmu
    from generator.sim.master import cosimulate
    from generator.sim.signals import Signal

    cfg = inputs.config
    install_fmus(inputs.files, root)
    fmus = {"plant": str(local_fmu(cfg.plant_fmu)),
            "controller": str(local_fmu(cfg.controller_fmu))}
    h = cfg.signals.step_size
    runs = [sig for s in specs for sig in s.signals(cfg.signals)]
    setup = 0.0
    t0 = time.perf_counter()
    for r, d in runs:
        t = h * np.arange(len(r))
        signals = {k: Signal("table", (), t, r[:, i], "hold")
                   for i, k in enumerate(cfg.reference_inputs)}
        signals.update({k: Signal("table", (), t, d[:, i], "hold")
                        for i, k in enumerate(cfg.disturbance_inputs)})
        res = cosimulate(fmus, list(cfg.connections), stop_time=float(t[-1]), step_size=h,
                         signals=signals, record=list(cfg.outputs + cfg.controls + cfg.scheduling),
                         progress=False)
        setup += res.wall_time - res.loop_time
    return time.perf_counter() - t0, setup


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fmus", type=Path)
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--stop-time", type=float, default=20.0)
    args = ap.parse_args()
    # closing one of two LocalClusters restores dask's INFO logging for the other
    logging.disable(logging.WARNING)

    from generator.campaign.inputs import load_inputs
    from generator.campaign.signals import random_pair

    with tempfile.TemporaryDirectory(prefix="lpvfmu_bench_campaign_") as tmp:
        fmus = args.fmus or generate_fmus(Path(tmp) / "fmus")
        inputs = load_inputs(model=None, fmus_dir=fmus, design="li2", stop_time=args.stop_time,
                             step_size=1e-3)
        specs = [random_pair(inputs.config.signals, 0, i) for i in range(args.pairs)]
        runs = 2 * len(specs)
        load0 = os.getloadavg()[0]
        engines = {k: start_engine(inputs, specs, k) for k in (1, 2)}
        bare, setup, one, one_sim, two, two_sim = [], [], [], [], [], []
        try:
            # interleaved, so that a change of the machine's load hits every variant alike
            for rep in range(args.repeats):
                b_, s_ = bare_cosimulations(inputs, specs, Path(tmp))
                bare.append(b_)
                setup.append(s_)
                w1, sim1 = campaign_round(engines[1], inputs, specs, rep)
                one.append(w1)
                one_sim.append(sim1)
                w2, sim2 = campaign_round(engines[2], inputs, specs, rep)
                two.append(w2)
                two_sim.append(sim2)
        finally:
            for e in engines.values():
                e.close()
        load1 = os.getloadavg()[0]
        setup = statistics.median(setup)

    b, t1, t2 = statistics.median(bare), statistics.median(one), statistics.median(two)
    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}, load average {load0:.2f} -> {load1:.2f}")
    print(f"campaign: {len(specs)} pairs = {runs} runs of {args.stop_time:g} s at h = 1 ms "
          f"(Duffing li2), medians over {args.repeats} repeats")
    print(f"bare co-simulation (this process):  {b / runs * 1e3:8.1f} ms/run  "
          f"{runs / b:6.2f} runs/s   of which unpack/instantiate/free "
          f"{setup / runs * 1e3:.1f} ms/run")
    sim1 = statistics.median(one_sim)
    print(f"campaign, 1 worker:                 {t1 / runs * 1e3:8.1f} ms/run  "
          f"{runs / t1:6.2f} runs/s   overhead over bare {100 * (t1 / b - 1):+.1f} % "
          f"(target <= 20 %); over the co-simulations inside its tasks "
          f"{100 * (t1 / sim1 - 1):+.1f} %")
    sim2 = statistics.median(two_sim)
    print(f"campaign, 2 workers:                {t2 / runs * 1e3:8.1f} ms/run  "
          f"{runs / t2:6.2f} runs/s   speed-up {t1 / t2:.2f}x (target >= 1.6x)")
    # with two free cores a co-simulation takes as long on 2 workers as on 1; longer means the
    # workers wait for a core (other processes on the machine)
    print(f"co-simulation inside the tasks: {sim1 / runs * 1e3:.1f} ms/run on 1 worker, "
          f"{sim2 / runs * 1e3:.1f} ms/run on 2 workers ({sim2 / sim1:.2f}x: "
          f"{'cores shared with other load' if sim2 > 1.3 * sim1 else 'two cores free'})")


if __name__ == "__main__":
    main()
