"""`--sampled` (synthesis/sampled.py): the discrete-time design on the lifted plant, its fitted
deployed controller, the velocity realization and the guarantee record."""

import math

import numpy as np
import pytest

from generator.errors import SampledOptionError
from generator.synthesis.design import check_sampled, design_controller
from generator.synthesis.hinf import closed_loop
from generator.synthesis.lifting import discrete_hinf_norm, lift_generalized_plant
from generator.synthesis.sampled import (
    FIT_RTOL,
    delta_plant,
    lifted_plant_at,
    reconstruct,
    uniform_grid,
    verify_sampled,
)

H = 1e-3


@pytest.fixture(scope="module")
def sampled_li2(designs):
    inc, realized, report = designs.get("li2", sampled=True, step_size=H, check=False)
    return inc, realized, report.generalized_plant


def test_gamma_bounds_the_lifted_loop_at_and_between_grid_points(sampled_li2):
    inc, _, gp = sampled_li2
    # the LMI grid (11 points) and the midpoints between them: the fitted controller
    pts = uniform_grid(inc.lower, inc.upper, 21)
    norms = []
    for rho in pts:
        lifted = lift_generalized_plant(gp.at(rho), H)          # the exact lifted plant
        norms.append(discrete_hinf_norm(*closed_loop(lifted.as_dict(), *inc.shift_matrices(rho))))
    assert max(norms) <= inc.gamma * (1 + 1e-3)
    # not vacuous: the bound is within 20 % of the worst frozen point (constant Lyapunov matrix)
    assert max(norms) >= 0.8 * inc.gamma


def test_fitted_matrices_match_the_reconstruction_off_the_nodes(sampled_li2):
    inc, _, gp = sampled_li2
    rng = np.random.default_rng(3)
    for rho in inc.lower + (inc.upper - inc.lower) * rng.random((7, 1)):
        exact = reconstruct(inc.decision, delta_plant(lifted_plant_at(gp, rho, H), H), rho)
        fitted = dict(zip(("Ak", "Bk", "Ck", "Dk"), inc.matrices(rho)))
        for name, M in exact.items():
            assert np.abs(fitted[name] - M).max() <= 10 * FIT_RTOL * max(np.abs(M).max(), 1e-300)


def test_verification_passes_and_the_record_says_sampled(sampled_li2):
    inc, realized, gp = sampled_li2
    ver = verify_sampled(gp, realized)
    assert ver.passed, [c for c in ver.checks() if c.state == "fail"]
    assert ver.max_norm <= inc.gamma * (1 + 1e-3) and ver.max_brl <= 1e-7
    g = inc.guarantee
    assert g.kind == "velocity_gain" and g.step == H and g.rate_scope == "any"
    assert "sampled-data" in g.time_domain and "1 ms" in g.time_domain
    assert "incremental" not in g.text().lower()
    rec = g.to_json()
    assert rec["step"] == H and "O(h |d rho/dt|)" in rec["assumption"]
    assert type(g).from_json(rec) == g


def test_velocity_identity_along_a_moving_rho(sampled_li2):
    """du_n = dK_rho_n(de_n) exactly, with rho_n crossing P several times."""
    inc, realized, _ = sampled_li2
    rng = np.random.default_rng(1)
    n = inc.order
    state, xk = np.zeros(realized.n_states), np.zeros(n)
    u_prev, e_prev = np.zeros(1), np.zeros(1)
    worst = scale = 0.0
    for i in range(300):
        e = np.array([0.3 * math.sin(0.05 * i) + 0.01 * rng.standard_normal()])
        rho = inc.lower + (inc.upper - inc.lower) * (0.5 + 0.5 * math.sin(0.2 * i))
        u, state = realized.step(state, e, rho)
        A, B, C, D = inc.shift_matrices(rho)
        du = C @ xk + D @ (e - e_prev)
        xk = A @ xk + B @ (e - e_prev)
        worst, scale = max(worst, abs((u - u_prev - du).item())), max(scale, abs(du.item()))
        u_prev, e_prev = u, e
    assert worst <= 1e-12 * scale
    # from rest u_0 = D_k e_0 (as the continuous realization)
    e0 = np.array([0.2])
    u0, _ = realized.step(np.zeros(realized.n_states), e0, inc.lower)
    assert u0 == pytest.approx(inc.matrices(inc.lower)[3] @ e0, rel=1e-15)


@pytest.mark.parametrize("design, step, field", [
    ("li2x", 1e-3, "sampled"), ("li2", 0.0, "step_size"), ("li2", -1e-3, "step_size"),
    ("li2", math.nan, "step_size"), ("li2", math.inf, "step_size"), ("li2", None, "step_size")])
def test_bad_input_names_the_option(designs, design, step, field):
    from generator.designs import DESIGNS
    with pytest.raises(SampledOptionError) as err:
        check_sampled(DESIGNS[design], step, {})
    assert err.value.field == field
    if design == "li2x":
        assert "column of y" in str(err.value)


def test_li2x_refused_before_any_synthesis(duffing):
    with pytest.raises(SampledOptionError, match="li2x cannot be synthesized"):
        design_controller(duffing, "li2x", sampled=True, step_size=H)


def test_options_that_do_not_apply_are_refused(duffing):
    with pytest.raises(SampledOptionError, match="constant Lyapunov"):
        design_controller(duffing, "li2", sampled=True, step_size=H, lyapunov="affine_y")
    with pytest.raises(SampledOptionError, match="grid"):
        design_controller(duffing, "li2", sampled=True, step_size=H, points="vertices")
