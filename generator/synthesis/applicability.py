"""The plant analysis with the rules of the controller classes: `lpv/analysis.py` decides what
every embedding needs (measured variables, the declared scheduling, an equilibrium for the
primal one); a controller class may need more of the model, and its rule is added here (li2x:
each scheduled gain integrable along one combination of the outputs, synthesis/injection.py).
This is the analysis `lpvfmu check`, `synthesize` and `generate` run (`analyze_plant`)."""

from __future__ import annotations

from dataclasses import replace

from ..designs import class_for
from ..errors import ModelError
from ..lpv.analysis import DesignAnalysis, PlantAnalysis, Reason
from ..lpv.analysis import analyze_plant as analyze_embeddings
from ..model.plant import Plant


def _class_reasons(plant: Plant, analysis: DesignAnalysis) -> tuple[Reason, ...]:
    """The class's own checks of the model (ControllerClass.check_design), as reasons."""
    design = analysis.design
    cls = class_for(design)
    try:
        spec = plant.designs[design.name]
        if spec.auto and analysis.auto is not None:    # the tool's choice is what is synthesized
            spec = replace(spec, scheduling=analysis.auto.variables)
        cls.check_design(plant, design, spec, None, {})
    except ModelError as exc:
        return (Reason(exc.detail.removeprefix(f"{design.name}: "), cls.design_fix(design),
                       exc.field or f"designs.{design.name}.scheduling"),)
    return ()


def analyze_plant(plant: Plant, designs=None, target: dict[str, float] | None = None
                  ) -> PlantAnalysis:
    """Every declared design of `plant` (or those named in `designs`): the classification of
    what its embedding depends on and every reason it does not apply, with its fix
    (docs/model_reference.md, Plant analysis); what `lpvfmu check` prints.

    Parameters
    ----------
    plant : Plant
    designs : sequence of str, optional
        The designs to analyse (default: every one the model declares).
    target : dict of str to float, optional
        The tracked outputs' operating values by name, where a proposed L2 equilibrium is
        placed.

    Returns
    -------
    PlantAnalysis
        `.applies`, `.of(design)`, `.require()` (an error listing every reason), `.to_dict()`.
    """
    analysis = analyze_embeddings(plant, designs, target)
    return replace(analysis, designs=tuple(
        replace(d, reasons=d.reasons + _class_reasons(plant, d)) for d in analysis.designs))
