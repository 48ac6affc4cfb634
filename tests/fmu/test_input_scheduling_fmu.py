"""A controller scheduled on its own control input (li2, `scheduling = "auto"` on a plant whose
Jacobian depends on u): the FMU computes rho from the u it outputs, u = x^_k + D_k e, with no
algebraic loop; the Duffing's FMUs are untouched by it (their C is rendered as before)."""

import tomllib

import fmpy
import numpy as np
import pytest
import sympy as sp
from testkit import EXAMPLES

from generator.errors import SampledOptionError
from generator.fmu.build import build_fmu
from generator.fmu.controller_sources import generate_controller_sources
from generator.model import model_from_dict
from generator.synthesis.design import design_controller


def _plant():
    data = tomllib.loads((EXAMPLES / "duffing.toml").read_text())
    # the input's gain depends on the position: dA/dx1 has 0.2 u, dB/du has 0.2 x1
    data["states"]["x2"]["derivative"] = "(-k1*x1 - k2*x1**3 - d*x2 + u + 0.2*x1*u)/m"
    data["outputs"]["y"]["range"] = [-1.0, 1.0]
    data["inputs"]["u"]["range"] = [-3.0, 3.0]
    data["designs"] = {"li2": {"scheduling": "auto"}}
    data.pop("experiment", None)
    return model_from_dict(data)


@pytest.mark.needs_cc
def test_fmu_schedules_on_the_u_it_outputs(tmp_path):
    plant = _plant()
    inc, real, report = design_controller(plant, "li2", "default")
    assert report.verification.passed
    u_sym = plant.symbol("u")
    maps = dict(zip(inc.scheduling_names, inc.scheduling_maps))
    assert any(u_sym in m.free_symbols for m in maps.values())
    fmu = build_fmu(generate_controller_sources(real, plant, 2), tmp_path / "c.fmu")
    md = fmpy.read_model_description(str(fmu))
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    t = np.linspace(0.0, 2.0, 201)
    signal = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in inputs])
    signal["time"] = t
    for n in inputs:   # a reference step and a measured output moving against it
        signal[n] = np.where(t > 0.5, 0.4, 0.0) if n.startswith("r") else 0.3 * np.sin(3 * t)
    res = fmpy.simulate_fmu(str(fmu), stop_time=2.0, step_size=1e-3, output_interval=1e-2,
                            input=signal, output=["u", "y", *maps])
    assert np.ptp(res["u"]) > 1e-3          # the controller acts
    for name, expr in maps.items():
        fun = sp.lambdify([plant.symbol("y"), u_sym], expr, modules="numpy")
        expected = np.broadcast_to(fun(res["y"], res["u"]), res["u"].shape)
        # the FMU's raw rho at each output point is psi(y, u) of that point's y and u
        assert np.max(np.abs(res[name] - expected)) <= 1e-12 * (1.0 + np.max(np.abs(expected)))


def test_sampled_controller_refuses_a_map_of_u_before_synthesis():
    """The --sampled core schedules on y only: refused before any LMI work, naming the input."""
    with pytest.raises(SampledOptionError, match="uses the control input u"):
        design_controller(_plant(), "li2", "default", sampled=True, step_size=1e-3)
