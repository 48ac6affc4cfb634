"""The main job through the library API instead of the CLI.

Synthesizes every controller a model declares (default: the built-in Duffing oscillator),
builds the FMUs into OUT, co-simulates the closed loop of each controller with a constant
input disturbance and prints what the paper's figures show: tracking error and scheduling
range.

    python examples/api_example.py [MODEL.toml] [--out DIR] [--stop-time 20] [--disturbance 6]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import generator as lpv


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", nargs="?")
    parser.add_argument("--out", default="api_example_out")
    parser.add_argument("--stop-time", type=float, help="default: the model's [experiment]")
    parser.add_argument("--disturbance", type=float, default=6.0)
    args = parser.parse_args(argv)

    plant = lpv.load_model(args.model) if args.model else lpv.builtin_model()
    # every design the model declares, synthesized and verified
    designed = {d: lpv.design_controller(plant, d, preset="default") for d in plant.designs}
    for design, controller in designed.items():
        print(f"{design}: gamma = {controller.gamma:.4f}, verification "
              f"{'passed' if controller.verification.passed else 'FAILED'}")

    # the FMUs of all of them, then one run each: the model's own experiment (the built-in
    # Duffing's is the paper's), its first reference, with a constant input disturbance
    built = lpv.build_fmus(plant, designed, args.out, fmi_version=2)
    for design in built.controller_fmus:
        run = designed[design].simulate(Path(args.out) / f"run_{design}", fmus=built,
                                        stop_time=args.stop_time, disturbance=args.disturbance)
        m, dev = run.metrics, run.deviation["sampled_data"]
        print(f"{design}, d_in = {args.disturbance:g}: max |e| over the last 5 s = "
              f"{m['max_abs_e_last']:.3g}, max rho = {m['max_rho']:.3g}, "
              f"co-simulation vs sampled-data reference {dev['max_abs_dy']:.2g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
