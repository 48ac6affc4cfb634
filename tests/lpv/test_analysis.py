"""The plant analysis (lpv/analysis.py): the classification of what each design's embedding
depends on, every reason a design does not apply, and the fixes in the model file's syntax."""

import numpy as np
import pytest
import sympy as sp
from testkit import EXAMPLE_MODELS, load_example

from generator.errors import PlantAnalysisError
from generator.lpv.analysis import analyze_plant, dependencies
from generator.model import builtin_model, model_from_dict
from generator.model.expressions import expression_to_text, parse_expression

#: a reactor-like plant: the Jacobian depends on x1 (not measured) and on u (an input), and
#: der(x1) = 0.072 at the origin
WALLS = {
    "model": {"name": "walls"},
    "parameters": {"k": 0.072},
    "states": {"x1": {"derivative": "k*(1 - x1)*exp(x2) - x1"},
               "x2": {"derivative": "-x2 + 0.5*x1*exp(x2) + u**3 + u"}},
    "inputs": {"u": {}},
    "outputs": {"y": {"expression": "x2"}},
    "generalized_plant": {"W1": 1.0, "W2": 1.0},
    "designs": {"l2": {"scheduling": {"rho": {"map": "y**2", "range": [0.0, 2.0]}}},
                "li2": {"scheduling": {"rho": {"map": "exp(y)", "range": [0.5, 2.0]}}}},
}


def test_duffing_applies_for_every_design():
    analysis = analyze_plant(builtin_model())
    assert analysis.applies
    assert [d.design.name for d in analysis.designs] == ["l2", "li2", "li2x"]
    for d in analysis.designs:
        assert d.dependencies.measured == ("y",)
        assert not (d.dependencies.unmeasured or d.dependencies.inputs)
        assert [e.key for e in d.entries] == ["A[1,0]"] and d.entries[0].variables == ("x1",)
    analysis.require()          # nothing raised


@pytest.mark.parametrize("model", EXAMPLE_MODELS)
def test_every_example_applies(model):
    assert analyze_plant(load_example(model)).applies


def test_every_reason_at_once_with_its_fix():
    analysis = analyze_plant(model_from_dict(WALLS))
    assert not analysis.applies
    l2, li2 = analysis.of("l2"), analysis.of("li2")
    for d in (l2, li2):
        assert d.dependencies.measured == ("y",)
        assert d.dependencies.unmeasured == ("x1",)
        assert d.dependencies.inputs == ("u",)
    texts = [r.text() for r in l2.reasons]
    # the three walls in one analysis, each with its fix in the model file's syntax
    assert any("x1 is not measured" in t and "`[outputs.x1_m]`" in t and "`tracked = false`" in t
               for t in texts), texts
    assert any("control input u enters nonlinearly" in t and "B2[1,0]" in t for t in texts), texts
    eq = next(r for r in l2.reasons if "equilibrium" in r.problem)
    assert "der(x1) = 0.072 at x = 0, u = 0" in eq.problem
    assert "`[model] operating_point = {" in eq.fix and "(computed)" in eq.fix
    # the computed operating point is an equilibrium
    op = l2.operating_point
    plant = model_from_dict(WALLS)
    at = dict(zip(plant.x + plant.u, [v for _, v in op.states + op.inputs]))
    assert np.max(np.abs(np.array(plant.f.subs(at), dtype=float))) < 1e-8
    # li2 needs no equilibrium; its exp(y) map reproduces the entries of measured variables
    assert not any("equilibrium" in r.problem for r in li2.reasons)
    assert not any("not affine" in r.problem for r in li2.reasons)
    assert len(li2.reasons) == 2
    with pytest.raises(PlantAnalysisError) as info:
        analysis.require()
    message = str(info.value)
    assert "design 'l2'" in message and "design 'li2'" in message and "(5)" in message


