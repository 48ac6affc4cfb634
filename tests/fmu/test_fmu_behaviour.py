"""Behaviour of the generated FMUs (FMI 2 and FMI 3) against the Python references.

Controller: exact zero-order hold of controller.state_space(rho) via scipy.linalg.expm, u within
1e-9 relative to max |u|. Plant: solve_ivp DOP853 (rtol 1e-12, atol 1e-14) with the same
piecewise-constant inputs, y within 1e-8 m. Plus the stiff case, state rollback, many instances,
rho clipping and the error paths of the FMI interface.
"""

from __future__ import annotations

import math

import fmpy
import numpy as np
import pytest
import scipy.linalg
import sympy as sp
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2LastSuccessfulTime,
)
from fmpy.fmi3 import FMU3Slave
from scipy.integrate import solve_ivp
from testkit.fmi_driver import Driver, step_signal

VERSIONS = [2, 3]
_ZOH_CACHE = {}


def zoh(A, B, h):
    """(Phi, Gamma) by scipy.linalg.expm of [A h, B h; 0, 0] (cached: the runs repeat (rho, h))."""
    key = (A.tobytes(), B.tobytes(), float(h))
    if key in _ZOH_CACHE:
        return _ZOH_CACHE[key]
    n = A.shape[0]
    M = np.zeros((n + B.shape[1], n + B.shape[1]))
    M[:n, :n], M[:n, n:] = A * h, B * h
    E = scipy.linalg.expm(M)
    _ZOH_CACHE[key] = E[:n, :n], E[:n, n:]
    return _ZOH_CACHE[key]


def scheduling_function(inc):
    """rho(y) of the design (numpy; sympy's sinc is the unnormalized sin(y)/y)."""
    return sp.lambdify([sp.Symbol(n, real=True) for n in inc.input_names], list(inc.scheduling_maps))


def controller_reference(realized, times, r, y):
    """u recorded the way fmpy records it: entry k+1 holds the inputs of step k, and u at k is
    C x_k + D e with the inputs held in the FMU at that moment."""
    inc = realized.incremental
    psi = scheduling_function(inc)
    x = np.zeros(realized.n_states)
    u = np.zeros(len(times))
    for k in range(len(times)):
        rho = np.clip(np.array(psi(y[k]), float), inc.lower, inc.upper)
        A, B, C, D = realized.state_space(rho)
        e = np.array([r[k] - y[k]])
        u[k] = (C @ x + D @ e)[0]
        if k + 1 < len(times):
            e = np.array([r[k + 1] - y[k + 1]])
            rho = np.clip(np.array(psi(y[k + 1]), float), inc.lower, inc.upper)
            A, B, _, _ = realized.state_space(rho)
            Phi, Gamma = zoh(A, B, times[k + 1] - times[k])
            x = Phi @ x + Gamma @ e
    return u


# ---- controller: fmpy.simulate_fmu against the exact ZOH reference ------------------------------

@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("design", ["l2", "li2"])
def test_controller_matches_exact_zoh(design, fmi_version, built_fmu, controller_of):
    rng = np.random.default_rng(1)
    switch = np.arange(0.0, 2.0 + 1e-9, 0.05)
    sig = step_signal(switch, [rng.uniform(-1, 1, len(switch)), rng.uniform(-1.35, 1.35, len(switch))], ["r", "y"])
    res = fmpy.simulate_fmu(str(built_fmu(design, fmi_version)), stop_time=2.0, output_interval=1e-3, input=sig,
                            output=["u", "r", "y", "rho", "rho_clipped"])
    u_ref = controller_reference(controller_of(design), res["time"], res["r"], res["y"])
    err = np.max(np.abs(res["u"] - u_ref)) / np.max(np.abs(u_ref))
    assert err <= 1e-9, err
    assert np.max(np.abs(u_ref)) > 1.0                   # the run exercises the controller
    assert np.array_equal(res["rho"], res["y"] ** 2)     # raw scheduling value, exact
    assert res["rho_clipped"][-1] == 0


def example_fmu(designs, built_fmu, model, design, fmi_version):
    """(controller FMU path, RealizedController) of an example plant (the session's)."""
    return built_fmu(design, fmi_version, model), designs.get(design, model=model, check=False)[1]


