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
    """Run `plan` (`cases.experiment_plan(plant)`) for every design under out_dir/experiment/
    and return the summary; summary["kind"] is 'paper' (judged by the paper's claim as well)
    or 'model'."""
    if is_paper_experiment(plant):
        return run_paper_experiment(plant, dict(fmus), dict(controllers), out_dir,
                                    progress=progress, workers=workers, plan=plan)
    return run_experiment(plant, fmus, controllers, out_dir, plan,
                          progress=progress, workers=workers)
