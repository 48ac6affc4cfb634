"""LMI synthesis: gamma against the frozen LTI optima and the issue's reference figures, the
options and their guarantees, infeasible and inaccurate solver outcomes, the other examples."""

import dataclasses
import tomllib
import warnings

import cvxpy as cp
import numpy as np
import pytest
from testkit import EXAMPLES

from generator.errors import InfeasibleError, SynthesisError
from generator.lpv.affine import Affine
from generator.lpv.embedding import resolve_design
from generator.lpv.genplant import MATRIX_NAMES, generalized_plant
from generator.model import model_from_dict
from generator.synthesis.hinf import closed_loop, hinf_norm
from generator.synthesis.lmi import build_controller, synthesize
from generator.synthesis.options import PRESETS, SynthesisOptions, default_grid_points, preset_options

# the reference figures (cvxpy 1.9 + clarabel on the unscaled full LMIs, same generalized
# plant): each was where clarabel's tolerances stopped it, 1-5 % above the optimum (issue 10: the
# scaled, eliminated LMIs reach lower values, every controller verified); they are upper bounds
PAPER_GAMMA = {"l2": 0.906, "li2": 0.982}              # the paper: 0.91, 0.98
FROZEN_FIGURES = {"l2": {0.0: 0.848, 2.0: 0.766}, "li2": {0.0: 0.848, 2.0: 0.755}}
RATE_BOUNDED_GAMMA = {"l2": 1.05, "li2": 1.35}        # X affine, nu = 1, grid
CONSTANT_VERTICES_GAMMA = {"l2": 1.06, "li2": 1.41}   # both blocks constant, vertices
#: how far below an old figure the accurate optimum may lie (measured: 2.5 % to 5.5 %)
BELOW_FIGURE = 0.92
RATE_BOUNDED = dict(lyapunov="affine_x", rate_bound=1.0)
CONSTANT_VERTICES = dict(lyapunov="constant", points="vertices")
SOLVER_RTOL = 1e-5       # relative accuracy of gamma from clarabel (for inequalities between optima)


def frozen_plant(gp, rho):
    """The generalized plant frozen at rho: every matrix constant, the scheduling range kept (its
    points then all carry the same LMIs)."""
    frozen = {n: Affine.constant(getattr(gp, n)(rho), gp.n_rho) for n in MATRIX_NAMES}
    return dataclasses.replace(gp, **frozen)


@pytest.fixture(scope="module")
def lti_optimum(duffing):
    """design -> rho -> (LMI gamma, achieved H-inf norm, LTI controller, frozen plant) of the frozen
    H-inf problem (constant Lyapunov, coupling 1: the standard LTI output-feedback LMIs, whose
    optimum is the LTI H-inf optimum gamma*). clarabel ends these with 'optimal_inaccurate': its
    gamma is a certified bound of the controller it returns, but up to ~1 % above gamma*; the
    achieved norm (Hamiltonian) is the sharper estimate from above of gamma*."""
    opts = SynthesisOptions(lyapunov="constant", points="vertices", coupling=1.0)
    out = {}
    for design in ("l2", "li2"):
        gp = generalized_plant(duffing, *resolve_design(duffing, design))
        for rho in (0.0, 2.0):
            gpf = frozen_plant(gp, [rho])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                res = synthesize(gpf, opts)
            inc = build_controller(gpf, res, preset="lti", input_names=["y"],
                                   output_names=["u"])
            P = gp.at([rho])
            achieved, _ = hinf_norm(*closed_loop(P, *inc.matrices([rho])))
            out.setdefault(design, {})[rho] = (res.gamma, achieved, P)
    return out


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_frozen_lmi_optima_are_achieved_by_their_lti_controllers(lti_optimum, design):
    for rho, figure in FROZEN_FIGURES[design].items():
        gamma, achieved, _ = lti_optimum[design][rho]
        # the LTI controller achieves its LMI bound (Hamiltonian H-inf norm), and the bound is
        # tight: the LMI optimum is the LTI H-inf optimum (exact for constant Lyapunov matrices)
        assert achieved <= gamma * (1 + 1e-3)
        assert gamma <= achieved * (1 + 2e-3), (design, rho, achieved, gamma)
        # the figure was an upper bound of gamma*: a controller achieves less
        assert BELOW_FIGURE * figure <= achieved <= figure, (design, rho, achieved, figure)