@pytest.mark.slow
@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("design", ["l2", "li2"])
@pytest.mark.parametrize("model", ["pendulum", "cubic_pendulum"])
def test_example_controllers_match_exact_zoh(model, design, fmi_version, designs, built_fmu):
    """Other plants (sinc in the pendulum's l2 map; two scheduling variables in the cubic
    pendulum's): fmpy.simulate_fmu against the exact ZOH, and the raw scheduling outputs."""
    path, realized = example_fmu(designs, built_fmu, model, design, fmi_version)
    inc = realized.incremental
    rng = np.random.default_rng(4)
    switch = np.arange(0.0, 2.0 + 1e-9, 0.05)
    sig = step_signal(switch, [rng.uniform(-1, 1, len(switch)), rng.uniform(-1.3, 1.3, len(switch))], ["r", "y"])
    names = list(inc.scheduling_names)
    res = fmpy.simulate_fmu(str(path), stop_time=2.0, output_interval=1e-3, input=sig,
                            output=["u", "r", "y", "rho_clipped", *names])
    u_ref = controller_reference(realized, res["time"], res["r"], res["y"])
    err = np.max(np.abs(res["u"] - u_ref)) / np.max(np.abs(u_ref))
    assert err <= 1e-9, err
    assert np.max(np.abs(u_ref)) > 1.0
    rho = np.array(scheduling_function(inc)(res["y"]), float).reshape(len(names), -1)
    for name, expected in zip(names, rho):
        assert np.allclose(res[name], expected, rtol=1e-15, atol=1e-15), name
    assert res["rho_clipped"][-1] == 0


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_clipping_warning_names_every_variable_outside(fmi_version, designs, built_fmu):
    """Two scheduling variables out of range at once: one warning naming both, given once."""
    path, realized = example_fmu(designs, built_fmu, "cubic_pendulum", "li2", fmi_version)
    drv = Driver(path).initialize()
    try:
        for k in range(6):
            drv.set(r=0.0, y=1.8 if k % 2 == 0 else 0.3)     # y = 1.8: rho1 = 3.24 > 2, cos(1.8) < 0.156
            drv.step(k * 1e-3, 1e-3)
        assert drv.get_int("rho_clipped") == 3
        warnings = [m[2] for m in drv.messages if m[1] == "logStatusWarning"]
        assert len(warnings) == 1, warnings
        assert "rho1 = 3.24" in warnings[0] and f"rho2 = {math.cos(1.8)!r}" in warnings[0], warnings[0]
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_controller_output_has_direct_feedthrough(fmi_version, built_fmu, controller_of):
    """After inputs are set, u = C x + D e with the current inputs (before any doStep)."""
    realized = controller_of("li2")
    drv = Driver(built_fmu("li2", fmi_version)).initialize(xk0_1=0.5, xk0_5=-0.25)
    try:
        drv.set(r=0.7, y=0.9)
        _, _, C, D = realized.state_space(0.81)
        x0 = np.zeros(realized.n_states)
        x0[0], x0[4] = 0.5, -0.25
        expected = (C @ x0 + D @ np.array([0.7 - 0.9]))[0]
        assert drv.get("u")[0] == pytest.approx(expected, rel=1e-12)
    finally:
        drv.close()


