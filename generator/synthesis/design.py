"""One design end to end: plant -> embedding -> generalized plant -> LMIs -> dK(rho) ->
realized controller -> verification."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Sequence

from ..designs import DEFAULT_DESIGN, Design
from ..errors import SynthesisError
from ..lpv.embedding import resolve_design
from ..lpv.genplant import GeneralizedPlant, generalized_plant
from ..model.experiment import DEFAULT_STEP_SIZE
from ..model.plant import Plant
from .injection import RealizedInjection, build_injection_controller, integrable_channels
from .lmi import SynthesisResult, build_controller, synthesize
from .options import DEFAULT_PRESET, preset_options
from .realization import IncrementalController, RealizedController, realize
from .verify import Verification, verify


def _design_injection(plant, gp, options, design, preset, check, t0, channels, step_size):
    """li2x: scheduled output injection (injection.py)."""
    try:
        inc, realized = build_injection_controller(plant, gp, options, channels, design=design,
                                                   preset=preset)
    except SynthesisError as exc:
        raise type(exc)(f"{plant.source}: {exc}") from None
    t1 = time.perf_counter()
    ver = verify(gp, realized, step_size) if check else None
    if ver is not None:
        inc, realized = with_verification(inc, ver)
    t2 = time.perf_counter()
    s = inc.synthesis
    result = SynthesisResult(inc.gamma, options, None, gp.lpv.scheduling.vertices(),
                             f"optimal after {s.iterations} alternating LMI steps (gamma "
                             f"{s.gamma_lpv:.4g} -> {s.gamma:.4g})" if s.status == "optimal"
                             else s.status, s.solve_time, 0.0, iterations=s.iterations,
                             formulation="alternating")
    return inc, realized, DesignReport(design, preset, gp, result, ver, t1 - t0, t2 - t1)


@dataclass(frozen=True, eq=False)
class DesignReport:
    """How a design was obtained: its generalized plant, the LMI solution, the verification, timings."""

    design: Design
    preset: str
    generalized_plant: GeneralizedPlant
    synthesis: SynthesisResult
    verification: Verification | None
    synthesis_time: float       # wall time of embedding + generalized plant + LMIs
    verification_time: float


def with_verification(inc: IncrementalController, verification: Verification
                      ) -> tuple[IncrementalController, RealizedController]:
    """The controller whose guarantee record carries the verification's sampled-data figure."""
    run = RealizedInjection if inc.design.structure == "injection" else realize
    if verification.sampled is None:
        return inc, run(inc)
    inc = replace(inc, guarantee=inc.guarantee.with_sampled(verification.sampled))
    return inc, run(inc)


def limits_text(plant: Plant) -> str:
    """The model's actuator limits in words, e.g. 'u <= 8 N, anti-windup clamp'."""
    parts = []
    for name, lim in plant.input_limits.items():
        unit = next((f" {v.unit}" for v in plant.inputs if v.name == name and v.unit), "")
        lo, hi = math.isfinite(lim.min), math.isfinite(lim.max)
        bound = (f"{lim.min:g}{unit} <= {name} <= {lim.max:g}{unit}" if lo and hi else
                 f"{name} <= {lim.max:g}{unit}" if hi else f"{name} >= {lim.min:g}{unit}")
        if lim.rate_max:
            bound += f", |d{name}/dt| <= {lim.rate_max:g}"
        parts.append(f"{bound}, anti-windup {lim.anti_windup}")
    return "; ".join(parts)


def design_controller(plant: Plant, design: str | Design = DEFAULT_DESIGN, preset: str = DEFAULT_PRESET, *,
                      check: bool = True, step_size: float | None = None,
                      advice_steps: Sequence[float] | None = None,
                      **overrides) -> tuple[IncrementalController, RealizedController, DesignReport]:
    """Synthesize, realize and (with check=True) verify the controller of `design`.

    Parameters
    ----------
    plant : Plant
        The model (`generator.load_model`).
    design : str or Design
        A registered design (`generator.designs.DESIGNS`, e.g. 'l2' or 'li2') that the model
        declares; resolved here, once, to the `Design` and the model's declaration of it.
    preset : str
        'default' or 'paper' (`generator.synthesis.lmi.PRESETS`).
    check : bool
        Verify the controller on a fine grid (`generator.synthesis.verify.verify`).
    step_size : float
        The FMU's communication step h of the sampled-data figure (default: the model
        experiment's default, 1 ms); the figure joins the guarantee record.
    advice_steps : sequence of float
        The step sizes of the step-size advice (default `guarantee.ADVICE_STEPS`: 1 ms, 0.3 ms,
        0.1 ms, 30 us); each must be positive.
    **overrides
        Fields of the preset's SynthesisOptions to replace (lyapunov, rate_bound, points,
        grid_points, coupling); None leaves a field as the preset has it.

    Returns
    -------
    (IncrementalController, RealizedController, DesignReport)

    Examples
    --------
    >>> from generator import builtin_model, design_controller
    >>> inc, realized, report = design_controller(builtin_model(), "li2")  # doctest: +SKIP
    >>> report.verification.passed  # doctest: +SKIP
    True
    """
    t0 = time.perf_counter()
    design, declaration = resolve_design(plant, design)
    options = preset_options(preset, **overrides)
    if design.structure == "injection":
        # the integrability of the scheduled gains first: it is a property of the model file
        channels = integrable_channels(plant, design, declaration)
        return _design_injection(plant, generalized_plant(plant, design, declaration), options,
                                 design, preset, check, t0, channels,
                                 DEFAULT_STEP_SIZE if step_size is None else step_size)
    gp = generalized_plant(plant, design, declaration)
    try:
        result = synthesize(gp, options)
    except SynthesisError as exc:
        raise type(exc)(f"{plant.source}: {exc}") from None
    inc = build_controller(gp, result, preset=preset,
                           input_names=[o.name for o in plant.outputs],
                           output_names=[v.name for v in plant.inputs])
    if plant.input_limits:
        inc = replace(inc, guarantee=inc.guarantee.with_saturation(limits_text(plant)))
    realized = realize(inc)
    t1 = time.perf_counter()
    ver = verify(gp, realized, DEFAULT_STEP_SIZE if step_size is None else step_size,
                 advice_steps=advice_steps) if check else None
    if ver is not None:
        inc, realized = with_verification(inc, ver)
    t2 = time.perf_counter()
    return inc, realized, DesignReport(design, preset, gp, result, ver, t1 - t0, t2 - t1)
