"""Model files and the Python API: good models load as the paper's, bad input is one clear error."""

import dataclasses
import math
import tomllib
from importlib import resources

import numpy as np
import pytest
import sympy as sp
from testkit import EXAMPLES

from generator.errors import LpvFmuError, ModelError
from generator.model import (
    BUILTIN_MODEL_NAME,
    Plant,
    TransferFunction,
    builtin_model,
    load_model,
    model_from_dict,
)

DUFFING_TEXT = (EXAMPLES / "duffing.toml").read_text()
S = Plant.symbol


def duffing_dict() -> dict:
    return tomllib.loads(DUFFING_TEXT)  # a fresh copy for every mutation


def load_text(tmp_path, text: str) -> Plant:
    path = tmp_path / "model.toml"
    path.write_text(text)
    return load_model(path)


# ---------------------------------------------------------------------------- good input
def test_builtin_is_the_papers_duffing():
    plant = builtin_model()
    assert plant.name == BUILTIN_MODEL_NAME == "duffing"
    x1, x2, u = S("x1"), S("x2"), S("u")
    m, k1, k2, d = 1.0, 0.5, 5.0, 0.2
    assert plant.parameters == {"m": m, "k1": k1, "k2": k2, "d": d}
    assert plant.x == (x1, x2) and plant.u == (u,) and plant.y == (S("y"),)
    paper_f = sp.Matrix([x2, (-k1 * x1 - k2 * x1**3 - d * x2 + u) / m])
    assert (plant.f - paper_f).applyfunc(sp.expand) == sp.zeros(2, 1)
    assert plant.h2 == sp.Matrix([x1])
    # parameters stay symbolic in the equations
    assert plant.derivatives[1].free_symbols == {x1, x2, u, S("m"), S("k1"), S("k2"), S("d")}
    assert plant.disturbances[0].adds_to == "u" and plant.disturbances[0].name == "d_in"


def test_builtin_weights_wiring_and_designs():
    plant = builtin_model()
    w = plant.wiring
    assert w.kind == "tracking"
    assert w.W1 == (TransferFunction((0.5012, 2.506), (1.0, 2.506e-4)),)
    assert w.W2 == (TransferFunction((10.0, 800.0), (1.0, 8.0e4)),)
    assert w.W3 == (TransferFunction((1.5,), (1.0,)),) and w.W3[0].is_static
    assert set(plant.designs) == {"l2", "li2", "li2x"}
    for name, spec in plant.designs.items():
        assert spec.name == name
        (rho,) = spec.scheduling
        assert (rho.name, rho.map, rho.lower, rho.upper) == ("rho", S("y") ** 2, 0.0, 2.0)
        assert plant.scheduling_in_states(spec) == sp.Matrix([S("x1") ** 2])
        assert dict(spec.embedding) == {}


def test_builtin_ships_as_package_data_identical_to_the_example():
    packaged = resources.files("generator.model").joinpath("duffing.toml").read_text()
    assert packaged == DUFFING_TEXT


def test_pendulum_example():
    plant = load_model(EXAMPLES / "pendulum.toml")
    g, l, m, b = (plant.parameters[k] for k in "glmb")
    x1, x2, u = S("x1"), S("x2"), S("u")
    expected = -(g / l) * sp.sin(x1) - b / (m * l**2) * x2 + u / (m * l**2)
    assert sp.simplify(plant.f[1] - expected) == 0
    assert plant.designs["li2"].scheduling[0].map == sp.cos(S("y"))
    assert plant.designs["l2"].scheduling[0].map == sp.sinc(S("y"))
    li2, l2 = plant.designs["li2"].scheduling[0], plant.designs["l2"].scheduling[0]
    assert (li2.lower, li2.upper) == (pytest.approx(math.cos(1.5), abs=1e-15), 1.0)
    assert (l2.lower, l2.upper) == (pytest.approx(math.sin(1.5) / 1.5, abs=1e-15), 1.0)


