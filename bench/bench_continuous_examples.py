"""Benchmark of the continuous reference (a) on every run of the examples' experiments.

For each model of examples/*.toml (and the unbalanced disk of tests/data, with its li2 default
law and with clamp, the saturating case), each design it declares (of --designs) and each case
of its experiment: the wall time of the continuous reference over the experiment's horizon, its
right-hand-side evaluations, and its note when it stopped (its evaluation budget,
experiment/reference.py CONTINUOUS_MAX_RHS_PER_SECOND). Target: at most 1 s per 20 s run.

    PYTHONPATH=. python bench/bench_continuous_examples.py [--designs l2,li2]
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")     # tiny matrices: threads only hurt

ROOT = Path(__file__).resolve().parents[1]
TARGET_PER_20_S = 1.0


def _models():
    import generator as lpv
    for path in sorted((ROOT / "examples").glob("*.toml")):
        yield path.stem, lpv.load_model(path)
    disk = lpv.load_model(ROOT / "tests" / "data" / "unbalanced_disk.toml")
    yield "unbalanced_disk (li2 default)", disk
    data = copy.deepcopy(disk.to_dict())
    data["inputs"]["u"]["anti_windup"] = "clamp"
    yield "unbalanced_disk (clamp)", lpv.model_from_dict(data, source="disk, clamp")


def _references(plant, case) -> list:
    """One reference per measured output, 0 for a measured-only one (as experiment/runs.py)."""
    tracked = iter(case.reference)
    return [next(tracked) if o.tracked else 0.0 for o in plant.outputs]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--designs", default="l2,li2", help="designs to run where declared")
    args = ap.parse_args(argv)
    import generator as lpv
    from generator.errors import LpvFmuError, SimulationError
    from generator.experiment.cases import experiment_plan
    from generator.experiment.reference_injection import references_for

    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {sys.version.split()[0]}")
    print(f"{'model':<30} {'design':<6} {'case':<8} {'horizon':>7} {'wall':>7} {'per 20 s':>8} "
          f"{'nfev':>7}  note")
    worst = 0.0
    for name, plant in _models():
        plan = experiment_plan(plant)
        for design in args.designs.split(","):
            if design not in plant.designs:
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    _, controller, _ = lpv.design_controller(plant, design, check=False)
            except LpvFmuError as exc:
                print(f"{name:<30} {design:<6} synthesis failed: {exc}")
                continue
            _, continuous = references_for(controller)
            for case in plan.cases:
                note, nfev = "", None
                for _ in range(2):      # the second call: the compiled kernel is cached
                    t0 = time.perf_counter()
                    try:
                        ref = continuous(plant, controller, reference=_references(plant, case),
                                         disturbance=list(case.disturbance), stop_time=plan.stop_time)
                        nfev = ref.stats.get("nfev")
                    except SimulationError as exc:
                        note = str(exc)[:90]
                    wall = time.perf_counter() - t0
                per20 = wall * 20.0 / plan.stop_time
                worst = max(worst, per20)
                flag = "" if per20 <= TARGET_PER_20_S else "  OVER TARGET"
                print(f"{name:<30} {design:<6} {case.name:<8} {plan.stop_time:6.3g}s {wall:6.3f}s "
                      f"{per20:7.3f}s {nfev if nfev is not None else '-':>7}  {note}{flag}")
    print(f"worst: {worst:.3f} s per 20 s run (target {TARGET_PER_20_S:g} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
