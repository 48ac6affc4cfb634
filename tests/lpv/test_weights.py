"""Weights from specifications (model/weights.py): makeweight's conventions, the loader's fields,
and the generalized plant they give against the equivalent explicit transfer functions."""

import copy
import math
import tomllib

import numpy as np
import pytest
from testkit import EXAMPLES

from generator.errors import ModelError
from generator.lpv.embedding import resolve_design
from generator.lpv.genplant import MATRIX_NAMES, generalized_plant
from generator.model import model_from_dict
from generator.model.weights import (
    bandwidth_weights,
    crossover_frequency,
    makeweight,
    weight_response,
)

GAIN_RTOL = 1e-10
PLANT_RTOL = 1e-12


def _duffing_dict() -> dict:
    with open(EXAMPLES / "duffing.toml", "rb") as f:
        return tomllib.load(f)


def _with_weights(**weights) -> dict:
    data = copy.deepcopy(_duffing_dict())
    gp = data["generalized_plant"]
    for key in ("W1", "W2"):
        gp.pop(key, None)
    gp.update(weights)
    return data


def _assert_same_generalized_plant(a, b, design="li2"):
    ga = generalized_plant(a, *resolve_design(a, design))
    gb = generalized_plant(b, *resolve_design(b, design))
    assert ga.state_names == gb.state_names
    for name in MATRIX_NAMES:
        for ta, tb in zip(getattr(ga, name).terms, getattr(gb, name).terms):
            scale = max(np.abs(tb).max(), 1e-300)
            assert np.abs(ta - tb).max() <= PLANT_RTOL * scale, name


@pytest.mark.parametrize("dc, freq, hf, mag, order", [
    (1e4, 2.9, 0.5, 1.0, 1), (0.01, 8040.0, 10.0, 1.0, 1), (100.0, 10.0, 0.1, 0.5, 2),
    (0.1, 3.0, 20.0, 1.0, 3), (50.0, 1.0, 0.0, 1.0, 1)])
def test_makeweight_meets_its_three_gains(dc, freq, hf, mag, order):
    """|W(0)| = dc_gain, |W(j freq)| = crossover_gain, |W(j inf)| = hf_gain, stable poles."""
    w = makeweight(dc, freq, hf, mag, order)
    assert len(w.den) == order + 1
    assert abs(abs(weight_response(w, 0.0)) - dc) <= GAIN_RTOL * max(dc, 1.0)
    assert abs(abs(weight_response(w, freq)) - mag) <= GAIN_RTOL * mag
    assert abs(abs(weight_response(w, 1e12 * freq)) - hf) <= 1e-9 * max(hf, mag)
    assert np.all(np.roots(w.den).real < 0)
    assert crossover_frequency(w, mag) == pytest.approx(freq, rel=1e-9)


def test_crossover_of_a_weight_that_does_not_cross_is_none():
    from generator.model import TransferFunction

    assert crossover_frequency(TransferFunction((2.0,), (1.0,))) is None           # static
    assert crossover_frequency(TransferFunction((2.0, 4.0), (1.0, 1.0))) is None   # 2 .. 4
    assert crossover_frequency(makeweight(0.1, 3.0, 20.0), 0.5) < 3.0              # rising


def test_first_order_is_the_closed_form():
    """(g_inf s + g0 b) / (s + b), b = freq sqrt((m^2 - g_inf^2) / (g0^2 - m^2)), by hand."""
    b = 10.0 * math.sqrt((1.0 - 0.01) / (1e4 - 1.0))
    w = makeweight(100.0, 10.0, 0.1)
    assert w.num == pytest.approx((0.1, 100.0 * b), rel=1e-14)
    assert w.den == pytest.approx((1.0, b), rel=1e-14)


def test_specification_gives_the_generalized_plant_of_the_explicit_weights():
    """A model with W1/W2 written as specifications and the same model with the transfer
    functions written out (coefficients from the closed form, by hand) give the same
    generalized plant, term by term, for every design."""
    b1 = 3.0 * math.sqrt((1.0 - 0.25) / (1e8 - 1.0))
    b2 = 5000.0 * math.sqrt((1.0 - 100.0) / (1e-4 - 1.0))
    by_spec = model_from_dict(_with_weights(
        W1={"dc_gain": 1e4, "crossover": 3.0, "hf_gain": 0.5},
        W2={"dc_gain": 0.01, "crossover": 5000.0, "hf_gain": 10.0}))
    explicit = model_from_dict(_with_weights(
        W1={"num": [0.5, 1e4 * b1], "den": [1.0, b1]},
        W2={"num": [10.0, 0.01 * b2], "den": [1.0, b2]}))
    for design in ("l2", "li2", "li2x"):
        _assert_same_generalized_plant(by_spec, explicit, design)