def test_cubic_pendulum_example_has_two_scheduling_variables():
    plant = load_model(EXAMPLES / "cubic_pendulum.toml")
    p = plant.parameters
    x1, x2, u = S("x1"), S("x2"), S("u")
    expected = (-p["k1"] * x1 - p["k3"] * x1**3 - p["c"] * sp.sin(x1) - p["d"] * x2 + u) / p["m"]
    assert sp.simplify(plant.f[1] - expected) == 0
    r2 = math.sqrt(2)
    for design, second, lower in (("li2", sp.cos, math.cos(r2)), ("l2", sp.sinc, math.sin(r2) / r2)):
        rho1, rho2 = plant.designs[design].scheduling
        assert (rho1.map, rho1.lower, rho1.upper) == (S("y") ** 2, 0.0, 2.0)
        assert rho2.map == second(S("y"))
        assert rho2.lower == pytest.approx(lower, abs=1e-15) and rho2.upper == 1.0


#: the output region an example's comments state, where it is not |y| <= bound
EXAMPLE_REGIONS = {"reactor": {"T": (0.5, 2.0), "c": (0.05, 0.5)},
                   "unbalanced_disk": {"y": (-0.3, 3.1)}}


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_every_example_loads_and_ranges_cover_the_maps(path):
    plant = load_model(path)
    assert plant.source == str(path)
    # every map stays inside its range on the output interval the comments state (|y| <= bound
    # for every measured output)
    bound = 1.5 if plant.name in ("pendulum", "inverted_pendulum") else math.sqrt(2)
    points = 401 if len(plant.y) == 1 else 41
    region = EXAMPLE_REGIONS.get(plant.name, {})
    axes = [np.linspace(*region.get(y.name, (-bound, bound)), points) for y in plant.y]
    grid = [g.ravel() for g in np.meshgrid(*axes)]
    for design, spec in plant.designs.items():
        for s in spec.scheduling:
            f = sp.lambdify(plant.y, plant.numeric(s.map), modules="numpy")
            values = np.broadcast_to(f(*grid), grid[0].shape)
            assert values.min() >= s.lower - 1e-12 and values.max() <= s.upper + 1e-12, (design, s)


def test_model_from_dict_builds_the_same_plant_as_the_toml():
    data = {
        "model": {"name": "duffing",
                  "description": "Duffing oscillator (mass with a hardening spring), the paper's example"},
        "parameters": {"m": {"value": 1.0, "positive": True}, "k1": 0.5, "k2": 5.0, "d": 0.2},
        "states": {"x1": {"derivative": "x2", "unit": "m", "description": "position"},
                   "x2": {"derivative": "(-k1*x1 - k2*x1**3 - d*x2 + u)/m", "unit": "m/s",
                          "description": "velocity"}},
        "inputs": {"u": {"unit": "N", "description": "actuator force"}},
        "disturbances": {"d_in": {"adds_to": "u", "unit": "N", "description":
                                  "input disturbance force (a 6 N force is d_i = 4 with W3 = 1.5)"}},
        "outputs": {"y": {"expression": "x1", "unit": "m", "description": "measured position"}},
        "generalized_plant": {"wiring": "tracking",
                              "W1": {"num": [0.5012, 2.506], "den": [1.0, 2.506e-4]},
                              "W2": {"num": [10.0, 800.0], "den": [1.0, 8.0e4]}, "W3": 1.5},
        "designs": {"l2": {"scheduling": {"rho": {"map": "y**2", "range": [0.0, 2.0]}}},
                    "li2": {"scheduling": {"rho": {"map": "y**2", "range": (0, 2)}}},
                    "li2x": {"scheduling": {"rho": {"map": "y**2", "range": [0.0, 2.0]}}}},
        "experiment": {"stop_time": 20, "step_size": 1e-3, "reference": "step:0:0.3:5",
                       "cases": {"d0": {"disturbance": "constant:0"},
                                 "d6": {"disturbance": ["constant:6"]}}},
    }
    plant = model_from_dict(data, source="api")
    assert plant.source == "api"
    assert dataclasses.replace(plant, source=builtin_model().source) == builtin_model()


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_to_dict_round_trips(path):
    plant = load_model(path)
    assert model_from_dict(plant.to_dict(), source=plant.source) == plant


def test_table_and_inline_forms_are_the_same(tmp_path):
    text = DUFFING_TEXT.replace(
        '[designs.li2]\nscheduling = { rho = { map = "y**2", range = [0.0, 2.0] } }',
        '[designs.li2.scheduling.rho]\nmap = "y**2"\nrange = [0.0, 2.0]\n'
        '[designs.li2.embedding]\n"A[1,0]" = "-k1/m - 3*k2/m*rho"\n" B2[ 1 , 0 ]" = "1/m"')
    plant = load_text(tmp_path, text)
    spec = plant.designs["li2"]
    assert spec.scheduling == builtin_model().designs["li2"].scheduling
    rho, k1, k2, m = S("rho"), S("k1"), S("k2"), S("m")
    assert dict(spec.embedding) == {"A[1,0]": -k1 / m - 3 * k2 / m * rho, "B2[1,0]": 1 / m}


