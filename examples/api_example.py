"""The main job through the library API instead of the CLI.

Synthesizes the L2 and Li2 controllers of a model (default: the built-in Duffing oscillator),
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
    # the model's own experiment (the built-in Duffing's is the paper's), its first reference
    plan = lpv.experiment_plan(plant, stop_time=args.stop_time)
    reference = plan.cases[0].reference
    designed = {}
    for design in plant.designs:          # the designs the model declares
        incremental, realized, report = lpv.design_controller(plant, design, preset="default")
        designed[design] = (incremental, realized, report)
        print(f"{design}: gamma = {incremental.gamma:.4f}, verification "
              f"{'passed' if report.verification.passed else 'FAILED'}")

    built = lpv.build_fmus(plant, designed, args.out, fmi_version=2)
    for design, fmu in built.controller_fmus.items():
        report = lpv.simulate(built.plant_fmu, fmu, Path(args.out) / f"run_{design}",
                              reference=reference, disturbance=args.disturbance,
                              stop_time=plan.stop_time, step_size=plan.step_size, progress=False)
        m, dev = report["metrics"], report["deviation"]["sampled_data"]
        print(f"{design}, d_in = {args.disturbance:g}: max |e| over the last 5 s = "
              f"{m['max_abs_e_last']:.3g}, max rho = {m['max_rho']:.3g}, "
              f"co-simulation vs sampled-data reference {dev['max_abs_dy']:.2g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
