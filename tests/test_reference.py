"""The reference simulations (generator/reference.py) against exact solutions.

With a linear plant (the Duffing with k2 = 0) and an LTI controller (a PI controller written as
decision data with X = I, Y = 0, so that Ak = A^ and Ck = C^), the closed loop is linear with
piecewise-constant inputs: the continuous loop and the sampled-data loop both have exact
solutions by matrix exponentials.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sympy as sp

from generator.errors import SimulationError
from generator.experiment.reference import compare, continuous_reference, sampled_data_reference, zoh
from generator.lpv.affine import Affine
from generator.model import builtin_model
from generator.sim.results import CoSimResult
from generator.synthesis.realization import Decision, IncrementalController, realize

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
        design="l2", preset="test", gamma=1.0, guarantee="test", options={},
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


def test_continuous_reference_is_exact_on_a_linear_loop():
    t = np.linspace(0, 3, 301)
    ref = continuous_reference(linear_plant(), pi_controller(), reference="step:0:0.3:0.5",
                               disturbance=D_IN, stop_time=3.0, t_eval=t)
    z = exact_continuous(t)
    np.testing.assert_allclose(ref.x, z[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.xc[:, 0], z[:, 2], rtol=0, atol=1e-9)
    # u = Ck xc + Dk (r - y): right-continuous at the step (t = 0.5 is grid point 50)
    r = np.where(t >= 0.5, 0.3, 0.0)
    np.testing.assert_allclose(ref.u[:, 0], KI * z[:, 2] + KP * (r - z[:, 0]), atol=1e-8)
    assert ref.stats["segments"] == 2
    assert ref.r[50, 0] == 0.3 and ref.r[49, 0] == 0.0


@pytest.mark.parametrize("method", ["Radau", "BDF"])
def test_continuous_reference_other_stiff_methods(method):
    t = np.linspace(0, 2, 201)
    ref = continuous_reference(linear_plant(), pi_controller(), reference="step:0:0.3:0.5",
                               disturbance=D_IN, stop_time=2.0, t_eval=t, method=method)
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


@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
def test_sampled_data_reference_is_exact_on_a_linear_loop(timing):
    h, stop = 1e-2, 2.0
    ref = sampled_data_reference(linear_plant(), pi_controller(), reference="step:0:0.3:0.5",
                                 disturbance=D_IN, stop_time=stop, step_size=h, timing=timing)
    y, u = exact_sampled(h, 200, timing)
    assert ref.time.shape == (201,)
    np.testing.assert_allclose(ref.y[:, 0], y, rtol=0, atol=1e-11)
    np.testing.assert_allclose(ref.u[:, 0], u, rtol=0, atol=1e-9)


def test_scheduling_is_clipped_to_P():
    # Ak(rho) = -1 - rho: the clipped range [0, 0.01] against an unclipped one must differ
    # exactly when y^2 leaves [0, 0.01]
    y = sp.Symbol("y", real=True)
    base = pi_controller().incremental
    dec = dataclasses.replace(base.decision, Ahat=Affine((np.array([[-1.0]]), np.array([[-1.0]]))))
    narrow = realize(dataclasses.replace(base, decision=dec, upper=np.array([0.01])))
    wide = realize(dataclasses.replace(base, decision=dec, upper=np.array([1e9])))
    assert narrow.incremental.scheduling_maps == (y ** 2,)
    kw = dict(reference="step:0:0.3:0.5", disturbance=0.0, stop_time=1.5, step_size=1e-2)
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


def test_lsoda_agrees_with_radau_on_the_li2_loop():
    from test_cosim import artifacts
    plant, controllers, _ = artifacts()
    t = np.linspace(0, 2.5, 251)
    kw = dict(reference="step:0:0.3:1", disturbance=6.0, stop_time=2.5, t_eval=t)
    a = continuous_reference(plant, controllers["li2"], **kw)
    b = continuous_reference(plant, controllers["li2"], method="Radau", **kw)
    assert np.max(np.abs(a.y - b.y)) <= 1e-8
    assert np.max(np.abs(a.u - b.u)) <= 1e-6 * np.max(np.abs(b.u))
