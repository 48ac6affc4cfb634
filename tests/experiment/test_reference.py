"""The reference simulations (generator/reference.py) against exact solutions, and the compiled
kernel (generator/reference_kernel.py) against the Python engine and scipy.

With a linear plant (the Duffing with k2 = 0) and an LTI controller (a PI controller written as
decision data with X = I, Y = 0, so that Ak = A^ and Ck = C^), the closed loop is linear with
piecewise-constant inputs: the continuous loop and the sampled-data loop both have exact
solutions by matrix exponentials. Both engines must reproduce them; on nonlinear loops (the
Duffing, the pendulum's sinc and cos, a 2x2 plant) the engines must agree to round-off.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sympy as sp
from testkit import EXAMPLES

from generator.designs import DESIGNS
from generator.errors import SimulationError
from generator.experiment.reference import (
    _LoopFunctions,
    compare,
    continuous_reference,
    sampled_data_reference,
    zoh,
)
from generator.experiment.reference_kernel import compiled_loop
from generator.lpv.affine import Affine
from generator.model import builtin_model, load_model
from generator.sim.results import CoSimResult
from generator.synthesis.guarantee import guarantee_of
from generator.synthesis.realization import Decision, IncrementalController, realize

ENGINES = ["compiled", "python"]

KP, KI = 10.0, 1.0          # PI gains: s^3 + 0.2 s^2 + 10.5 s + 1 is Hurwitz
R_STEP = (0.0, 0.3, 0.5)    # reference step 0 -> 0.3 at 0.5 s
D_IN = 2.0


def linear_plant():
    p = builtin_model()
    return dataclasses.replace(p, parameters={**p.parameters, "k2": 0.0})


def lti_controller(Ak, Bk, Ck, Dk, *, lower=0.0, upper=2.0):
    """dK with constant matrices as decision data: X = I, Y = 0, C2 = 0 give Ak = A^, Ck = C^."""
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(M, float)) for M in (Ak, Bk, Ck, Dk))
    n = Ak.shape[0]
    c = lambda M: Affine.constant(M, 1)
    y = sp.Symbol("y", real=True)
    dec = Decision(X=c(np.eye(n)), Y=c(np.zeros((n, n))), Ahat=c(Ak), Bhat=Bk, Chat=c(Ck),
                   Dhat=Dk)
    inc = IncrementalController(
        design=DESIGNS["l2"], preset="test", gamma=1.0, guarantee=guarantee_of(DESIGNS["l2"], {}), options={},
        scheduling_names=("rho",), scheduling_maps=(y ** 2,), lower=np.array([lower]),
        upper=np.array([upper]), input_names=("y",), output_names=("u",), decision=dec,
        A=c(np.zeros((n, n))), B2=c(np.zeros((n, 1))), C2=c(np.zeros((1, n))), Bk=Bk, Dk=Dk)
    return realize(inc)


def pi_controller():
    return lti_controller([[0.0]], [[1.0]], [[KI]], [[KP]])


def plant_matrices():
    # m = 1, k1 = 0.5, d = 0.2: x1' = x2, x2' = -0.5 x1 - 0.2 x2 + u
    return np.array([[0.0, 1.0], [-0.5, -0.2]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])


def closed_loop_matrices():
    """z = [x1, x2, xc], inputs [r, d]."""
    Ap, Bp, Cp = plant_matrices()
    Ak, Bk, Ck, Dk = np.zeros((1, 1)), np.ones((1, 1)), np.array([[KI]]), np.array([[KP]])
    A = np.block([[Ap - Bp @ Dk @ Cp, Bp @ Ck], [-Bk @ Cp, Ak]])
    B = np.block([[Bp @ Dk, Bp], [Bk, np.zeros((1, 1))]])
    return A, B


def exact_continuous(t_eval):
    A, B = closed_loop_matrices()
    out = np.zeros((len(t_eval), 3))
    v0, v1, ts = R_STEP
    for i, t in enumerate(t_eval):
        z = np.zeros(3)
        for (a, b, r) in ((0.0, min(t, ts), v0), (ts, t, v1)):
            if b <= a:
                continue
            Phi, Gam = zoh(A, B, b - a)
            z = Phi @ z + Gam @ np.array([r, D_IN])
        out[i] = z
    return out


def test_zoh_is_exact_for_a_scalar_system():
    a, b, h = -3.0, 2.0, 0.1
    Phi, Gam = zoh(np.array([[a]]), np.array([[b]]), h)
    assert Phi[0, 0] == pytest.approx(np.exp(a * h), rel=1e-15)
    assert Gam[0, 0] == pytest.approx((np.exp(a * h) - 1) / a * b, rel=1e-14)


@pytest.mark.parametrize("engine", ENGINES)
def test_continuous_reference_is_exact_on_a_linear_loop(engine):
    t = np.linspace(0, 3, 301)
    ref = continuous_reference(linear_plant(), pi_controller(), reference="step:0:0.3:0.5",
                               disturbance=D_IN, stop_time=3.0, t_eval=t, engine=engine)
    assert ref.stats["engine"] == engine
    z = exact_continuous(t)
    np.testing.assert_allclose(ref.x, z[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.xc[:, 0], z[:, 2], rtol=0, atol=1e-9)
    # u = Ck xc + Dk (r - y): right-continuous at the step (t = 0.5 is grid point 50)
    r = np.where(t >= 0.5, 0.3, 0.0)
    np.testing.assert_allclose(ref.u[:, 0], KI * z[:, 2] + KP * (r - z[:, 0]), atol=1e-8)
    assert ref.stats["segments"] == 2
    assert ref.r[50, 0] == 0.3 and ref.r[49, 0] == 0.0


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("method", ["Radau", "BDF"])
def test_continuous_reference_other_stiff_methods(method, engine):
    t = np.linspace(0, 2, 201)
    ref = continuous_reference(linear_plant(), pi_controller(), reference="step:0:0.3:0.5",
                               disturbance=D_IN, stop_time=2.0, t_eval=t, method=method,
                               engine=engine)
    np.testing.assert_allclose(ref.x, exact_continuous(t)[:, :2], rtol=0, atol=1e-8)


def exact_sampled(h, n, timing):
    Ap, Bp, Cp = plant_matrices()
    Phip, Gamp = zoh(Ap, Bp, h)
    x, xc = np.zeros(2), 0.0
    e_prev = 0.0
    ys, us = [], []
    for k in range(n + 1):
        t = k * h
        r = 0.3 if t >= 0.5 - 1e-12 else 0.0
        y = x[0]
        e = r - y
        u = KI * xc + KP * (e if timing == "gauss-seidel" else e_prev)
        ys.append(y)
        us.append(u)
        x = Phip @ x + Gamp[:, 0] * (u + D_IN)
        xc = xc + h * e          # the integrator: exact ZOH is the rectangle rule
        e_prev = e
    return np.array(ys), np.array(us)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
def test_sampled_data_reference_is_exact_on_a_linear_loop(timing, engine):
    h, stop = 1e-2, 2.0
    ref = sampled_data_reference(linear_plant(), pi_controller(), reference="step:0:0.3:0.5",
                                 disturbance=D_IN, stop_time=stop, step_size=h, timing=timing,
                                 engine=engine)
    assert ref.stats["engine"] == engine
    y, u = exact_sampled(h, 200, timing)
    assert ref.time.shape == (201,)
    np.testing.assert_allclose(ref.y[:, 0], y, rtol=0, atol=1e-11)
    np.testing.assert_allclose(ref.u[:, 0], u, rtol=0, atol=1e-9)


@pytest.mark.parametrize("engine", ENGINES)
def test_scheduling_is_clipped_to_P(engine):
    # Ak(rho) = -1 - rho: the clipped range [0, 0.01] against an unclipped one must differ
    # exactly when y^2 leaves [0, 0.01]
    y = sp.Symbol("y", real=True)
    base = pi_controller().incremental
    dec = dataclasses.replace(base.decision, Ahat=Affine((np.array([[-1.0]]), np.array([[-1.0]]))))
    narrow = realize(dataclasses.replace(base, decision=dec, upper=np.array([0.01])))
    wide = realize(dataclasses.replace(base, decision=dec, upper=np.array([1e9])))
    assert narrow.incremental.scheduling_maps == (y ** 2,)
    kw = dict(reference="step:0:0.3:0.5", disturbance=0.0, stop_time=1.5, step_size=1e-2,
              engine=engine)
    a = sampled_data_reference(linear_plant(), narrow, **kw)
    b = sampled_data_reference(linear_plant(), wide, **kw)
    first_out = int(np.argmax(a.rho_raw[:, 0] > 0.01))
    assert first_out > 0 and np.all(a.rho[:, 0] <= 0.01)
    np.testing.assert_array_equal(a.y[:first_out + 1], b.y[:first_out + 1])
    assert np.max(np.abs(a.y - b.y)) > 1e-6


def test_compare_reports_the_largest_deviation():
    t = np.linspace(0, 1, 11)
    ref = sampled_data_reference(linear_plant(), pi_controller(), reference="step:0:0.3:0.5",
                                 disturbance=0.0, stop_time=1.0, step_size=0.1)
    y = ref.y[:, 0].copy()
    y[7] += 3e-6
    res = CoSimResult(time=t, values={"plant.y": y, "controller.u": ref.u[:, 0] - 1e-4},
                      complete=True, error=None, mode="gauss-seidel", step_size=0.1,
                      start_time=0.0, stop_time=1.0, fmi_versions={}, final={}, steps_done=10,
                      wall_time=0.0, loop_time=0.0)
    dev = compare(res, ref)
    assert dev.max_abs_dy == pytest.approx(3e-6, rel=1e-9) and dev.t_max_dy == pytest.approx(0.7)
    assert dev.max_abs_du == pytest.approx(1e-4, rel=1e-9)
    assert dev.to_dict()["reference"] == "sampled-data"


def test_mismatched_controller_and_plant():
    c = pi_controller()
    inc = dataclasses.replace(c.incremental, input_names=("z",))
    with pytest.raises(SimulationError, match=r"controller inputs \('z',\) do not match"):
        sampled_data_reference(linear_plant(), realize(inc), reference=0.1, stop_time=0.1,
                               step_size=0.01)


@pytest.mark.slow
def test_lsoda_agrees_with_radau_on_the_li2_loop(artifacts):
    plant, controllers, _ = artifacts
    t = np.linspace(0, 2.5, 251)
    kw = dict(reference="step:0:0.3:1", disturbance=6.0, stop_time=2.5, t_eval=t)
    a = continuous_reference(plant, controllers["li2"], **kw)
    b = continuous_reference(plant, controllers["li2"], method="Radau", **kw)
    assert np.max(np.abs(a.y - b.y)) <= 1e-8
    assert np.max(np.abs(a.u - b.u)) <= 1e-6 * np.max(np.abs(b.u))


def test_unknown_engine():
    with pytest.raises(SimulationError, match="unknown reference engine 'fortran'"):
        sampled_data_reference(linear_plant(), pi_controller(), reference=0.1, stop_time=0.1,
                               step_size=0.01, engine="fortran")


# ------------------------------------------------------------------------------------------
# the compiled kernel, piece by piece
# ------------------------------------------------------------------------------------------

def pendulum():
    return load_model(EXAMPLES / "pendulum.toml")


@pytest.mark.parametrize("which", ["duffing", "pendulum l2 (sinc)", "pendulum li2 (cos)"])
def test_kernel_plant_functions_equal_sympy(which):
    plant = builtin_model() if which == "duffing" else pendulum()
    y = sp.Symbol("y", real=True)
    maps = {"duffing": y ** 2, "pendulum l2 (sinc)": sp.sinc(y), "pendulum li2 (cos)": sp.cos(y)}
    base = pi_controller().incremental
    ctrl = realize(dataclasses.replace(base, scheduling_maps=(maps[which],)))
    loop, fn = compiled_loop(plant, ctrl), _LoopFunctions(plant, ctrl)
    rng = np.random.default_rng(3)
    pts = [np.zeros(3)] + [rng.uniform(-2, 2, size=3) for _ in range(20)]
    for p in pts:
        x, u = p[:2], p[2:]
        f, fx, fu, h, hx, rho = loop.plant_functions(x, u)
        np.testing.assert_allclose(f, fn.f(x, u), rtol=1e-14, atol=1e-14)
        fx_ref, fu_ref = fn.jac(x, u)
        if which == "pendulum l2 (sinc)" or not np.all(x == 0):
            np.testing.assert_allclose(fx, fx_ref, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(fu, fu_ref, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(h, fn.h(x), rtol=1e-15)
        np.testing.assert_allclose(hx, fn.hx(x), rtol=1e-15)
        np.testing.assert_allclose(rho, fn.psi(fn.h(x)), rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_kernel_controller_equals_the_realization(design, artifacts):
    plant, controllers, _ = artifacts
    ctrl = controllers[design]
    loop = compiled_loop(plant, ctrl)
    inc = ctrl.incremental
    for rho in np.linspace(inc.lower[0] - 0.5, inc.upper[0] + 0.5, 13):    # inside and outside P
        got = loop.state_space([rho])
        want = ctrl.state_space(np.array([rho]))
        for g, w in zip(got, want):
            assert g.shape == w.shape
            # the two solves with (I - Y X), cond up to 6e7 for the scaled synthesis (measured on
            # P widened by 0.5): round-off 1.1e-11 relative at worst (measured), bound 1e-10
            assert np.max(np.abs(g - w)) <= 1e-10 * max(np.max(np.abs(w)), 1e-300), (rho, g, w)


def _random_stable(rng, n, scale):
    T = rng.normal(size=(n, n)) + 2 * np.eye(n)
    lam = -np.abs(rng.normal(size=n)) * scale
    return T @ np.diag(lam) @ np.linalg.inv(T)


@pytest.mark.parametrize("case", ["slow", "moderate", "stiff (|A h| = 100)", "integrator"])
def test_kernel_zoh_equals_expm(case):
    import scipy.linalg
    rng = np.random.default_rng(7)
    # a kernel context of the size to test: an LTI dK of order 4 (l2: 4 states, 1 input)
    n = 4
    big = lti_controller(np.diag([-1.0, -2.0, -3.0, -4.0]), np.ones((n, 1)), np.ones((1, n)),
                         [[1.0]])
    loop = compiled_loop(linear_plant(), big)
    A = {"slow": _random_stable(rng, n, 0.01), "moderate": _random_stable(rng, n, 10.0),
         "stiff (|A h| = 100)": _random_stable(rng, n, 1e5),
         "integrator": np.diag([0.0, -1.0, -2.0, -3.0])}[case]
    B = rng.normal(size=(n, 1))
    for h in (1e-3, 0.1):
        Phi, Gamma = loop.zoh(A, B, h)
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n:] = A * h, B * h
        E = scipy.linalg.expm(M)
        scale = max(1.0, np.linalg.norm(M, 1))
        np.testing.assert_allclose(Phi, E[:n, :n], rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(Gamma, E[:n, n:], rtol=0,
                                   atol=1e-13 * scale * np.max(np.abs(E[:n, n:])))


@pytest.mark.parametrize("rtol", [1e-6, 1e-9, 1e-12])
def test_kernel_plant_integrator_meets_its_tolerance(rtol):
    """The plant with its input held over H: linear (exact by expm) and the Duffing against
    DOP853 at 1e-14; the error stays within the tolerance and the work grows as it shrinks."""
    import scipy.integrate
    lin = compiled_loop(linear_plant(), pi_controller())
    Ap, Bp, _ = plant_matrices()
    x0, u = np.array([0.3, -1.0]), np.array([2.5])
    for H in (1e-3, 0.1, 2.0):
        x1, stats = lin.plant_advance(x0, u, H, rtol=rtol, atol=rtol * 1e-2)
        Phi, Gam = zoh(Ap, Bp, H)
        exact = Phi @ x0 + Gam @ u
        assert np.max(np.abs(x1 - exact) / (1 + np.abs(exact))) <= 10 * rtol, (H, x1, exact)
    duff = compiled_loop(builtin_model(), pi_controller())
    fn = _LoopFunctions(builtin_model(), pi_controller())
    x0, u, H = np.array([1.5, 0.0]), np.array([40.0]), 1.0     # fast, strongly nonlinear
    x1, stats = duff.plant_advance(x0, u, H, rtol=rtol, atol=rtol * 1e-2)
    sol = scipy.integrate.solve_ivp(lambda t, x: fn.f(x, u), (0, H), x0, method="DOP853",
                                    rtol=1e-13, atol=1e-15)
    assert np.max(np.abs(x1 - sol.y[:, -1]) / (1 + np.abs(sol.y[:, -1]))) <= 10 * rtol
    assert stats["substeps"] > 1                # the step control is exercised


def test_kernel_plant_integrator_works_harder_for_a_tighter_tolerance():
    duff = compiled_loop(builtin_model(), pi_controller())
    work = [duff.plant_advance(np.array([1.5, 0.0]), np.array([40.0]), 1.0, rtol=rtol,
                               atol=rtol * 1e-2)[1]["nfev"] for rtol in (1e-6, 1e-9, 1e-12)]
    assert work[0] < work[1] < work[2], work


# ------------------------------------------------------------------------------------------
# the engines agree on nonlinear loops
# ------------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("design, dist, timing", [("l2", 0.0, "gauss-seidel"),
                                                  ("li2", 6.0, "gauss-seidel"),
                                                  ("li2", 6.0, "jacobi")])
def test_engines_agree_on_the_duffing_loops(design, dist, timing, artifacts):
    plant, controllers, _ = artifacts
    kw = dict(reference="step:0:0.3:1", disturbance=dist, stop_time=3.0)
    a = sampled_data_reference(plant, controllers[design], step_size=1e-3, timing=timing,
                               engine="compiled", **kw)
    b = sampled_data_reference(plant, controllers[design], step_size=1e-3, timing=timing,
                               engine="python", **kw)
    assert a.stats["plant_method"] == "Gragg-Bulirsch-Stoer" and b.stats["plant_method"] == "DOP853"
    assert np.max(np.abs(a.y - b.y)) <= 1e-12
    assert np.max(np.abs(a.u - b.u)) <= 1e-10 * np.max(np.abs(b.u))
    np.testing.assert_allclose(a.rho_raw, b.rho_raw, rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(a.xc, b.xc, rtol=0, atol=1e-10 * np.max(np.abs(b.xc)))
    if timing == "gauss-seidel":
        c = continuous_reference(plant, controllers[design], engine="compiled", **kw)
        d = continuous_reference(plant, controllers[design], engine="python", **kw)
        assert c.stats["engine"] == "compiled" and d.stats["engine"] == "python"
        assert np.max(np.abs(c.y - d.y)) <= 1e-9       # the solver's tolerances, not the engine
        assert np.max(np.abs(c.u - d.u)) <= 1e-7 * np.max(np.abs(d.u))


@pytest.mark.slow
def test_engines_agree_on_the_pendulum(designs):
    plant = designs.plant("pendulum")
    for design in ("l2", "li2"):
        _, ctrl, _ = designs.get(design, model="pendulum", check=False)
        kw = dict(reference="step:0:0.5:0.5", disturbance=0.5, stop_time=2.0)
        a = sampled_data_reference(plant, ctrl, step_size=1e-3, engine="compiled", **kw)
        b = sampled_data_reference(plant, ctrl, step_size=1e-3, engine="python", **kw)
        assert np.max(np.abs(a.y - b.y)) <= 1e-12, design
        c = continuous_reference(plant, ctrl, engine="compiled", t_eval=a.time, **kw)
        d = continuous_reference(plant, ctrl, engine="python", t_eval=a.time, **kw)
        assert np.max(np.abs(c.y - d.y)) <= 1e-9, design
        assert abs(a.y[-1, 0] - 0.5) < 0.1              # the loop moved


TWO_BY_TWO = """
[model]
name = "coupled"
[parameters]
k = 0.8
[states.x1]
derivative = "x2"
[states.x2]
derivative = "-x1 - 0.5*x1**3 - 0.3*x2 + k*(x3 - x1) + u1"
[states.x3]
derivative = "x4"
[states.x4]
derivative = "-2*x3 - 0.2*x4 + k*(x1 - x3) + sin(x3)*0.1 + u2"
[inputs.u1]
[inputs.u2]
{disturbances}
[outputs.y1]
expression = "x1"
[outputs.y2]
expression = "x3 + 0.1*x1"
[generalized_plant]
wiring = "tracking"
W1 = {{ num = [0.5, 2.5], den = [1.0, 2.5e-4] }}
W2 = {{ num = [10.0, 800.0], den = [1.0, 8.0e4] }}
[designs.li2.scheduling.rho1]
map = "y1**2"
range = [0.0, 2.0]
[designs.li2.scheduling.rho2]
map = "y2**2"
range = [0.0, 0.02]
"""


def two_by_two_controller():
    """K of an LTI-plus-scheduled dK (X = I, Y = 0): two PI loops, A^ depending on rho."""
    n = 2
    y1, y2 = sp.Symbol("y1", real=True), sp.Symbol("y2", real=True)
    Ahat = Affine((np.array([[-0.5, 0.1], [0.0, -0.3]]), np.array([[-0.4, 0.0], [0.0, 0.0]]),
                   np.array([[0.0, 0.0], [0.2, -2.0]])))
    c = lambda M: Affine.constant(M, 2)
    dec = Decision(X=c(np.eye(n)), Y=c(np.zeros((n, n))), Ahat=Ahat, Bhat=np.eye(2),
                   Chat=c(np.array([[1.0, 0.0], [0.2, 0.8]])), Dhat=np.array([[8.0, 0.0], [0.0, 6.0]]))
    inc = IncrementalController(
        design=DESIGNS["li2"], preset="test", gamma=1.0, guarantee=guarantee_of(DESIGNS["li2"], {}), options={},
        scheduling_names=("rho1", "rho2"), scheduling_maps=(y1 ** 2, y2 ** 2),
        lower=np.array([0.0, 0.0]), upper=np.array([2.0, 0.02]), input_names=("y1", "y2"),
        output_names=("u1", "u2"), decision=dec, A=c(np.zeros((n, n))),
        B2=c(np.zeros((n, 2))), C2=c(np.zeros((2, n))), Bk=np.eye(2), Dk=dec.Dhat)
    return realize(inc)


@pytest.mark.slow
@pytest.mark.parametrize("disturbances", ["one", "none"])
def test_engines_agree_on_a_two_by_two_plant(tmp_path, disturbances):
    text = TWO_BY_TWO.format(disturbances='[disturbances.d1]\nadds_to = "u2"'
                             if disturbances == "one" else "")
    (tmp_path / "coupled.toml").write_text(text)
    plant = load_model(tmp_path / "coupled.toml")
    ctrl = two_by_two_controller()
    assert ctrl.n_states == 4 and len(plant.disturbances) == (1 if disturbances == "one" else 0)
    kw = dict(reference=["step:0:0.4:0.2", "step:0:-0.2:0.6"],
              disturbance=["constant:0.7"] if disturbances == "one" else 0.0, stop_time=2.0)
    for timing in ("gauss-seidel", "jacobi"):
        a = sampled_data_reference(plant, ctrl, step_size=2e-3, timing=timing, engine="compiled", **kw)
        b = sampled_data_reference(plant, ctrl, step_size=2e-3, timing=timing, engine="python", **kw)
        assert a.y.shape == (1001, 2) and a.u.shape == (1001, 2) and a.rho_raw.shape == (1001, 2)
        assert np.max(np.abs(a.y - b.y)) <= 1e-12, timing
        assert np.max(np.abs(a.u - b.u)) <= 1e-11 * np.max(np.abs(b.u)), timing
        assert np.any(a.rho[:, 1] == 0.02) and np.any(a.rho_raw[:, 1] > 0.02)   # clipped
    c = continuous_reference(plant, ctrl, engine="compiled", **kw)
    d = continuous_reference(plant, ctrl, engine="python", **kw)
    assert np.max(np.abs(c.y - d.y)) <= 1e-9
    # both loops moved towards their references (a toy controller: not a tracking claim)
    assert c.y[-1, 0] > 0.05 and c.y[-1, 1] < -0.02, c.y[-1]


def test_a_diverging_loop_is_a_clear_error():
    """A softening spring (k2 < 0) driven hard escapes to infinity in finite time: both
    references stop there with a SimulationError naming the time, quickly."""
    import time
    plant = builtin_model()
    soft = dataclasses.replace(plant, parameters={**plant.parameters, "k2": -5.0})
    ctrl = pi_controller()
    kw = dict(reference="step:0:0.3:0.5", disturbance=200.0, stop_time=3.0, engine="compiled")
    t0 = time.perf_counter()
    with pytest.raises(SimulationError, match=r"plant integration failed on \[0\.\d+, 0\.\d+\] s"):
        sampled_data_reference(soft, ctrl, step_size=1e-3, **kw)
    # (the derivatives turn non-finite, or the solver's evaluation budget runs out first)
    with pytest.raises(SimulationError, match=r"continuous reference(?: on \[0, 0\.5\] s: the "
                                              r"closed loop diverges|: stopped at t = 0\.\d+ s)"):
        continuous_reference(soft, ctrl, **kw)
    assert time.perf_counter() - t0 < 30


def test_without_a_c_compiler_auto_falls_back_to_python(monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    plant = builtin_model()
    # parameters no kernel of this process was built for (a built one is reused without cc)
    plant = dataclasses.replace(plant, parameters={**plant.parameters, "k1": 0.6123})
    kw = dict(reference="step:0:0.3:0.5", disturbance=0.0, stop_time=0.2, step_size=1e-2)
    ref = sampled_data_reference(plant, pi_controller(), **kw)
    assert ref.stats["engine"].startswith("python (no compiled kernel: no C compiler")
    with pytest.raises(SimulationError, match="reference kernel: no C compiler"):
        sampled_data_reference(plant, pi_controller(), engine="compiled", **kw)


# ------------------------------------------------------------------------------------------
# li2x (reference_injection.py): the loops in the kernel against the loops in Python
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
def test_li2x_sampled_data_kernel_equals_the_python_loop(designs, duffing, timing):
    """The kernel's li2x loop (ref_inj_sampled_data) against the loop in Python (scipy's DOP853
    between samples, lambdified G): the same trajectory to the plant integrators' tolerance,
    over a horizon whose last step is shorter (a second zero-order hold)."""
    from generator.experiment import reference_injection as ri

    _, controller, _ = designs.get("li2x", check=False)
    kw = dict(reference="step:0:0.3:0.3", disturbance=6.0, stop_time=1.2005, step_size=1e-3,
              timing=timing)
    a = ri.sampled_data_reference(duffing, controller, engine="compiled", **kw)
    b = ri.sampled_data_reference(duffing, controller, engine="python", **kw)
    assert a.stats["engine"] == "compiled" and b.stats["engine"] == "python"
    assert len(a.time) == 1202 and a.time[-1] == pytest.approx(1.2005)
    assert np.max(np.abs(a.y - b.y)) <= 1e-11 * max(1.0, np.max(np.abs(b.y)))
    assert np.max(np.abs(a.u - b.u)) <= 1e-9 * max(1.0, np.max(np.abs(b.u)))
    assert np.max(np.abs(a.xc - b.xc)) <= 1e-9 * max(1.0, np.max(np.abs(b.xc)))


def test_li2x_continuous_kernel_equals_the_python_loop(designs, duffing):
    """The li2x continuous loop's right-hand side and Jacobian from the kernel (ref_inj_rhs,
    ref_inj_jac) give LSODA the trajectory of the Python functions, within its tolerance."""
    from generator.experiment import reference_injection as ri

    _, controller, _ = designs.get("li2x", check=False)
    kw = dict(reference="step:0:0.3:0.3", disturbance=6.0, stop_time=1.5,
              t_eval=np.linspace(0.0, 1.5, 151))
    a = ri.continuous_reference(duffing, controller, engine="compiled", **kw)
    b = ri.continuous_reference(duffing, controller, engine="python", **kw)
    assert a.stats["engine"] == "compiled" and b.stats["engine"] == "python"
    assert np.max(np.abs(a.y - b.y)) <= 1e-8 * max(1.0, np.max(np.abs(b.y)))
    assert np.max(np.abs(a.u - b.u)) <= 1e-6 * max(1.0, np.max(np.abs(b.u)))
    pl = ri._Plant(duffing, controller, "compiled")
    z = np.array([0.2, -0.4, *np.linspace(0.1, 0.5, controller.n_states)])
    r, d = np.array([0.3]), np.array([6.0])
    fn = ri._Plant(duffing, controller, "python")
    Ak, Bv, Ck, Dv = controller.gains()
    v = controller.input_map(r, fn.output(z[:2]))
    f = fn.evaluate(z[:2], Ck @ z[2:] + Dv @ v + fn.fn.Bd @ d)[0]
    np.testing.assert_allclose(pl.loop_rhs(z, r, d), np.concatenate([f, Ak @ z[2:] + Bv @ v]),
                               rtol=1e-12, atol=1e-12)
    eps = 1e-7
    fd = np.column_stack([(pl.loop_rhs(z + eps * e, r, d) - pl.loop_rhs(z - eps * e, r, d))
                          / (2 * eps) for e in np.eye(len(z))])
    np.testing.assert_allclose(pl.loop_jac(z, r, d), fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(fd)))