def test_second_order_specification_gives_the_squared_sections():
    """order = 2 is (first-order section of the square roots of the gains)^2, written out."""
    g0, m, ginf = 100.0 ** 0.5, 0.5 ** 0.5, 0.1 ** 0.5
    b = 4.0 * math.sqrt((m * m - ginf * ginf) / (g0 * g0 - m * m))
    num = np.polymul([ginf, g0 * b], [ginf, g0 * b]).tolist()
    den = np.polymul([1.0, b], [1.0, b]).tolist()
    by_spec = model_from_dict(_with_weights(
        W1={"dc_gain": 100.0, "crossover": 4.0, "crossover_gain": 0.5, "hf_gain": 0.1, "order": 2},
        W2={"num": [10.0, 800.0], "den": [1.0, 8.0e4]}))
    explicit = model_from_dict(_with_weights(W1={"num": num, "den": den},
                                             W2={"num": [10.0, 800.0], "den": [1.0, 8.0e4]}))
    _assert_same_generalized_plant(by_spec, explicit)


def test_bandwidth_derives_w1_and_w2_and_an_explicit_weight_wins():
    wb = 8.0
    derived = model_from_dict(_with_weights(bandwidth=wb))
    w1, w2 = bandwidth_weights(wb)
    assert derived.wiring.W1 == (w1,) and derived.wiring.W2 == (w2,)
    assert crossover_frequency(w1) == pytest.approx(wb, rel=1e-9)
    assert abs(weight_response(w1, 0.0)) == pytest.approx(1e4)
    assert abs(weight_response(w2, 1e15)) == pytest.approx(10.0)
    mixed = model_from_dict(_with_weights(bandwidth=wb, W2={"num": [10.0, 800.0],
                                                            "den": [1.0, 8.0e4]}))
    assert mixed.wiring.W1 == (w1,) and mixed.wiring.W2[0].num == (10.0, 800.0)
    gp = generalized_plant(derived, *resolve_design(derived, "li2"))
    assert gp.bandwidth == pytest.approx(wb, rel=1e-9)


def test_duffing_weights_cross_where_docs_say():
    """docs/weights.md reads the Duffing's weights as specifications: W1 crosses 1 at 2.896 rad/s,
    W2 at 8040 rad/s."""
    duffing = model_from_dict(_duffing_dict())
    assert crossover_frequency(duffing.wiring.W1[0]) == pytest.approx(2.896, rel=1e-3)
    assert crossover_frequency(duffing.wiring.W2[0]) == pytest.approx(8040.0, rel=1e-3)


@pytest.mark.parametrize("weights, field, words", [
    ({"W1": {"dc_gain": 1e4, "crossover": 2.9}, "W2": 1.0}, "W1.hf_gain", "missing"),
    ({"W1": {"dc_gain": 1e4, "crossover": 2.9, "hf_gain": 2.0}, "W2": 1.0}, "W1",
     "strictly ordered"),
    ({"W1": {"dc_gain": 1e4, "crossover": -1.0, "hf_gain": 0.5}, "W2": 1.0}, "W1.crossover",
     "> 0"),
    ({"W1": {"dc_gain": -3.0, "crossover": 1.0, "hf_gain": 0.5}, "W2": 1.0}, "W1.dc_gain", ">= 0"),
    ({"W1": {"dc_gain": 1e4, "crossover": 1.0, "hf_gain": 0.5, "order": 1.5}, "W2": 1.0},
     "W1.order", "integer"),
    ({"W1": {"dc_gain": 1e4, "crossover": 1.0, "hf_gain": 0.5, "order": 9}, "W2": 1.0},
     "W1.order", "from 1 to 8"),
    ({"W1": {"dc_gain": 1e4, "crossover": 1.0, "hf_gain": 0.5, "num": [1.0]}, "W2": 1.0},
     "W1.num", "not both"),
    ({"W1": {"dc_gain": 1e4, "crossover": 1.0, "hf_gain": 0.5, "slope": 2}, "W2": 1.0},
     "W1", "slope"),
    ({"bandwidth": 0.0}, "bandwidth", "> 0"),
    ({"W2": 1.0}, "W1", "bandwidth"),
])
def test_bad_specification_names_its_field(weights, field, words):
    with pytest.raises(ModelError) as err:
        model_from_dict(_with_weights(**weights))
    text = str(err.value)
    assert f"generalized_plant.{field}" in text and words in text, text
