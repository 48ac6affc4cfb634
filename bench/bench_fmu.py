"""Benchmark of the generated FMUs (a script, not a test).

Prints, for each FMU: generation + compile (+ zip + validation) wall time, with the compiled
FMI wrapper taken from the object cache (the usual case: generator.fmu.object_cache_dir) and,
once per FMI version, with an empty cache; and through fmpy's FMU2Slave/FMU3Slave the doStep
cost of the controller (rho changing every step), the plant (h = 1 ms) and a trivial generated
FMU (y = k u) measured in the same run. Medians (doStep: the lowest of --blocks block medians,
which keeps other processes on the machine out of the figure).
Targets (issue 3): build <= 1.0 s per FMU; doStep controller <= 2 us, plant <= 1.5 us.

    PYTHONPATH=. python bench/bench_fmu.py [--steps 20000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import fmpy  # noqa: E402
from fmpy import read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.fmi3 import FMU3Slave  # noqa: E402

from generator.fmu.build import (
    CACHE_ENV,
    build_controller_fmu,
    build_gain_fmu,
    build_plant_fmu,
    c_compiler,
    object_cache_dir,
)
from generator.fmu.controller_sources import generate_controller_sources, generate_gain_sources
from generator.fmu.plant_sources import generate_plant_sources
from generator.model import builtin_model  # noqa: E402
from generator.synthesis.design import design_controller


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cc = subprocess.run(c_compiler() + ["--version"], capture_output=True, text=True).stdout.splitlines()[0]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}, {os.cpu_count()} CPUs, load {load:.1f}; {platform.system()} {platform.release()}; "
            f"Python {platform.python_version()}, fmpy {fmpy.__version__}; {cc}")


def open_instance(path: Path):
    md = read_model_description(str(path))
    cls = FMU2Slave if md.fmiVersion == "2.0" else FMU3Slave
    unzipdir = fmpy.extract(str(path))
    fmu = cls(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="bench")
    fmu.instantiate()
    if md.fmiVersion == "2.0":
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        setter = fmu.setReal
    else:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        setter = fmu.setFloat64
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, setter, vr, unzipdir


def do_step_cost(path: Path, kind: str, steps: int, h: float = 1e-3, blocks: int = 5) -> float:
    """Wall time of one fmu.doStep call (inputs set before, untimed): the lowest of `blocks`
    medians over `steps` steps each."""
    fmu, setter, vr, unzipdir = open_instance(path)
    clock = time.perf_counter_ns
    medians, samples = [], []
    try:
        for k in range(steps * blocks):
            if k % steps == 0:
                if k:
                    medians.append(statistics.median(samples))
                samples = []
            t = k * h
            if kind == "controller":     # a new rho every step: state space + expm every step
                setter([vr["r"], vr["y"]], [1.0, 1.2 * math.sin(37.0 * t)])
            elif kind == "plant":
                setter([vr["u"], vr["d_in"]], [5.0 * math.sin(3.0 * t), 6.0 if t > 1.0 else 0.0])
            else:
                setter([vr["u"]], [t])
            t0 = clock()
            fmu.doStep(t, h)
            samples.append(clock() - t0)
        medians.append(statistics.median(samples))
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    return min(medians) * 1e-3     # microseconds


_CORE_DRIVER = r"""
#include <math.h>
#include <stdlib.h>
#include <stdio.h>
#include <time.h>
#include "model.c"
/* The model core alone (no FMI wrapper, no Python): argv = steps, kind (0 controller, 1 plant,
 * 2 trivial). Prints ns per step (setting the inputs included), the lowest of 20 blocks: that
 * keeps other processes on the machine out of the figure. */