def test_a_scheduling_that_misses_an_entry_names_the_map_that_would():
    data = {**WALLS, "states": {"x1": {"derivative": "x2"},
                                "x2": {"derivative": "-sin(x1) - x2 + u"}},
            "outputs": {"y": {"expression": "2*x1 + 1"}},
            "designs": {"li2": {"scheduling": {"rho": {"map": "y**2", "range": [0.0, 2.0]}}}}}
    li2 = analyze_plant(model_from_dict(data)).of("li2")
    (reason,) = li2.reasons
    assert "A[1,0] = -cos(x1)" in reason.problem and "not affine" in reason.problem
    # x1 = (y - 1)/2 from the output: the map that would schedule the entry, parsed back
    hint = reason.fix.split('map = "')[1].split('"')[0]
    y = sp.Symbol("y", real=True)
    assert sp.simplify(sp.sympify(hint, locals={"y": y}) + sp.cos((y - 1) / 2)) == 0


def test_a_declared_operating_point_that_is_no_equilibrium_is_refused():
    data = {**WALLS, "model": {"name": "walls", "operating_point": {"x1": 0.0, "x2": 0.0, "u": 0.0}}}
    plant = model_from_dict(data)
    l2 = analyze_plant(plant).of("l2")
    assert any("declared operating point is not an equilibrium" in r.problem for r in l2.reasons)


def test_dependencies_of_one_design_for_the_scheduling():
    deps, entries = dependencies(model_from_dict(WALLS), "li2")
    assert deps.unmeasured == ("x1",) and deps.inputs == ("u",)
    assert {e.key: e.variables for e in entries}["A[0,1]"] == ("x1", "x2")


def test_a_model_not_finite_on_the_samples_does_not_apply():
    """A Torricelli tank, sqrt(h): `check` said "applies" and `generate` then refused the
    model on the embedding's samples; the analysis gives generate's reason, with a fix."""
    tank = {"model": {"name": "tank"}, "parameters": {"a": 0.1, "g": 9.81},
            "states": {"h": {"derivative": "q - a*sqrt(2*g*h)", "start": 1.0}},
            "inputs": {"q": {}}, "outputs": {"y": {"expression": "h"}},
            "generalized_plant": {"W1": 1.0, "W2": 1.0},
            "designs": {"li2": {"scheduling": {"rho": {"map": "1/sqrt(y)", "range": [0.5, 1.5]}}}}}
    (reason,) = analyze_plant(model_from_dict(tank)).of("li2").reasons
    assert reason.field == "designs.li2.scheduling.rho.map"
    assert "is nan at h = " in reason.problem and "h = h0 + dh" in reason.fix
    # the same entry written where it is finite (h = dh + 2.5) applies
    tank["states"] = {"dh": {"derivative": "q - a*sqrt(2*g*(dh + 2.5))", "start": -1.5}}
    tank["outputs"] = {"y": {"expression": "dh + 2.5"}}
    assert analyze_plant(model_from_dict(tank)).applies
    # an entry (not the map) that is not finite: its equation's field
    tank["states"] = {"h": {"derivative": "q - a*sqrt(2*g*h)", "start": 1.0}}
    tank["outputs"] = {"y": {"expression": "h"}}
    tank["designs"]["li2"]["scheduling"]["rho"]["map"] = "y"
    (reason,) = analyze_plant(model_from_dict(tank)).of("li2").reasons
    assert reason.field == "states.h.derivative" and "A[0,0]" in reason.problem


def test_an_equilibrium_the_origin_start_cannot_reach_is_found():
    """A levitated mass, der(v) = 1 - u**2: f's Jacobian in u vanishes at the origin, so the
    solver started there stayed and the analysis said "no equilibrium was found"; it is u = +-1."""
    lev = {"model": {"name": "lev"},
           "states": {"z": {"derivative": "v"}, "v": {"derivative": "1 - u**2"}},
           "inputs": {"u": {}}, "outputs": {"y": {"expression": "z"}},
           "generalized_plant": {"W1": 1.0, "W2": 1.0},
           "designs": {"l2": {"scheduling": {"rho": {"map": "y", "range": [-1.0, 1.0]}}}}}
    l2 = analyze_plant(model_from_dict(lev)).of("l2")
    (reason,) = [r for r in l2.reasons if "equilibrium" in r.problem]
    assert "(computed)" in reason.fix and "no equilibrium" not in reason.fix
    op = l2.operating_point
    plant = model_from_dict(lev)
    at = dict(zip(plant.x + plant.u, [v for _, v in op.states + op.inputs]))
    assert np.max(np.abs(np.array(plant.f.subs(at), dtype=float))) < 1e-8
    # the nearest equilibrium: z = v = 0, u = +-1
    assert abs(dict(op.inputs)["u"]) == pytest.approx(1.0, abs=1e-6)
    assert dict(op.states) == pytest.approx({"z": 0.0, "v": 0.0}, abs=1e-6)


