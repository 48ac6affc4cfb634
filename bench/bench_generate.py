"""Benchmark of `lpvfmu generate` (no arguments: built-in Duffing, every design it declares,
default preset, FMI 2, the paper's experiment with its 6 co-simulated runs, their reference
simulations, the figures and the report page).

Prints, as medians over repeats (each repeat a fresh Python process, as a user runs it):
  * the wall time of `python -m generator generate --out DIR`, its CPU time (user + system: on a
    machine shared with other jobs the wall time follows the load, the CPU time much less) and
    its exit code;
  * with --phases: where that wall time goes (imports, the designs, FMU builds, the experiment's
    runs, figures, the report page, the rest), measured in a child process that wraps the
    pipeline's stage functions with timers and runs the same `generate`.
Target (issue 17): <= 10 s wall on the 2-core machine, every check of today (exit code 0).

    PYTHONPATH=. python bench/bench_generate.py [--repeats 3] [--phases] [--model FILE]

--model FILE times `generate FILE` (every design the file declares, its [experiment]) instead
of the built-in Duffing; the Duffing's 10 s target does not apply to it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# (module, attribute, phase): the stage functions `generate` calls, looked up at call time
PHASES = (
    # the designs run in worker processes (one per core): their synthesis and verification are
    # timed together, as the wall time of all of them
    ("generator.synthesis.design", "design_controllers", "synthesis + verification"),
    ("generator.experiment.runner", "run_cases", "experiment runs (co-simulation + references)"),
    ("generator.workflow", "build_fmus", "fmu builds + controller json"),
    ("generator.experiment.paper", "paper_figures", "experiment figures"),
    ("generator.cli", "_write_report", "report page"),
)


def child(out_dir: str, model: list[str]) -> None:
    """Run `generate` once with timers around the stage functions; print the phases as JSON."""
    t_start = time.perf_counter()
    import importlib

    from generator import cli
    for mod in {m for m, _, _ in PHASES}:
        importlib.import_module(mod)
    t_imported = time.perf_counter()
    totals: dict[str, float] = {}
    active = [0]      # nesting depth: a stage called inside another counts once

    def timed(fun, phase):
        def wrapper(*args, **kwargs):
            if active[0]:
                return fun(*args, **kwargs)
            active[0] += 1
            t0 = time.perf_counter()
            try:
                return fun(*args, **kwargs)
            finally:
                totals[phase] = totals.get(phase, 0.0) + time.perf_counter() - t0
                active[0] -= 1
        return wrapper

    for mod, attr, phase in PHASES:
        m = sys.modules[mod]
        setattr(m, attr, timed(getattr(m, attr), phase))
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["generate", *model, "--out", out_dir])
    t_end = time.perf_counter()
    totals["imports"] = t_imported - t_start
    totals["rest"] = (t_end - t_start) - sum(totals.values())
    totals["total (in process)"] = t_end - t_start
    print(json.dumps({"exit_code": code, "phases": totals}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--phases", action="store_true", help="also the per-phase breakdown")
    ap.add_argument("--model", help="model file to generate (default: the built-in Duffing)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    model = [str(Path(args.model).resolve())] if args.model else []
    if args.child:
        child(args.child, model)
        return 0

    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    walls, cpus, codes, phases = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            load = " ".join(f"{x:.2f}" for x in os.getloadavg())
            out = Path(tmp) / f"run{i}"
            t0 = time.perf_counter()
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            proc = subprocess.run([sys.executable, "-m", "generator", "generate", *model, "--out", str(out)],
                                  cwd=ROOT, env=env, capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
            codes.append(proc.returncode)
            print(f"  run {i + 1}: {walls[-1]:.2f} s wall, {cpus[-1]:.2f} s CPU, exit code "
                  f"{proc.returncode} (load average before: {load})")
            if proc.returncode not in (0, 1):
                print(proc.stderr[-2000:])
            if args.phases:
                proc = subprocess.run([sys.executable, __file__, "--child", str(out) + "_p",
                                       *(["--model", args.model] if args.model else [])],
                                      cwd=ROOT, env=env, capture_output=True, text=True)
                if proc.returncode != 0:
                    print(proc.stderr[-2000:])
                    return 1
                phases.append(json.loads(proc.stdout.strip().splitlines()[-1])["phases"])
    print(f"lpvfmu generate: median {statistics.median(walls):.2f} s wall over {len(walls)} runs "
          f"({', '.join(f'{w:.2f}' for w in walls)}), median {statistics.median(cpus):.2f} s CPU, "
          f"exit codes {codes}" + (f" ({args.model})" if args.model else " (target <= 10 s wall, exit 0)"))
    if phases:
        print("phases (median over the runs, seconds, in one process):")
        for name in phases[0]:
            print(f"  {name:<46} {statistics.median(p.get(name, 0.0) for p in phases):7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
