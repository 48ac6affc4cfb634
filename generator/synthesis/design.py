"""One design end to end: plant -> embedding -> generalized plant -> LMIs -> dK(rho) ->
realized controller -> verification."""

from __future__ import annotations

import time
from dataclasses import dataclass

from ..designs import DEFAULT_DESIGN, Design
from ..errors import SynthesisError
from ..lpv.embedding import resolve_design
from ..lpv.genplant import GeneralizedPlant, generalized_plant
from ..model.plant import Plant
from .lmi import SynthesisResult, build_controller, synthesize
from .options import preset_options
from .realization import IncrementalController, RealizedController, realize
from .verify import Verification, verify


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


def design_controller(plant: Plant, design: str | Design = DEFAULT_DESIGN, preset: str = "default", *,
                      check: bool = True,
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
    gp = generalized_plant(plant, design, declaration)
    try:
        result = synthesize(gp, options)
    except SynthesisError as exc:
        raise type(exc)(f"{plant.source}: {exc}") from None
    inc = build_controller(gp, result, preset=preset,
                           input_names=[o.name for o in plant.outputs],
                           output_names=[v.name for v in plant.inputs])
    realized = realize(inc)
    t1 = time.perf_counter()
    ver = verify(gp, realized) if check else None
    t2 = time.perf_counter()
    return inc, realized, DesignReport(design, preset, gp, result, ver, t1 - t0, t2 - t1)