def test_a_primal_entry_that_is_missed_gets_the_map_of_its_factor():
    """Van der Pol, l2 scheduled on y**2 only: the factor of -2 mu x1 x2 - 1 is -(2 mu/3) x1 x2 - 1,
    so the hint is the map y*v (an affine function of rho covers the offset and the scale);
    the fix said only "add a scheduling variable whose map makes A[1,0] affine"."""
    vdp = {"model": {"name": "vdp"}, "parameters": {"mu": 0.5},
           "states": {"x1": {"derivative": "x2"}, "x2": {"derivative": "mu*(1 - x1**2)*x2 - x1 + u"}},
           "inputs": {"u": {}},
           "outputs": {"y": {"expression": "x1"}, "v": {"expression": "x2", "tracked": False}},
           "generalized_plant": {"W1": 1.0, "W2": 1.0},
           "designs": {"l2": {"scheduling": {"rho2": {"map": "y**2", "range": [0.0, 1.0]}}}}}
    (reason,) = analyze_plant(model_from_dict(vdp)).of("l2").reasons
    assert "A[1,0]" in reason.problem
    hint = reason.fix.split('map = "')[1].split('"')[0]
    assert sp.sympify(hint) == sp.sympify("v*y"), reason.fix
    vdp["designs"]["l2"]["scheduling"]["rho1"] = {"map": hint, "range": [-1.0, 1.0]}
    assert analyze_plant(model_from_dict(vdp)).applies


def test_check_prints_numbers_to_ten_digits_in_the_model_files_syntax():
    """A Torricelli tank: the Jacobian's number was printed as -0.15660459763365828 (a float's
    shortest repr after sympy's arithmetic); `check` prints it to 10 significant digits, and the
    text still parses back to the entry (to those digits)."""
    tank = {"model": {"name": "tank"}, "parameters": {"a": 0.1, "g": 9.81, "A": 1.0},
            "states": {"h": {"derivative": "(u - a*sqrt(2*g*h))/A"}},
            "inputs": {"u": {}}, "outputs": {"y": {"expression": "h"}},
            "generalized_plant": {"W1": 1.0, "W2": 1.0},
            "designs": {"li2": {"scheduling": {"rho": {"map": "y", "range": [0.5, 2.0]}}}}}
    li2 = analyze_plant(model_from_dict(tank)).of("li2")
    (entry,) = li2.entries
    assert entry.expression == "-0.1566045976*sqrt(2)/sqrt(h)"
    assert "-0.1566045976*sqrt(2)" in li2.reasons[0].problem
    h = sp.Symbol("h")
    exact = (-0.1 * sp.sqrt(2 * 9.81 * h)).diff(h)
    parsed = parse_expression(entry.expression, {"h": h}, source="<test>", field="entry")
    assert float(parsed.subs(h, 1.3)) == \
        pytest.approx(float(exact.subs(h, 1.3)), rel=1e-9)


def test_the_files_written_keep_the_exact_float():
    """Only the analysis's text is shortened: the default printer (controller JSON, the
    model written back) keeps the shortest repr that reads back the same float."""
    x = sp.Symbol("x")
    assert expression_to_text(sp.Float(-0.49050000000000005) * x) == "-0.49050000000000005*x"
    assert expression_to_text(sp.Float(-0.49050000000000005) * x, 10) == "-0.4905*x"
    assert expression_to_text(sp.Float(2.0) * x, 10) == "2.0*x"
