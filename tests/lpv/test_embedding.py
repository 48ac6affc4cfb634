"""LPV embeddings: every example embeds and reproduces its plant; wrong or unschedulable
embeddings are rejected naming the entry."""

import tomllib

import numpy as np
import pytest
import sympy as sp
from testkit import EXAMPLE_MODELS, EXAMPLES, load_example

from generator.errors import EmbeddingError, ModelError
from generator.lpv.embedding import embed, resolve_design
from generator.model import model_from_dict

RTOL = 1e-9
SAMPLES = 300


def duffing_dict() -> dict:
    return tomllib.loads((EXAMPLES / "duffing.toml").read_text())


def _functions(plant, design):
    """Numeric f, h2, Jacobians and rho = psi(h2(x)) as functions of z = [x; u]."""
    args = plant.x + plant.u
    x, u = sp.Matrix(plant.x), sp.Matrix(plant.u)

    def fun(m):
        g = sp.lambdify(args, m, modules="numpy")
        return lambda z: np.array(g(*z), dtype=float).reshape(m.shape)
    return {"f": fun(plant.f), "h2": fun(plant.h2), "Abar": fun(plant.f.jacobian(x)),
            "Bbar2": fun(plant.f.jacobian(u)), "Cbar2": fun(plant.h2.jacobian(x)),
            "rho": fun(plant.scheduling_in_states(plant.designs[design]))}


@pytest.mark.parametrize("model", EXAMPLE_MODELS)
@pytest.mark.parametrize("design", ["l2", "li2"])
def test_every_example_embeds_and_reproduces_the_plant(model, design):
    """Independent of embed()'s own check: incremental, A(rho(x)) = df/dx etc.; primal,
    A(rho(x)) x + B2(rho(x)) u = f(x, u) - f(0, 0) and C2(rho(x)) x = h2(x)."""
    plant = load_example(model)
    lpv = embed(plant, *resolve_design(plant, design))
    nx, nu = len(plant.x), len(plant.u)
    assert lpv.form == ("incremental" if design == "li2" else "primal")
    assert lpv.A.shape == (nx, nx) and lpv.B2.shape == (nx, nu) and lpv.C2.shape == (len(plant.y), nx)
    assert lpv.A.n_rho == lpv.scheduling.n_rho == len(plant.designs[design].scheduling)
    assert lpv.check["max_relative_deviation"] <= 1e-8
    fn = _functions(plant, design)
    f0 = fn["f"](np.zeros(nx + nu))
    rng = np.random.default_rng(11)
    for z in rng.uniform(-1.5, 1.5, size=(SAMPLES, nx + nu)):
        x, u, rho = z[:nx], z[nx:], fn["rho"](z).ravel()
        A, B2, C2 = lpv.A(rho), lpv.B2(rho), lpv.C2(rho)
        if design == "li2":
            pairs = [(A, fn["Abar"](z)), (B2, fn["Bbar2"](z)), (C2, fn["Cbar2"](z))]
        else:
            pairs = [(A @ x + B2 @ u, fn["f"](z).ravel() - f0.ravel()), (C2 @ x, fn["h2"](z).ravel())]
        for got, want in pairs:
            assert np.abs(got - want).max() <= RTOL * (1 + np.abs(want).max()), (model, design, z)


def test_duffing_embeddings_are_the_papers():
    """Primal: x2' = -(k1 + k2 rho) x1 - d x2 + u; incremental: -(k1 + 3 k2 rho) (m = 1)."""
    plant = load_example("duffing")
    for design, k2_term in (("l2", -5.0), ("li2", -15.0)):
        lpv = embed(plant, *resolve_design(plant, design))
        A0, A1 = lpv.A.terms
        np.testing.assert_allclose(A0, [[0.0, 1.0], [-0.5, -0.2]], rtol=0, atol=1e-12)
        np.testing.assert_allclose(A1, [[0.0, 0.0], [k2_term, 0.0]], rtol=0, atol=1e-12)
        assert lpv.B2.is_constant and lpv.C2.is_constant
        np.testing.assert_allclose(lpv.B2.terms[0], [[0.0], [1.0]], atol=1e-12)
        np.testing.assert_allclose(lpv.C2.terms[0], [[1.0, 0.0]], atol=1e-12)
        np.testing.assert_allclose(lpv.A([2.0])[1, 0], -0.5 + 2 * k2_term, rtol=1e-12)


def test_other_examples_embed_with_the_expected_coefficients():
    g = 9.81
    pend = load_example("pendulum")
    for design in ("l2", "li2"):     # -g/l sinc(y) x1 (primal) and -g/l cos(y) (incremental)
        A0, A1 = embed(pend, *resolve_design(pend, design)).A.terms
        assert abs(A0[1, 0]) <= 1e-12 and A1[1, 0] == pytest.approx(-g, rel=1e-10)
    cubic = load_example("cubic_pendulum")
    for design, k3_term in (("l2", -2.0), ("li2", -6.0)):
        A0, A1, A2 = embed(cubic, *resolve_design(cubic, design)).A.terms
        assert A0[1, 0] == pytest.approx(-0.5, rel=1e-10)
        assert A1[1, 0] == pytest.approx(k3_term, rel=1e-10)
        assert A2[1, 0] == pytest.approx(-2.0, rel=1e-10)


