"""lpvfmu: the command line. Sub-commands are verbs: check, synthesize, generate, simulate, export, report.

This module owns argparse and every line printed; it calls the library (`generator`'s public
API) with explicit keyword arguments. User errors (LpvFmuError, a bad command line, an OS error
writing the outputs) are printed as one line and exit with code 2; no traceback.

Every option is checked before any work (`_check_options`): numbers finite and in range when
argparse reads them, then the combinations (stop time / step size), the output folder or file,
the signals -- so a bad option never costs a synthesis or a build and never writes anything.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

from . import __version__
from .designs import DEFAULT_DESIGN, DESIGN_NAMES
from .errors import LpvFmuError, OptionError, UsageError
from .experiment.scenario import PAPER
from .fmu.versions import DEFAULT_FMI_VERSION, FMI_VERSIONS
from .interop.engine_c import ENGINES
from .interop.exports import EXPORT_KINDS
from .model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME
from .sim.plan import DEFAULT_MODE, EXCHANGE_MODES
from .synthesis.options import DEFAULT_PRESET, LYAPUNOV_CHOICES, POINT_CHOICES, PRESETS

DEFAULT_OUT = Path("fmus")
_SIGNAL_HELP = "step:V0:V1:T, constant:V, or a CSV file time,value"


class _Parser(argparse.ArgumentParser):
    """argparse with its errors raised as UsageError (one line, exit 2, through `main`)
    instead of a usage block and sys.exit."""

    def error(self, message):
        raise UsageError(f"{message} (see '{self.prog} --help')")


# ---- option types: every number finite, every count a positive integer ----------------------

def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive(what: str):
    def positive(text: str) -> float:
        value = _number(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{what} must be positive, got {text!r}")
        return value
    return positive


def _count(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def _steps(text: str) -> tuple[float, ...]:
    """A comma-separated list of positive step sizes in seconds."""
    out = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected step sizes in s, got {item.strip()!r} "
                                             f"in {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"every step size must be positive and finite, got "
                                             f"{item.strip()!r} in {text!r}")
        out.append(value)
    return tuple(out)


def _add_sampled_steps(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sampled-steps", type=_steps, metavar="H,H,...",
                   help="step sizes (s) of the sampled-data step-size advice (default "
                        "1e-3,3e-4,1e-4,3e-5): the largest whose sampled-data norm stays within "
                        "5%% of gamma is advised")


def _add_sampled(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sampled", action="store_true",
                   help="synthesize for the loop the FMU runs (plant continuous, u held, y sampled "
                        "at the step size): discrete-time LMIs on the lifted plant, the controller "
                        "a difference equation (designs l2 and li2; docs/sampled.md)")


def _sampled_step(args, plant) -> float | None:
    """The step h of a --sampled synthesis: --step-size, else the model's [experiment] step_size
    (None: neither; design_controller names the missing option)."""
    if args.step_size is not None:
        return args.step_size
    return plant.experiment.step_size if plant.experiment is not None else None


def _load_plant(model: str | None):
    from .model.loader import builtin_model, load_model
    return builtin_model() if model is None else load_model(model)


def _add_synthesis_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("synthesis options (override the preset)")
    g.add_argument("--preset", choices=tuple(PRESETS), default=DEFAULT_PRESET,
                   help="'paper': the paper's numbers; 'default': well conditioned, for FMUs (default)")
    g.add_argument("--lyapunov", choices=LYAPUNOV_CHOICES,
                   help="which Lyapunov block depends on rho (affine_y: filter block, frozen rho only; "
                        "affine_x: state-feedback block, with --rate-bound; constant: any rate)")
    g.add_argument("--rate-bound", type=_number, metavar="NU",
                   help="bound nu on |d rho/dt| (a guarantee for rates up to nu; needs --lyapunov affine_x)")
    g.add_argument("--points", choices=POINT_CHOICES, help="impose the LMIs on a grid or the vertices")
    g.add_argument("--grid-points", type=_count, metavar="N", help="grid points per scheduling axis")
    g.add_argument("--coupling", type=_number, metavar="BETA",
                   help="coupling margin beta >= 1 in [X beta I; beta I Y] >= 0")


def _overrides(args) -> dict:
    return {"lyapunov": args.lyapunov, "rate_bound": args.rate_bound, "points": args.points,
            "grid_points": args.grid_points, "coupling": args.coupling}


_MARK = {"pass": "pass", "fail": "FAIL", "info": "info", "warn": "warn"}


def print_design(report, inc, file=None) -> None:
    """The synthesis result and the verification table of one design."""
    file = file or sys.stdout
    print(f"design {inc.design.name}  preset {inc.preset}  gamma = {inc.gamma:.4f}", file=file)
    auto = getattr(report.generalized_plant.lpv, "auto", None)
    if auto is not None:
        print(auto.summary(), file=file)
    print(f"guarantee: {inc.guarantee.text(with_sampled=False)}", file=file)
    print(f"synthesis: {report.synthesis_time:.2f} s (LMI solver status '{report.synthesis.status}')",
          file=file)
    ver = report.verification
    if ver is None:
        return
    width = max(len(c.name) for c in ver.checks())
    print(f"verification on {ver.points} scheduling points ({report.verification_time:.1f} s):", file=file)
    for check in ver.checks():
        print(f"  {_MARK[check.state]} {check.name:<{width}}  {check.measured}", file=file)


# ---- the checks of the options, before any work ---------------------------------------------

def _check_run(args) -> None:
    """The run's options as one `RunOptions` (args.run_options: what `simulate` and `export`
    pass on). generate: the model's [experiment] decides, its plan builds them; given options
    are checked here with the default of the other, before the model is read."""
    from .sim.options import RunOptions
    args.run_options = None
    if args.step_size is None and args.stop_time is None:
        return
    step = DEFAULT_STEP_SIZE if args.step_size is None else args.step_size
    stop = DEFAULT_STOP_TIME if args.stop_time is None else args.stop_time
    try:
        args.run_options = RunOptions(stop_time=stop, step_size=step,
                                      mode=getattr(args, "mode", DEFAULT_MODE))
    except OptionError as exc:
        raise UsageError(f"--stop-time {stop:g} / --step-size {step:g}: {exc.detail}") from None


def _check_signal(option: str, text: str) -> None:
    from .sim.signals import parse_signal
    try:
        parse_signal(text, name=option)
    except LpvFmuError as exc:
        raise UsageError(str(exc)) from None


def _named_signals(option: str, given: list[str] | None):
    """The values of a repeatable signal option: None (not given), one signal for every input,
    or {name: signal} from NAME=SIGNAL; each signal checked. Two for one name, two plain ones
    or a plain one beside named ones: a UsageError naming both."""
    if not given:
        return None
    plain, named = [], {}
    for text in given:
        name, sep, signal = text.partition("=")
        if sep and name.strip().isidentifier():
            name = name.strip()
            if name in named:
                raise UsageError(f"{option} {name}={named[name]} and {option} {text}: two "
                                 f"signals for '{name}' (give one)")
            _check_signal(f"{option} {name}", signal)
            named[name] = signal
        else:
            _check_signal(option, text)
            plain.append(text)
    if len(plain) > 1:
        raise UsageError(f"{option} {plain[0]} and {option} {plain[1]}: two signals for every "
                         f"input (give one, or NAME=SIGNAL per input)")
    if plain and named:
        first = next(iter(named))
        raise UsageError(f"{option} {plain[0]} and {option} {first}={named[first]}: one signal "
                         f"for every input beside one for '{first}' (give NAME=SIGNAL for each)")
    return named or plain[0]


def _check_out_folder(out: str) -> None:
    from .files import check_output_folder
    try:
        check_output_folder(out)
    except LpvFmuError as exc:
        raise UsageError(f"--out {exc}") from None


def _check_options(args) -> None:
    """Every option of the sub-command checked, before anything is loaded, run or written."""
    if args.command in ("synthesize", "generate", "simulate"):
        _check_out_folder(args.out)
    if args.command in ("generate", "simulate", "export"):
        _check_run(args)
    if args.command == "simulate":
        args.reference = _named_signals("--reference", args.reference)
        args.disturbance = _named_signals("--disturbance", args.disturbance)
    if args.command == "export":
        from .interop.exports import default_target
        from .interop.loop import check_target
        _check_signal("--reference", args.reference)
        _check_signal("--disturbance", args.disturbance)
        target = args.out if args.out is not None else default_target(args.kind, args.model,
                                                                      args.design)
        if args.kind == "c":        # a folder: the library's files
            _check_out_folder(str(target))
            return
        try:
            check_target(target)
        except LpvFmuError as exc:
            raise UsageError(f"--out {exc}") from None


_CLASS_LABELS = (("measured", "measured outputs"), ("unmeasured", "unmeasured states"),
                 ("inputs", "control inputs"), ("references", "references"),
                 ("disturbances", "disturbances"))


def format_analysis(analysis) -> str:
    """The plant analysis as `lpvfmu check` prints it."""
    lines = [f"model {analysis.model} ({analysis.source})"]
    for d in analysis.designs:
        verdict = "applies" if d.applies else f"does NOT apply ({len(d.reasons)} reason" + \
            ("s)" if len(d.reasons) > 1 else ")")
        lines.append(f"design {d.design.name} ({d.form} embedding): {verdict}")
        deps = d.dependencies
        classes = [f"{label} {', '.join(getattr(deps, key))}" for key, label in _CLASS_LABELS
                   if getattr(deps, key)]
        lines.append(f"  depends on: {'; '.join(classes) if classes else 'nothing (a linear plant)'}")
        if d.entries and d.form == "primal":      # the entries shown are not the factor's
            lines.append(f"  (entries of the Jacobian; the {d.design.name} factorization "
                         f"integrates each along the segment from the origin of its coordinates)")
        for e in d.entries:
            lines.append(f"    {e.key} = {e.expression}  [{', '.join(e.variables)}]")
        if getattr(d, "auto", None) is not None:     # scheduling = "auto": the tool's choice
            lines.extend("  " + line for line in d.auto.summary().splitlines())
        if d.operating_point is not None:
            op = d.operating_point
            lines.append(f"  operating point ({'declared' if op.declared else 'computed'}): "
                         + ", ".join(f"{n} = {v:.6g}" for n, v in op.states + op.inputs)
                         + (f" ({op.chosen})" if op.chosen else ""))
        for k, r in enumerate(d.reasons, 1):
            lines.append(f"  {k}. {r.problem}")
            lines.append(f"     fix: {r.fix}")
    return "\n".join(lines)


def _operating_outputs(plant) -> dict[str, float] | None:
    """The tracked outputs' values at the experiment's operating point: the final value of
    each reference of its first case (a sine's offset), None without an [experiment] or
    where a reference cannot be read (its own check reports that, with the field)."""
    from .sim.signals import parse_signal

    if plant.experiment is None:
        return None
    out = {}
    for output, spec in zip(plant.tracked_outputs, plant.experiment.cases[0].reference):
        try:
            signal = parse_signal(spec.text, name=spec.field)
        except (LpvFmuError, OSError, ValueError):
            return None
        out[output.name] = (signal.params[2] if signal.kind == "sine"
                            else float(signal(plant.experiment.stop_time)))
    return out


def _analysis(plant, designs):
    from .synthesis.applicability import analyze_plant
    return analyze_plant(plant, designs, _operating_outputs(plant))


def cmd_check(args) -> int:
    import json
    plant = _load_plant(args.model)
    analysis = _analysis(plant, None)
    if args.json:
        print(json.dumps(analysis.to_dict(), indent=2))
    else:
        print(format_analysis(analysis))
    failing = [d.design.name for d in analysis.designs if not d.applies]
    if failing:
        print(f"lpvfmu: error: {analysis.source}: design(s) {', '.join(failing)} do not apply "
              f"(every reason and its fix above)", file=sys.stderr)
        return 2
    return 0


def cmd_synthesize(args) -> int:
    from .interop.controller_json import write_controller_json
    from .synthesis.design import design_controller
    plant = _load_plant(args.model)
    _analysis(plant, (args.design,)).require()
    sampled = {"sampled": True, "step_size": _sampled_step(args, plant)} if args.sampled else {}
    inc, _, report = design_controller(plant, args.design, args.preset,
                                       advice_steps=args.sampled_steps, **sampled,
                                       **_overrides(args))
    print_design(report, inc)
    path = write_controller_json(Path(args.out) / f"{plant.name}_{args.design}_controller.json", inc,
                                 plant, report.generalized_plant, report.verification)
    print(f"wrote {path}")
    return 0 if report.verification.passed else 1


def cmd_generate(args) -> int:
    from .cli_tables import format_experiment_summary
    from .experiment.cases import experiment_plan
    from .experiment.job import run_model_experiment
    from .fmu.platforms import check_platforms
    from .synthesis.design import design_controllers
    from .workflow import build_fmus

    platforms = check_platforms(args.platforms, args.fmi)     # before the synthesis
    plant = _load_plant(args.model)
    # the experiment's signals and options checked before any synthesis
    plan = experiment_plan(plant, stop_time=args.stop_time, step_size=args.step_size)
    # "all" (the default): every registered design the model declares ("both": its old name)
    every = args.design in ("all", "both")
    if args.design == "both":
        print("note: --design both means every design the model declares: --design all")
    designs = tuple(d for d in DESIGN_NAMES if d in plant.designs) if every else (args.design,)
    sampled = {}
    if args.sampled:
        from .synthesis.design import SAMPLED_DESIGNS
        sampled = {"sampled": True, "step_size": _sampled_step(args, plant)}
        skipped = [d for d in designs if d not in SAMPLED_DESIGNS]
        if every and skipped:
            designs = tuple(d for d in designs if d in SAMPLED_DESIGNS)
            print(f"note: --sampled: {', '.join(skipped)} skipped (no sampled-data synthesis for "
                  f"it: see --design {skipped[0]} --sampled)")
    _analysis(plant, designs).require()
    ok = True
    # every design synthesized and verified before anything is written (in worker processes,
    # one per core: the designs are independent)
    designed = design_controllers(plant, designs, args.preset, skip_unsupported=every,
                                  **({"step_size": plan.step_size} | sampled),
                                  advice_steps=args.sampled_steps, **_overrides(args))
    for inc, _realized, report in designed.values():
        print_design(report, inc)
        print()
        ok &= report.verification.passed
    failed = [d for d, (_, _, r) in designed.items() if not r.verification.passed]
    if failed and not args.force:
        print(f"lpvfmu: error: the verification of {', '.join(failed)} failed (see FAIL above): "
              f"no FMUs written; --force writes them, labelled unverified", file=sys.stderr)
        return 1
    if failed:
        print(f"lpvfmu: warning: --force: writing the unverified {', '.join(failed)} controller "
              f"FMU(s), labelled so in their description and JSON", file=sys.stderr)
    t = time.perf_counter()
    built = build_fmus(plant, designed, Path(args.out), fmi_version=args.fmi,
                       platforms=platforms)
    for path in built.files():
        print(f"wrote {path}")
    print(f"({time.perf_counter() - t:.2f} s to build)")
    if not args.no_check:
        if plan.note:
            print(f"note: {plan.note}")
        summary = run_model_experiment(plant, plan, built.fmus(), built.controllers, Path(args.out),
                                       workers=None)
        print(format_experiment_summary(summary))
        ok &= bool(summary.get("passed", True))
    _write_report(args.out)
    return 0 if ok else 1


def _write_report(folder) -> None:
    from .report import write_report
    t = time.perf_counter()
    written = write_report(folder)
    print(f"wrote {written.page} ({time.perf_counter() - t:.2f} s; figures in "
          f"{written.page.parent / 'design'})")


def cmd_report(args) -> int:
    _write_report(args.folder)
    return 0


def cmd_simulate(args) -> int:
    from .experiment.runs import simulate, simulate_experiment
    out = Path(args.out)
    common = dict(model=args.model, progress=False if args.no_progress else None, engine=args.engine)
    if args.reference is None and args.disturbance is None:
        # no signal given: the experiment the controller's model declares
        reports = simulate_experiment(args.plant, args.controller, out, case=args.case,
                                      stop_time=args.stop_time, step_size=args.step_size,
                                      mode=args.mode, **common)
        for name, report in reports.items():
            print(f"case {name}: reference {_described(report['reference_signal'])}, "
                  f"disturbance {_described(report['disturbance_signal'])}, "
                  f"{report['stop_time']:g} s, h = {report['step_size']:g} s")
            _print_run(out / name, report)
        return 0
    # (args.run_options filled a missing horizon or step with the global default: here the
    # model's experiment gives it)
    report = simulate(args.plant, args.controller, out, reference=args.reference,
                      disturbance=args.disturbance, stop_time=args.stop_time,
                      step_size=args.step_size, mode=args.mode, case=args.case, **common)
    _print_run(out, report)
    return 0


def _described(signal) -> str:
    return ", ".join(signal) if isinstance(signal, list) else str(signal)


def _print_run(out: Path, report: dict) -> None:
    m = report["metrics"]
    print(f"wrote {out / 'trajectory.csv'} and {out / 'report.json'}")
    def g(key):
        v = m.get(key)
        return "n/a" if v is None else f"{v:.4g}"

    window = m.get("window") or [0.0, 0.0]
    print(f"max |e| over the last {window[1] - window[0]:.3g} s: {g('max_abs_e_last')}, peak |e| after the "
          f"reference change: {g('peak_abs_e_after_change')}, undershoot {g('undershoot_percent')} %, "
          f"overshoot {g('overshoot_percent')} %, rho in [{g('min_rho')}, {g('max_rho')}], "
          f"u in [{g('u_min')}, {g('u_max')}]")
    if "time_saturated" in m:       # a model with actuator limits
        print(f"time saturated: {m['time_saturated']:.3g} s (the guarantee's bound does not hold then)")
    judged = report.get("transient") or {}
    if judged.get("text"):
        print(f"verdict: {judged['text']}")
    for key, what in (("sampled_data_reference_note", "sampled-data reference"),
                      ("continuous_reference_note", "continuous reference")):
        if report.get(key):
            print(f"info: {what} {report[key]}")
    for kind, d in (report.get("deviation") or {}).items():
        print(f"deviation from the {kind.replace('_', '-')} reference: max |dy| = "
              f"{d['max_abs_dy']:.3g}, max |du| = {d['max_abs_du']:.3g}")
    if report.get("deviation") is None and report.get("deviation_note"):
        print(report["deviation_note"])


def cmd_export(args) -> int:
    from .interop.exports import export_loop
    if args.step_size is None and args.kind != "c":     # c: the controller FMU's step
        args.step_size = DEFAULT_STEP_SIZE
    path = export_loop(args.kind, fmus_dir=args.fmus, model=args.model, design=args.design,
                       reference=args.reference, disturbance=args.disturbance,
                       stop_time=args.stop_time, step_size=args.step_size, out=args.out,
                       fmi_version=args.fmi)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="lpvfmu", description="Incremental LPV control of nonlinear plants, delivered as FMI "
        "co-simulation FMUs (Koelewijn, Toth, Nijmeijer).")
    parser.add_argument("--version", action="version", version=f"lpvfmu {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("check", help="analyze a model: what each design needs, whether it applies",
                       description="The plant analysis, before any synthesis: per declared design "
                       "the variables its embedding depends on (measured outputs, unmeasured "
                       "states, control inputs, references, disturbances), whether it applies and "
                       "every reason it does not, each with its fix. Exit 0 when every design "
                       "applies, 2 otherwise; writes nothing.")
    p.add_argument("model", nargs="?", help="model file (TOML); default: the built-in Duffing oscillator")
    p.add_argument("--json", action="store_true", help="print the analysis as JSON")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("synthesize", help="synthesize and verify one controller; write its JSON",
                       description="Synthesize the L2 (primal) or Li2 (incremental) LPV controller of a "
                       "model, verify it on a fine grid and write <out>/<model>_<design>_controller.json.")
    p.add_argument("model", nargs="?", help="model file (TOML); default: the built-in Duffing oscillator")
    p.add_argument("--design", choices=DESIGN_NAMES, default=DEFAULT_DESIGN, help=f"default: {DEFAULT_DESIGN}")
    p.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: fmus/)")
    p.add_argument("--step-size", type=_positive("step size"),
                   help="with --sampled: the FMU's communication step h (s; default: the model's "
                        "[experiment] step_size)")
    _add_synthesis_options(p)
    _add_sampled(p)
    _add_sampled_steps(p)
    p.set_defaults(func=cmd_synthesize)

    p = sub.add_parser("generate", help="generate the plant and controller FMUs (and run the experiment)",
                       description="Synthesize, generate and build <out>/<model>_plant.fmu and "
                       "<out>/<model>_<design>_controller.fmu (+ JSON); then, unless --no-check, run the "
                       "model's experiment (its [experiment] table; the built-in Duffing's is the paper's) "
                       "through fmpy and compare with the reference simulations.")
    p.add_argument("model", nargs="?", help="model file (TOML); default: the built-in Duffing oscillator")
    p.add_argument("--design", choices=DESIGN_NAMES + ("all", "both"), default="all",
                   help="default: all (every design the model declares; 'both' is an alias)")
    p.add_argument("--fmi", type=int, choices=FMI_VERSIONS, default=DEFAULT_FMI_VERSION,
                   help=f"FMI version (default {DEFAULT_FMI_VERSION})")
    p.add_argument("--platforms", default="native", metavar="native|all|LIST",
                   help="binaries to build: native (default), all (FMI 2: linux64,win64,darwin64; "
                        "FMI 3: x86_64-linux,aarch64-linux,x86_64-windows,x86_64-darwin,aarch64-darwin) "
                        "or a comma-separated list; other than native needs zig (pip install ziglang)")
    p.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: fmus/)")
    p.add_argument("--no-check", action="store_true", help="skip the experiment and the comparisons")
    p.add_argument("--force", action="store_true",
                   help="write the FMUs even when a verification fails (labelled unverified)")
    p.add_argument("--step-size", type=_positive("step size"),
                   help=f"experiment communication step (s; default: the model's [experiment], else "
                        f"{DEFAULT_STEP_SIZE:g})")
    p.add_argument("--stop-time", type=_positive("stop time"),
                   help=f"experiment horizon (s; default: the model's [experiment], else {DEFAULT_STOP_TIME:g})")
    _add_synthesis_options(p)
    _add_sampled(p)
    _add_sampled_steps(p)
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("simulate", help="co-simulate a plant FMU and a controller FMU with fmpy",
                       description="Closed-loop co-simulation of the two FMUs; writes OUT/trajectory.csv "
                       "and OUT/report.json (metrics, the verdict, deviations from the reference "
                       "simulations). Without --reference and --disturbance it runs the experiment "
                       "of the controller's model, each case into OUT/<case>/.")
    p.add_argument("--plant", required=True, help="plant FMU")
    p.add_argument("--controller", required=True, help="controller FMU")
    p.add_argument("--model", help="model file of the controller for the reference simulations "
                                   "(default: the one its JSON names)")
    p.add_argument("--stop-time", type=_positive("stop time"),
                   help="horizon (s; default: the model's experiment's)")
    p.add_argument("--step-size", type=_positive("step size"),
                   help="communication step (s; default: the model's experiment's)")
    p.add_argument("--reference", action="append", metavar="[OUTPUT=]SIGNAL",
                   help=f"reference signal: {_SIGNAL_HELP}; OUTPUT=SIGNAL for one measured "
                        f"output (repeat it for each). Without --reference and --disturbance: "
                        f"the experiment the controller's model declares (every case, or --case; "
                        f"each into OUT/<case>/); what is not given comes from that case")
    p.add_argument("--disturbance", action="append", metavar="[NAME=]SIGNAL",
                   help="physical input disturbance, same syntax (NAME=SIGNAL for one "
                        "disturbance input); default: the model's experiment's")
    p.add_argument("--case", help="the case of the model's experiment to run (default: every "
                                  "case, or the first when a signal is given)")
    p.add_argument("--mode", choices=EXCHANGE_MODES, default=DEFAULT_MODE)
    p.add_argument("--engine", choices=ENGINES, default="fmpy",
                   help="co-simulation engine: fmpy (the reference master, default) or c (the "
                        "compiled engine, the same trajectory)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("export", help="export for other tool chains (SSP, container FMU, MATLAB .mat, C)",
                       description="Export generated FMUs and controllers to other tool chains; 'c': the "
                       "controller as a standalone C99 library (no FMI, no allocation, no stdio).")
    p.add_argument("kind", choices=EXPORT_KINDS)
    p.add_argument("--fmus", default=str(DEFAULT_OUT), help="folder with the generated FMUs (default fmus/)")
    p.add_argument("--design", choices=DESIGN_NAMES, default=DEFAULT_DESIGN)
    p.add_argument("--model", default="duffing", help="model name (file prefix; default duffing)")
    p.add_argument("--reference", default=PAPER.reference,
                   help=f"reference signal of the exported loop (default {PAPER.reference})")
    p.add_argument("--disturbance", default="0",
                   help="d_in of the exported loop: a constant in N or a signal description (default 0)")
    p.add_argument("--fmi", type=int, choices=FMI_VERSIONS, help="FMI version of the container FMU")
    p.add_argument("--stop-time", type=_positive("stop time"), default=DEFAULT_STOP_TIME)
    p.add_argument("--step-size", type=_positive("step size"),
                   help=f"communication step (s; default {DEFAULT_STEP_SIZE:g}; 'c': the fixed step h of the "
                        f"library, default the controller FMU's default experiment step)")
    p.add_argument("--out", help="target file (default <model>_<design>_loop.ssp / _loop.fmu / "
                                 "_controller.mat in the current folder); 'c': the library's folder "
                                 "(default <model>_<design>_c)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("report", help="(re)build DIR/report.html from a generate or campaign output",
                       description="Build DIR/report.html, one self-contained page (the model, each "
                       "design's guarantee, verification and frozen-rho frequency responses, the "
                       "experiment, the campaign), from the files 'lpvfmu generate' or 'lpvfmu "
                       "campaign' wrote in DIR; the frozen-rho figures also as DIR/design/*.png.")
    p.add_argument("folder", metavar="DIR", help="a generate --out or campaign --out folder")
    p.set_defaults(func=cmd_report)

    from .cli_campaign import add_campaign_parser
    add_campaign_parser(sub)
    return parser


def _one_line_warning(message, category, filename, lineno, line=None) -> str:  # noqa: ARG001
    return f"lpvfmu: warning: {message}\n"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


#: the library's option fields whose flag is not `--` + the field with '-' for '_'
_FLAG_OF = {"fmus_dir": "--fmus", "out_dir": "--out", "fmi_version": "--fmi"}


def _flag(field: str) -> str:
    """The command-line flag of a library option (the CLI alone names flags)."""
    return _FLAG_OF.get(field, "--" + field.replace("_", "-"))


def _message(exc: LpvFmuError) -> str:
    if isinstance(exc, OptionError):
        return f"{exc.where(_flag(exc.field))}: {exc.detail}"
    return str(exc)


def main(argv=None) -> int:
    warnings.formatwarning = _one_line_warning
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        _check_options(args)
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            return int(args.func(args) or 0)
    except LpvFmuError as exc:
        print(f"lpvfmu: error: {_one_line(_message(exc))}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:      # the environment (a full disk, a folder gone): not a bug
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"lpvfmu: error: {_one_line(where + (exc.strerror or str(exc)))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # Ctrl-C, or SIGTERM raised as its subclass with exit_code 143 (__main__ installs the
        # handlers: generator/cores.py)
        code = getattr(exc, "exit_code", 130)
        print("lpvfmu: terminated" if code == 143 else "lpvfmu: interrupted", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