@pytest.mark.parametrize("design", ["l2", "li2"])
@pytest.mark.parametrize("preset", ["paper", "default"])
def test_lpv_gamma_is_above_the_frozen_lower_bounds(designs, lti_optimum, design, preset):
    """gamma >= the frozen LTI optimum at rho = 0 and 2, and the LPV controller frozen at rho (an
    LTI controller) cannot beat the LTI optimum there, while its frozen H-inf norm stays <= gamma."""
    inc, _, report = designs.get(design, preset)
    for rho, (gamma_lti, achieved, P) in lti_optimum[design].items():
        assert inc.gamma >= gamma_lti * (1 - SOLVER_RTOL)
        h, _ = hinf_norm(*closed_loop(P, *inc.matrices([rho])))
        # the LTI optimum (= its controller's achieved norm, previous test) bounds the frozen
        # LPV controller's norm from below
        assert achieved * (1 - 2e-3) <= h <= inc.gamma * (1 + 1e-3)
    assert report.verification.worst_hinf <= inc.gamma * (1 + 1e-3)
    assert report.verification.all_stable


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_paper_preset_is_at_least_as_good_as_the_paper(designs, design):
    """The paper's 0.91 / 0.98 are upper bounds: the accurate optimum of the same LMIs is lower
    (measured 0.881 / 0.940)."""
    inc, _, report = designs.get(design, "paper")
    assert BELOW_FIGURE * PAPER_GAMMA[design] <= inc.gamma <= PAPER_GAMMA[design]
    assert report.verification.passed, report.verification.checks()
    assert report.synthesis.points.shape == (11, 1)       # the 11-point grid
    assert inc.guarantee.rate_scope == "frozen" and "frozen rho only" in inc.guarantee.text()
    assert "slowly" not in inc.guarantee.text()


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_default_preset_is_close_to_the_paper_and_well_conditioned(designs, design):
    paper, _, _ = designs.get(design, "paper")
    inc, _, report = designs.get(design, "default")
    assert paper.gamma * (1 - SOLVER_RTOL) <= inc.gamma <= 1.05 * paper.gamma
    ver = report.verification
    assert ver.passed, ver.checks()
    assert -1e4 < ver.fastest_pole < 0
    # independently: the frozen controller's poles on the verification grid
    fastest = min(np.linalg.eigvals(inc.matrices([r])[0]).real.min() for r in np.linspace(0, 2, 41))
    assert fastest == pytest.approx(ver.fastest_pole, rel=1e-9)
    # the coupling margin is what conditions it: the paper preset's fastest pole is far faster
    assert designs.get(design, "paper")[2].verification.fastest_pole < -1e5


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_rate_bounded_design_synthesizes_and_verifies(designs, design):
    inc, _, report = designs.get(design, "paper", **RATE_BOUNDED)
    assert BELOW_FIGURE * RATE_BOUNDED_GAMMA[design] <= inc.gamma <= RATE_BOUNDED_GAMMA[design]
    ver = report.verification
    assert ver.passed, ver.checks()
    assert inc.guarantee.rate_scope == "bounded" and "|d rho_i/dt| <= 1" in inc.guarantee.text()
    # the rate terms enter the LMIs checked on the fine grid (both rate vertices)
    assert ver.lmi_max_eig_rel <= 1e-6
    # a constant X is the special case X1 = 0: the rate-bounded gamma cannot be worse than the
    # quadratic (constant Lyapunov on all of P) one
    quadratic = designs.get(design, "paper", check=False, **CONSTANT_VERTICES)[0].gamma
    assert inc.gamma <= quadratic * (1 + SOLVER_RTOL)


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_constant_lyapunov_on_vertices(designs, design):
    inc, _, _ = designs.get(design, "paper", check=False, **CONSTANT_VERTICES)
    assert (BELOW_FIGURE * CONSTANT_VERTICES_GAMMA[design] <= inc.gamma
            <= CONSTANT_VERTICES_GAMMA[design])
    assert inc.guarantee.rate_scope == "any"
    assert "quadratic stability" in inc.guarantee.text() and "vertices" in inc.guarantee.text()
    frozen = designs.get(design, "paper")[0].gamma
    assert inc.gamma >= frozen * (1 - SOLVER_RTOL)
    # verification with the default preset's coupling margin (the paper's coupling gives a
    # controller pole near -5e6 rad/s, which makes the Gateaux check's ODE very stiff)
    inc_d, _, report = designs.get(design, "default", **CONSTANT_VERTICES)
    assert report.verification.passed, report.verification.checks()
    assert inc_d.gamma >= inc.gamma * (1 - SOLVER_RTOL)