def test_correct_user_entry_is_accepted():
    data = duffing_dict()
    data["designs"]["li2"]["embedding"] = {"A[1,0]": "-k1/m - 3*k2/m*rho"}
    loaded = model_from_dict(data)
    lpv = embed(loaded, *resolve_design(loaded, "li2"))
    assert lpv.A.terms[1][1, 0] == pytest.approx(-15.0, rel=1e-12)


@pytest.mark.parametrize("design, wrong", [
    ("li2", "-k1/m - 2*k2/m*rho"),       # the factor 3 of the derivative forgotten
    ("l2", "-k1/m - 3*k2/m*rho"),        # the incremental entry given for the primal design
])
def test_wrong_user_entry_is_rejected_naming_the_entry(design, wrong):
    data = duffing_dict()
    data["designs"][design]["embedding"] = {"A[1,0]": wrong}
    with pytest.raises(EmbeddingError, match=r"A\[1,0\]") as info:
        loaded = model_from_dict(data)
        embed(loaded, *resolve_design(loaded, design))
    message = str(info.value)
    assert f"design '{design}'" in message and "given in the model" in message
    assert "\n" not in message


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_entry_on_an_unmeasured_state_cannot_be_scheduled(design):
    """x2' = -k1 x1 - d x2 - x2^3 + u with y = x1: d/dx2 depends on x2, which rho = y^2 misses."""
    data = duffing_dict()
    data["states"]["x2"]["derivative"] = "(-k1*x1 - d*x2 - x2**3 + u)/m"
    with pytest.raises(EmbeddingError, match=r"entry A\[1,1\] .*no affine function of rho") as info:
        loaded = model_from_dict(data)
        embed(loaded, *resolve_design(loaded, design))
    assert "\n" not in str(info.value)


def test_entry_not_affine_in_the_map_is_rejected():
    """x2' = -x1^2 + u: d/dx1 = -2 x1 is no affine function of rho = y^2."""
    data = duffing_dict()
    data["states"]["x2"]["derivative"] = "-x1**2 - d*x2 + u"
    with pytest.raises(EmbeddingError, match=r"A\[1,0\]"):
        loaded = model_from_dict(data)
        embed(loaded, *resolve_design(loaded, "li2"))


def test_primal_embedding_needs_an_equilibrium_at_the_origin():
    data = duffing_dict()
    data["states"]["x2"]["derivative"] = "(-k1*x1 - k2*x1**3 - d*x2 + u + 1)/m"
    with pytest.raises(EmbeddingError, match=r"der\(x2\).*equilibrium|equilibrium.*der\(x2\)"):
        loaded = model_from_dict(data)
        embed(loaded, *resolve_design(loaded, "l2"))
    loaded = model_from_dict(data)
    embed(loaded, *resolve_design(loaded, "li2"))     # the incremental form does not need one


def test_user_entry_must_be_affine_in_rho():
    data = duffing_dict()
    data["designs"]["li2"]["embedding"] = {"A[1,0]": "-k1 - 3*k2*rho**2"}
    with pytest.raises(ModelError, match=r"designs\.li2\.embedding\.A\[1,0\].*not affine"):
        loaded = model_from_dict(data)
        embed(loaded, *resolve_design(loaded, "li2"))


def test_unknown_design_is_a_model_error():
    data = duffing_dict()
    del data["designs"]["l2"]
    with pytest.raises(ModelError, match="no design 'l2'"):
        loaded = model_from_dict(data)
        embed(loaded, *resolve_design(loaded, "l2"))


def test_user_primal_factorization_other_than_the_integral_one_is_accepted():
    """x2' = -k1 x1 - d x2 - x1 x2 + u, y = x1: the integral factorization has A[1,0] = -k1 - x2/2
    (unmeasured), but A = [0 1; -k1  -d - rho] with rho = y reproduces f exactly."""
    data = duffing_dict()
    data["states"]["x2"]["derivative"] = "(-k1*x1 - d*x2 - x1*x2 + u)/m"
    data["designs"] = {"l2": {"scheduling": {"rho": {"map": "y", "range": [-1.0, 1.0]}},
                              "embedding": {"A[1,0]": "-k1/m", "A[1,1]": "(-d - rho)/m"}}}
    loaded = model_from_dict(data)
    lpv = embed(loaded, *resolve_design(loaded, "l2"))
    assert lpv.A.terms[1][1, 1] == pytest.approx(-1.0)
