"""Benchmark of the reference simulations (reference.py) of the paper's experiment.

Prints, as medians over repeats, the wall time of the sampled-data reference (b) and of the
continuous reference (a) of each of the 4 runs of `lpvfmu generate` (Duffing, L2 and Li2
controllers of the default preset, step 0 -> 0.3 at 5 s, 0 and 6 N, 20 s, 1 ms grid), with the
compiled kernel (the default engine) and with the Python engine (the first implementation),
and the largest difference between the two engines' outputs y.
Target: each reference of one 20 s run well under a second.

    PYTHONPATH=. python bench/bench_reference.py [--repeats 5] [--python-repeats 1]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")     # tiny matrices: threads only hurt

import numpy as np  # noqa: E402


def timed(fun, repeats: int, **kw):
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fun(**kw)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the compiled engine")
    ap.add_argument("--python-repeats", type=int, default=1,
                    help="repeats of the Python engine (0: skip it)")
    ap.add_argument("--stop-time", type=float, default=20.0)
    args = ap.parse_args(argv)

    from generator.experiment.reference import continuous_reference, sampled_data_reference
    from generator.experiment.reference_kernel import compiled_loop
    from generator.model import builtin_model
    from generator.synthesis.design import design_controller

    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    plant = builtin_model()
    controllers = {d: design_controller(plant, d, check=False)[1] for d in ("l2", "li2")}
    t0 = time.perf_counter()
    for c in controllers.values():
        compiled_loop(plant, c)                     # compiled (or taken from the cache) once
    print(f"kernel build or cache load: {time.perf_counter() - t0:.2f} s (once per plant)")
    head = (f"{'run':<8} {'engine':<9} {'sampled-data (b)':>17} {'continuous (a)':>15} "
            f"{'b: |dy| engines':>16} {'a: |dy| engines':>16}")
    print(f"{args.stop_time:g} s at 1 ms, median wall time per reference")
    print(head)
    print("-" * len(head))
    totals = {"compiled": [0.0, 0.0], "python": [0.0, 0.0]}
    for design, controller in controllers.items():
        for dist in (0.0, 6.0):
            kw = dict(plant=plant, controller=controller, reference="step:0:0.3:5",
                      disturbance=dist, stop_time=args.stop_time)
            rows = {}
            for engine, repeats in (("compiled", args.repeats), ("python", args.python_repeats)):
                if repeats <= 0:
                    continue
                tb, b = timed(sampled_data_reference, repeats, step_size=1e-3, engine=engine, **kw)
                ta, a = timed(continuous_reference, repeats, t_eval=b.time, engine=engine, **kw)
                rows[engine] = (tb, ta, b, a)
                totals[engine][0] += tb
                totals[engine][1] += ta
            for engine, (tb, ta, b, a) in rows.items():
                dev = ""
                if engine == "python" and "compiled" in rows:
                    cb, ca = rows["compiled"][2], rows["compiled"][3]
                    dev = (f"{np.max(np.abs(cb.y - b.y)):16.1e} "
                           f"{np.max(np.abs(ca.y - a.y)):16.1e}")
                print(f"{design}_d{dist:g}".ljust(8) + f" {engine:<9} {tb:15.3f} s {ta:13.3f} s {dev}")
    for engine, (tb, ta) in totals.items():
        if tb:
            print(f"sum of the 4 runs, {engine:<8}: sampled-data {tb:.2f} s, continuous {ta:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