def test_weights_per_channel_and_defaults():
    data = duffing_dict()
    data["generalized_plant"]["W1"] = [{"num": [0.0, 2.0], "den": [1.0, 3.0]}]
    del data["generalized_plant"]["W3"], data["generalized_plant"]["wiring"]
    plant = model_from_dict(data)
    assert plant.wiring.W1 == (TransferFunction((2.0,), (1.0, 3.0)),)  # leading zeros dropped
    assert plant.wiring.W3 == (TransferFunction((1.0,), (1.0,)),)
    assert plant.wiring.kind == "tracking"


def test_two_inputs_get_one_weight_each():
    data = duffing_dict()
    data["inputs"]["v"] = {}
    data["states"]["x1"]["derivative"] = "x2 + v"
    data["generalized_plant"]["W3"] = [1.5, {"num": [2.0], "den": [1.0, 1.0]}]
    plant = model_from_dict(data)
    assert plant.wiring.W2 == (plant.wiring.W2[0],) * 2 and len(plant.wiring.W2) == 2
    assert plant.wiring.W3 == (TransferFunction((1.5,), (1.0,)), TransferFunction((2.0,), (1.0, 1.0)))
    assert plant.u == (S("u"), S("v"))


# ----------------------------------------------------------------------------- bad input
def _set(path, value):
    def mutate(data):
        *parents, last = path
        for key in parents:
            data = data[key]
        data[last] = value
    return mutate


def _delete(*path):
    def mutate(data):
        *parents, last = path
        for key in parents:
            data = data[key]
        del data[last]
    return mutate


def _rename(path, old, new):
    def mutate(data):
        for key in path:
            data = data[key]
        data[new] = data.pop(old)
    return mutate


def _scheduling(design="l2", **entry):
    return _set(("designs", design, "scheduling", "rho"), {"map": "y**2", "range": [0.0, 2.0], **entry})


