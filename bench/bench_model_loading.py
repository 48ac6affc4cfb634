"""Benchmark of loading a model file against the number of its [experiment] cases.

Issue 15: the loader searched the whole file for every field's line, so loading was quadratic
in the number of tables (1000 cases 8 s, 8000 cases 234 s). Now the table headers are found once
per file. Prints the median load time of the Duffing with N extra cases (the case limit
MAX_EXPERIMENT_CASES is lifted for the measurement: beyond it a file is refused at once) and the
time per case. Target: linear (the time per case about constant).

    PYTHONPATH=. python bench/bench_model_loading.py [--cases 250 1000 4000 8000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import generator.model.loader as loader

ROOT = Path(__file__).resolve().parents[1]


def model_text(cases: int) -> str:
    text = (ROOT / "examples" / "duffing.toml").read_text()
    return text + "".join(f'\n[experiment.cases.c{i}]\ndisturbance = "constant:{i % 7}"\n'
                          for i in range(cases))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, nargs="*", default=[250, 1000, 4000, 8000])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    loader.MAX_EXPERIMENT_CASES = 10**9
    print(f"{platform.platform()}, Python {platform.python_version()}")
    print(f"{'cases':>7} {'load [s]':>9} {'per case [ms]':>14}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.cases:
            path = Path(tmp) / f"cases{n}.toml"
            path.write_text(model_text(n))
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                plant = loader.load_model(path)
                times.append(time.perf_counter() - t0)
            assert len(plant.experiment.cases) == n + 2
            t = statistics.median(times)
            print(f"{n:>7} {t:>9.3f} {1e3 * t / n:>14.3f}")


if __name__ == "__main__":
    main()
