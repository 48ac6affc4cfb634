"""The plant FMU's Model Exchange interface (FMI 2 and FMI 3), next to its co-simulation one.

fmpy.simulate_fmu(fmi_type='ModelExchange') with CVODE against scipy's DOP853 with the same
piecewise-constant inputs (<= 1e-6 m); the directional derivatives (symbolic Jacobian of f and
h2) against central finite differences of the FMU's own derivatives and outputs (<= 1e-6
relative); states, nominal values and the ME call sequence through fmpy's low-level API.
"""

from __future__ import annotations

import ctypes
import shutil
import xml.etree.ElementTree as ET
import zipfile

import fmpy
import numpy as np
import pytest
import sympy as sp
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp
from testkit.fmi_driver import step_signal

VERSIONS = [2, 3]
def plant_fmu(designs, built_fmu, model: str, fmi_version: int):
    """(plant FMU, Plant) of an example model (the session's)."""
    return built_fmu("plant", fmi_version, model), designs.plant(model)


class ModelExchange:
    """One model-exchange instance through fmpy's low-level API (FMI 2 or FMI 3), in
    continuous-time mode after initialization."""

    def __init__(self, path, **start):
        self.md = read_model_description(str(path))
        self.version = 2 if self.md.fmiVersion == "2.0" else 3
        self.unzipdir = fmpy.extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages = []
        cls = FMU2Model if self.version == 2 else FMU3Model
        self.fmu = cls(guid=self.md.guid, unzipDirectory=self.unzipdir,
                       modelIdentifier=self.md.modelExchange.modelIdentifier, instanceName="me")
        self.nx = self.md.numberOfContinuousStates
        if self.version == 2:
            self.fmu.instantiate()
            self.fmu.setupExperiment(startTime=0.0)
            self.set(**start)
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
            self.fmu.newDiscreteStates()
        else:
            self.fmu.instantiate()
            self.set(**start)
            self.fmu.enterInitializationMode(startTime=0.0)
            self.fmu.exitInitializationMode()
            self.fmu.updateDiscreteStates()
        self.fmu.enterContinuousTimeMode()

    def set(self, **values):
        if values:
            setter = self.fmu.setReal if self.version == 2 else self.fmu.setFloat64
            setter([self.vr[k] for k in values], [float(v) for v in values.values()])

    def get(self, *names):
        getter = self.fmu.getReal if self.version == 2 else self.fmu.getFloat64
        return np.array(getter([self.vr[n] for n in names]))

    def set_states(self, x):
        self.fmu.setContinuousStates((ctypes.c_double * self.nx)(*x), self.nx)

    def states(self):
        x = (ctypes.c_double * self.nx)()
        self.fmu.getContinuousStates(x, self.nx)
        return np.array(x)

    def derivatives(self):
        dx = (ctypes.c_double * self.nx)()
        (self.fmu.getDerivatives if self.version == 2 else self.fmu.getContinuousStateDerivatives)(dx, self.nx)
        return np.array(dx)

    def nominals(self):
        n = (ctypes.c_double * self.nx)()
        self.fmu.getNominalsOfContinuousStates(n, self.nx)
        return np.array(n)

    def directional(self, unknowns, knowns, seed):
        vu, vk = [self.vr[n] for n in unknowns], [self.vr[n] for n in knowns]
        return np.array(self.fmu.getDirectionalDerivative(vu, vk, list(seed)))

    def close(self):
        try:
            try:
                self.fmu.terminate()
            except FMICallException:       # in the error state only freeInstance is allowed
                pass
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self.unzipdir, ignore_errors=True)


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_plant_describes_both_interfaces(fmi_version, built_fmu):
    path = built_fmu("plant", fmi_version)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.coSimulation is not None and md.modelExchange is not None
    assert md.modelExchange.modelIdentifier == md.coSimulation.modelIdentifier
    assert md.numberOfContinuousStates == 2 and md.numberOfEventIndicators == 0
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    attribute = "providesDirectionalDerivative" + ("s" if fmi_version == 3 else "")
    assert root.find("ModelExchange").get(attribute) == "true" and root.find("CoSimulation").get(attribute) == "false"
    states = [v.derivative.name for v in md.modelVariables if v.derivative is not None]
    assert states == ["x1", "x2"]
    assert {v.name: float(v.nominal) for v in md.modelVariables if v.name in states} == {"x1": 1.0, "x2": 1.0}
    for kind in ("li2", "gain"):       # the other components stay co-simulation only
        assert read_model_description(str(built_fmu(kind, fmi_version))).modelExchange is None


def plant_response(plant, switch, values, x0, times):
    """x at `times` for the plant driven by the input total u + d_in = values[i] on
    [switch[i], switch[i+1]) (scipy DOP853, rtol 1e-12, atol 1e-14)."""
    f = sp.lambdify((plant.x, plant.u), list(plant.f), "math")
    xs = np.zeros((len(times), len(x0)))
    x = np.array(x0, float)
    edges = list(switch) + [np.inf]
    for i, u in enumerate(values):
        t0, t1 = edges[i], min(edges[i + 1], times[-1])
        if t1 <= t0:
            break
        sol = solve_ivp(lambda _t, z, u=u: f(z, [u]), (t0, t1), x, method="DOP853", rtol=1e-12, atol=1e-14,
                        dense_output=True)
        inside = (times >= t0) & (times <= t1)
        xs[inside] = sol.sol(times[inside]).T
        x = sol.y[:, -1]
    return xs