BAD = {
    # unknown keys, with the near one suggested
    "unknown key": (_rename(("states", "x2"), "derivative", "derivatve"), "states.x2.derivatve",
                    "unknown key 'derivatve' (did you mean 'derivative'?)"),
    "unknown top key": (_rename((), "parameters", "parameter"), "parameter",
                        "unknown key 'parameter' (did you mean 'parameters'?)"),
    "unknown weight key": (_set(("generalized_plant", "W2"), {"num": [1.0], "dem": [1.0]}),
                           "generalized_plant.W2.dem", "(did you mean 'den'?)"),
    "unknown scheduling key": (_scheduling(rnge=[0, 1]), "designs.l2.scheduling.rho.rnge",
                               "(did you mean 'range'?)"),
    "unknown key, no near one": (_set(("model", "colour"), "red"), "model.colour",
                                 "unknown key 'colour' (allowed: name, description, operating_point)"),
    # missing fields
    "missing derivative": (_delete("states", "x2", "derivative"), "states.x2.derivative",
                           "missing required field"),
    "missing model name": (_delete("model", "name"), "model.name", "missing required field"),
    "missing states": (_delete("states"), "states", "missing required field"),
    "no inputs": (_set(("inputs",), {}), "inputs", "at least one entry"),
    "missing output expression": (_delete("outputs", "y", "expression"), "outputs.y.expression",
                                  "missing required field"),
    "missing adds_to": (_delete("disturbances", "d_in", "adds_to"), "disturbances.d_in.adds_to",
                        "missing required field"),
    "missing W1": (_delete("generalized_plant", "W1"), "generalized_plant.W1", "missing required field"),
    "missing den": (_set(("generalized_plant", "W2"), {"num": [1.0]}), "generalized_plant.W2.den",
                    "missing required field"),
    "missing designs": (_delete("designs"), "designs", "missing required field"),
    # a design without scheduling is `scheduling = "auto"` (tests/lpv/test_autoschedule.py)
    "scheduling neither table nor auto": (_set(("designs", "li2", "scheduling"), "automatic"),
                                          "designs.li2.scheduling", 'or "auto", got \'automatic\''),
    "missing range": (_set(("designs", "l2", "scheduling", "rho"), {"map": "y"}),
                      "designs.l2.scheduling.rho.range", "missing required field"),
    # wrong types
    "parameter not a number": (_set(("parameters", "m"), "1.0"), "parameters.m", "expected a number"),
    "start not a number": (_set(("states", "x1", "start"), True), "states.x1.start", "expected a number"),
    "nan parameter": (_set(("parameters", "m"), float("nan")), "parameters.m", "finite"),
    # expressions
    "undeclared symbol": (_set(("states", "x2", "derivative"), "x2 + z"), "states.x2.derivative",
                          "undeclared symbol 'z'"),
    "__import__": (_set(("states", "x1", "derivative"), "__import__('os')"), "states.x1.derivative",
                   "unknown function '__import__'"),
    "attribute": (_set(("outputs", "y", "expression"), "x1.real"), "outputs.y.expression",
                  "attribute access is not allowed"),
    "lambda": (_set(("states", "x1", "derivative"), "(lambda: x2)()"), "states.x1.derivative",
               "lambda expressions are not allowed"),
    "unknown function": (_set(("states", "x2", "derivative"), "foo(x1)"), "states.x2.derivative",
                         "unknown function 'foo' (allowed: sin,"),
    "output uses input": (_set(("outputs", "y", "expression"), "x1 + u"), "outputs.y.expression",
                          "output expressions may not use inputs (y = h2(x) only)"),
    "equation uses output": (_set(("states", "x1", "derivative"), "y"), "states.x1.derivative",
                             "uses a measured output 'y'"),
    "equation uses disturbance": (_set(("states", "x2", "derivative"), "u + d_in"),
                                  "states.x2.derivative", "uses disturbance 'd_in'"),
    # names
    "reserved: time": (_rename(("states",), "x1", "time"), "states.time", "reserved"),
    "reserved: r": (_rename(("parameters",), "m", "r"), "parameters.r", "reserved"),
    "reserved: e": (_rename(("parameters",), "m", "e"), "parameters.e", "reserved"),
    "reserved: rho_clipped": (_rename(("parameters",), "m", "rho_clipped"), "parameters.rho_clipped",
                              "reserved"),
    "reserved: fmi prefix": (_rename(("inputs",), "u", "fmiU"), "inputs.fmiU", "reserved prefix 'fmi'"),
    "reserved: lpv_ prefix": (_rename(("outputs",), "y", "lpv_y"), "outputs.lpv_y", "'lpv_'"),
    "reserved: underscore": (_rename(("parameters",), "d", "_d"), "parameters._d", "reserved prefix '_'"),
    "reserved: C keyword": (_rename(("parameters",), "d", "double"), "parameters.double", "C keyword"),
    "reserved: inline": (_rename(("parameters",), "d", "inline"), "parameters.inline", "C keyword"),
    "reserved: restrict": (_rename(("parameters",), "d", "restrict"), "parameters.restrict", "C keyword"),
    "reserved: _Bool": (_rename(("parameters",), "d", "_Bool"), "parameters._Bool", "C keyword"),
    "reserved: math.h": (_rename(("parameters",), "d", "pow"), "parameters.pow", "math.h"),
    "reserved: fabs": (_rename(("parameters",), "d", "fabs"), "parameters.fabs", "math.h"),
    "reserved: sin": (_rename(("parameters",), "d", "sin"), "parameters.sin", "math.h"),
    "reserved: sinc": (_rename(("parameters",), "d", "sinc"), "parameters.sinc", "reserved"),
    "reserved: Python keyword": (_rename(("parameters",), "d", "lambda"), "parameters.lambda",
                                 "Python keyword"),
    "reserved: numpy": (_rename(("parameters",), "d", "numpy"), "parameters.numpy", "reserved"),
    "not a C identifier": (_rename(("states",), "x1", "x-1"), "states.x-1", "not a valid C identifier"),
    "starts with digit": (_rename(("parameters",), "d", "1d"), "parameters.1d", "not a valid C identifier"),
    "non-ASCII": (_rename(("parameters",), "d", "δ"), "parameters.δ", "not a valid C identifier"),
    "model name": (_set(("model", "name"), "my model"), "model.name", "not a valid C identifier"),
    "reserved scheduling name": (_rename(("designs", "l2", "scheduling"), "rho", "time"),
                                 "designs.l2.scheduling.time", "reserved"),
    # duplicates across kinds
    "duplicate parameter/output": (_rename(("parameters",), "d", "y"), "outputs.y",
                                   "duplicate name 'y': already declared as a parameter"),
    "duplicate state/input": (_rename(("inputs",), "u", "x1"), "inputs.x1",
                              "duplicate name 'x1': already declared as a state"),
    "duplicate disturbance": (_rename(("disturbances",), "d_in", "u"), "disturbances.u",
                              "already declared as a control input"),
    "duplicate scheduling": (_rename(("designs", "li2", "scheduling"), "rho", "x2"),
                             "designs.li2.scheduling.x2", "already declared as a state"),
    # scheduling
    "map uses a state": (_scheduling(map="x2**2"), "designs.l2.scheduling.rho.map",
                         "scheduling map uses 'x2', which is not a measured output"),
    "map uses a measured state": (_scheduling(map="x1**2"), "designs.l2.scheduling.rho.map",
                                  "not a measured output (the controller can only compute maps "
                                  "of measured outputs, its own control inputs and parameters): "
                                  "output 'y' reads it, "
                                  "write the map in 'y'"),
    "map uses an input": (_scheduling(map="y + u"), "designs.l2.scheduling.rho.map",
                          "scheduling map uses 'u', which is not a measured output"),
    "constant map": (_scheduling(map="k1"), "designs.l2.scheduling.rho.map", "uses no measured output"),
    "inverted range": (_scheduling(range=[2.0, 0.0]), "designs.l2.scheduling.rho.range",
                       "inverted range"),
    "empty range": (_scheduling(range=[1.0, 1.0]), "designs.l2.scheduling.rho.range", "empty range"),
    "range of one number": (_scheduling(range=[1.0]), "designs.l2.scheduling.rho.range",
                            "expected [lower, upper]"),
    "range not numbers": (_scheduling(range=["0", 1]), "designs.l2.scheduling.rho.range[0]",
                          "expected a number"),
    "no scheduling variable": (_set(("designs", "l2", "scheduling"), {}), "designs.l2.scheduling",
                               "at least one scheduling variable"),
    # weights
    "improper weight": (_set(("generalized_plant", "W2"), {"num": [1.0, 2.0, 3.0], "den": [1.0, 4.0]}),
                        "generalized_plant.W2", "improper weight: numerator degree 2 > denominator degree 1"),
    "zero leading den": (_set(("generalized_plant", "W1"), {"num": [1.0], "den": [0.0, 1.0]}),
                         "generalized_plant.W1.den", "leading denominator coefficient is zero"),
    "unstable weight": (_set(("generalized_plant", "W1"), {"num": [1.0], "den": [1.0, -2.0]}),
                        "generalized_plant.W1.den", "closed right half plane"),
    "integrator weight": (_set(("generalized_plant", "W1"), {"num": [1.0], "den": [1.0, 0.0]}),
                          "generalized_plant.W1.den", "closed right half plane"),
    "imaginary poles": (_set(("generalized_plant", "W2"), {"num": [1.0], "den": [1.0, 0.0, 4.0]}),
                        "generalized_plant.W2.den", "closed right half plane"),
    "zero weight": (_set(("generalized_plant", "W3"), 0.0), "generalized_plant.W3", "identically zero"),
    "empty num": (_set(("generalized_plant", "W2"), {"num": [], "den": [1.0]}),
                  "generalized_plant.W2.num", "non-empty list"),
    "too many W1": (_set(("generalized_plant", "W1"), [1.0, 2.0]), "generalized_plant.W1",
                    "wrong number of weights: 2 given, expected one per tracked output (1)"),
    "too few W2": (_set(("generalized_plant", "W2"), []), "generalized_plant.W2",
                   "wrong number of weights: 0 given, expected one per control input (1)"),
    "unknown wiring": (_set(("generalized_plant", "wiring"), "feedforward"), "generalized_plant.wiring",
                       "unknown wiring 'feedforward' (supported: tracking)"),
    # disturbances, designs, embeddings
    "adds_to not an input": (_set(("disturbances", "d_in", "adds_to"), "x1"), "disturbances.d_in.adds_to",
                             "adds_to 'x1' is not a control input"),
    "unknown design": (_rename(("designs",), "li2", "lpv"), "designs.lpv", "unknown design 'lpv'"),
    "design typo": (_rename(("designs",), "li2", "lii2"), "designs.lii2", "did you mean 'li2'?"),
    "embedding key form": (_set(("designs", "li2", "embedding"), {"A(1,0)": "rho"}),
                           "designs.li2.embedding.A(1,0)", "not of the form M[i,j]"),
    "embedding matrix": (_set(("designs", "li2", "embedding"), {"B1[0,0]": "rho"}),
                         "designs.li2.embedding.B1[0,0]", "not of the form M[i,j]"),
    "embedding out of range": (_set(("designs", "li2", "embedding"), {"A[2,0]": "rho"}),
                               "designs.li2.embedding.A[2,0]", "out of range: A is 2x2"),
    "embedding B2 column": (_set(("designs", "li2", "embedding"), {"B2[1,1]": "1"}),
                            "designs.li2.embedding.B2[1,1]", "out of range: B2 is 2x1"),
    "embedding C2 row": (_set(("designs", "l2", "embedding"), {"C2[1,0]": "1"}),
                         "designs.l2.embedding.C2[1,0]", "out of range: C2 is 1x2"),
    "embedding uses a state": (_set(("designs", "li2", "embedding"), {"A[1,0]": "-k1 - 3*k2*x1**2"}),
                               "designs.li2.embedding.A[1,0]",
                               "uses 'x1', which is neither a scheduling variable of design 'li2'"),
    "embedding uses other design's rho": (
        lambda data: (_rename(("designs", "l2", "scheduling"), "rho", "sigma")(data),
                      _set(("designs", "l2", "embedding"), {"A[1,0]": "rho"})(data)),
        "designs.l2.embedding.A[1,0]", "undeclared symbol 'rho'"),
    "embedding entry twice": (_set(("designs", "li2", "embedding"), {"A[1,0]": "1", "A[ 1,0 ]": "2"}),
                              "designs.li2.embedding.A[ 1,0 ]", "given twice"),
    "embedding bad expression": (_set(("designs", "li2", "embedding"), {"A[1,0]": "rho.x"}),
                                 "designs.li2.embedding.A[1,0]", "attribute access"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_clear_error_naming_the_field(case):
    mutate, field, message = BAD[case]
    data = duffing_dict()
    mutate(data)
    with pytest.raises(ModelError) as info:
        model_from_dict(data, source="bad.toml")
    error = info.value
    assert isinstance(error, LpvFmuError) and error.exit_code == 2
    assert error.field == field
    assert message in error.detail
    assert str(error) == f"bad.toml: field '{field}': {error.detail}"
    assert "\n" not in str(error)


def test_model_from_dict_needs_a_dict():
    with pytest.raises(ModelError, match="expected a dict"):
        model_from_dict(["not", "a", "dict"])


# ------------------------------------------------------------- file errors with line numbers
def test_malformed_toml_names_file_and_line(tmp_path):
    text = DUFFING_TEXT.replace("k2 = 5.0", "k2 = 5.0.0")
    with pytest.raises(ModelError) as info:
        load_text(tmp_path, text)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("k2 = "))
    assert info.value.line == line
    assert str(info.value).startswith(f"{tmp_path / 'model.toml'}:{line}: malformed TOML: ")


def test_malformed_toml_at_end_of_file(tmp_path):
    with pytest.raises(ModelError, match="malformed TOML: Unterminated string"):
        load_text(tmp_path, DUFFING_TEXT + '\n[model2]\nname = "abc')


def test_duplicate_table_is_malformed_toml(tmp_path):
    with pytest.raises(ModelError, match="malformed TOML") as info:
        load_text(tmp_path, DUFFING_TEXT + '\n[states.x1]\nderivative = "0"\n')
    assert info.value.line == len(DUFFING_TEXT.splitlines()) + 2


@pytest.mark.parametrize("old, new, field, line_of", [
    ('derivative = "x2"', 'derivatve = "x2"', "states.x1.derivatve", 'derivatve = "x2"'),
    ("- d*x2 + u)/m", "- d*x2 + z)/m", "states.x2.derivative", "- d*x2 + z)/m"),
    ("\nW3 = 1.5", "\nW3 = [1.5, 2.0]", "generalized_plant.W3", "W3 = [1.5, 2.0]"),
    ('derivative = "x2"\n', "\n", "states.x1.derivative", "[states.x1]"),  # missing: the table
    ('[designs.li2]\nscheduling = { rho = { map = "y**2", range = [0.0, 2.0] } }',
     '[designs.li2.scheduling.rho]\nmap = "x2"\nrange = [0.0, 2.0]',
     "designs.li2.scheduling.rho.map", 'map = "x2"'),
])
def test_errors_in_files_name_the_line(tmp_path, old, new, field, line_of):
    assert old in DUFFING_TEXT
    text = DUFFING_TEXT.replace(old, new, 1)
    with pytest.raises(ModelError) as info:
        load_text(tmp_path, text)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if line_of in t)
    assert (info.value.field, info.value.line) == (field, line)
    assert str(info.value).startswith(f"{tmp_path / 'model.toml'}:{line}: field '{field}': ")


