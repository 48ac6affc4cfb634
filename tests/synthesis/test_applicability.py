"""The analysis with the controller classes' rules: li2x's integrability is a reason of
`lpvfmu check` (with its fix), beside the embedding's reasons, before any synthesis."""

from generator import analyze_plant
from generator.model import builtin_model, model_from_dict

#: a map of the product y1*y2: fine for li2, not integrable for li2x
PRODUCT = {
    "model": {"name": "product"},
    "states": {"x1": {"derivative": "x2"}, "x2": {"derivative": "-x1*x2 - x2 + u"}},
    "inputs": {"u": {}},
    "outputs": {"y1": {"expression": "x1"}, "y2": {"expression": "x2"}},
    "generalized_plant": {"W1": 1.0, "W2": 1.0},
    "designs": {"li2": {"scheduling": {"rho1": {"map": "y1", "range": [-1.0, 1.0]},
                                       "rho2": {"map": "y2", "range": [-1.0, 1.0]}}},
                "li2x": {"scheduling": {"rho": {"map": "y1*y2", "range": [-1.0, 1.0]}}}},
}


def test_li2x_integrability_is_a_reason_with_its_fix():
    analysis = analyze_plant(model_from_dict(PRODUCT))
    assert analysis.of("li2").applies
    li2x = analysis.of("li2x")
    curl = [r for r in li2x.reasons if "cannot be integrated" in r.problem]
    assert len(curl) == 1 and "y1*y2" in curl[0].problem
    assert "one combination c'y" in curl[0].fix and curl[0].field.startswith("designs.li2x")
    # the embedding's own reasons are listed in the same run
    assert any("not affine" in r.problem for r in li2x.reasons)


def test_the_duffing_li2x_applies():
    assert analyze_plant(builtin_model()).of("li2x").applies