def stiff_run_error(realized, fmu, times, discretize) -> float:
    """Drive the controller FMU with a square-wave r and a stepped y (rho changes every few steps)
    on the communication points `times`; max |u_fmu - u_ref| / max |u_ref|, where the reference
    advances x with discretize(A, B, h) -> (Phi, Gamma) at each step's frozen rho."""
    drv = Driver(fmu).initialize(start_time=times[0])
    try:
        n = len(times) - 1
        r = np.where(np.arange(n) % 20 < 10, 1.0, -0.5)
        y = 0.6 * np.sin(np.arange(n) // 6 / 1.5)
        x = np.zeros(realized.n_states)
        u_fmu, u_ref = [], []
        for k in range(n):
            drv.set(r=r[k], y=y[k])
            A, B, C, D = realized.state_space(y[k] ** 2)
            e = np.array([r[k] - y[k]])
            u_fmu.append(drv.get("u")[0])
            u_ref.append((C @ x + D @ e)[0])
            h = times[k + 1] - times[k]
            drv.step(times[k], h)
            Phi, Gamma = discretize(A, B, h)
            x = Phi @ x + Gamma @ e
        u_fmu, u_ref = np.array(u_fmu), np.array(u_ref)
        assert np.all(np.isfinite(u_fmu))
        return float(np.max(np.abs(u_fmu - u_ref)) / np.max(np.abs(u_ref)))
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("design", ["stiff_l2", "stiff_li2"])
def test_stiff_controller_is_exact_at_all_step_sizes(design, fmi_version, built_fmu, controller_of):
    """A frozen pole at -1e7 rad/s: bounded and exact for h = 1e-5 ... 0.1 s, with step sizes
    computed as differences of times (varying in their last bits)."""
    realized = controller_of(design)
    for h in (1e-5, 1e-4, 1e-3, 1e-2, 0.1):
        times = np.array([k * h for k in range(61)]) + 0.1     # offset: h varies in the last bits
        err = stiff_run_error(realized, built_fmu(design, fmi_version), times, zoh)
        assert err <= 1e-9, (h, err)


def zoh_high_precision(A, B, h, digits=40):
    """(Phi, Gamma) from mpmath's expm of [A h, B h; 0, 0] at `digits` digits (as floats)."""
    import mpmath
    with mpmath.workdps(digits):
        n, m = A.shape[0], B.shape[1]
        M = mpmath.zeros(n + m, n + m)
        hh = mpmath.mpf(h)
        for i in range(n):
            for j in range(n + m):
                M[i, j] = mpmath.mpf(float(A[i, j] if j < n else B[i, j - n])) * hh
        E = np.array(mpmath.expm(M, method="pade").tolist(), dtype=float)
    return E[:n, :n], E[:n, n:]


@pytest.mark.slow
@pytest.mark.parametrize("design", ["stiff_l2", "stiff_li2"])
def test_stiff_controller_matches_a_high_precision_zoh(design, built_fmu, controller_of):
    """Against a 40-digit matrix exponential (scipy's expm itself is off by up to 1.6e-10 here):
    the scaling and squaring of E - I keeps the slow modes exact next to the -1e7 rad/s pole
    (error 5e-10 when squaring E itself)."""
    realized = controller_of(design)
    for h in (1e-2, 0.1):
        cache = {}

        def discretize(A, B, h_step):
            # y takes few distinct values: one 40-digit expm per frozen rho
            key = (A.tobytes(), B.tobytes(), h_step)
            if key not in cache:  # noqa: B023
                cache[key] = zoh_high_precision(A, B, h_step)  # noqa: B023
            return cache[key]  # noqa: B023
        times = np.arange(61) * h            # exact multiples: the same h at every step
        err = stiff_run_error(realized, built_fmu(design, 2), times, discretize)
        assert err <= 1e-11, (h, err)


# ---- plant: fmpy.simulate_fmu against solve_ivp ----------------------------------------------

def plant_reference(duffing, times, u_total, x0):
    """solve_ivp DOP853 over each stretch of constant input; x at every time."""
    plant = duffing
    f = sp.lambdify((plant.x, plant.u), list(plant.f), "math")
    xs = np.zeros((len(times), len(x0)))
    xs[0] = x0
    k = 0
    while k < len(times) - 1:
        j = k + 1
        while j < len(times) - 1 and u_total[j + 1] == u_total[k + 1]:
            j += 1
        uk = u_total[k + 1]
        sol = solve_ivp(lambda t, x: f(x, [uk]), (times[k], times[j]), xs[k], method="DOP853",  # noqa: B023
                        rtol=1e-12, atol=1e-14, t_eval=times[k:j + 1])
        xs[k:j + 1] = sol.y.T
        k = j
    return xs


@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("step", [1e-3, 0.05])
def test_plant_matches_solve_ivp(fmi_version, step, built_fmu, duffing):
    switch = np.arange(0.0, 20.0 + 1e-9, 0.5)
    rng = np.random.default_rng(2)
    sig = step_signal(switch, [rng.uniform(-8, 8, len(switch)), np.where(switch >= 10, 6.0, 0.0)], ["u", "d_in"])
    res = fmpy.simulate_fmu(str(built_fmu("plant", fmi_version)), stop_time=20.0, output_interval=step, input=sig,
                            output=["y", "x1", "x2", "u", "d_in"], start_values={"x1_start": 0.1})
    u_total = res["u"] + res["d_in"]      # entry k+1 holds the input of step k
    xs = plant_reference(duffing, res["time"], u_total, np.array([0.1, 0.0]))
    assert np.max(np.abs(res["y"] - xs[:, 0])) <= 1e-8
    assert np.max(np.abs(res["x2"] - xs[:, 1])) <= 1e-7
    assert np.array_equal(res["y"], res["x1"])
    assert np.max(np.abs(res["y"])) > 0.5


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_plant_parameters_are_fmi_parameters(fmi_version, built_fmu):
    """k2 = 0 makes the Duffing linear: compare with the exact linear response."""
    drv = Driver(built_fmu("plant", fmi_version)).initialize(k2=0.0, x1_start=1.0)
    try:
        A = np.array([[0.0, 1.0], [-0.5, -0.2]])
        for k in range(100):
            drv.step(k * 0.01, 0.01)
        x_ref = scipy.linalg.expm(A * 1.0) @ np.array([1.0, 0.0])
        assert np.allclose(drv.get("x1", "x2"), x_ref, rtol=0, atol=1e-10)
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_plant_never_answers_ok_with_a_non_finite_state(fmi_version, built_fmu):
    drv = Driver(built_fmu("plant", fmi_version)).initialize(x1_start=1e100)
    try:
        with pytest.raises(FMICallException):
            drv.step(0.0, 1e-3)
        assert drv.errors()
        with pytest.raises(FMICallException):      # now in the error state
            drv.step(1e-3, 1e-3)
    finally:
        drv.close()


# ---- state rollback, serialization, reset, many instances --------------------------------------

def _run(drv, t0, n, h=1e-3, names=("u",), inputs=None):
    out = []
    for k in range(n):
        if inputs:
            drv.set(**inputs(k))
        drv.step(t0 + k * h, h)
        out.append(drv.get(*names))
    return np.array(out)


@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("kind", ["li2", "plant"])
def test_state_rollback_and_serialization(kind, fmi_version, built_fmu):
    names = ("u", "rho") if kind == "li2" else ("y", "x2")
    inputs = (lambda k: {"r": 1.0, "y": 0.5 * math.sin(k / 10)}) if kind == "li2" else \
        (lambda k: {"u": 3.0 * math.cos(k / 15), "d_in": 1.0})
    drv = Driver(built_fmu(kind, fmi_version)).initialize()
    try:
        _run(drv, 0.0, 50, names=names, inputs=inputs)
        state = drv.get_state()
        blob = drv.serialize(state)
        first = _run(drv, 0.05, 80, names=names, inputs=inputs)
        drv.set_state(state)
        again = _run(drv, 0.05, 80, names=names, inputs=inputs)
        assert np.array_equal(first, again)
        restored = drv.deserialize(blob)
        drv.set_state(restored)
        third = _run(drv, 0.05, 80, names=names, inputs=inputs)
        assert np.array_equal(first, third)
        drv.free_state(state)
        drv.free_state(restored)
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_reset_restarts_from_start_values(fmi_version, built_fmu):
    drv = Driver(built_fmu("li2", fmi_version)).initialize()
    inputs = lambda k: {"r": 1.0, "y": 0.3}
    try:
        first = _run(drv, 0.0, 30, inputs=inputs)
        drv.fmu.reset()
        drv.initialize()
        again = _run(drv, 0.0, 30, inputs=inputs)
        assert np.array_equal(first, again)
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_hundred_instances_are_independent(fmi_version, built_fmu, controller_of):
    path = built_fmu("li2", fmi_version)
    realized = controller_of("li2")
    md = read_model_description(str(path))
    unzipdir = fmpy.extract(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    cls = FMU2Slave if fmi_version == 2 else FMU3Slave
    fmus = []
    try:
        for i in range(100):
            fmu = cls(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=f"c{i}")
            fmu.instantiate()
            if fmi_version == 2:
                fmu.setupExperiment(startTime=0.0)
                fmu.enterInitializationMode()
                fmu.exitInitializationMode()
            else:
                fmu.enterInitializationMode(startTime=0.0)
                fmu.exitInitializationMode()
            fmus.append(fmu)
        setr = (lambda f, v, x: f.setReal(v, x)) if fmi_version == 2 else (lambda f, v, x: f.setFloat64(v, x))
        getr = (lambda f, v: f.getReal(v)) if fmi_version == 2 else (lambda f, v: f.getFloat64(v))
        h, n = 1e-3, 20
        for k in range(n):                      # interleaved: each instance its own reference
            for i, fmu in enumerate(fmus):
                setr(fmu, [vr["r"], vr["y"]], [0.01 * i, 0.5 - 0.01 * i])
                fmu.doStep(k * h, h)
        u = np.array([getr(fmu, [vr["u"]])[0] for fmu in fmus])
        for i in (0, 37, 99):
            rho = (0.5 - 0.01 * i) ** 2
            A, B, C, D = realized.state_space(np.clip(rho, 0, 2))
            Phi, Gamma = zoh(A, B, h)
            x = np.zeros(realized.n_states)
            e = np.array([0.01 * i - (0.5 - 0.01 * i)])
            for _ in range(n):
                x = Phi @ x + Gamma @ e
            u_ref = (C @ x + D @ e)[0]
            assert u[i] == pytest.approx(u_ref, rel=1e-9, abs=1e-12)
        assert len(set(np.round(u, 12))) == 100
    finally:
        for fmu in fmus:
            fmu.freeInstance()


# ---- scheduling outside P ------------------------------------------------------------------------

@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_rho_outside_range_is_clipped_counted_and_logged_once(fmi_version, built_fmu, controller_of):
    realized = controller_of("li2")
    drv = Driver(built_fmu("li2", fmi_version)).initialize()
    try:
        y = 1.8                                  # rho = 3.24 > 2
        x = np.zeros(realized.n_states)
        A, B, C, D = realized.state_space(2.0)   # the controller uses rho clipped to P
        Phi, Gamma = zoh(A, B, 1e-3)
        for k in range(10):
            drv.set(r=0.0, y=y if k < 5 else 0.5)
            e = np.array([-(y if k < 5 else 0.5)])
            if k >= 5:
                A, B, C, D = realized.state_space(0.25)
                Phi, Gamma = zoh(A, B, 1e-3)
            assert drv.get("rho")[0] == (y if k < 5 else 0.5) ** 2     # raw value
            drv.step(k * 1e-3, 1e-3)
            x = Phi @ x + Gamma @ e
        assert drv.get_int("rho_clipped") == 5
        assert drv.get("u")[0] == pytest.approx((C @ x + D @ np.array([-0.5]))[0], rel=1e-9)
        warnings = [m for m in drv.messages if m[1] == "logStatusWarning"]
        assert len(warnings) == 1 and "clipped" in warnings[0][2]
    finally:
        drv.close()


# ---- bad input: each returns an error status without crashing ---------------------------------

@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_out_of_order_calls_are_rejected(fmi_version, built_fmu):
    drv = Driver(built_fmu("li2", fmi_version))
    try:
        with pytest.raises(FMICallException):
            drv.step(0.0, 1e-3)                  # doStep before initialization
        with pytest.raises(FMICallException):
            drv.get("u")                          # get in the instantiated state
        with pytest.raises(FMICallException):
            drv.fmu.exitInitializationMode()      # exit without enter
        assert any("must not be called" in m[2] for m in drv.errors())
        drv.initialize()
        with pytest.raises(FMICallException):
            drv.fmu.enterInitializationMode()     # twice
        with pytest.raises(FMICallException):
            drv.set(xk0_1=1.0)                    # fixed parameter in step mode
        drv.step(0.0, 1e-3)                       # still usable
        drv.fmu.terminate()
        with pytest.raises(FMICallException):
            drv.step(1e-3, 1e-3)                  # after terminate
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_inputs_are_rejected(fmi_version, bad, built_fmu):
    drv = Driver(built_fmu("li2", fmi_version)).initialize()
    try:
        drv.set(r=0.5, y=0.2)
        with pytest.raises(FMICallException):
            drv.set(y=bad)
        assert drv.get("y")[0] == 0.2            # the rejected value was not stored
        assert any("not finite" in m[2] for m in drv.errors())
        drv.step(0.0, 1e-3)
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_unknown_value_references_are_rejected(fmi_version, built_fmu):
    drv = Driver(built_fmu("plant", fmi_version)).initialize()
    try:
        getter = drv.fmu.getReal if fmi_version == 2 else drv.fmu.getFloat64
        setter = drv.fmu.setReal if fmi_version == 2 else drv.fmu.setFloat64
        with pytest.raises(FMICallException):
            getter([12345])
        with pytest.raises(FMICallException):
            setter([12345], [1.0])
        with pytest.raises(FMICallException):
            setter([drv.vr["y"]], [1.0])        # an output cannot be set
        assert any("unknown value reference 12345" in m[2] for m in drv.errors())
        if fmi_version == 2:                    # time (value reference 0) is not an FMI 2 variable
            with pytest.raises(FMICallException):
                getter([0])
            assert any("unknown value reference 0" in m[2] for m in drv.errors())
        else:
            assert getter([0]) == [0.0]
        drv.step(0.0, 1e-3)
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("h", [0.0, -1e-3, float("nan")])
def test_non_positive_steps_are_rejected(fmi_version, h, built_fmu):
    drv = Driver(built_fmu("plant", fmi_version)).initialize()
    try:
        with pytest.raises(FMICallException):
            drv.step(0.0, h)
        assert any("step size must be positive" in m[2] for m in drv.errors())
        drv.step(0.0, 1e-3)                      # the instance is still usable
        if fmi_version == 3:
            assert drv.get("time")[0] == 1e-3
        else:                                    # FMI 2 has no time variable
            assert drv.fmu.getRealStatus(fmi2LastSuccessfulTime) == 1e-3
    finally:
        drv.close()
