"""The controller-class registry (generator/designs.py) and the interface every class implements
(generator/controllers/base.py): each class resolves, each refusal comes before any synthesis."""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest

from generator.controllers.base import ControllerClass
from generator.designs import (
    CONTROLLER_CLASSES,
    DESIGNS,
    class_for,
    class_of,
    class_of_json,
    controller_class,
)
from generator.errors import LpvFmuError, SampledOptionError
from generator.interop.controller_json import controller_to_json
from generator.synthesis.design import design_controller, sampled_designs


@pytest.mark.parametrize("name", CONTROLLER_CLASSES)
def test_every_class_implements_the_interface(name):
    cls = controller_class(name)
    assert isinstance(cls, ControllerClass) and cls.name == name
    assert not inspect.isabstract(type(cls))


def test_an_unknown_class_is_an_error_naming_the_known_ones():
    with pytest.raises(LpvFmuError, match="unknown controller class 'x'.*lpv, injection"):
        controller_class("x")


@pytest.mark.parametrize("design", DESIGNS)
def test_every_design_has_a_class_and_a_sampled_answer(design):
    cls = class_for(design)
    assert cls.name == DESIGNS[design].structure
    sampled = class_for(design, sampled=True)
    if cls.sampled_class is None:
        # no --sampled variant: the class stays, and it says why
        assert sampled is cls and len(cls.sampled_refusal) > 20
    else:
        assert sampled.name == cls.sampled_class and not sampled.continuous
    assert (design in sampled_designs()) == (cls.sampled_class is not None)


@pytest.mark.parametrize("design", [d for d in DESIGNS if class_for(d).sampled_class is None])
def test_sampled_refusal_comes_before_any_synthesis(duffing, monkeypatch, design):
    def synthesize(*args, **kwargs):
        raise AssertionError("synthesis started before the refusal")

    for name in CONTROLLER_CLASSES:
        monkeypatch.setattr(type(controller_class(name)), "design", synthesize)
    plant = duffing
    if design not in plant.designs:         # a design the built-in Duffing does not declare
        from generator.model.loader import model_from_dict
        data = plant.to_dict()
        data["designs"][design] = data["designs"]["li2x"]
        plant = model_from_dict(data)
    with pytest.raises(SampledOptionError, match=f"design {design} cannot be synthesized"):
        design_controller(plant, design, sampled=True, step_size=1e-3)


def test_export_refusals_name_their_reason():
    assert class_for("l2").export_refusal("c") is None
    assert class_for("l2", sampled=True).export_refusal("mat").startswith("a --sampled controller")
    assert "scheduled output injection" in class_for("li2x").export_refusal("c")
    assert class_for("li2x").export_refusal("ssp") is None


@pytest.mark.parametrize("design", ["l2", "li2", "li2x"])
def test_objects_and_json_name_their_class(designs, design):
    inc, realized, report = designs.get(design, check=False)
    assert class_of(inc) is class_of(realized) is class_for(design)
    data = json.loads(json.dumps(controller_to_json(inc, designs.plant(), report.generalized_plant,
                                                    None)))
    assert class_of_json(data) is class_for(design)
    inc2, realized2 = class_of_json(data).from_json(data, "<test>")
    assert inc2.gamma == inc.gamma and inc2.kind == inc.kind
    rho = (inc.lower + inc.upper) / 2
    for a, b in zip(class_of(realized).frozen(realized, rho), class_of(realized2).frozen(realized2, rho)):
        assert a.shape == b.shape and (a == b).all()


def test_actuator_limits_refused_before_synthesis_where_unsupported(duffing, monkeypatch):
    from generator.errors import SynthesisError
    from generator.model.loader import model_from_dict
    refusing = [d for d in ("li2x", "lti") if class_for(d).limits_refusal]
    if not refusing:
        pytest.skip("every class runs with actuator limits")
    for name in CONTROLLER_CLASSES:
        monkeypatch.setattr(type(controller_class(name)), "design",
                            lambda *a, **k: pytest.fail("synthesis started before the refusal"))
    data = duffing.to_dict()
    data["inputs"]["u"] = dict(data["inputs"]["u"], max=8.0)
    data["designs"]["lti"] = data["designs"]["li2x"]
    plant = model_from_dict(data, source="limited.toml")
    for design in refusing:
        with pytest.raises(SynthesisError, match=rf"limited.toml: field 'inputs.u.max': actuator limits .* not for {design}"):
            design_controller(plant, design)


@pytest.mark.parametrize("design", ["l2", "li2", "li2x"])
def test_the_frozen_loop_of_the_interface_is_bounded_by_gamma(designs, design):
    """frozen_plant and frozen give the frozen closed loop the synthesis bounds: its
    H-infinity norm <= gamma at every rho of a grid of P (frozen rho: every design's scope)."""
    from generator.synthesis.hinf import closed_loop, hinf_norm
    inc, realized, report = designs.get(design, check=False)
    cls = class_of(realized)
    assert len(cls.frozen_inputs(realized)) == cls.frozen(realized, inc.lower)[1].shape[1]
    for rho in np.linspace(inc.lower, inc.upper, 7):
        P = cls.frozen_plant(report.generalized_plant, realized, rho)
        A, B, C, D = cls.frozen(realized, rho)
        assert all(np.array_equal(a, b) for a, b in zip((A, B, C, D), cls.frozen(inc, rho)))
        cl = closed_loop(P, A, B, C, D)
        assert np.all(np.linalg.eigvals(cl[0]).real < 0)
        assert hinf_norm(*cl, rtol=1e-9)[0] <= inc.gamma * (1 + 1e-3)


def test_the_builtin_duffing_does_not_declare_the_baseline(duffing):
    """generate's default set (the registered designs the model declares) stays the paper's
    two and li2x: a registered class adds no FMU to a model that does not declare it."""
    from generator.designs import DESIGN_NAMES
    assert "lti" in DESIGN_NAMES
    assert tuple(d for d in DESIGN_NAMES if d in duffing.designs) == ("l2", "li2", "li2x")
