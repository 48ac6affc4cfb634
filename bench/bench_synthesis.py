"""Benchmark of the LMI synthesis (a script, not a test).

Prints medians of the wall time of
  1. each Duffing synthesis (l2 / li2 x paper / default): embedding + generalized plant + LMIs +
     reconstruction, i.e. design_controller(check=False), split into setup (checks, LMI data, the
     pilot solve that scales the LMIs) and the final solve; wall and process (cpu) time -- on a
     shared machine the cpu time is what the wall time would be on an idle core;
     target (issue 2): <= 1.0 s with the default preset;
  2. the growth with plant order: chains of 1 to 8 Duffing-like masses (2 to 16 plant states), the
     cubic spring on the measured first mass (generalized plant order = 2 masses + W1 + W2);
     target (issue 10): every chain succeeds and verifies, <= 10 s at 16 plant states;
  3. the growth with the number of scheduling variables (1 to 3): the Duffing with further
     nonlinear springs of the measured position, li2 maps y^2, cos(y), 1/(1 + y^2); target
     (issue 10): <= 30 s with 3 scheduling variables;
each with its gamma and whether verify(gp, realized) passed (its time is not in the medians), and
the machine it ran on.

    PYTHONPATH=. python bench/bench_synthesis.py [--repeats 5] [--growth-repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import clarabel  # noqa: E402
import cvxpy  # noqa: E402
import numpy  # noqa: E402

import generator  # noqa: E402,F401  (sets single-threaded BLAS before numpy loads)
from generator.errors import SynthesisError  # noqa: E402
from generator.lpv.embedding import resolve_design
from generator.lpv.genplant import generalized_plant
from generator.model import builtin_model, model_from_dict  # noqa: E402
from generator.synthesis.design import design_controller
from generator.synthesis.verify import verify as verify_controller

WEIGHTS = {"wiring": "tracking", "W1": {"num": [0.5012, 2.506], "den": [1.0, 2.506e-4]},
           "W2": {"num": [10.0, 800.0], "den": [1.0, 8.0e4]}, "W3": 1.5}


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = ""
    if hasattr(os, "getloadavg"):
        load = "  load average (1 min) %.2f" % os.getloadavg()[0]
    return (f"{platform.platform()}  {cpu}  {os.cpu_count()} CPUs{load}\n"
            f"Python {platform.python_version()}, numpy {numpy.__version__}, cvxpy {cvxpy.__version__}, "
            f"clarabel {clarabel.__version__}")


def chain_model(masses: int) -> dict:
    """`masses` masses in a chain (linear coupling springs), the first with the Duffing's cubic
    spring to ground, the actuator and the position sensor."""
    states, params = {}, {"m": 1.0, "k1": 0.5, "k2": 5.0, "d": 0.2, "kc": 1.0}
    for i in range(1, masses + 1):
        force = [f"- d*v{i}"]
        if i == 1:
            force += ["- k1*p1", "- k2*p1**3", "+ u"]
        if i > 1:
            force.append(f"- kc*(p{i} - p{i - 1})")
        if i < masses:
            force.append(f"- kc*(p{i} - p{i + 1})")
        states[f"p{i}"] = {"derivative": f"v{i}"}
        states[f"v{i}"] = {"derivative": f"({' '.join(force)})/m"}
    rho = {"rho": {"map": "y**2", "range": [0.0, 2.0]}}
    return {"model": {"name": f"chain{masses}"}, "parameters": params, "states": states,
            "inputs": {"u": {}}, "disturbances": {"d_in": {"adds_to": "u"}},
            "outputs": {"y": {"expression": "p1"}}, "generalized_plant": WEIGHTS,
            "designs": {"l2": {"scheduling": rho}, "li2": {"scheduling": rho}}}


def scheduled_model(n_rho: int) -> dict:
    """The Duffing with 1..3 nonlinear springs of the measured position; for |y| <= sqrt(2) the
    li2 maps y^2, cos(y), 1/(1 + y^2) lie in the given ranges."""
    force = ["-k1*x1", "-k2*x1**3", "-c*sin(x1)", "-a*atan(x1)"][:n_rho + 1]
    maps = [("rho1", "y**2", [0.0, 2.0]), ("rho2", "cos(y)", [0.15594369476537437, 1.0]),
            ("rho3", "1/(1 + y**2)", [1.0 / 3.0, 1.0])][:n_rho]
    return {"model": {"name": f"sched{n_rho}"},
            "parameters": {"m": 1.0, "k1": 0.5, "k2": 5.0, "d": 0.2, "c": 2.0, "a": 1.0},
            "states": {"x1": {"derivative": "x2"},
                       "x2": {"derivative": "(" + " ".join(force) + " - d*x2 + u)/m"}},
            "inputs": {"u": {}}, "disturbances": {"d_in": {"adds_to": "u"}},
            "outputs": {"y": {"expression": "x1"}}, "generalized_plant": WEIGHTS,
            "designs": {"li2": {"scheduling": {n: {"map": m, "range": r} for n, m, r in maps}}}}


def time_synthesis(plant, design: str, preset: str, repeats: int, *, verify: bool = False):
    """Medians of (wall, cvxpy setup, solver) seconds, the last gamma / solver status and report,
    and (verify=True) whether verify(gp, realized) passed on the last run (not timed in the wall).
    A failed synthesis is reported (wall time of the failed attempt, status = the error)."""
    walls, cpus, setups, solves = [], [], [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                inc, realized, report = design_controller(plant, design, preset, check=False)
        except SynthesisError as exc:
            return Timing(time.perf_counter() - t0, time.process_time() - c0, float("nan"),
                          float("nan"), float("nan"), f"FAILED: {exc}", None, None)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        setups.append(report.synthesis.setup_time)
        solves.append(report.synthesis.solve_time)
    verified = None
    if verify:
        ver = verify_controller(report.generalized_plant, realized)
        verified = "yes" if ver.passed else "NO: " + "; ".join(
            f"{name} {measured}" for name, measured, ok in ver.checks() if not ok)
    return Timing(statistics.median(walls), statistics.median(cpus), statistics.median(setups),
                  statistics.median(solves), inc.gamma, report.synthesis.status, report, verified)


@dataclass
class Timing:
    wall: float
    cpu: float          # process time: what the wall time would be on an idle core
    setup: float
    solve: float
    gamma: float
    status: str
    report: object
    verified: str | None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="runs per Duffing synthesis (default 5)")
    ap.add_argument("--growth-repeats", type=int, default=3, help="runs per growth point (default 3)")
    ap.add_argument("--quick", action="store_true", help="chains of 1 to 3 masses only and 1 repeat")
    ap.add_argument("--masses", type=int, nargs="*", help="chain lengths to run (default 1 to 8)")
    ap.add_argument("--no-verify", action="store_true", help="skip the verification of the growth points")
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats = args.growth_repeats = 1
    print(machine())
    print()

    print(f"1. Duffing synthesis (embedding + generalized plant + LMIs + reconstruction), median "
          f"of {args.repeats}")
    print(f"   {'design':6} {'preset':8} {'wall s':>8} {'cpu s':>8} {'setup s':>8} {'solve s':>8} "
          f"{'gamma':>8}  status")
    duffing = builtin_model()
    for design in ("l2", "li2"):
        for preset in ("paper", "default"):
            t = time_synthesis(duffing, design, preset, args.repeats)
            flag = "  (target <= 1.0 s: " + ("met)" if t.wall <= 1.0 else "NOT met)") \
                if preset == "default" else ""
            print(f"   {design:6} {preset:8} {t.wall:8.3f} {t.cpu:8.3f} {t.setup:8.3f} {t.solve:8.3f} "
                  f"{t.gamma:8.4f}  {t.status}{flag}", flush=True)
    print()

    masses = args.masses or ((1, 2, 3) if args.quick else range(1, 9))
    header = (f"   {'states':>6} {'order':>5} {'n_rho':>5} {'points':>6} {'wall s':>8} {'cpu s':>8} "
              f"{'setup s':>8} {'solve s':>8} {'gamma':>8}  {'verified':8}  status")

    def row(plant_states, order, n_rho, t: Timing, target: float) -> str:
        points = len(t.report.synthesis.points) if t.report else 0
        verified = "-" if t.verified is None else t.verified
        met = t.report is not None and t.verified in (None, "yes") and t.wall <= target
        what = f"<= {target:g} s" + ("" if t.verified is None else " and verified")
        flag = f"  (target {what}: " + ("met)" if met else "NOT met)")
        return (f"   {plant_states:6d} {order:5d} {n_rho:5d} {points:6d} {t.wall:8.3f} {t.cpu:8.3f} "
                f"{t.setup:8.3f} {t.solve:8.3f} {t.gamma:8.4f}  {verified:8}  {t.status}{flag}")

    print(f"2. growth with plant order (chain of Duffing-like masses, li2, default preset, 11-point "
          f"grid), median of {args.growth_repeats}")
    print(header)
    for k in masses:
        plant = model_from_dict(chain_model(k), source=f"<chain of {k}>")
        t = time_synthesis(plant, "li2", "default", args.growth_repeats, verify=not args.no_verify)
        order = generalized_plant(plant, *resolve_design(plant, "li2")).order
        print(row(len(plant.states), order, 1, t, 10.0), flush=True)
    print()

    print(f"3. growth with the number of scheduling variables (li2, default preset, default grid "
          f"11 / 5x5 / 3x3x3), median of {args.growth_repeats}")
    print(header)
    for n_rho in (1, 2, 3):
        plant = model_from_dict(scheduled_model(n_rho), source=f"<{n_rho} scheduling variables>")
        t = time_synthesis(plant, "li2", "default", args.growth_repeats, verify=not args.no_verify)
        order = generalized_plant(plant, *resolve_design(plant, "li2")).order
        print(row(len(plant.states), order, n_rho, t, 30.0), flush=True)
    if hasattr(os, "getloadavg"):
        print(f"\nload average (1 min) at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