def test_bk_dk_are_constant_by_construction(designs):
    """B_k = B^ - Y(rho) B2 D^ is constant because Y_i B2 = 0 (paper's footnote)."""
    inc, _, _ = designs.get("li2", "paper")
    B2 = inc.B2.terms[0]
    for Yi in inc.decision.Y.terms[1:]:
        assert np.abs(Yi @ B2).max() <= 1e-12 * np.abs(Yi).max() * np.abs(B2).max()
    Bk0 = inc.matrices([0.0])[1]
    for rho in np.linspace(0, 2, 9):
        Ak, Bk, Ck, Dk = inc.matrices([rho])
        assert np.array_equal(Bk, Bk0) and np.array_equal(Dk, inc.Dk)


def test_default_grid_sizes():
    assert [default_grid_points(n) for n in (1, 2, 3)] == [11, 5, 3]
    assert PRESETS["paper"].coupling == 1.0 and PRESETS["default"].coupling > 1.0


@pytest.mark.parametrize("model", ["pendulum", "cubic_pendulum"])
@pytest.mark.parametrize("design", ["l2", "li2"])
def test_other_examples_synthesize_and_verify(designs, model, design):
    inc, _, report = designs.get(design, "default", model=model)
    n_rho = len(designs.plant(model).designs[design].scheduling)
    assert report.synthesis.points.shape == ({1: 11, 2: 25}[n_rho], n_rho)   # 5 per axis for 2
    ver = report.verification
    assert ver.points == {1: 41, 2: 121}[n_rho]
    assert ver.passed, ver.checks()
    assert -1e4 < ver.fastest_pole < 0
    assert 0 < inc.gamma < 2.0


# -------------------------------------------------------------------------- options, errors
@pytest.mark.parametrize("options, message", [
    (dict(lyapunov="affine_y", rate_bound=1.0), "affine_y' supports nu = 0 only"),
    (dict(coupling=0.5), "coupling beta must be >= 1"),
    (dict(rate_bound=-1.0), "rate bound nu must be >= 0"),
    (dict(lyapunov="affine"), "unknown lyapunov"),
    (dict(points="corners"), "unknown points"),
    (dict(grid_points=1), "grid_points must be >= 2"),
])
def test_invalid_options_are_rejected_before_solving(duffing, options, message):
    gp = generalized_plant(duffing, *resolve_design(duffing, "l2"))
    with pytest.raises(SynthesisError, match=message.replace("(", r"\(").replace("|", r"\|")):
        synthesize(gp, preset_options("default", **options))


def test_unknown_preset():
    with pytest.raises(SynthesisError, match="unknown preset 'fast'"):
        preset_options("fast")


def test_overrides_of_none_keep_the_preset():
    assert preset_options("paper", lyapunov=None, rate_bound=None) == PRESETS["paper"]


def test_uncontrollable_unstable_mode_is_infeasible():
    """An unstable state that neither u nor y sees: no controller stabilizes it; found before
    solving, and the message names the state."""
    data = tomllib.loads((EXAMPLES / "duffing.toml").read_text())
    data["states"]["x3"] = {"derivative": "x3"}
    loaded = model_from_dict(data)
    gp = generalized_plant(loaded, *resolve_design(loaded, "l2"))
    with pytest.raises(InfeasibleError, match=r"not stabilizable .* mode at s = 1 \(mostly state "
                                              r"'x3'\)") as info:
        synthesize(gp, preset_options("default"))
    assert "\n" not in str(info.value)


def test_inaccurate_status_warns_and_returns_the_solution(duffing, monkeypatch):
    original = cp.Problem.solve

    def inaccurate_solve(self, *args, **kwargs):
        value = original(self, *args, **kwargs)
        self._status = cp.OPTIMAL_INACCURATE
        return value
    monkeypatch.setattr(cp.Problem, "solve", inaccurate_solve)
    gp = generalized_plant(duffing, *resolve_design(duffing, "l2"))
    opts = preset_options("default", grid_points=3)
    with pytest.warns(RuntimeWarning, match="optimal_inaccurate.*verification decides"):
        res = synthesize(gp, opts)
    assert res.status == "optimal_inaccurate" and np.isfinite(res.gamma) and res.gamma > 0
