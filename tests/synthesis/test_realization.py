"""dK(rho) from the decision data and the primal realization K (paper's eq. for K)."""

import numpy as np
import pytest

from generator.designs import DESIGNS
from generator.lpv.affine import Affine
from generator.synthesis.guarantee import guarantee_of
from generator.synthesis.realization import (
    Decision,
    IncrementalController,
    RealizedController,
    primal_state_space,
    realize,
)

CASES = [("l2", "paper"), ("l2", "default"), ("li2", "paper"), ("li2", "default")]


def hand_made(seed=0, n=3, n_rho=1, X=None, Y=None):
    """A controller from random decision data (generalized plant matrices random as well)."""
    rng = np.random.default_rng(seed)

    def aff(shape):
        return Affine(tuple(rng.normal(size=shape) for _ in range(n_rho + 1)))
    X = X if X is not None else Affine.constant(np.eye(n), n_rho)
    Y = Y if Y is not None else Affine.constant(np.zeros((n, n)), n_rho)
    Bhat, Dhat = rng.normal(size=(n, 1)), rng.normal(size=(1, 1))
    dec = Decision(X=X, Y=Y, Ahat=aff((n, n)), Bhat=Bhat, Chat=aff((1, n)), Dhat=Dhat)
    B2 = Affine.constant(rng.normal(size=(n, 1)), n_rho)
    return IncrementalController(
        design=DESIGNS["li2"], preset="test", gamma=1.0, guarantee=guarantee_of(DESIGNS["li2"], {}), options={},
        scheduling_names=("rho",) * n_rho, scheduling_maps=(), lower=np.zeros(n_rho),
        upper=np.ones(n_rho), input_names=("y",), output_names=("u",), decision=dec,
        A=aff((n, n)), B2=B2, C2=aff((1, n)), Bk=Bhat - Y(np.zeros(n_rho)) @ B2.terms[0] @ Dhat,
        Dk=Dhat)


