"""Run `python -m generator generate examples/<model>.toml` for every example model and print the
results table of examples/README.md (markdown) and the wall time of each generate.

    PYTHONPATH=$PWD python examples/run_examples.py [--out DIR] [MODEL ...]

Every number of the table is read from what generate wrote: <DIR>/<model>/experiment/summary.json
(the runs: checks, verdicts, metrics, deviations) and <DIR>/<model>/<model>_<design>_controller.json
(gamma). Without --out the outputs go to a temporary folder that is removed afterwards.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
MODELS = ("duffing", "pendulum", "cubic_pendulum", "inverted_pendulum", "coupled_duffing",
          "mass_chain", "unbalanced_disk", "reactor")
DESIGNS = ("l2", "li2")
HEADER = ("| model | γ l2 | γ li2 | run | checks | tracks | ρ in P | overshoot | settling "
          "| max \\|e\\| last quarter | \\|Δy\\| sampled-data | \\|Δy\\| continuous |")
SEPARATOR = "|" + "---|" * 12


def generate(model: str, out: Path) -> tuple[float, subprocess.CompletedProcess]:
    """`python -m generator generate examples/<model>.toml --out out/<model>`: wall time, process."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "generator", "generate", str(EXAMPLES / f"{model}.toml"),
           "--out", str(out / model)]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    return time.perf_counter() - start, proc


def synthesis_times(stdout: str) -> dict[str, str]:
    """'synthesis: 12.3 s (...)' per design, from generate's printout."""
    times, design = {}, None
    for line in stdout.splitlines():
        if line.startswith("design "):
            design = line.split()[1]
        elif line.startswith("synthesis:") and design is not None:
            times[design] = line.split()[1]
    return times


def _e(v) -> str:
    return "n/a" if v is None else f"{v:.1e}"


def _tracks(metrics: dict) -> bool | None:
    # the verdict of generator/experiment/runner.tracks, for the paper's runs that do not carry it
    from generator.experiment.runner import tracks
    return tracks(metrics)


def _yes(v) -> str:
    return {True: "yes", False: "no", None: "n/a"}[v]


def run_rows(model: str, summary: dict, gammas: dict[str, float], unit: str) -> list[str]:
    rows = []
    for i, r in enumerate(summary["runs"]):
        case = r.get("case") or f"d{r['disturbance_N']:g}"
        run = f"{r['design']}_{case}"
        head = (f"{model} (paper)" if summary["kind"] == "paper" else model) if i == 0 else ""
        g = [f"{gammas[d]:.4f}" if i == 0 and d in gammas else "" for d in DESIGNS]
        if not r.get("complete"):
            rows.append(f"| {head} | {g[0]} | {g[1]} | {run} | FAIL: {r.get('error')} "
                        "| | | | | | | |")
            continue
        m, dev = r["metrics"], r.get("deviation") or {}
        checks = r.get("checks") or {}
        state = "pass" if checks and all(checks.values()) else ("info¹" if not checks else "FAIL")
        verdicts = r.get("verdicts") or {}
        tracks = verdicts.get("tracks", _tracks(m))
        inside = verdicts.get("rho_inside_P", m["time_rho_outside"] == 0)
        over = "n/a" if m["overshoot_percent"] is None else f"{m['overshoot_percent']:.1f} %"
        settle = "n/a" if m["settling_time"] is None else f"{m['settling_time']:.2f} s"
        rows.append(
            f"| {head} | {g[0]} | {g[1]} | {run} | {state} | {_yes(tracks)} | {_yes(inside)} "
            f"| {over} | {settle} | {m['max_abs_e_last']:.1e} {unit} "
            f"| {_e((dev.get('sampled_data') or {}).get('max_abs_dy'))} "
            f"| {_e((dev.get('continuous') or {}).get('max_abs_dy'))} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="*", metavar="MODEL",
                        help=f"some of {', '.join(MODELS)} (default: every one)")
    parser.add_argument("--out", type=Path, help="keep the outputs here (default: a temporary folder)")
    args = parser.parse_args(argv)
    unknown = [m for m in args.models if m not in MODELS]
    if unknown:
        parser.error(f"unknown example model(s): {', '.join(unknown)}")
    sys.path.insert(0, str(ROOT))
    from generator.model import load_model

    with tempfile.TemporaryDirectory(prefix="lpvfmu_examples_") as tmp:
        out = args.out or Path(tmp)
        rows, walls, ok = [], [], True
        for model in args.models or MODELS:
            wall, proc = generate(model, out)
            syn = synthesis_times(proc.stdout)
            syn_text = ", ".join(f"synthesis {d} {t} s" for d, t in syn.items())
            walls.append(f"{model}: {wall:.0f} s (exit {proc.returncode}"
                         + (f"; {syn_text}" if syn_text else "") + ")")
            print(f"# {walls[-1]}", file=sys.stderr, flush=True)
            summary_path = out / model / "experiment" / "summary.json"
            if not summary_path.is_file():
                ok = False
                last = (proc.stderr.strip() or proc.stdout.strip()).splitlines()
                rows.append(f"| {model} | — | — | | FAIL: {last[-1] if last else '?'} "
                            "| | | | | | | |")
                continue
            summary = json.loads(summary_path.read_text())
            gammas = {d: json.loads(p.read_text())["gamma"] for d in DESIGNS
                      if (p := out / model / f"{model}_{d}_controller.json").is_file()}
            unit = load_model(EXAMPLES / f"{model}.toml").outputs[0].unit or ""
            rows += run_rows(model, summary, gammas, unit)
            ok = ok and proc.returncode == 0 and bool(summary.get("passed"))
        print("\n".join([HEADER, SEPARATOR] + rows))
        print()
        print("wall time of `python -m generator generate examples/<model>.toml`:")
        print("\n".join(f"* {w}" for w in walls))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
