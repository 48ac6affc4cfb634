"""Benchmark of every command's fixed costs, as a user runs it: one fresh process per run.

For each command it prints the whole-process wall time and CPU time (user + system of the
process and its children: on a shared machine the wall time follows the load, the CPU time much
less), medians over --repeats runs, and the import cost of the command's modules
(`python -X importtime`, summed over the top-level imports; one run).

Commands: `lpvfmu --help`, `check` (when the CLI has it), `synthesize`, `generate` (the main
job), `simulate`, `campaign --pairs 12 --workers 1` with both engines, `report`. The FMUs for
simulate, campaign and report are generated once into a temporary folder first.

    PYTHONPATH=. python bench/bench_startup.py [--repeats 3] [--only help,campaign-c]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LPVFMU = [sys.executable, "-m", "generator"]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_once(args: list[str], cwd: Path) -> tuple[float, float, int]:
    """(wall s, CPU s of the process and its children, exit code) of one fresh process, into a
    fresh --out folder (a campaign resumes from the task results of an old one)."""
    if "--out" in args:
        shutil.rmtree(args[args.index("--out") + 1], ignore_errors=True)
    before = os.times()
    t0 = time.perf_counter()
    proc = subprocess.run(args, cwd=cwd, env=_env(), stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    if proc.returncode not in (0, 1):
        sys.stderr.write(f"{' '.join(args[2:])}: exit {proc.returncode}\n{proc.stderr[-2000:]}\n")
    return wall, cpu, proc.returncode


def import_cost(args: list[str], cwd: Path) -> float:
    """Seconds spent importing (the top-level entries of -X importtime), one run."""
    if "--out" in args:
        shutil.rmtree(args[args.index("--out") + 1], ignore_errors=True)
    proc = subprocess.run([args[0], "-X", "importtime", *args[1:]], cwd=cwd, env=_env(),
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    total_us = 0
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:"):
            continue
        parts = line.split("|")
        if len(parts) == 3 and not parts[2].startswith("  ") and parts[1].strip().isdigit():
            total_us += int(parts[1])
    return total_us / 1e6


def commands(work: Path, fmus: Path, model: Path | None) -> dict[str, list[str]]:
    cmds = {
        "help": [*LPVFMU, "--help"],
        "synthesize": [*LPVFMU, "synthesize", "--out", str(work / "syn")],
        "generate": [*LPVFMU, "generate", "--out", str(work / "gen")],
        "simulate": [*LPVFMU, "simulate", "--plant", str(fmus / "duffing_plant.fmu"),
                     "--controller", str(fmus / "duffing_li2_controller.fmu"),
                     "--out", str(work / "sim")],
        "campaign-c": [*LPVFMU, "campaign", "--fmus", str(fmus), "--design", "li2", "--pairs", "12",
                       "--workers", "1", "--engine", "c", "--out", str(work / "camp_c")],
        "campaign-fmpy": [*LPVFMU, "campaign", "--fmus", str(fmus), "--design", "li2", "--pairs", "12",
                          "--workers", "1", "--engine", "fmpy", "--out", str(work / "camp_fmpy")],
        "report": [*LPVFMU, "report", str(fmus)],
    }
    if model is not None:
        cmds["check"] = [*LPVFMU, "check", str(model)]
    return cmds


def has_check() -> bool:
    proc = subprocess.run([*LPVFMU, "check", "--help"], cwd=ROOT, env=_env(),
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return proc.returncode == 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="", help="comma-separated subset of the commands")
    a = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, "
          f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, python {platform.python_version()}")
    with tempfile.TemporaryDirectory(prefix="lpvfmu-startup-") as tmp:
        work = Path(tmp)
        fmus = work / "fmus"
        subprocess.run([*LPVFMU, "generate", "--no-check", "--out", str(fmus)], cwd=ROOT, env=_env(),
                       check=True, stdout=subprocess.DEVNULL)
        model = ROOT / "generator" / "model" / "duffing.toml"
        cmds = commands(work, fmus, model if has_check() and model.exists() else None)
        only = [c for c in a.only.split(",") if c]
        print(f"{'command':<15} {'wall s':>8} {'cpu s':>8} {'imports s':>10}  exit   (medians of {a.repeats})")
        walls = {}
        for name, args in cmds.items():
            if only and name not in only:
                continue
            runs = [run_once(args, work) for _ in range(a.repeats)]
            wall = statistics.median(r[0] for r in runs)
            cpu = statistics.median(r[1] for r in runs)
            walls[name] = wall
            imp = import_cost(args, work)
            codes = ",".join(sorted({str(r[2]) for r in runs}))
            print(f"{name:<15} {wall:8.2f} {cpu:8.2f} {imp:10.2f}  {codes}")
        if "campaign-c" in walls and "campaign-fmpy" in walls:
            print(f"campaign fmpy / c (whole command): {walls['campaign-fmpy'] / walls['campaign-c']:.2f}x")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
