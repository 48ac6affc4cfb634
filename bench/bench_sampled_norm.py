"""The sampled-data norm at rho = 0 (synthesis/lifting.py) against a brute-force sine sweep
through the FMUs, for the step sizes of the step-size advice.

    python bench/bench_sampled_norm.py DIR [DIR ...] [--design li2] [--steps 1e-3,3e-4,1e-4,3e-5]

Each DIR holds FMUs and controller JSONs written by `lpvfmu generate`. Per design and step h:
the lifted norm at rho = 0 (from the JSON's sample there), the frozen continuous-time H-infinity
norm, and the largest ||z|| / ||w|| over a steady-state window of small sines on r (rho stays
~0, the loop is LTI there) at frequencies around the lifted r -> z peak -- a lower bound of the
norm, through the FMUs as the master runs them (inputs held, u a staircase). Prints the table
and the machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from generator.campaign.inputs import load_inputs
from generator.campaign.tasks import install_fmus, simulate
from generator.synthesis.hinf import closed_loop, hinf_norm
from generator.synthesis.lifting import (
    lift_generalized_plant,
    lifted_closed_loop,
    sampled_data_norm,
    zoh_controller,
)

AMPLITUDE = 0.02            # r: y ~ 0.02, rho = y^2 ~ 4e-4 (frozen at 0 to 1e-3 of P)
SWEEP = (0.9, 0.95, 1.0, 1.05, 1.1)


def rho0_sample(json_path: Path):
    raw = json.loads(json_path.read_text())
    s = min(raw["samples"], key=lambda s: np.abs(np.array(s["rho"])).max())
    P = {k: np.atleast_2d(np.array(v, float)) for k, v in s["plant"].items()}
    K = tuple(np.atleast_2d(np.array(s["controller"][k], float)) for k in ("Ak", "Bk", "Ck", "Dk"))
    return raw, P, K


def r_peak(P, K, h) -> float:
    """The frequency (rad/s) of the lifted loop's largest r -> z gain."""
    A, B, C, D = lifted_closed_loop(lift_generalized_plant(P, h), zoh_controller(*K, h))
    w = np.geomspace(0.5, np.pi / h, 3000)
    g = [np.linalg.norm(C @ np.linalg.solve(np.exp(1j * x * h) * np.eye(len(A)) - A, B[:, :1])
                        + D[:, :1]) for x in w]
    k = int(np.argmax(g))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    fine = np.linspace(lo, hi, 200)
    g = [np.linalg.norm(C @ np.linalg.solve(np.exp(1j * x * h) * np.eye(len(A)) - A, B[:, :1])
                        + D[:, :1]) for x in fine]
    return float(fine[int(np.argmax(g))])


def sine_ratio(inp, h, omega, settle, window) -> float:
    cfg = inp.config
    # an integer number of periods in the window (else the sine's mean square is biased), and
    # the window's ends on the grid
    period = 2 * np.pi / omega
    window = max(1, round(window / period)) * period
    settle, window = h * round(settle / h), h * round(window / h)
    import dataclasses
    signals = dataclasses.replace(cfg.signals, step_size=h, stop_time=settle + window)
    assert signals.n_steps == round((settle + window) / h)
    cfg = dataclasses.replace(cfg, signals=signals, norms=cfg.norms.with_step(h))
    t = h * np.arange(signals.n_steps + 1)
    onset = 0.5 * (1 - np.cos(np.pi * np.clip(t / 0.5, 0, 1)))
    r = (AMPLITUDE * onset * np.sin(omega * t))[:, None] * np.ones((1, len(cfg.reference_inputs)))
    d = np.zeros((len(t), len(cfg.disturbance_inputs)))
    run = simulate(cfg, r, d)
    n1 = int(round(settle / h))
    # energy over the window [settle, T]: the whole horizon minus its prefix (filters from rest)
    z2 = cfg.norms.z_squared(run.r, run.y, run.u) - cfg.norms.z_squared(
        run.r[:n1 + 1], run.y[:n1 + 1], run.u[:n1 + 1])
    w2 = cfg.norms.w_squared(run.r, run.d) - cfg.norms.w_squared(run.r[:n1 + 1], run.d[:n1 + 1])
    return float(np.sqrt(z2 / w2)), float(np.abs(run.rho).max())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--design", default="li2")
    ap.add_argument("--steps", default="1e-3,3e-4,1e-4,3e-5")
    ap.add_argument("--settle", type=float, default=2.0)
    ap.add_argument("--window", type=float, default=2.0)
    args = ap.parse_args()
    steps = [float(s) for s in args.steps.split(",")]
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()}")
    tmp = tempfile.mkdtemp()
    for folder in args.dirs:
        for design in args.design.split(","):
            jp = Path(folder) / f"duffing_{design}_controller.json"
            if not jp.is_file():
                continue
            raw, P, K = rho0_sample(jp)
            cont = hinf_norm(*closed_loop(P, *K), rtol=1e-9)[0]
            opts = raw["options"]
            label = (f"{design} lyapunov {opts['lyapunov']} nu {opts['rate_bound']:g} points "
                     f"{opts['points']} (gamma {raw['gamma']:.4g}, frozen Hinf at rho=0 {cont:.4g})")
            print(label)
            for h in steps:
                inp = load_inputs(model=None, fmus_dir=folder, design=design,
                                  stop_time=h * round(4.0 / h), step_size=h)
                install_fmus(inp.files, tmp)
                lifted = sampled_data_norm(P, K, h)
                w0 = r_peak(P, K, h)
                t0 = time.perf_counter()
                best, where, rho_max = 0.0, None, 0.0
                for f in SWEEP:
                    ratio, rmax = sine_ratio(inp, h, f * w0, args.settle, args.window)
                    rho_max = max(rho_max, rmax)
                    if ratio > best:
                        best, where = ratio, f * w0
                print(f"  h = {h:g}: lifted {lifted:.4f}, sine sweep max {best:.4f} at "
                      f"{where:.1f} rad/s ({best / lifted - 1:+.2%}), max |rho| {rho_max:.2g}, "
                      f"{time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
