"""Run the benchmark scripts and write their figures to one page (docs/benchmarks.md).

    python bench/run_all.py --write docs/benchmarks.md            # every bench, full settings
    python bench/run_all.py --quick --write docs/benchmarks.md    # the fast ones, short settings
    python bench/run_all.py --only synthesis,generate             # a subset, printed only

Each bench is a script of this folder that prints its own medians and the machine it ran on;
this runner starts each one in its own process (so one bench's imports and caches do not time
another), records its exit status and wall time, and writes, under a header with the machine
and the date, a summary table (one row per bench) and each bench's printed figures as they
came. The page is generated, not edited by hand: rerun this script to refresh it. Figures from a
machine that other jobs share vary with them; compare the figures of one page.
"""

import argparse
import datetime
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


@dataclass(frozen=True)
class Bench:
    """One benchmark script: what it measures and the arguments of a full and of a quick run."""

    name: str
    script: str
    measures: str
    full: tuple = ()
    quick: tuple | None = None        # None: left out of --quick (it has no short setting)


BENCHES = (
    Bench("synthesis", "bench_synthesis.py", "synthesis time and γ: the Duffing and chains of masses",
          (), ("--quick", "--repeats", "1")),
    Bench("startup", "bench_startup.py", "every command's whole-process wall and CPU time and import cost",
          (), ("--repeats", "1", "--only", "help,synthesize")),
    Bench("generate", "bench_generate.py", "wall and CPU time of `lpvfmu generate`, by phase",
          ("--repeats", "3", "--phases"), ("--repeats", "1")),
    Bench("model_loading", "bench_model_loading.py", "loading model files with many experiment cases",
          (), ("--cases", "250", "--repeats", "1")),
    Bench("hinf", "bench_hinf.py", "frozen-ρ H∞ norms: synthesis/hinf.py against python-control", (), ()),
    Bench("continuous_examples", "bench_continuous_examples.py",
          "the continuous reference on every run of the examples' experiments", ()),
    Bench("reference", "bench_reference.py", "reference simulations: compiled kernel against Python",
          (), ("--repeats", "1", "--stop-time", "5")),
    Bench("cosim", "bench_cosim.py", "the fmpy master's cost per step",
          (), ("--repeats", "1", "--stop-time", "5")),
    Bench("fmu", "bench_fmu.py", "FMU build time and doStep cost",
          (), ("--steps", "2000", "--repeats", "1", "--blocks", "1")),
    Bench("export_c", "bench_export_c.py", "the embedded C library: ns per step",
          (), ("--steps", "20000", "--repeats", "1")),
    Bench("report", "bench_report.py", "the report page: size and time to write it", (), ()),
    Bench("experiment", "bench_experiment.py", "the model's experiment on 1 and 2 workers",
          (), ("--repeats", "1", "--workers", "1")),
    Bench("campaign", "bench_campaign.py", "campaigns: compiled engine against the fmpy master", ()),
    Bench("sampled_design", "bench_sampled_design.py", "sampled-data designs: γ and solve time per step", ()),
    Bench("platforms", "bench_platforms.py", "cross-compiled builds (needs zig)", ("--repeats", "3")),
    Bench("fuzz", "fuzz_fmus.py", "the FMI fuzzer: calls per second", ("--calls", "100000")),
)


def machine() -> list[str]:
    """The lines of the page's header that say where and when it was measured."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ""
    if hasattr(os, "getloadavg"):
        load = ", load average at the start " + " ".join(f"{x:.2f}" for x in os.getloadavg())
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip() or "unknown"
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return [f"- date: {now}; commit {commit}",
            f"- machine: {cpu}, {os.cpu_count()} CPUs{load}",
            f"- system: {platform.platform()}, Python {platform.python_version()}"]


def run(bench: Bench, quick: bool, timeout: float) -> dict:
    """Run one bench script; its output, exit status and wall time."""
    args = bench.quick if quick else bench.full
    cmd = [sys.executable, str(HERE / bench.script), *args]
    print(f"== {bench.name}: python bench/{bench.script} {' '.join(args)}", flush=True)
    t0 = time.perf_counter()
    try:
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)))
        status, out = ("ok" if done.returncode == 0 else f"exit {done.returncode}"), done.stdout
        if done.returncode:
            out += "\n" + done.stderr[-2000:]
    except subprocess.TimeoutExpired as exc:
        status = f"timed out after {timeout:g} s"
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
    wall = time.perf_counter() - t0
    print(out, flush=True)
    return {"bench": bench, "args": args, "status": status, "wall": wall, "out": out.rstrip()}


def page(results: list[dict], quick: bool) -> str:
    """The markdown page: header, summary table, then each bench's printed figures."""
    lines = ["# Benchmarks", "",
             "Written by `python bench/run_all.py --write docs/benchmarks.md"
             + (" --quick" if quick else "") + "` (do not edit: rerun it). Each bench prints medians",
             "of its repeats; on a machine shared with other jobs wall times follow the load, so",
             "compare figures of one page.", "", *machine(), "",
             "| bench | what it measures | command | wall time | status |", "|---|---|---|---|---|"]
    for r in results:
        cmd = " ".join(["python", f"bench/{r['bench'].script}", *r["args"]])
        lines.append(f"| [{r['bench'].name}](#{r['bench'].name}) | {r['bench'].measures} "
                     f"| `{cmd}` | {r['wall']:.1f} s | {r['status']} |")
    for r in results:
        lines += ["", f"## {r['bench'].name}", "", r["bench"].measures + ".", "", "```text",
                  r["out"] or "(no output)", "```"]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", type=Path, help="write the page here (e.g. docs/benchmarks.md)")
    ap.add_argument("--quick", action="store_true", help="only the benches with a short setting, short")
    ap.add_argument("--only", help="comma-separated bench names: " + ", ".join(b.name for b in BENCHES))
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per bench (default 1800)")
    args = ap.parse_args(argv)
    chosen = [b for b in BENCHES if not args.quick or b.quick is not None]
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = sorted(set(names) - {b.name for b in BENCHES})
        if unknown:
            ap.error(f"--only: no bench named {', '.join(unknown)}")
        chosen = [b for b in BENCHES if b.name in names]
    results = [run(b, args.quick and b.quick is not None, args.timeout) for b in chosen]
    if args.write:
        args.write.write_text(page(results, args.quick), encoding="utf-8")
        print(f"wrote {args.write}")
    return 0 if all(r["status"] == "ok" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