@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("model", ["duffing", "pendulum"])
def test_model_exchange_with_cvode_matches_scipy(model, fmi_version, designs, built_fmu):
    path, plant = plant_fmu(designs, built_fmu, model, fmi_version)
    rng = np.random.default_rng(5)
    switch = np.arange(0.0, 20.0, 0.5)
    u = rng.uniform(-8, 8, len(switch))
    d = np.where(switch >= 10, 6.0, 0.0)
    sig = step_signal(np.append(switch, 20.0), [np.append(u, u[-1]), np.append(d, d[-1])], ["u", "d_in"])
    res = fmpy.simulate_fmu(str(path), fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-11,
                            stop_time=20.0, output_interval=0.01, input=sig, output=["y", "x1", "x2"],
                            start_values={"x1_start": 0.1})
    xs = plant_response(plant, switch, u + d, [0.1, 0.0], res["time"])
    error = np.max(np.abs(res["y"] - xs[:, 0]))
    assert error <= 1e-6, error
    assert np.max(np.abs(res["y"])) > 0.3
    assert np.array_equal(res["y"], res["x1"])


@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("model", ["duffing", "pendulum"])
def test_directional_derivatives_match_central_differences(model, fmi_version, designs, built_fmu):
    path, plant = plant_fmu(designs, built_fmu, model, fmi_version)
    me = ModelExchange(path)
    states = [s.name for s in plant.states]
    unknowns = [f"der({s})" for s in states] + [o.name for o in plant.outputs] + states
    knowns = states + [u.name for u in plant.inputs] + [d.name for d in plant.disturbances]
    rng = np.random.default_rng(8)
    try:
        for _ in range(5):
            x = rng.uniform(-1.5, 1.5, len(states))
            inputs = dict(zip(knowns[len(states):], rng.uniform(-5, 5, len(knowns) - len(states))))
            me.set_states(x)
            me.set(**inputs)
            J = np.column_stack([me.directional(unknowns, knowns, np.eye(len(knowns))[j]) for j in range(len(knowns))])
            # the whole Jacobian at once: seeds combine linearly
            seed = rng.normal(size=len(knowns))
            assert np.allclose(me.directional(unknowns, knowns, seed), J @ seed, rtol=1e-14, atol=1e-14)

            def unknown_values():
                return np.concatenate([me.derivatives(), me.get(*unknowns[len(states):])])

            fd = np.zeros_like(J)
            for j, name in enumerate(knowns):
                value = x[j] if j < len(states) else inputs[name]
                h = 1e-6 * max(1.0, abs(value))
                columns = []
                for sign in (1, -1):
                    if j < len(states):
                        me.set_states(x + sign * h * np.eye(len(states))[j])
                    else:
                        me.set(**{name: value + sign * h})
                    columns.append(unknown_values())
                me.set_states(x)
                me.set(**inputs)
                fd[:, j] = (columns[0] - columns[1]) / (2 * h)
            relative = np.abs(fd - J) / np.maximum(np.abs(J), 1e-12)
            assert np.max(relative) <= 1e-6, (np.max(relative), J, fd)
            assert np.count_nonzero(J) >= len(states) + 2
    finally:
        me.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_model_exchange_states_nominals_and_refusals(fmi_version, duffing, built_fmu):
    me = ModelExchange(built_fmu("plant", fmi_version), x1_start=0.25, x2_start=-1.0)
    try:
        assert list(me.states()) == [0.25, -1.0]
        assert list(me.nominals()) == [1.0, 1.0]
        me.set_states([0.5, 0.1])
        me.set(u=2.0, d_in=1.0)
        p = duffing.parameters
        assert list(me.derivatives()) == pytest.approx(
            [0.1, (-p["k1"] * 0.5 - p["k2"] * 0.5 ** 3 - p["d"] * 0.1 + 3.0) / p["m"]], rel=1e-15)
        assert list(me.get("y", "x1", "x2")) == [0.5, 0.5, 0.1]
        with pytest.raises(FMICallException):
            me.set_states([float("nan"), 0.0])                # not finite
        assert list(me.states()) == [0.5, 0.1]
        with pytest.raises(FMICallException):
            me.directional(["der(x1)"], ["m"], [1.0])         # a parameter is not a known
        with pytest.raises(FMICallException):
            me.directional(["u"], ["x1"], [1.0])              # an input is not an unknown
        do_step = getattr(me.fmu.dll, f"fmi{fmi_version}DoStep")   # fmpy's ME class does not load it
        do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int] + \
            [ctypes.c_void_p] * (4 if fmi_version == 3 else 0)
        args = [None] * 4 if fmi_version == 3 else []
        assert do_step(me.fmu.component, 0.0, 1e-3, 1, *args) == 3          # fmiError: not a CS instance
        me.fmu.setTime(0.5)
        me.set_states([1e200, 1e200])
        with pytest.raises(FMICallException):
            me.derivatives()                                  # x1^3 overflows: an error, not inf
    finally:
        me.close()
