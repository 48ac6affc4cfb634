"""The generalized plant: the Duffing one against the independent reference, weights, structure."""

import numpy as np
import pytest
from testkit import EXAMPLE_MODELS, load_example, reference_generalized_plant

from generator.errors import ModelError
from generator.lpv.embedding import resolve_design
from generator.lpv.genplant import (
    MATRIX_NAMES,
    controllable_form,
    generalized_plant,
    realize_weight,
)
from generator.model import TransferFunction

TF_RTOL = 1e-9
FREQUENCIES = np.logspace(-5, 7, 241)     # around every weight pole (2.5e-4, 8e4) and the plant's
RHO_POINTS = (0.0, 0.37, 1.0, 2.0)


def _transfer(A, B, C, D, w):
    return C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B) + D


def _full(P: dict):
    """[z; e] = G [w; u] of the generalized plant as one system (A, B, C, D)."""
    B = np.hstack([P["B1"], P["B2"]])
    C = np.vstack([P["C1"], P["C2"]])
    D = np.block([[P["D11"], P["D12"]], [P["D21"], P.get("D22", np.zeros((P["C2"].shape[0],
                                                                          P["B2"].shape[1])))]])
    return P["A"], B, C, D


def _reference_at(ref: dict, rho: float) -> dict:
    P = {k: np.array(v, dtype=float) for k, v in ref.items() if k not in ("A0", "A1")}
    P["A"] = np.array(ref["A0"], dtype=float) + rho * np.array(ref["A1"], dtype=float)
    return P


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_duffing_matches_the_independent_generalized_plant(duffing, design):
    """All channels w, u -> z, e at frozen rho; the weight states' coordinates may differ, so the
    transfer functions are compared (relative 1e-9 per channel)."""
    ref = reference_generalized_plant()
    gp = generalized_plant(duffing, *resolve_design(duffing, design))
    assert gp.order == 4 == len(ref["states"])
    for rho in RHO_POINTS:
        ours, theirs = _full(gp.at([rho])), _full(_reference_at(ref[design], rho))
        assert ours[2].shape == theirs[2].shape and ours[1].shape == theirs[1].shape
        for w in FREQUENCIES:
            G, Gref = _transfer(*ours, w), _transfer(*theirs, w)
            # a channel that is zero in the reference (e.g. r -> W2 u) must be zero to round-off
            floor = 1e-12 * np.abs(Gref).max()
            err = np.abs(G - Gref) / np.maximum(np.abs(Gref), floor)
            assert err.max() <= TF_RTOL, (design, rho, w, err)


def test_duffing_structure_and_names(duffing):
    gp = generalized_plant(duffing, *resolve_design(duffing, "li2"))
    assert gp.n_rho == 1
    assert gp.state_names[:2] == ("x1", "x2") and len(gp.state_names) == 4
    assert len(gp.w_names) == 2 and len(gp.z_names) == 2
    # only A depends on rho; the rho term is the incremental -3 k2 at x2' <- x1
    for name in MATRIX_NAMES:
        M = getattr(gp, name)
        assert M.is_constant == (name != "A"), name
    A1 = gp.A.terms[1]
    assert A1[1, 0] == pytest.approx(-15.0) and np.count_nonzero(A1) == 1
    P = gp.at([1.0])
    assert not np.any(P["D22"])
    np.testing.assert_array_equal(P["D21"], [[1.0, 0.0]])     # e = r - y
    np.testing.assert_array_equal(P["C2"][:, :2], [[-1.0, 0.0]])
    np.testing.assert_allclose(P["B1"][:2, 1], [0.0, 1.5])     # plant input u + W3 d_i


@pytest.mark.parametrize("model", EXAMPLE_MODELS)
def test_generalized_plant_of_every_example_is_affine_with_the_embedding(model):
    plant = load_example(model)
    for design in plant.designs:
        gp = generalized_plant(plant, *resolve_design(plant, design))
        n_rho = len(plant.designs[design].scheduling)
        assert gp.n_rho == n_rho and gp.order == len(plant.states) + 2
        rho = 0.5 * (gp.lpv.scheduling.lower + gp.lpv.scheduling.upper)
        np.testing.assert_allclose(gp.at(rho)["A"][:len(plant.states), :len(plant.states)],
                                   gp.lpv.A(rho), rtol=0, atol=1e-12)


@pytest.mark.parametrize("num, den", [((0.5012, 2.506), (1.0, 2.506e-4)), ((10.0, 800.0), (1.0, 8e4)),
                                      ((1.5,), (1.0,)), ((2.0, 3.0, 4.0), (1.0, 0.4, 9.0)),
                                      ((1.0,), (1.0, 3.0, 2.0))])
def test_weight_realization_has_the_weights_transfer_function(num, den):
    a, b, c, d = realize_weight(TransferFunction(num, den))
    assert a.shape[0] == len(den) - 1
    for w in np.logspace(-4, 6, 50):
        s = 1j * w
        want = np.polyval(num, s) / np.polyval(den, s)
        got = _transfer(a, b, c, d, w)[0, 0] if a.size else d[0, 0]
        assert abs(got - want) <= 1e-12 * abs(want)


@pytest.mark.parametrize("num, den", [((0.5012, 2.506), (1.0, 2.506e-4)), ((10.0, 800.0), (3.0, 8e4)),
                                      ((2.0, 3.0, 4.0), (2.0, 0.4, 9.0)), ((1.0,), (1.0, 3.0, 2.0)),
                                      ((0.0, 1.0, 2.0), (0.0, 1.0, 3.0, 2.0))])
def test_controllable_form_is_scipys_tf2ss(num, den):
    """The weights' realization is written here (importing scipy.signal took seconds): the
    same matrices as scipy.signal.tf2ss, to the bit, so that every design is unchanged."""
    import scipy.signal

    for got, want in zip(controllable_form(num, den), scipy.signal.tf2ss(num, den)):
        assert got.shape == want.shape and np.array_equal(got, want)


def test_first_order_weight_is_balanced():
    a, b, c, d = realize_weight(TransferFunction((10.0, 800.0), (1.0, 8e4)))
    assert abs(b[0, 0]) == pytest.approx(abs(c[0, 0]), rel=1e-14)


def test_improper_weight_is_rejected():
    with pytest.raises(ModelError, match="improper"):
        realize_weight(TransferFunction((1.0, 0.0, 0.0), (1.0, 1.0)))
