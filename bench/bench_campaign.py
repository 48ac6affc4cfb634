"""Benchmark of the verification campaign's engine (generator/campaign/).

Prints, as medians over repeats:
  * runs per second of the campaign's pair tasks on a LocalCluster with 1 and with 2 worker
    processes (cluster start and a warm-up round excluded; no result cache), and the speed-up;
    target >= 1.6x with 2 workers;
  * the campaign's per-run overhead: wall time per run of those tasks on 1 worker against a
    bare co-simulation of the same runs (generator.cosim.cosimulate with the same held signals,
    in this process, nothing else); target <= 20 %;
  * the machine: CPU count and load average (the speed-up needs two free cores).

    PYTHONPATH=. python bench/bench_campaign.py [--fmus DIR] [--pairs 12] [--repeats 3]
                                                [--stop-time 20]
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


def campaign_rate(inputs, specs, workers: int, repeats: int) -> list[float]:
    """Wall time of the pair tasks on `workers` local workers, per repeat."""
    from generator.campaign.engine import Engine, Task, task_key
    from generator.campaign.tasks import evaluate_pair

    engine = Engine.start(workers=workers, scheduler=None, files=inputs.files)
    try:
        cfg = inputs.config
        # warm-up: every worker imports the package and installs the FMUs once
        warm = [Task(task_key("bench-warm", i, time.time()), evaluate_pair, (cfg, specs[i]))
                for i in range(workers)]
        engine.run(warm, None, progress=False, label="warm-up")
        times = []
        for rep in range(repeats):
            tasks = [Task(task_key("bench", rep, time.time(), s.to_json()), evaluate_pair, (cfg, s))
                     for s in specs]
            t0 = time.perf_counter()
            engine.run(tasks, None, progress=False, label="bench")
            times.append(time.perf_counter() - t0)
        return times
    finally:
        engine.close()


def bare_cosimulations(inputs, specs, root: Path) -> float:
    """Wall time of the same runs as bare co-simulations in this process."""
    from generator.cosim import Signal, cosimulate
    from generator.campaign.tasks import install_fmus, local_fmu

    cfg = inputs.config
    install_fmus(inputs.files, root)
    fmus = {"plant": str(local_fmu(cfg.plant_fmu)),
            "controller": str(local_fmu(cfg.controller_fmu))}
    h = cfg.signals.step_size
    runs = [sig for s in specs for sig in s.signals(cfg.signals)]
    t0 = time.perf_counter()
    for r, d in runs:
        t = h * np.arange(len(r))
        signals = {k: Signal("table", (), t, r[:, i], "hold")
                   for i, k in enumerate(cfg.reference_inputs)}
        signals.update({k: Signal("table", (), t, d[:, i], "hold")
                        for i, k in enumerate(cfg.disturbance_inputs)})
        cosimulate(fmus, list(cfg.connections), stop_time=float(t[-1]), step_size=h,
                   signals=signals, record=list(cfg.outputs + cfg.controls + cfg.scheduling),
                   progress=False)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fmus", type=Path)
    ap.add_argument("--pairs", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stop-time", type=float, default=20.0)
    args = ap.parse_args()
    logging.getLogger("distributed").setLevel(logging.ERROR)

    from generator.campaign.inputs import load_inputs
    from generator.campaign.signals import random_pair

    with tempfile.TemporaryDirectory(prefix="lpvfmu_bench_campaign_") as tmp:
        fmus = args.fmus or generate_fmus(Path(tmp) / "fmus")
        inputs = load_inputs(model=None, fmus_dir=fmus, design="li2", stop_time=args.stop_time,
                             step_size=1e-3)
        specs = [random_pair(inputs.config.signals, 0, i) for i in range(args.pairs)]
        runs = 2 * len(specs)
        load0 = os.getloadavg()[0]
        bare = [bare_cosimulations(inputs, specs, Path(tmp)) for _ in range(args.repeats)]
        one = campaign_rate(inputs, specs, 1, args.repeats)
        two = campaign_rate(inputs, specs, 2, args.repeats)
        load1 = os.getloadavg()[0]

    b, t1, t2 = statistics.median(bare), statistics.median(one), statistics.median(two)
    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}, load average {load0:.2f} -> {load1:.2f}")
    print(f"campaign: {len(specs)} pairs = {runs} runs of {args.stop_time:g} s at h = 1 ms "
          f"(Duffing li2), medians over {args.repeats} repeats")
    print(f"bare co-simulation (this process):  {b / runs * 1e3:8.1f} ms/run  "
          f"{runs / b:6.2f} runs/s")
    print(f"campaign, 1 worker:                 {t1 / runs * 1e3:8.1f} ms/run  "
          f"{runs / t1:6.2f} runs/s   overhead over bare {100 * (t1 / b - 1):+.1f} % "
          f"(target <= 20 %)")
    print(f"campaign, 2 workers:                {t2 / runs * 1e3:8.1f} ms/run  "
          f"{runs / t2:6.2f} runs/s   speed-up {t1 / t2:.2f}x (target >= 1.6x)")


if __name__ == "__main__":
    main()