def test_reconstruction_with_x_identity_y_zero():
    """X = I, Y = 0 (N = I, M = I): Ak = A^ - Bk C2, Ck = C^ - Dk C2, Bk = B^, Dk = D^."""
    inc = hand_made()
    d = inc.decision
    for rho in np.random.default_rng(1).uniform(-1, 2, size=(10, 1)):
        Ak, Bk, Ck, Dk = inc.matrices(rho)
        np.testing.assert_allclose(Ak, d.Ahat(rho) - d.Bhat @ inc.C2(rho), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(Ck, d.Chat(rho) - d.Dhat @ inc.C2(rho), rtol=1e-13, atol=1e-13)
        assert np.array_equal(Bk, d.Bhat) and np.array_equal(Dk, d.Dhat)


def _forward_change_of_variables(inc, rho):
    """The decision data from (Ak, Bk, Ck, Dk) with N = I, M = I - X Y (Scherer et al.)."""
    d = inc.decision
    X, Y, A, B2, C2 = d.X(rho), d.Y(rho), inc.A(rho), inc.B2(rho), inc.C2(rho)
    Ak, Bk, Ck, Dk = inc.matrices(rho)
    Mt = np.eye(len(X)) - Y @ X                      # M' (X, Y symmetric)
    Chat = Ck @ Mt + Dk @ C2 @ X
    Ahat = Ak @ Mt + Bk @ C2 @ X + Y @ B2 @ Ck @ Mt + Y @ (A + B2 @ Dk @ C2) @ X
    Bhat = Bk + Y @ B2 @ Dk
    return Ahat, Bhat, Chat, Dk


def _close(got, want, rtol):
    return np.abs(got - want).max() <= rtol * max(np.abs(want).max(), 1e-300)


def test_reconstruction_inverts_the_change_of_variables_on_random_data():
    rng = np.random.default_rng(3)
    n = 3
    S1, S2 = rng.normal(size=(n, n)), rng.normal(size=(n, n))
    X = Affine((np.eye(n) * 2 + 0.1 * (S1 + S1.T), 0.1 * np.eye(n)))
    Y = Affine((np.eye(n) + 0.1 * (S2 + S2.T), np.zeros((n, n))))
    inc = hand_made(seed=4, X=X, Y=Y)
    d = inc.decision
    for rho in rng.uniform(0, 1, size=(8, 1)):
        Ahat, Bhat, Chat, Dhat = _forward_change_of_variables(inc, rho)
        assert _close(Ahat, d.Ahat(rho), 1e-11) and _close(Chat, d.Chat(rho), 1e-11)
        assert _close(Bhat, d.Bhat, 1e-12) and np.array_equal(Dhat, d.Dhat)


@pytest.mark.parametrize("design, preset", CASES)
def test_synthesized_controller_reproduces_its_decision_data(designs, design, preset):
    """Exact reconstruction at any rho (not only the LMI grid): forward change of variables."""
    inc, _, _ = designs.get(design, preset, check=False)
    d = inc.decision
    # the paper preset's I - X Y is nearly singular (pole near -1e8): cancellation costs digits
    rtol = 1e-6 if preset == "paper" else 1e-9
    for rho in np.random.default_rng(5).uniform(0, 2, size=(7, 1)):
        Ahat, Bhat, Chat, _ = _forward_change_of_variables(inc, rho)
        assert _close(Ahat, d.Ahat(rho), rtol), rho
        assert _close(Chat, d.Chat(rho), rtol), rho
        assert _close(Bhat, d.Bhat, 1e-9)


@pytest.mark.parametrize("design, preset", CASES)
def test_closed_loop_congruence_gives_the_lmi_blocks(designs, design, preset):
    """Pi2' Acl Pi1 = [A X + B2 C^, A + B2 D^ C2; A^, Y A + B^ C2] with Pi1 = [X I; M' 0],
    Pi2 = [I Y; 0 N'] (N = I): the controller closes the loop the LMIs were written for."""
    inc, _, report = designs.get(design, preset, check=False)
    gp, d = report.generalized_plant, inc.decision
    rtol = 1e-6 if preset == "paper" else 1e-9
    for rho in (np.array([0.0]), np.array([0.77]), np.array([2.0])):
        P = gp.at(rho)
        A, B2, C2 = P["A"], P["B2"], P["C2"]
        Ak, Bk, Ck, Dk = inc.matrices(rho)
        X, Y = d.X(rho), d.Y(rho)
        n = len(X)
        Acl = np.block([[A + B2 @ Dk @ C2, B2 @ Ck], [Bk @ C2, Ak]])
        Pi1 = np.block([[X, np.eye(n)], [(np.eye(n) - X @ Y).T, np.zeros((n, n))]])
        Pi2 = np.block([[np.eye(n), Y], [np.zeros((n, n)), np.eye(n)]])
        got = Pi2.T @ Acl @ Pi1
        want = np.block([[A @ X + B2 @ d.Chat(rho), A + B2 @ d.Dhat @ C2],
                         [d.Ahat(rho), Y @ A + d.Bhat @ C2]])
        assert _close(got, want, rtol), (rho, np.abs(got - want).max())


def test_primal_state_space_structure():
    inc = hand_made(seed=8)
    Ak, Bk, Ck, Dk = inc.matrices([0.3])
    A, B, C, D = primal_state_space(Ak, Bk, Ck, Dk)
    n = len(Ak)
    np.testing.assert_array_equal(A[:n, :n], Ak)
    np.testing.assert_array_equal(A[n:, :n], Ck)
    assert not np.any(A[:, n:])                       # x^ is an integrator of Ck (x~ + Bk e)
    np.testing.assert_allclose(B, np.vstack([Ak @ Bk, Ck @ Bk]), rtol=1e-15)
    np.testing.assert_array_equal(C, np.hstack([np.zeros((1, n)), np.eye(1)]))
    np.testing.assert_array_equal(D, Dk)


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_realize_chooses_the_form_of_the_design(designs, design):
    inc, realized, _ = designs.get(design, "default", check=False)
    assert isinstance(realized, RealizedController) and realized.design.name == design
    again = realize(inc)
    assert again.primal_form == (design == "li2")
    A, B, C, D = again.state_space([1.3])
    assert A.shape == (again.n_states,) * 2
    if design == "l2":
        assert again.n_states == inc.order
        for got, want in zip(again.state_space([1.3]), inc.matrices([1.3])):
            np.testing.assert_array_equal(got, want)
    else:
        assert again.n_states == inc.order + len(inc.output_names)


@pytest.mark.parametrize("preset", ["paper", "default"])
def test_frozen_K_equals_frozen_dK(designs, preset):
    """K(s) = Ck (sI - Ak)^-1 s Bk / s + Dk = dK(s): equal transfer functions at frozen rho."""
    inc, realized, _ = designs.get("li2", preset, check=False)
    for rho in np.linspace(0, 2, 7):
        Ak, Bk, Ck, Dk = inc.matrices([rho])
        A, B, C, D = realized.state_space([rho])
        for w in np.logspace(-2, 4, 49):
            s = 1j * w
            g_dk = Ck @ np.linalg.solve(s * np.eye(len(Ak)) - Ak, Bk) + Dk
            g_k = C @ np.linalg.solve(s * np.eye(len(A)) - A, B) + D
            assert np.abs(g_k - g_dk).max() <= 1e-7 * np.abs(g_dk).max(), (rho, w)
