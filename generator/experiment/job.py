"""The experiment of the main job (`lpvfmu generate`): the paper's for the paper's Duffing,
the model's own (or the default) for any other model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

from ..model.plant import Plant
from ..synthesis.realization import RealizedController
from .cases import ExperimentPlan
from .paper import is_paper_experiment, run_paper_experiment
from .runner import DEFAULT_WORKERS, run_experiment


def run_model_experiment(plant: Plant, plan: ExperimentPlan, fmus: Mapping[str, Path],
                         controllers: Mapping[str, RealizedController], out_dir: Path, *,
                         progress: bool | None = None,
                         workers: int | None = DEFAULT_WORKERS) -> dict:
    """Run the experiment `plan` for every design under out_dir/experiment/ (what
    `lpvfmu generate` runs after the build): the paper's for the paper's Duffing, else the
    model's [experiment] (or the default step).

    Parameters
    ----------
    plant : Plant
    plan : ExperimentPlan
        `generator.experiment.cases.experiment_plan(plant)`: the cases and the run options.
    fmus : mapping
        'plant' and each design -> its FMU (`GeneratedSet.fmus()` of `build_fmus`).
    controllers : mapping
        design -> the controller in its FMU (`GeneratedSet.controllers`).
    out_dir : path
    progress : bool, optional
        A progress line per run (default: when stdout is a terminal).
    workers : int, optional
        Runs in parallel (None: one per idle core).

    Returns
    -------
    dict
        The summary; summary["kind"] is 'paper' (judged by the paper's claim as well) or
        'model'.
    """
    if is_paper_experiment(plant):
        return run_paper_experiment(plant, dict(fmus), dict(controllers), out_dir,
                                    progress=progress, workers=workers, plan=plan)
    return run_experiment(plant, fmus, controllers, out_dir, plan,
                          progress=progress, workers=workers)