static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
}
static int cmp(const void *a, const void *b) {
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}
int main(int argc, char **argv) {
    const long steps = atol(argv[1]);
    const int kind = atoi(argv[2]);
    const double h = 1e-3;
    double block[20];
    long k, b;
    ModelData *m = calloc(1, model_data_size());
    model_reset(m);
    model_initialize(m, 0.0, NULL);
    (void)argc;
    for (b = 0; b < 20; b++) {
        const double t0 = now();
        for (k = b * steps; k < (b + 1) * steps; k++) {
            const double t = k * h;
            if (kind == 0) {            /* controller: r, y (a new rho every step) */
                model_set_float64(m, CORE_IN1, 1.0, NULL);
                model_set_float64(m, CORE_IN2, 1.2 * sin(37.0 * t), NULL);
            } else if (kind == 1) {     /* plant: u, d_in */
                model_set_float64(m, CORE_IN1, 5.0 * sin(3.0 * t), NULL);
                model_set_float64(m, CORE_IN2, t > 1.0 ? 6.0 : 0.0, NULL);
            } else {
                model_set_float64(m, CORE_IN1, t, NULL);
            }
            if (model_do_step(m, t, h, NULL) != MODEL_OK) { printf("nan\n"); return 1; }
        }
        block[b] = (now() - t0) / steps;
    }
    qsort(block, 20, sizeof block[0], cmp);
    printf("%.1f\n", block[0]);
    return 0;
}
"""
_CORE_INPUTS = {"controller": (0, "vr_r", "vr_y"), "plant": (1, "vr_u", "vr_d_in"),
                "gain": (2, "vr_u", "vr_u")}


def core_step_cost(sources, kind: str, steps: int = 1000) -> float:
    """ns per doStep of the model core alone, compiled like the FMU (-O2) into a C loop (the
    lowest of 20 blocks of `steps` steps)."""
    code, in1, in2 = _CORE_INPUTS[kind]
    with tempfile.TemporaryDirectory(prefix="lpvfmu-bench-core-") as tmp:
        root = Path(tmp)
        for rel, text in sources.files.items():
            if rel.startswith("sources/"):
                (root / Path(rel).name).write_text(text)
        extra = [str(root / "zoh.c")] if (root / "zoh.c").is_file() else []
        (root / "driver.c").write_text(_CORE_DRIVER)
        exe = root / "driver"
        subprocess.run(c_compiler() + ["-std=c99", "-O2", "-D_POSIX_C_SOURCE=199309L", f"-DCORE_IN1={in1}",
                                       f"-DCORE_IN2={in2}", "-I", str(root), str(root / "driver.c"), *extra,
                                       "-o", str(exe), "-lm"], check=True)
        out = subprocess.run([str(exe), str(steps), str(code)], capture_output=True, text=True, check=True)
    return float(out.stdout)


def timer_overhead(n: int = 20000) -> float:
    clock = time.perf_counter_ns
    samples = []
    for _ in range(n):
        t0 = clock()
        samples.append(clock() - t0)
    return statistics.median(samples) * 1e-3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="doSteps per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="builds per FMU for the build-time median")
    parser.add_argument("--blocks", type=int, default=5, help="blocks of --steps doSteps (lowest median)")
    args = parser.parse_args()

    print(f"machine: {machine()}")
    plant = builtin_model()
    t0 = time.perf_counter()
    controllers = {d: design_controller(plant, d, check=False)[1] for d in ("l2", "li2")}
    print(f"(synthesis of l2 + li2, not part of the build time: {time.perf_counter() - t0:.2f} s)")

    out = Path(tempfile.mkdtemp(prefix="lpvfmu-bench-"))
    saved_cache = os.environ.get(CACHE_ENV)
    print(f"object cache: {object_cache_dir()}")
    builders = {
        "plant": lambda p, v: build_plant_fmu(plant, p, fmi_version=v),
        "l2_controller": lambda p, v: build_controller_fmu(controllers["l2"], plant, p, fmi_version=v),
        "li2_controller": lambda p, v: build_controller_fmu(controllers["li2"], plant, p, fmi_version=v),
        "gain (trivial)": lambda p, v: build_gain_fmu(p, fmi_version=v),
    }
    paths = {}
    try:
        print(f"\ngeneration + compile + zip + validation, median of {args.repeats} (target <= 1.0 s):")
        for v in (2, 3):
            for name, build in builders.items():
                path = out / f"{name.split()[0]}_fmi{v}.fmu"
                build(path, v)                   # the compiled wrapper is in the cache from now on
                times = []
                for _i in range(args.repeats):
                    t0 = time.perf_counter()
                    build(path, v)
                    times.append(time.perf_counter() - t0)
                paths[(name, v)] = path
                print(f"  FMI {v}  {name:16s} {statistics.median(times):6.3f} s   (min {min(times):.3f} s)")
            cold = []
            for _i in range(args.repeats):
                with tempfile.TemporaryDirectory(prefix="lpvfmu-bench-cache-") as cache:
                    os.environ[CACHE_ENV] = cache
                    try:
                        t0 = time.perf_counter()
                        builders["li2_controller"](out / "cold.fmu", v)
                        cold.append(time.perf_counter() - t0)
                    finally:
                        if saved_cache is None:
                            del os.environ[CACHE_ENV]
                        else:
                            os.environ[CACHE_ENV] = saved_cache
            print(f"  FMI {v}  {'li2, empty cache':16s} {statistics.median(cold):6.3f} s   (min {min(cold):.3f} s)")

        print(f"\ndoStep through fmpy, lowest of {args.blocks} medians of {args.steps} steps at h = 1 ms "
              f"(timer overhead {timer_overhead():.3f} us, included):")
        for v in (2, 3):
            trivial = do_step_cost(paths[("gain (trivial)", v)], "gain", args.steps, blocks=args.blocks)
            ctrl = {d: do_step_cost(paths[(f"{d}_controller", v)], "controller", args.steps, blocks=args.blocks)
                    for d in ("l2", "li2")}
            plant_cost = do_step_cost(paths[("plant", v)], "plant", args.steps, blocks=args.blocks)
            print(f"  FMI {v}  trivial FMU            {trivial:6.2f} us")
            for d, c in ctrl.items():
                print(f"  FMI {v}  {d:3s} controller (new rho) {c:6.2f} us   (target <= 2.0; "
                      f"{c - trivial:+.2f} us over trivial)")
            print(f"  FMI {v}  plant                  {plant_cost:6.2f} us   (target <= 1.5; "
                  f"{plant_cost - trivial:+.2f} us over trivial)")

        print("\nmodel core alone in a C loop (no FMI wrapper, no Python; same core for FMI 2 and 3), "
              "ns per step with the inputs set every step, lowest of 20 blocks:")
        sources = {"controller l2": generate_controller_sources(controllers["l2"], plant, 2),
                   "controller li2": generate_controller_sources(controllers["li2"], plant, 2),
                   "plant": generate_plant_sources(plant, 2), "trivial": generate_gain_sources(2)}
        for name, src in sources.items():
            kind = name.split()[0].replace("trivial", "gain")
            print(f"  {name:16s} {core_step_cost(src, kind):8.1f} ns")
    finally:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
