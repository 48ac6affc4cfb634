"""`--sampled` against the continuous designs at the FMU's step (docs/sampled.md).

For each step h: the gamma of the sampled-data design (synthesis/sampled.py: the bound of the
loop the FMU runs at h), its LMI iterations, solve time, fit degree and error, the deployed
controller's largest frozen-rho lifted norm; beside it the sampled-data norm at h of the
continuous designs (lifting.py, max over the verification grid and the advice points), which is
what those controllers achieve when the FMU runs them at h.

    python bench/bench_sampled_design.py [H ...]      (default 1e-3 3e-4 1e-4 3e-5)
"""

from __future__ import annotations

import os
import platform
import time

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from generator import builtin_model, design_controller  # noqa: E402

STEPS = (1e-3, 3e-4, 1e-4, 3e-5)


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("steps", nargs="*", type=float, metavar="H", help=f"step sizes (default {STEPS})")
    steps = tuple(parser.parse_args().steps) or STEPS
    plant = builtin_model()
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cpus, load "
          f"{os.getloadavg()[0]:.1f}")
    continuous = {}
    for label, design, opts in (("li2 default", "li2", {}),
                                ("li2 any rate", "li2", {"lyapunov": "constant", "points": "vertices"}),
                                ("l2 default", "l2", {})):
        inc, _, rep = design_controller(plant, design, step_size=steps[0], advice_steps=steps, **opts)
        continuous[label] = (inc.gamma, dict(rep.verification.sampled.advice))
    print("continuous designs: gamma, and the sampled-data norm at each h (lifting.py)")
    for label, (g, adv) in continuous.items():
        print(f"  {label:<13} gamma {g:.4f}  " + "  ".join(f"h={h:g}: {adv[h]:.4f}" for h in steps))
    print("sampled-data designs (--sampled):")
    print(f"  {'design':<6} {'h':>7} {'gamma':>8} {'iters':>5} {'solve s':>8} {'fit deg':>7} "
          f"{'fit err':>8} {'lifted max':>10} {'verified':>8}")
    for design in ("li2", "l2"):
        for h in steps:
            t = time.perf_counter()
            inc, _, rep = design_controller(plant, design, sampled=True, step_size=h)
            s, v = inc.synthesis, rep.verification
            print(f"  {design:<6} {h:>7g} {inc.gamma:>8.4f} {s.iterations:>5d} {s.solve_time:>8.2f} "
                  f"{s.fit_degree:>7d} {s.fit_error:>8.1e} {v.max_norm:>10.4f} {str(v.passed):>8}"
                  f"   ({time.perf_counter() - t:.1f} s wall)")


if __name__ == "__main__":
    main()