def test_missing_file_and_non_utf8(tmp_path):
    with pytest.raises(ModelError, match="cannot read model file"):
        load_model(tmp_path / "absent.toml")
    path = tmp_path / "latin1.toml"
    path.write_bytes(DUFFING_TEXT.replace("paper's", "paper\xe9s").encode("latin-1"))
    with pytest.raises(ModelError, match="not UTF-8"):
        load_model(path)


def test_python_api_accepts_numpy_values():
    import numpy as np
    data = duffing_dict()
    data["parameters"]["k1"] = np.float64(0.5)
    data["generalized_plant"]["W2"] = {"num": np.array([10.0, 800.0]), "den": np.array([1.0, 8.0e4])}
    data["designs"]["l2"]["scheduling"]["rho"]["range"] = np.array([0.0, 2.0])
    assert dataclasses.replace(model_from_dict(data), source=builtin_model().source) == builtin_model()


# -------------------------------------------------------------------------- [experiment]
def test_the_builtin_declares_the_papers_experiment():
    exp = builtin_model().experiment
    assert (exp.stop_time, exp.step_size) == (20.0, 1e-3)
    assert [c.name for c in exp.cases] == ["d0", "d6"]
    assert all([s.text for s in c.reference] == ["step:0:0.3:5"] for c in exp.cases)
    assert [[s.text for s in c.disturbance] for c in exp.cases] == [["constant:0"], ["constant:6"]]
    # each signal knows where it was written (for the experiment stage's errors)
    lines = DUFFING_TEXT.splitlines()
    d6 = exp.cases[1].disturbance[0]
    assert d6.field == "experiment.cases.d6.disturbance"
    assert lines[d6.line - 1] == 'disturbance = "constant:6"'
    assert lines[lines.index("[experiment.cases.d6]") + 1] == lines[d6.line - 1]


