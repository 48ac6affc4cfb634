"""lpvfmu: the command line. Sub-commands are verbs: synthesize, generate, simulate, export.

User errors (LpvFmuError) are printed as one line and exit with code 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from . import __version__
from .errors import LpvFmuError

DEFAULT_OUT = Path("fmus")


def _load_plant(model: str | None):
    from .model import builtin_model, load_model
    return builtin_model() if model is None else load_model(model)


def _add_synthesis_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("synthesis options (override the preset)")
    g.add_argument("--preset", choices=("paper", "default"), default="default",
                   help="'paper': the paper's numbers; 'default': well conditioned, for FMUs (default)")
    g.add_argument("--lyapunov", choices=("constant", "affine_x", "affine_y"),
                   help="which Lyapunov block depends on rho (affine_y: filter block, frozen rho only; "
                        "affine_x: state-feedback block, with --rate-bound; constant: any rate)")
    g.add_argument("--rate-bound", type=float, metavar="NU",
                   help="bound nu on |d rho/dt| (a guarantee for rates up to nu; needs --lyapunov affine_x)")
    g.add_argument("--points", choices=("grid", "vertices"), help="impose the LMIs on a grid or the vertices")
    g.add_argument("--grid-points", type=int, metavar="N", help="grid points per scheduling axis")
    g.add_argument("--coupling", type=float, metavar="BETA",
                   help="coupling margin beta >= 1 in [X beta I; beta I Y] >= 0")


def _overrides(args) -> dict:
    return {"lyapunov": args.lyapunov, "rate_bound": args.rate_bound, "points": args.points,
            "grid_points": args.grid_points, "coupling": args.coupling}


def print_design(report, inc, file=None) -> None:
    file = file or sys.stdout
    print(f"design {inc.design}  preset {inc.preset}  gamma = {inc.gamma:.4f}", file=file)
    print(f"guarantee: {inc.guarantee}", file=file)
    print(f"synthesis: {report.synthesis_time:.2f} s (LMI solver status '{report.synthesis.status}')",
          file=file)
    ver = report.verification
    if ver is None:
        return
    width = max(len(c) for c, _, _ in ver.checks())
    print(f"verification on {ver.points} scheduling points ({report.verification_time:.1f} s):", file=file)
    for check, measured, ok in ver.checks():
        print(f"  {'ok  ' if ok else 'FAIL'} {check:<{width}}  {measured}", file=file)
    print(f"fastest frozen controller pole: {ver.fastest_pole:.4g} rad/s", file=file)


def cmd_synthesize(args) -> int:
    from .controller_json import write_controller_json
    from .pipeline import design_controller
    plant = _load_plant(args.model)
    inc, realized, report = design_controller(plant, args.design, args.preset, **_overrides(args))
    print_design(report, inc)
    path = write_controller_json(Path(args.out) / f"{plant.name}_{args.design}_controller.json", inc,
                                 plant, report.generalized_plant, report.verification)
    print(f"wrote {path}")
    return 0 if report.verification.passed else 1


def cmd_generate(args) -> int:
    from .pipeline import generate
    return generate(model=args.model, designs=("l2", "li2") if args.design == "both" else (args.design,),
                    preset=args.preset, fmi_version=args.fmi, out_dir=Path(args.out),
                    run_experiment=not args.no_check, overrides=_overrides(args),
                    step_size=args.step_size, stop_time=args.stop_time)


def cmd_simulate(args) -> int:
    from .experiment import simulate_command
    return simulate_command(args)


def cmd_export(args) -> int:
    from .export import export_command
    return export_command(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lpvfmu", description="Incremental LPV control of nonlinear plants, delivered as FMI "
        "co-simulation FMUs (Koelewijn, Toth, Nijmeijer).")
    parser.add_argument("--version", action="version", version=f"lpvfmu {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("synthesize", help="synthesize and verify one controller; write its JSON",
                       description="Synthesize the L2 (primal) or Li2 (incremental) LPV controller of a "
                       "model, verify it on a fine grid and write <out>/<model>_<design>_controller.json.")
    p.add_argument("model", nargs="?", help="model file (TOML); default: the built-in Duffing oscillator")
    p.add_argument("--design", choices=("l2", "li2"), default="li2", help="default: li2")
    p.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: fmus/)")
    _add_synthesis_options(p)
    p.set_defaults(func=cmd_synthesize)

    p = sub.add_parser("generate", help="generate the plant and controller FMUs (and run the experiment)",
                       description="Synthesize, generate and build <out>/<model>_plant.fmu and "
                       "<out>/<model>_<design>_controller.fmu (+ JSON); then, unless --no-check, run the "
                       "paper's experiment through fmpy and compare with the reference simulations.")
    p.add_argument("model", nargs="?", help="model file (TOML); default: the built-in Duffing oscillator")
    p.add_argument("--design", choices=("l2", "li2", "both"), default="both", help="default: both")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default 2)")
    p.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: fmus/)")
    p.add_argument("--no-check", action="store_true", help="skip the experiment and the comparisons")
    p.add_argument("--step-size", type=float, default=1e-3, help="experiment communication step (s)")
    p.add_argument("--stop-time", type=float, default=20.0, help="experiment horizon (s)")
    _add_synthesis_options(p)
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("simulate", help="co-simulate a plant FMU and a controller FMU with fmpy",
                       description="Closed-loop co-simulation of the two FMUs; writes DIR/trajectory.csv "
                       "and DIR/report.json (metrics and deviations from the reference simulations).")
    p.add_argument("--plant", required=True, help="plant FMU")
    p.add_argument("--controller", required=True, help="controller FMU")
    p.add_argument("--model", help="model file for the reference simulations (default: built-in)")
    p.add_argument("--stop-time", type=float, default=20.0)
    p.add_argument("--step-size", type=float, default=1e-3)
    p.add_argument("--reference", default="step:0:0.3:5",
                   help="reference signal: step:V0:V1:T, constant:V, or a CSV file time,value "
                        "(default step:0:0.3:5)")
    p.add_argument("--disturbance", default="constant:0",
                   help="physical input disturbance d_in, same syntax (default constant:0)")
    p.add_argument("--mode", choices=("gauss-seidel", "jacobi"), default="gauss-seidel")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("export", help="export for other tool chains (SSP, container FMU, MATLAB .mat)",
                       description="Export generated FMUs and controllers to other tool chains.")
    p.add_argument("kind", choices=("ssp", "container", "mat"))
    p.add_argument("--fmus", default=str(DEFAULT_OUT), help="folder with the generated FMUs (default fmus/)")
    p.add_argument("--design", choices=("l2", "li2"), default="li2")
    p.add_argument("--model", default="duffing", help="model name (file prefix; default duffing)")
    p.add_argument("--reference", default="step:0:0.3:5",
                   help="reference signal of the exported loop (default step:0:0.3:5)")
    p.add_argument("--disturbance", default="0",
                   help="d_in of the exported loop: a constant in N or a signal description (default 0)")
    p.add_argument("--fmi", type=int, choices=(2, 3), help="FMI version of the container FMU")
    p.add_argument("--stop-time", type=float, default=20.0)
    p.add_argument("--step-size", type=float, default=1e-3)
    p.add_argument("--out", help="target file (default <model>_<design>_loop.ssp / _loop.fmu / "
                                 "_controller.mat in the current folder)")
    p.set_defaults(func=cmd_export)

    from .campaign.cli import add_campaign_parser
    add_campaign_parser(sub)
    return parser


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    return f"lpvfmu: warning: {message}\n"


def main(argv=None) -> int:
    warnings.formatwarning = _one_line_warning
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            return int(args.func(args) or 0)
    except LpvFmuError as exc:
        print(f"lpvfmu: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("lpvfmu: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
