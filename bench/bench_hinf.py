"""synthesis/hinf.py against python-control's H-infinity norm (issue 20: should hinf.py give way?).

    python bench/bench_hinf.py [FOLDER]

On every verification point of every controller JSON in FOLDER (default: both Duffing designs,
synthesized here) the frozen closed loop w -> z (hinf.closed_loop) is measured by
  * hinf_norm (ours: Hamiltonian iteration, rtol 1e-7 as verify.py uses it),
  * control.norm(sys, 'inf', method='scipy')   (python-control's own bisection, tol 1e-7),
  * control.norm(sys, 'inf', method='slycot')  (SLICOT AB13DD, if slycot is installed),
  * a dense frequency sweep (20000 log-spaced points + the peaks' neighbourhood), a lower bound,
and prints the worst relative difference between them and the median time per norm.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from generator.synthesis.hinf import closed_loop, hinf_norm, sigma_max  # noqa: E402
from generator.synthesis.verify import HINF_RTOL  # noqa: E402


def loops_from_json(folder: Path):
    for p in sorted(folder.glob("*_controller.json")):
        data = json.loads(p.read_text())
        for s in data["samples"]:
            P = {k: np.atleast_2d(np.array(v, float)) for k, v in s["plant"].items()}
            K = [np.atleast_2d(np.array(s["controller"][k], float)) for k in ("Ak", "Bk", "Ck", "Dk")]
            yield data["design"], closed_loop(P, *K)


def loops_synthesized():
    from generator.model import builtin_model
    from generator.synthesis.design import design_controller
    from generator.synthesis.verify import verification_grid

    plant = builtin_model()
    for design in ("l2", "li2"):
        inc, _, report = design_controller(plant, design, "default", check=False)
        gp = report.generalized_plant
        for rho in verification_grid(gp):
            yield design, closed_loop(gp.at(rho), *inc.matrices(rho))


def sweep(A, B, C, D, peak_w: float) -> float:
    w = np.logspace(-6, 7, 20000)
    if np.isfinite(peak_w) and peak_w > 0:
        w = np.concatenate([w, peak_w * np.linspace(0.98, 1.02, 2001)])
    n = A.shape[0]
    G = C @ np.linalg.solve(1j * w[:, None, None] * np.eye(n) - A, B) + D
    return float(np.linalg.svd(G, compute_uv=False)[:, 0].max()) if G.size else 0.0


def timed(fn, *args, repeats: int = 3, **kwargs):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn(*args, **kwargs)
        times.append(time.perf_counter() - t)
    return out, min(times)


def main() -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", type=Path, help="controller JSONs (default: both Duffing "
                        "designs, synthesized here)")
    args = parser.parse_args()
    import control as ct

    try:
        import slycot  # noqa: F401
        methods = ("scipy", "slycot")
    except ImportError:
        methods = ("scipy",)
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.1f}; python {platform.python_version()}, control {ct.__version__}"
          f"{', slycot installed' if 'slycot' in methods else ', no slycot'}")
    loops = list(loops_from_json(args.folder) if args.folder else loops_synthesized())
    times = {"hinf.py": [], **{m: [] for m in methods}}
    worst = {m: 0.0 for m in methods}
    worst_sweep = {"hinf.py": -np.inf, **{m: -np.inf for m in methods}}
    for _design, (A, B, C, D) in loops:
        (ours, w_peak), t = timed(hinf_norm, A, B, C, D, rtol=HINF_RTOL)
        times["hinf.py"].append(t)
        sys_ = ct.ss(A, B, C, D)
        lower = max(sweep(A, B, C, D, w_peak), sigma_max(A, B, C, D, w_peak))
        worst_sweep["hinf.py"] = max(worst_sweep["hinf.py"], (lower - ours) / ours)
        for m in methods:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                theirs, t = timed(ct.norm, sys_, "inf", tol=1e-7, method=m)
                theirs = float(theirs)
            times[m].append(t)
            worst[m] = max(worst[m], abs(theirs - ours) / ours)
            worst_sweep[m] = max(worst_sweep[m], (lower - theirs) / theirs)
    print(f"{len(loops)} frozen closed loops (w -> z, order {loops[0][1][0].shape[0]})")
    for name, ts in times.items():
        line = f"  {name:<22} median {1e3 * statistics.median(ts):7.2f} ms per norm"
        if name in worst:
            line += f"; max |theirs - hinf.py| / hinf.py = {worst[name]:.2e}"
        line += f"; sweep lower bound above it by at most {worst_sweep[name]:+.2e} (rel)"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
