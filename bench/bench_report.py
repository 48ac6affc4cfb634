"""Time and size of report.html for the built-in Duffing (issue 20: <= 2 s, <= 3 MB).

    python bench/bench_report.py [FOLDER]

FOLDER: an existing `lpvfmu generate` output (default: one is generated into a temporary folder
first, the paper's experiment included). Prints the median of 3 in-process `write_report` calls
(wall and CPU: the machine is shared, CPU time is the figure a quiet machine would show as wall),
the split between the frozen-rho analysis and the figures, one cold `lpvfmu report` (a new
process: imports included) and the page's size.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from generator.report import figures as F
from generator.report import write_report
from generator.report.frozen import analyse


def timed(fn, *args):
    t, c = time.perf_counter(), time.process_time()
    out = fn(*args)
    return out, time.perf_counter() - t, time.process_time() - c


def main() -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", help="an existing `lpvfmu generate` output (default: "
                        "one is generated first)")
    args = parser.parse_args()
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; python {platform.python_version()}")
    if args.folder:
        folder = Path(args.folder)
    else:
        folder = Path(tempfile.mkdtemp(prefix="bench_report_"))
        _, wall, _ = timed(lambda: subprocess.run(
            [sys.executable, "-m", "generator", "generate", "--out", str(folder)], check=True,
            stdout=subprocess.DEVNULL, cwd=ROOT))
        print(f"lpvfmu generate (experiment and report included): {wall:.1f} s wall")
    write_report(folder)                       # warm: imports, matplotlib's font cache
    runs = [timed(lambda: write_report(folder)) for _ in range(3)]
    page = runs[-1][0].page
    print(f"write_report (warm, median of 3): {statistics.median(r[1] for r in runs):.2f} s wall, "
          f"{statistics.median(r[2] for r in runs):.2f} s CPU")
    for p in sorted(folder.glob("*_controller.json")):
        data = json.loads(p.read_text())
        a, wall, cpu = timed(analyse, data)
        parts = [f"analysis {cpu:.2f}"]
        for name, fn in (("S/KS/T", F.sensitivity_figure), ("Bode", F.bode_figure),
                         ("poles", F.poles_figure)):
            _, _, c = timed(fn, a, "bench")
            parts.append(f"{name} {c:.2f}")
        print(f"  {data['design']}: " + ", ".join(parts) + " s CPU")
    _, wall, _ = timed(lambda: subprocess.run(
        [sys.executable, "-m", "generator", "report", str(folder)], check=True,
        stdout=subprocess.DEVNULL, cwd=ROOT))
    print(f"lpvfmu report (cold process, imports included): {wall:.2f} s wall")
    size = page.stat().st_size
    print(f"{page.name}: {size / 1e6:.2f} MB ({size} bytes); target <= 2 s, <= 3 MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