def test_experiment_defaults_and_forms():
    data = duffing_dict()
    data["experiment"] = {"stop_time": 5, "reference": 0.1}       # no cases, no step size
    exp = model_from_dict(data).experiment
    assert (exp.stop_time, exp.step_size) == (5.0, 1e-3)
    ((case),) = exp.cases
    assert case.name == "nominal" and [s.text for s in case.reference] == ["0.1"]
    assert [s.text for s in case.disturbance] == ["0.0"]          # no disturbance by default
    # a case inherits what it does not set; the table-wide disturbance is the default
    data["experiment"] = {"stop_time": 5, "reference": "step:0:1:1", "disturbance": 2,
                          "cases": {"a": {}, "b-2": {"reference": ["sine:1:0.5"]}}}
    a, b = model_from_dict(data).experiment.cases
    assert [s.text for s in a.disturbance] == ["2"] and [s.text for s in a.reference] == ["step:0:1:1"]
    assert [s.text for s in b.reference] == ["sine:1:0.5"] and b.disturbance == a.disturbance
    # a model without disturbances: no disturbance field, or an empty list
    del data["disturbances"]
    data["experiment"] = {"stop_time": 5, "reference": 1.0, "cases": {"x": {"disturbance": []}}}
    assert model_from_dict(data).experiment.cases[0].disturbance == ()
    # without the table: None (the experiment stage then builds the default)
    del data["experiment"]
    assert model_from_dict(data).experiment is None


