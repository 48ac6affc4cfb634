"""Verification (item 8): the H-infinity norm, the frozen checks, and the realization along a
time-varying rho(t) -- including controllers built to fail each check."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

from generator.lpv.affine import Affine
from generator.synthesis.hinf import closed_loop, hinf_norm, sigma_max
from generator.synthesis.realization import IncrementalController, realize
from generator.synthesis.verify import (
    BK_TOL,
    GATEAUX_TOL,
    TF_TOL,
    gateaux_check,
    lmi_residual,
    verification_grid,
    verify,
)


# ---------------------------------------------------------------------------- H-inf norm
def _tf_system(num, den):
    """Controllable canonical form of a strictly proper or proper SISO num/den."""
    import scipy.signal
    return scipy.signal.tf2ss(num, den)


def test_hinf_of_first_order_lag():
    A, B, C, D = _tf_system([1.0], [1.0, 2.0])
    h, w = hinf_norm(A, B, C, D)
    assert h == pytest.approx(0.5, rel=1e-9) and w == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("zeta", [0.3, 0.1, 1e-4])
def test_hinf_of_resonance(zeta):
    """wn^2 / (s^2 + 2 zeta wn s + wn^2): peak 1 / (2 zeta sqrt(1 - zeta^2)) at
    wn sqrt(1 - 2 zeta^2). zeta = 1e-4 has a peak of width ~1e-3 rad/s that a sweep misses."""
    wn = 3.0
    h, w = hinf_norm(*_tf_system([wn**2], [1.0, 2 * zeta * wn, wn**2]), rtol=1e-9)
    assert h == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta**2)), rel=1e-6)
    # the peak is flat: its frequency is only determined to ~sqrt(rtol)
    assert w == pytest.approx(wn * np.sqrt(1 - 2 * zeta**2), rel=1e-3)


def test_hinf_of_mimo_diagonal_and_static():
    A = np.diag([-1.0, -10.0])
    B, C = np.eye(2), np.diag([1.0, 3.0])
    assert hinf_norm(A, B, C, np.zeros((2, 2)))[0] == pytest.approx(1.0, rel=1e-9)
    D = np.array([[0.0, 2.0], [0.5, 0.0]])
    assert hinf_norm(A, np.zeros((2, 2)), C, D)[0] == pytest.approx(2.0, rel=1e-12)


def test_hinf_of_unstable_system_is_infinite():
    h, _ = hinf_norm(np.array([[0.5]]), np.eye(1), np.eye(1), np.zeros((1, 1)))
    assert h == float("inf")


def _random_stable(rng, n, m, p):
    """Random system with a few lightly damped modes (sharp peaks) and a feedthrough."""
    blocks = []
    for _ in range(n // 2):
        sigma, omega = -rng.uniform(0.01, 1.0) * (10 ** rng.uniform(-1, 2)), 10 ** rng.uniform(-1, 2)
        blocks.append(np.array([[sigma, omega], [-omega, sigma]]))
    Lam = np.zeros((n, n))
    for k, b in enumerate(blocks):
        Lam[2 * k:2 * k + 2, 2 * k:2 * k + 2] = b
    if n % 2:
        Lam[-1, -1] = -rng.uniform(0.1, 5.0)
    T = rng.normal(size=(n, n)) + 3 * np.eye(n)
    A = T @ Lam @ np.linalg.inv(T)
    return A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), 0.3 * rng.normal(size=(p, m))


@pytest.mark.parametrize("seed", range(8))
def test_hinf_against_dense_sweep_and_local_refinement(seed):
    rng = np.random.default_rng(seed)
    n, m, p = int(rng.integers(2, 8)), int(rng.integers(1, 4)), int(rng.integers(1, 4))
    A, B, C, D = _random_stable(rng, n, m, p)
    h, w_peak = hinf_norm(A, B, C, D, rtol=1e-9)
    ws = np.concatenate([[0.0], np.logspace(-3, 4, 3000)])
    sig = np.array([sigma_max(A, B, C, D, w) for w in ws])
    # the Hamiltonian iteration certifies norm < (1 + 2 rtol) h: never below a sweep
    assert h * (1 + 2e-9) >= sig.max()
    # refine the sweep's best local maxima (and the reported peak) in log-frequency
    candidates = list(np.argsort(sig)[-5:])
    refined = sig.max()
    for k in candidates:
        lo, hi = ws[max(k - 1, 0)], ws[min(k + 1, len(ws) - 1)]
        if hi <= 0:
            continue
        lo = max(lo, 1e-6)
        r = minimize_scalar(lambda lw: -sigma_max(A, B, C, D, 10 ** lw),
                            bounds=(np.log10(lo), np.log10(hi)), method="bounded",
                            options={"xatol": 1e-12})
        refined = max(refined, -r.fun)
    assert abs(h - refined) <= 1e-5 * refined
    assert sigma_max(A, B, C, D, w_peak) == pytest.approx(h, rel=1e-12)


# ------------------------------------------------------------------- verification results
@pytest.mark.parametrize("design", ["l2", "li2"])
@pytest.mark.parametrize("preset", ["paper", "default"])
def test_verification_of_the_duffing_designs(designs, design, preset):
    inc, _, report = designs.get(design, preset)
    ver = report.verification
    assert ver.points == 41 == len(ver.rows) and ver.passed
    assert ver.all_stable and ver.slowest_closed_loop_pole < 0
    assert ver.worst_hinf <= inc.gamma * (1 + 1e-3)
    assert ver.bk_max_rel <= BK_TOL
    # a grid design may violate its LMIs between grid points; here it does not (beyond round-off)
    assert ver.lmi_max_eig_rel <= 1e-6
    if design == "li2":
        assert ver.tf_max_rel <= TF_TOL and ver.gateaux_max_rel <= GATEAUX_TOL
    else:
        assert ver.tf_max_rel is None and ver.gateaux_max_rel is None
    data = ver.to_json()
    assert data["passed"] is True and len(data["rows"]) == 41
    assert {"rho", "hinf", "closed_loop_max_re", "fastest_controller_pole"} <= set(data["rows"][0])


def test_verification_grid_sizes(designs):
    from generator.lpv.embedding import resolve_design
    from generator.lpv.genplant import generalized_plant
    loaded = designs.plant("duffing")
    assert len(verification_grid(generalized_plant(loaded, *resolve_design(loaded, "li2")))) == 41
    loaded = designs.plant("cubic_pendulum")
    grid = verification_grid(generalized_plant(loaded, *resolve_design(loaded, "li2")))
    assert grid.shape == (121, 2)


def test_hinf_check_fails_when_gamma_is_claimed_too_low(designs):
    inc, realized, report = designs.get("l2", "default")
    bad = dataclasses.replace(inc, gamma=0.9 * inc.gamma)
    ver = verify(report.generalized_plant, realize(bad))
    assert not ver.passed
    failed = [c.name for c in ver.checks() if c.state == "fail"]
    assert failed == ["frozen Hinf <= gamma (1 + 1e-3)"]
    # the LMIs at the claimed gamma do not hold either
    assert lmi_residual(report.generalized_plant, bad, np.array([0.0]), (0.0,)) > 0


def test_bk_check_fails_when_y_b2_is_not_zero(designs):
    """Y(rho) = Y0 + rho Y1 with Y1 B2 != 0 makes B_k = B^ - Y(rho) B2 D_k vary with rho."""
    inc, _, report = designs.get("l2", "default")
    assert np.abs(inc.Dk).max() > 0
    d = inc.decision
    b2 = inc.B2.terms[0]
    Y1 = 1e-3 * np.abs(d.Y.terms[0]).max() * (b2 @ b2.T) / (b2.T @ b2)
    bad_decision = dataclasses.replace(d, Y=Affine((d.Y.terms[0], d.Y.terms[1] + Y1)))
    bad = dataclasses.replace(inc, decision=bad_decision)
    ver = verify(report.generalized_plant, realize(bad))
    assert ver.bk_max_rel > 1e3 * BK_TOL and not ver.passed


# -------------------------------------------------- the realization along a time-varying rho(t)
def _rho_of_t(inc):
    lo, hi = inc.lower, inc.upper
    return lambda t: lo + (hi - lo) * (0.5 + 0.45 * np.sin(2.3 * t))


def independent_gateaux_error(realized, t_end=1.5):
    """K (RealizedController.state_space, the system that runs) driven by e(t) and dK driven by
    de/dt along one rho(t): d/dt u_K = C (A x + B e) + D de/dt must equal dK's output.
    No finite differences: the derivative of u_K is exact (C, D of K are constant)."""
    inc = realized.incremental
    rho = _rho_of_t(inc)

    def e(t):
        return np.array([0.2 * np.sin(1.3 * t) + 0.05 * np.cos(3.1 * t)])

    def edot(t):
        return np.array([0.26 * np.cos(1.3 * t) - 0.155 * np.sin(3.1 * t)])

    nK, nk = realized.n_states, inc.order
    C0, D0 = realized.state_space(rho(0.0))[2:]

    def rhs(t, z):
        A, B, _, _ = realized.state_space(rho(t))
        Ak, Bk, _, _ = inc.matrices(rho(t))
        return np.concatenate([A @ z[:nK] + B @ e(t), Ak @ z[nK:] + Bk @ edot(t)])

    def jac(t, z):
        J = np.zeros((nK + nk, nK + nk))
        J[:nK, :nK] = realized.state_space(rho(t))[0]
        J[nK:, nK:] = inc.matrices(rho(t))[0]
        return J

    # dK's state starts at x~(0) + Bk e(0) (the paper's realization: dx_k = x~_k + Bk u_k)
    z0 = np.concatenate([np.zeros(nK), inc.matrices(rho(0.0))[1] @ e(0.0)])
    ts = np.linspace(0.2, t_end, 40)
    sol = solve_ivp(rhs, (0.0, t_end), z0, method="Radau", jac=jac, t_eval=ts, rtol=1e-9,
                    atol=1e-12)
    err, scale = 0.0, 0.0
    for t, z in zip(sol.t, sol.y.T):
        A, B, C, D = realized.state_space(rho(t))
        assert np.array_equal(C, C0) and np.array_equal(D, D0)
        du_K = C @ (A @ z[:nK] + B @ e(t)) + D @ edot(t)
        _, _, Ck, Dk = inc.matrices(rho(t))
        du_dK = Ck @ z[nK:] + Dk @ edot(t)
        err, scale = max(err, np.abs(du_K - du_dK).max()), max(scale, np.abs(du_dK).max())
    return err / scale


@pytest.mark.slow
def test_independent_gateaux_check_passes_for_the_synthesized_realization(designs):
    _, realized, _ = designs.get("li2", "default", check=False)
    assert independent_gateaux_error(realized) <= 1e-7


@pytest.fixture
def wrong_realization(designs, monkeypatch):
    """The li2 default controller whose matrices() scales Bk by (1 + rho): the frozen transfer
    functions of K and dK still agree, but the primal realization no longer is dK's."""
    inc, _, _ = designs.get("li2", "default", check=False)
    bad = dataclasses.replace(inc)          # a separate object: the cached one stays correct
    original = IncrementalController.matrices

    def matrices(self, rho):
        Ak, Bk, Ck, Dk = original(self, rho)
        if self is bad:
            Bk = Bk * (1.0 + float(np.sum(rho)))
        return Ak, Bk, Ck, Dk
    monkeypatch.setattr(IncrementalController, "matrices", matrices)
    return realize(bad)


