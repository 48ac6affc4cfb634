"""Benchmark of the generated FMUs (a script, not a test).

Prints, for each FMU: generation + compile (+ zip + validation) wall time; and through fmpy's
FMU2Slave/FMU3Slave the doStep cost of the controller (rho changing every step), the plant
(h = 1 ms) and a trivial generated FMU (y = k u) measured in the same run. Medians.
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

from generator.fmu import build_controller_fmu, build_gain_fmu, build_plant_fmu, c_compiler  # noqa: E402
from generator.model import builtin_model  # noqa: E402
from generator.pipeline import design_controller  # noqa: E402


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


def do_step_cost(path: Path, kind: str, steps: int, h: float = 1e-3) -> float:
    """Median over `steps` of the wall time of one fmu.doStep call (inputs set before, untimed)."""
    fmu, setter, vr, unzipdir = open_instance(path)
    clock = time.perf_counter_ns
    samples = []
    try:
        for k in range(steps):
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
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    return statistics.median(samples) * 1e-3     # microseconds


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
    args = parser.parse_args()

    print(f"machine: {machine()}")
    plant = builtin_model()
    t0 = time.perf_counter()
    controllers = {d: design_controller(plant, d, check=False)[1] for d in ("l2", "li2")}
    print(f"(synthesis of l2 + li2, not part of the build time: {time.perf_counter() - t0:.2f} s)")

    out = Path(tempfile.mkdtemp(prefix="lpvfmu-bench-"))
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
                times = []
                for i in range(args.repeats):
                    path = out / f"{name.split()[0]}_fmi{v}.fmu"
                    t0 = time.perf_counter()
                    build(path, v)
                    times.append(time.perf_counter() - t0)
                paths[(name, v)] = path
                print(f"  FMI {v}  {name:16s} {statistics.median(times):6.3f} s   (min {min(times):.3f} s)")

        print(f"\ndoStep through fmpy, median of {args.steps} steps at h = 1 ms "
              f"(timer overhead {timer_overhead():.3f} us, included):")
        for v in (2, 3):
            trivial = do_step_cost(paths[("gain (trivial)", v)], "gain", args.steps)
            ctrl = {d: do_step_cost(paths[(f"{d}_controller", v)], "controller", args.steps) for d in ("l2", "li2")}
            plant_cost = do_step_cost(paths[("plant", v)], "plant", args.steps)
            print(f"  FMI {v}  trivial FMU            {trivial:6.2f} us")
            for d, c in ctrl.items():
                print(f"  FMI {v}  {d:3s} controller (new rho) {c:6.2f} us   (target <= 2.0; "
                      f"{c - trivial:+.2f} us over trivial)")
            print(f"  FMI {v}  plant                  {plant_cost:6.2f} us   (target <= 1.5; "
                  f"{plant_cost - trivial:+.2f} us over trivial)")
    finally:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
