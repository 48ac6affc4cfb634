"""Figures name a design by its name first, then the registry's label ('li2x (Li2
controller, exact realization)'), never by the label alone."""

from __future__ import annotations

import numpy as np

from generator.designs import DESIGNS
from generator.experiment.plots import _design_series
from generator.sim.results import CoSimResult


def test_every_design_is_labelled_by_its_name():
    t = np.linspace(0.0, 1.0, 11)
    res = CoSimResult(time=t, values={"plant.y": np.sin(t)}, complete=True, error=None,
                      mode="gauss-seidel", step_size=0.1, start_time=0.0, stop_time=1.0,
                      fmi_versions={}, final={}, steps_done=10, wall_time=0.0, loop_time=0.0)
    for name, design in DESIGNS.items():
        label = _design_series(res, "plant.y", name, dashed=False).label
        assert label.startswith(f"{name} (") and design.label in label
    assert _design_series(res, "plant.y", "li2x", dashed=False).label == \
        "li2x (Li2 controller, exact realization)"
    assert _design_series(res, "plant.y", "mine", dashed=False).label == "mine"
