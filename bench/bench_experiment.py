"""Benchmark of the main job's experiment (a script, not a test): serial vs parallel runs.

Builds the Duffing's FMUs once, then times the paper's experiment (2 designs x 2 cases, each
a co-simulation + the sampled-data and continuous references) with the runs in one process
(`workers=1`) and in worker processes (`workers=2`, ...), alternating, and prints the medians,
whether the trajectories are byte-identical, and the machine with its load.

    PYTHONPATH=. python bench/bench_experiment.py [--repeats 3] [--workers 1 2] [--model FILE]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
# single-threaded BLAS before numpy loads (as the package sets it)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from bench_synthesis import machine  # noqa: E402

from generator.experiment.cases import experiment_plan
from generator.experiment.job import run_model_experiment
from generator.model import builtin_model, load_model  # noqa: E402
from generator.synthesis.design import design_controller
from generator.workflow import build_fmus


def trajectories(exp_dir: Path) -> dict[str, bytes]:
    return {p.parent.name: p.read_bytes() for p in sorted(exp_dir.glob("*/trajectory.csv"))}


def _cpu_seconds() -> float:
    """User + system time of this process and of its finished child processes (the workers)."""
    own, children = (resource.getrusage(who) for who in (resource.RUSAGE_SELF,
                                                          resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--model", help="model file (default: the built-in Duffing)")
    args = ap.parse_args(argv)
    print(machine())
    plant = load_model(args.model) if args.model else builtin_model()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        designed = {d: design_controller(plant, d, check=False) for d in plant.designs}
    plan = experiment_plan(plant)
    with tempfile.TemporaryDirectory() as tmp:
        built = build_fmus(plant, designed, Path(tmp) / "fmus")
        times: dict[int, list[float]] = {w: [] for w in args.workers}
        cpu: dict[int, list[float]] = {w: [] for w in args.workers}
        outputs: dict[int, dict[str, bytes]] = {}
        for _ in range(args.repeats):
            for w in args.workers:
                out = Path(tmp) / f"w{w}"
                t0, c0 = time.perf_counter(), _cpu_seconds()
                summary = run_model_experiment(plant, plan, built.fmus(), built.controllers, out,
                                               progress=False, workers=w)
                times[w].append(time.perf_counter() - t0)
                cpu[w].append(_cpu_seconds() - c0)
                outputs[w] = trajectories(out / "experiment")
                if not summary["passed"]:
                    print(f"workers={w}: comparisons FAILED", flush=True)
        runs = len(plan.cases) * len(designed)
        print(f"\n{plant.name}: {runs} runs of {plan.stop_time:g} s at h = {plan.step_size:g} s, "
              f"median of {args.repeats} (load average after: {os.getloadavg()[0]:.2f})")
        base = args.workers[0]
        for w in args.workers:
            same = outputs[w] == outputs[base]
            print(f"  workers={w}: {statistics.median(times[w]):7.2f} s wall, "
                  f"{statistics.median(cpu[w]):6.2f} s CPU  "
                  f"(wall of each: {', '.join(f'{t:.2f}' for t in times[w])})  "
                  f"trajectories {'identical to' if same else 'DIFFER from'} workers={base}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
