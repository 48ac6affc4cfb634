"""Automatic scheduling (`scheduling = "auto"`): the variables chosen from the embedding, their
range P over the operating region, the embedding check; user scheduling still wins; scheduling
maps on control inputs accepted where the controller computes them without a loop."""

import dataclasses
import tomllib

import numpy as np
import pytest
import sympy as sp
from testkit import EXAMPLES

from generator.designs import design_of
from generator.errors import EmbeddingError, ModelError
from generator.lpv.autoschedule import CHECK_TOL, RANGE_MARGIN
from generator.lpv.embedding import automatic_scheduling, embed, resolve_design
from generator.model import load_model, model_from_dict


def _duffing(**designs) -> dict:
    data = tomllib.loads((EXAMPLES / "duffing.toml").read_text())
    data["designs"] = designs
    data["outputs"]["y"]["range"] = [-np.sqrt(2.0), np.sqrt(2.0)]
    return data


def test_duffing_auto_finds_the_papers_scheduling():
    """li2's Jacobian has -k1 - 3 k2 x1^2: the one variable is y^2 (the paper's rho), P is
    [0, 2] (|y| <= sqrt 2) widened by the stated margin, and the embedding reproduces the
    Jacobian on the region."""
    plant = model_from_dict(_duffing(li2={"scheduling": "auto"}, l2={}))
    for name in ("li2", "l2"):
        choice = automatic_scheduling(plant, name)
        (var,) = choice.variables
        y = plant.symbol("y")
        assert sp.simplify(var.map - y**2) == 0
        pad = RANGE_MARGIN * 2.0
        assert var.lower == pytest.approx(-pad, abs=1e-12)
        assert var.upper == pytest.approx(2.0 + pad, rel=1e-12)
        assert choice.max_relative_deviation <= CHECK_TOL
        design, spec = resolve_design(plant, name)
        assert spec.scheduling == choice.variables
        lpv = embed(plant, design, spec)
        assert lpv.auto is choice


def test_user_scheduling_wins():
    plant = model_from_dict(_duffing(li2={"scheduling": {"rho": {"map": "y**2", "range": [0, 3]}}}))
    _, spec = resolve_design(plant, "li2")
    assert not spec.auto and spec.chosen is None and spec.scheduling[0].upper == 3.0


def test_missing_region_is_named():
    data = _duffing(li2={"scheduling": "auto"})
    del data["outputs"]["y"]["range"]
    plant = model_from_dict(data)
    with pytest.raises(ModelError, match=r"outputs.y|states.x1.range"):
        automatic_scheduling(plant, "li2")


def test_unmeasured_state_is_refused():
    """der(x2) with a term x2^3: the Jacobian depends on x2, which no output measures."""
    data = _duffing(li2={"scheduling": "auto"})
    data["states"]["x2"]["derivative"] = "(-k1*x1 - k2*x1**3 - d*x2**3 + u)/m"
    data["states"]["x2"]["range"] = [-1, 1]
    plant = model_from_dict(data)
    with pytest.raises(EmbeddingError, match="x2 is not"):
        automatic_scheduling(plant, "li2")


def test_embedding_entries_need_a_declared_scheduling():
    with pytest.raises(ModelError, match="embedding entries need a declared scheduling"):
        model_from_dict(_duffing(li2={"scheduling": "auto", "embedding": {"A[1,0]": "-k1"}}))


@pytest.mark.parametrize("design,accepted", [("li2", True), ("l2", False), ("li2x", False)])
def test_input_maps_only_where_no_algebraic_loop(design, accepted):
    """li2's output u = x^_k + D_k e does not depend on rho: a map of u is computed after u.
    l2 (u = C_k(rho) x + D_k e) and li2x (integrated gains on y) are refused at load."""
    data = _duffing(**{design: {"scheduling": {"rho": {"map": "y**2 + 0*u", "range": [0, 2]}}}})
    data["designs"][design]["scheduling"]["rho"]["map"] = "y**2 + u"
    if accepted:
        plant = model_from_dict(data)
        assert plant.designs[design].scheduling[0].map.free_symbols == {plant.symbol("y"),
                                                                       plant.symbol("u")}
    else:
        with pytest.raises(ModelError, match="scheduling map uses 'u', which is not a measured "
                                             "output: design"):
            model_from_dict(data)


