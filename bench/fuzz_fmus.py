"""Long runs of the FMI call-sequence fuzzer (tests/drivers/fmi_fuzz.c): a script, not a test.

Builds the Duffing plant and the l2 / li2 controller FMUs (FMI 2 and 3), compiles each FMU's
own sources/ with ASan + UBSan, and runs fmi_fuzz on them for --calls calls per FMU (default
10^6), split into seeds of --calls-per-seed calls, --jobs runs at a time. Prints per FMU: the
calls, the fuzzer's calls per second, the sanitizer reports (must be 0), and the findings (OK
with a non-finite output, OK for an unknown value reference) grouped by kind, each with the
first seed and call that reproduces it:

    fmi_fuzz FMI_VERSION LIB TOKEN SEED CALLS VARIABLES -v      (prints every call)

    PYTHONPATH=. python bench/fuzz_fmus.py [--calls 1000000] [--keepstates] [--shipped]
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import os
import platform
import re
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from drivers.build import (  # noqa: E402
    SANITIZE,
    compile_driver,
    fuzz_arguments,
    instrumented_library,
    range_arguments,
    run_fuzzer,
)

from generator.fmu.build import build_controller_fmu, build_plant_fmu
from generator.model import builtin_model  # noqa: E402
from generator.synthesis.design import design_controller


def kind_of(message: str) -> str:
    """A finding without its numbers: the kind it is of."""
    text = re.sub(r"(-?nan|-?inf|-?[0-9.]+(e[-+]?\d+)?)$", "X", message)
    return re.sub(r"(vr|reference) \d+", r"\1 N", text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=10 ** 6, help="calls per FMU (default 10^6)")
    parser.add_argument("--calls-per-seed", type=int, default=10 ** 4)
    parser.add_argument("--first-seed", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--keepstates", action="store_true",
                        help="free instances with FMU states still allocated (leak check)")
    parser.add_argument("--shipped", action="store_true",
                        help="fuzz the shipped -O2 binaries (uninstrumented) instead of ASan/UBSan builds")
    args = parser.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.1f}; Python {platform.python_version()}")
    work = Path(tempfile.mkdtemp(prefix="lpvfmu-fuzz-"))
    plant = builtin_model()
    controllers = {d: design_controller(plant, d, check=False)[1] for d in ("l2", "li2")}
    fuzzer = compile_driver("fmi_fuzz", work, extra_flags=SANITIZE)
    seeds = range(args.first_seed, args.first_seed + -(-args.calls // args.calls_per_seed))
    extra = ("-keepstates",) if args.keepstates else ()
    print(f"{len(seeds)} seeds x {args.calls_per_seed} calls per FMU, {args.jobs} at a time"
          f"{', FMU states kept at FreeInstance' if args.keepstates else ''}"
          f"{', shipped binaries' if args.shipped else ', sources built with ' + ' '.join(SANITIZE)}")
    grand_total, clean = 0, True
    for v in (2, 3):
        for kind in ("plant", "l2", "li2"):
            fmu = work / f"{kind}_fmi{v}.fmu"
            if kind == "plant":
                build_plant_fmu(plant, fmu, fmi_version=v)
            else:
                build_controller_fmu(controllers[kind], plant, fmu, fmi_version=v)
            if args.shipped:
                with zipfile.ZipFile(fmu) as zf:
                    name, = [n for n in zf.namelist() if n.startswith("binaries/")]
                    library = work / f"shipped_{kind}_{v}{Path(name).suffix}"
                    library.write_bytes(zf.read(name))
            else:
                library = instrumented_library(fmu, work)
            arguments = fuzz_arguments(fmu)
            ranges = range_arguments(fmu)        # the solver tolerances' documented range

            def one(seed):
                start = time.perf_counter()
                run = run_fuzzer(fuzzer, library, arguments, seed, args.calls_per_seed,  # noqa: B023
                                 *ranges, *extra)  # noqa: B023
                return seed, run, time.perf_counter() - start

            t0 = time.perf_counter()
            with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
                timed = list(pool.map(one, seeds))
            elapsed = time.perf_counter() - t0
            runs = [(seed, run) for seed, run, _ in timed]
            per_run = sorted(calls_ / dt for (_, r, dt), calls_ in
                             zip(timed, (r.summary.get("calls", 0) for _, r, _ in timed)))
            calls = sum(r.summary.get("calls", 0) for _, r in runs)
            reports = sum(r.sanitizer_reports for _, r in runs)
            crashes = [seed for seed, r in runs if r.returncode not in (0, 3) and not r.sanitizer_reports]
            kinds, first = collections.Counter(), {}
            for seed, r in runs:
                for m in re.finditer(r"FINDING \d+: seed \d+, call (\d+): (.*)", r.stdout):
                    k = kind_of(m.group(2))
                    kinds[k] += 1
                    first.setdefault(k, (seed, int(m.group(1))))
            grand_total += calls
            clean &= not reports and not crashes
            print(f"\nFMI {v} {kind:5s}: {calls} calls in {elapsed:.1f} s wall; one fuzzer process: median "
                  f"{per_run[len(per_run) // 2]:,.0f} calls/s (process start included); sanitizer reports "
                  f"{reports}; crashes {len(crashes)}; seeds with findings "
                  f"{sum(1 for _, r in runs if r.summary.get('findings'))} of {len(runs)}")
            for seed, r in runs:
                if r.sanitizer_reports:
                    print(f"  seed {seed}: " + "\n    ".join(r.stderr.strip().splitlines()[:12]))
                    break
            for k, count in kinds.most_common():
                seed, call = first[k]
                print(f"  {count:5d} x {k}  (first: seed {seed}, call {call})")
    print(f"\ntotal {grand_total} calls; sanitizer reports and crashes: {'none' if clean else 'SOME (above)'}")


if __name__ == "__main__":
    main()
