"""Benchmark of the standalone C export (`lpvfmu export c`): nanoseconds per controller step on
this host.

Prints, per Duffing design (li2, l2) and real type (double, float), the median over repeats of
the wall time of one `<p>_step` call:
  * varying: y changes every step, so rho changes and each step recomputes dK(rho), the
    controller that runs and its exact zero-order hold (the worst case, the experiment's);
  * held: y constant, so the cached matrices are reused (the cost of the state update alone);
and the machine (CPU, compiler).

    PYTHONPATH=. python bench/bench_export_c.py [--steps 200000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TIMER = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "PFX.h"
static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}
int main(int argc, char **argv) {
    const long n = atol(argv[1]);
    const int varying = atoi(argv[2]);
    PFX_state s;
    PFX_real r[1] = {0.5}, y[1] = {0.1}, u[1];
    volatile double sink = 0.0;
    double t0, t1;
    long k;
    PFX_init(&s);
    t0 = now();
    for (k = 0; k < n; k++) {
        if (varying) y[0] = (PFX_real)(0.9 * sin(1e-3 * (double)k));
        if (PFX_step(&s, r, y, u) != 0) return 1;
        sink += u[0];
    }
    t1 = now();
    printf("%.3f\n", 1e9 * (t1 - t0) / (double)n);
    (void)sink;
    return 0;
}
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    from generator.interop.c_export import c_library_files
    from generator.model import builtin_model
    from generator.synthesis.design import design_controller

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        sys.exit("no C compiler (gcc / cc) on PATH")
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    print(f"machine: {platform.machine()} {platform.processor() or ''} ({os.cpu_count()} CPUs), "
          f"load {os.getloadavg()[0]:.2f}; compiler: {version}; flags -O2 -ffp-contract=off")
    plant = builtin_model()
    with tempfile.TemporaryDirectory() as tmp:
        for design in ("li2", "l2"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                _, realized, _ = design_controller(plant, design, check=False)
            lib = Path(tmp) / design
            lib.mkdir()
            for name, text in c_library_files(realized, model="duffing", step_size=1e-3).items():
                (lib / name).write_text(text)
            p = f"duffing_{design}"
            (lib / "timer.c").write_text(TIMER.replace("PFX", p))
            for real in ("double", "float"):
                exe = lib / f"timer_{real}"
                flags = [f"-D{p.upper()}_FLOAT"] if real == "float" else []
                subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", *flags, "timer.c", f"{p}.c",
                                f"{p}_zoh.c", "-lm", "-o", str(exe)], cwd=lib, check=True)
                for varying, label in ((1, "varying rho"), (0, "held rho")):
                    times = sorted(float(subprocess.run([str(exe), str(args.steps), str(varying)],
                                                        capture_output=True, text=True, check=True).stdout)
                                   for _ in range(args.repeats))
                    print(f"{design:4s} {real:6s} {label:12s}: {times[len(times) // 2]:9.1f} ns/step "
                          f"(median of {args.repeats} x {args.steps} steps; min {times[0]:.1f})")


if __name__ == "__main__":
    main()