def test_auto_refuses_input_scheduling_for_l2_and_li2x():
    """The Jacobian depends on u: li2 gets a map of u, li2x is refused with the reason."""
    data = _duffing(li2={"scheduling": "auto"}, li2x={"scheduling": "auto"})
    data["states"]["x2"]["derivative"] = "(-k1*x1 - k2*x1**3 - d*x2 + u + 0.2*x1*u)/m"
    data["inputs"]["u"]["range"] = [-3.0, 3.0]
    plant = model_from_dict(data)
    _, spec = resolve_design(plant, "li2")
    assert any(plant.symbol("u") in s.map.free_symbols for s in spec.scheduling)
    with pytest.raises(EmbeddingError, match="depends on the control input u.*integrates"):
        resolve_design(plant, "li2x")


def test_two_link_arm_choice_reproduces_the_jacobian():
    """The arm's Jacobian (q2, both velocities, both torques): a basis of its nonlinear entries,
    every one a map of outputs and inputs; dense samples of the region reproduce every
    Jacobian entry to 1e-9 relative (independent of the tool's own check: lambdified here)."""
    plant = load_model(EXAMPLES / "two_link_arm.toml")
    choice = automatic_scheduling(plant, "li2")
    allowed = set(plant.y) | set(plant.u)
    assert 1 <= len(choice.variables) <= 8
    assert all(v.map.free_symbols <= allowed for v in choice.variables)
    assert any(v.map.free_symbols & set(plant.u) for v in choice.variables)   # on the torques
    # 8 variables: refused for synthesis before any LMI, with the count (the rank is minimal)
    with pytest.raises(EmbeddingError, match="needs 8 scheduling variables"):
        resolve_design(plant, "li2")
    design = design_of("li2")
    spec = dataclasses.replace(plant.designs["li2"], scheduling=choice.variables, chosen=choice)
    lpv = embed(plant, design, spec)
    rng = np.random.default_rng(7)
    box = {n: (lo, hi) for n, lo, hi, _ in choice.region}
    syms = plant.x + plant.u
    pts = np.column_stack([rng.uniform(*box.get(s.name, (-1.0, 1.0)), 500) for s in syms])
    jac = sp.lambdify(syms, plant.f.jacobian(sp.Matrix(plant.x)), modules="numpy")
    jac_u = sp.lambdify(syms, plant.f.jacobian(sp.Matrix(plant.u)), modules="numpy")
    psi = sp.lambdify(syms, plant.scheduling_in_states(spec), modules="numpy")
    for z in pts:
        rho = np.asarray(psi(*z), float).ravel()
        assert np.all(rho >= [v.lower for v in spec.scheduling])
        assert np.all(rho <= [v.upper for v in spec.scheduling])
        for model, target in ((lpv.A(rho), jac(*z)), (lpv.B2(rho), jac_u(*z))):
            target = np.asarray(target, float)
            assert np.max(np.abs(model - target)) <= 1e-9 * np.max(np.abs(target))


def test_analysis_accepts_li2_scheduled_on_u_and_shows_the_automatic_choice():
    """lpvfmu check's analysis: an li2 map of u answers the input's dependence (no reason);
    a map of y only still lists it, with the fix naming the map of u; auto shows the choice."""
    from generator.synthesis.applicability import analyze_plant
    data = _duffing(li2={"scheduling": {"rho1": {"map": "y", "range": [-1, 1]},
                                        "rho2": {"map": "0.2*u - 15*y**2", "range": [-16, 2]}}})
    data["states"]["x2"]["derivative"] = "(-k1*x1 - k2*x1**3 - d*x2 + u + 0.2*x1*u)/m"
    assert analyze_plant(model_from_dict(data)).applies
    data["designs"]["li2"]["scheduling"] = {"rho": {"map": "y**2", "range": [0, 2]}}
    (reason,) = [r for r in analyze_plant(model_from_dict(data)).of("li2").reasons
                 if "control input u" in r.problem]
    assert "a map of u" in reason.fix
    data["designs"]["li2"] = {"scheduling": "auto"}
    data["inputs"]["u"]["range"] = [-3.0, 3.0]
    d = analyze_plant(model_from_dict(data)).of("li2")
    assert d.applies and d.auto is not None and len(d.auto.variables) == 2
    assert d.to_dict()["auto_scheduling"]["embedding_check"]["passed"]
