"""The synthesis pipeline end to end: plant -> embedding -> generalized plant -> LMIs ->
dK(rho) -> realized controller -> verification."""

from __future__ import annotations

import time
from pathlib import Path
from dataclasses import dataclass

from .genplant import GeneralizedPlant, generalized_plant
from .model import Plant
from .realization import IncrementalController, RealizedController, realize
from .errors import SynthesisError
from .synthesis import SynthesisResult, build_controller, preset_options, synthesize
from .verify import Verification, verify

DESIGNS = ("l2", "li2")


@dataclass(frozen=True, eq=False)
class DesignReport:
    design: str
    preset: str
    generalized_plant: GeneralizedPlant
    synthesis: SynthesisResult
    verification: Verification | None
    synthesis_time: float       # wall time of embedding + generalized plant + LMIs
    verification_time: float


def design_controller(plant: Plant, design: str, preset: str = "default", *, check: bool = True,
                      **overrides) -> tuple[IncrementalController, RealizedController, DesignReport]:
    """Synthesize, realize and (with check=True) verify the controller of `design`.

    `overrides` replace fields of the preset's SynthesisOptions (lyapunov, rate_bound, points,
    grid_points, coupling)."""
    t0 = time.perf_counter()
    options = preset_options(preset, **overrides)
    gp = generalized_plant(plant, design)
    try:
        result = synthesize(gp, options)
    except SynthesisError as exc:
        raise type(exc)(f"{plant.source}: {exc}") from None
    inc = build_controller(gp, result, design=design, preset=preset,
                           input_names=[o.name for o in plant.outputs],
                           output_names=[v.name for v in plant.inputs])
    realized = realize(inc)
    t1 = time.perf_counter()
    ver = verify(gp, realized) if check else None
    t2 = time.perf_counter()
    return inc, realized, DesignReport(design, preset, gp, result, ver, t1 - t0, t2 - t1)


def generate(*, model: str | None, designs=DESIGNS, preset: str = "default", fmi_version: int = 2,
             out_dir: Path, run_experiment: bool = True, overrides: dict | None = None,
             step_size: float = 1e-3, stop_time: float = 20.0, out=None, platforms=("native",)) -> int:
    """The `generate` command: synthesize + verify each design, write its JSON and controller FMU,
    the plant FMU (binaries for `platforms`, see fmu.build_fmu), and (run_experiment) the paper's
    experiment through fmpy. Returns the exit code:
    0 when every verification and comparison passed, 1 otherwise."""
    import sys

    from .cli import print_design
    from .controller_json import write_controller_json
    from .fmu import build_controller_fmu, build_plant_fmu
    from .model import builtin_model, load_model

    out = out or sys.stdout
    plant = builtin_model() if model is None else load_model(model)
    source = plant.source
    out_dir = Path(out_dir)
    ok = True
    # synthesize every design before writing anything: a failure leaves no half set behind
    designed = {}
    for design in designs:
        inc, realized, report = design_controller(plant, design, preset, **(overrides or {}))
        print_design(report, inc, file=out)
        print(file=out)
        ok &= report.verification.passed
        designed[design] = (inc, realized, report)
    controllers, fmus = {}, {}
    # the plant first: its C comes from the user's equations, the likelier one to fail to build
    fmus["plant"] = build_plant_fmu(plant, out_dir / f"{plant.name}_plant.fmu", fmi_version=fmi_version,
                                    model_source=source, platforms=platforms)
    print(f"wrote {fmus['plant']}", file=out)
    for design, (inc, realized, report) in designed.items():
        stem = f"{plant.name}_{design}_controller"
        t = time.perf_counter()
        fmus[design] = build_controller_fmu(realized, plant, out_dir / f"{stem}.fmu",
                                            fmi_version=fmi_version, model_source=source,
                                            platforms=platforms)
        write_controller_json(out_dir / f"{stem}.json", inc, plant, report.generalized_plant,
                              report.verification)
        print(f"wrote {fmus[design]} and {stem}.json ({time.perf_counter() - t:.2f} s to build)",
              file=out)
        controllers[design] = realized
    if run_experiment:
        from .experiment import format_summary_table, run_paper_experiment
        summary = run_paper_experiment(plant, fmus, controllers, out_dir, step_size=step_size,
                                       stop_time=stop_time)
        print(format_summary_table(summary), file=out)
        ok &= bool(summary.get("passed", True))
    return 0 if ok else 1
