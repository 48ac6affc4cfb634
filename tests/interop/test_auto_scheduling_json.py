"""The controller JSON of a design with `scheduling = "auto"`: the chosen variables, their P,
the region and the embedding check (new fields; the existing `scheduling` block is the same
choice); it loads back, maps of the control inputs included."""

import json
import tomllib

import numpy as np
import pytest
from testkit import EXAMPLES

from generator.interop.controller_json import load_controller_json, write_controller_json
from generator.lpv.autoschedule import CHECK_TOL
from generator.model import model_from_dict
from generator.synthesis.design import design_controller


def _plant():
    data = tomllib.loads((EXAMPLES / "duffing.toml").read_text())
    data["states"]["x2"]["derivative"] = "(-k1*x1 - k2*x1**3 - d*x2 + u + 0.2*x1*u)/m"
    data["outputs"]["y"]["range"] = [-1.0, 1.0]
    data["inputs"]["u"]["range"] = [-3.0, 3.0]
    data["designs"] = {"li2": {"scheduling": "auto"}}
    data.pop("experiment", None)
    return model_from_dict(data)


def test_controller_json_records_the_automatic_scheduling(tmp_path):
    plant = _plant()
    inc, real, report = design_controller(plant, "li2", "default")
    path = write_controller_json(tmp_path / "c.json", inc, plant, report.generalized_plant,
                                 report.verification)
    data = json.loads(path.read_text())
    auto = data["auto_scheduling"]
    names = [v["name"] for v in auto["variables"]]
    assert names == data["scheduling"]["names"]
    assert [v["map"] for v in auto["variables"]] == data["scheduling"]["maps"]
    assert np.allclose([v["range"] for v in auto["variables"]],
                       np.column_stack([data["scheduling"]["lower"], data["scheduling"]["upper"]]))
    assert any("u" in v["map"] for v in auto["variables"])          # scheduled on its own u
    assert {r["name"]: r["range"] for r in auto["region"]} == {"x1": [-1.0, 1.0], "u": [-3.0, 3.0]}
    check = auto["embedding_check"]
    assert check["passed"] and check["max_relative_deviation"] <= CHECK_TOL
    assert check["samples"] >= 1000
    # P contains the sampled extremes with the margin, and the margin is stated
    for v, lo, hi in zip(auto["variables"], auto["sampled_lower"], auto["sampled_upper"]):
        assert v["range"][0] < lo < hi < v["range"][1]
    assert "margin" in auto["range_method"] or "widened" in auto["range_method"]
    # the model definition keeps "auto" and the controller loads back with its maps of u
    assert data["model_definition"]["designs"]["li2"]["scheduling"] == "auto"
    inc2, _ = load_controller_json(path)
    y, u = plant.symbol("y"), plant.symbol("u")
    for a, b in zip(inc2.scheduling_maps, inc.scheduling_maps):
        for point in ({y: 0.3, u: -1.2}, {y: -0.9, u: 2.5}):
            assert float(a.subs(point)) == pytest.approx(float(b.subs(point)), rel=1e-14)


def test_declared_scheduling_writes_no_auto_field(tmp_path, designs):
    inc, real, report = designs.get("li2")
    path = write_controller_json(tmp_path / "d.json", inc, designs.plant(),
                                 report.generalized_plant, report.verification)
    assert "auto_scheduling" not in json.loads(path.read_text())