@pytest.mark.slow
def test_gateaux_check_fails_for_a_wrong_realization(designs, wrong_realization):
    err, tol = gateaux_check(wrong_realization)
    assert tol <= GATEAUX_TOL and err > 1e3 * GATEAUX_TOL
    assert independent_gateaux_error(wrong_realization) > 1e-2
    # the frozen comparison cannot see it: only the time-varying check catches this error
    from generator.synthesis.verify import _frequency_check
    grid = np.linspace(0, 2, 11).reshape(-1, 1)
    assert _frequency_check(wrong_realization.incremental, grid) <= TF_TOL


def test_closed_loop_is_the_lower_lft():
    """hinf.closed_loop against an explicit interconnection (D22 = 0)."""
    rng = np.random.default_rng(2)
    n, nk, nw, nz, nu, ny = 3, 2, 2, 2, 1, 1
    P = {"A": rng.normal(size=(n, n)), "B1": rng.normal(size=(n, nw)), "B2": rng.normal(size=(n, nu)),
         "C1": rng.normal(size=(nz, n)), "C2": rng.normal(size=(ny, n)),
         "D11": rng.normal(size=(nz, nw)), "D12": rng.normal(size=(nz, nu)),
         "D21": rng.normal(size=(ny, nw)), "D22": np.zeros((ny, nu))}
    K = (rng.normal(size=(nk, nk)), rng.normal(size=(nk, ny)), rng.normal(size=(nu, nk)),
         rng.normal(size=(nu, ny)))
    Acl, Bcl, Ccl, Dcl = closed_loop(P, *K)
    x, xk, w = rng.normal(size=n), rng.normal(size=nk), rng.normal(size=nw)
    e = P["C2"] @ x + P["D21"] @ w
    u = K[2] @ xk + K[3] @ e
    dx = P["A"] @ x + P["B1"] @ w + P["B2"] @ u
    dxk = K[0] @ xk + K[1] @ e
    z = P["C1"] @ x + P["D11"] @ w + P["D12"] @ u
    state = np.concatenate([x, xk])
    np.testing.assert_allclose(Acl @ state + Bcl @ w, np.concatenate([dx, dxk]), rtol=1e-12)
    np.testing.assert_allclose(Ccl @ state + Dcl @ w, z, rtol=1e-12)


def test_every_line_of_the_verification_is_pass_fail_or_info(designs):
    """A line that no threshold judges (the LMI residual between grid points, the fastest pole,
    D_k constant by construction) reads 'info', never 'pass'."""
    for design in ("l2", "li2"):
        _, _, report = designs.get(design, "default")
        checks = {c.name: c.state for c in report.verification.checks()}
        assert set(checks.values()) <= {"pass", "fail", "info"}
        assert checks["LMI max eigenvalue / |LMI| on fine grid"] == "info"
        assert checks["fastest frozen controller pole"] == "info"
        assert checks["D_k independent of rho"] == "info"
        assert checks["B_k independent of rho"] == "pass"
        # the realization checks apply to the primal realization only
        primal = design == "li2"
        assert (checks["K(jw) = dK(jw), 1e-2..1e4 rad/s"] == "pass") == primal
        assert (checks["d/dt K(e) = dK(de/dt) along rho(t)"] == "pass") == primal
        as_json = report.verification.to_json()["checks"]
        assert [c["state"] for c in as_json] == list(checks.values())