def _two_outputs(data):
    data["outputs"]["v"] = {"expression": "x2"}


BAD_EXPERIMENT = {
    "not a table": (_set(("experiment",), 5), "experiment", "expected a table"),
    "unknown key": (_set(("experiment", "stop"), 1.0), "experiment.stop",
                    "unknown key 'stop' (did you mean 'stop_time'?)"),
    "unknown case key": (_set(("experiment", "cases", "d0", "disturbence"), "0"),
                         "experiment.cases.d0.disturbence", "(did you mean 'disturbance'?)"),
    "missing stop time": (_delete("experiment", "stop_time"), "experiment.stop_time",
                          "missing required field"),
    "missing reference": (_delete("experiment", "reference"), "experiment.reference",
                          "missing required field"),
    "negative stop time": (_set(("experiment", "stop_time"), -1.0), "experiment.stop_time",
                           "expected a positive number, got -1"),
    "step size a string": (_set(("experiment", "step_size"), "1ms"), "experiment.step_size",
                           "expected a number, got the string '1ms'"),
    "step longer than the run": (_set(("experiment", "step_size"), 30.0), "experiment.step_size",
                                 "step size 30 s is longer than the stop time 20 s"),
    "reference list too long": (_set(("experiment", "reference"), ["step:0:0.3:5", "constant:0"]),
                                "experiment.reference", "wrong number of signals: 2 given, "
                                "expected one per tracked output (y), or a single signal"),
    "reference list too short, two outputs": (
        lambda data: (_two_outputs(data), _set(("experiment", "reference"), ["constant:1"])(data)),
        "experiment.reference", "1 given, expected one per tracked output (y, v)"),
    "case disturbance list empty": (_set(("experiment", "cases", "d6", "disturbance"), []),
                                    "experiment.cases.d6.disturbance",
                                    "wrong number of signals: 0 given, expected one per "
                                    "disturbance input (d_in)"),
    "signal a bool": (_set(("experiment", "reference"), True), "experiment.reference",
                      "expected a signal (a number or a string"),
    "signal empty": (_set(("experiment", "cases", "d0", "disturbance"), "  "),
                     "experiment.cases.d0.disturbance", "expected a signal"),
    "signal in a list a table": (_set(("experiment", "reference"), [{"step": 1}]),
                                 "experiment.reference[0]", "expected a signal"),
    "signal not finite": (_set(("experiment", "reference"), math.inf), "experiment.reference",
                          "expected a finite number"),
    "case name with a space": (_rename(("experiment", "cases"), "d6", "d 6"), "experiment.cases.d 6",
                               "case name 'd 6' is not a safe file name"),
    "case name a path": (_rename(("experiment", "cases"), "d6", "../d6"), "experiment.cases.../d6",
                         "not a safe file name"),
    "case name too long": (_rename(("experiment", "cases"), "d6", "d" * 41), "experiment.cases." + "d" * 41,
                           "longer than 40 characters"),
    "case names differ in case only": (_rename(("experiment", "cases"), "d6", "D0"),
                                       "experiment.cases.D0", "differs from case 'd0' only in letter case"),
    "no cases": (_set(("experiment", "cases"), {}), "experiment.cases", "at least one case"),
    "case not a table": (_set(("experiment", "cases", "d0"), "constant:0"), "experiment.cases.d0",
                         "expected a table"),
    "disturbance for a model without": (
        lambda data: data.pop("disturbances"), "experiment.cases.d0.disturbance",
        "the model has no disturbance inputs"),
}


