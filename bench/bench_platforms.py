"""Benchmark of multi-platform FMU builds (a script, not a test).

Prints, per FMU (Duffing plant, l2 and li2 controllers; FMI 2 and 3), the median wall time of
generation + compile + pack + validation for `--platforms native` and `--platforms all`:
  * new model.c each build (a comment appended, so neither our object cache nor zig's compile
    cache holds the component's object: the cost of building a new model), shared wrappers
    from the object cache (the usual case);
  * all platforms with an empty object cache (the wrappers compiled too, for every target);
  * with --cold-zig, once: a fresh zig cache (zig builds compiler_rt, the MinGW CRT and the
    glibc stubs first: the cost of the very first cross build on a machine, e.g. in CI).
Target (issue 12): native <= 1 s per FMU.

    PYTHONPATH=. python bench/bench_platforms.py [--repeats 5] [--cold-zig]
"""

from __future__ import annotations

import argparse
import dataclasses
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

from generator.fmu.build import CACHE_ENV, build_fmu, c_compiler
from generator.fmu.controller_sources import generate_controller_sources
from generator.fmu.plant_sources import generate_plant_sources
from generator.fmu.platforms import compiler_version, zig_executable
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
    zig = compiler_version((zig_executable(), "cc")) if zig_executable() else "no zig"
    return (f"{cpu}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; {platform.system()} "
            f"{platform.release()}; Python {platform.python_version()}; {cc}; {zig}")


def with_new_model_c(sources, k: int):
    """The same sources with model.c made unique (a trailing comment): no cache holds its object."""
    files = dict(sources.files)
    files["sources/model.c"] += f"\n/* bench build {k} {time.time_ns()} */\n"
    return dataclasses.replace(sources, files=files)


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cold-zig", action="store_true", help="also time one build with a fresh zig cache")
    args = parser.parse_args()
    if zig_executable() is None:
        sys.exit("bench_platforms: needs zig (pip install ziglang)")
    print(f"machine: {machine()}")
    plant = builtin_model()
    controllers = {d: design_controller(plant, d, check=False)[1] for d in ("l2", "li2")}
    out = Path(tempfile.mkdtemp(prefix="lpvfmu-bench-platforms-"))
    saved = os.environ.get(CACHE_ENV)
    try:
        print(f"\nmedian of {args.repeats} builds, new model.c each time (seconds; target native <= 1.0):")
        print(f"  {'FMU':22s} {'native':>8s} {'all':>8s} {'all, empty object cache':>24s}")
        for v in (2, 3):
            sources = {"plant": generate_plant_sources(plant, v),
                       "l2 controller": generate_controller_sources(controllers["l2"], plant, v),
                       "li2 controller": generate_controller_sources(controllers["li2"], plant, v)}
            for name, src in sources.items():
                path = out / f"{name.split()[0]}_{v}.fmu"
                build_fmu(src, path, platforms="all")            # wrappers into the object cache
                native = [timed(lambda k=k: build_fmu(with_new_model_c(src, k), path))  # noqa: B023
                          for k in range(args.repeats)]
                every = [timed(lambda k=k: build_fmu(with_new_model_c(src, 100 + k), path, platforms="all"))  # noqa: B023
                         for k in range(args.repeats)]
                cold = []
                for k in range(args.repeats):
                    with tempfile.TemporaryDirectory(prefix="lpvfmu-bench-cache-") as cache:
                        os.environ[CACHE_ENV] = cache
                        cold.append(timed(lambda k=k: build_fmu(with_new_model_c(src, 200 + k), path,  # noqa: B023
                                                                platforms="all")))
                    if saved is None:
                        del os.environ[CACHE_ENV]
                    else:
                        os.environ[CACHE_ENV] = saved
                print(f"  FMI {v} {name:16s} {statistics.median(native):8.3f} {statistics.median(every):8.3f} "
                      f"{statistics.median(cold):24.3f}")
        if args.cold_zig:
            with tempfile.TemporaryDirectory(prefix="lpvfmu-bench-zig-") as zig_cache, \
                    tempfile.TemporaryDirectory(prefix="lpvfmu-bench-cache-") as cache:
                os.environ["ZIG_GLOBAL_CACHE_DIR"], os.environ[CACHE_ENV] = zig_cache, cache
                for v in (2, 3):
                    t = timed(lambda: build_fmu(generate_plant_sources(plant, v), out / "cold.fmu",  # noqa: B023
                                                platforms="all"))
                    print(f"\nfirst cross build with a fresh zig cache, FMI {v} plant, all platforms: {t:.1f} s")
                del os.environ["ZIG_GLOBAL_CACHE_DIR"]
    finally:
        shutil.rmtree(out, ignore_errors=True)
        if saved is None:
            os.environ.pop(CACHE_ENV, None)
        else:
            os.environ[CACHE_ENV] = saved


if __name__ == "__main__":
    main()