@pytest.mark.parametrize("case", list(BAD_EXPERIMENT))
def test_bad_experiment_is_one_clear_error_naming_the_field(case):
    mutate, field, message = BAD_EXPERIMENT[case]
    data = duffing_dict()
    mutate(data)
    with pytest.raises(ModelError) as info:
        model_from_dict(data, source="bad.toml")
    assert info.value.field == field
    assert message in info.value.detail
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("old, new, field, line_of", [
    ('reference = "step:0:0.3:5"', 'referense = "step:0:0.3:5"', "experiment.referense", "referense"),
    ('[experiment.cases.d6]\ndisturbance = "constant:6"', '[experiment.cases.d6]\ndisturbance = [1, 2]',
     "experiment.cases.d6.disturbance", "disturbance = [1, 2]"),
    ("[experiment.cases.d6]", '[experiment.cases."d/6"]', "experiment.cases.d/6", '[experiment.cases."d/6"]'),
])
def test_experiment_errors_in_files_name_the_line(tmp_path, old, new, field, line_of):
    assert old in DUFFING_TEXT
    text = DUFFING_TEXT.replace(old, new, 1)
    with pytest.raises(ModelError) as info:
        load_text(tmp_path, text)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if line_of in t)
    assert (info.value.field, info.value.line) == (field, line)
