"""References of an li2 loop scheduled on its own control input: the compiled kernel and the
Python loop both form u = x^_k + Dk e (saturated) before rho, and agree."""

import tomllib

import numpy as np
import pytest
from testkit import EXAMPLES

from generator.experiment.reference import continuous_reference, sampled_data_reference
from generator.model import model_from_dict
from generator.synthesis.design import design_controller


def _plant(limits: bool):
    data = tomllib.loads((EXAMPLES / "duffing.toml").read_text())
    data["states"]["x2"]["derivative"] = "(-k1*x1 - k2*x1**3 - d*x2 + u + 0.2*x1*u)/m"
    data["outputs"]["y"]["range"] = [-1.0, 1.0]
    # with limits, min/max stand for the input's range
    data["inputs"]["u"].update({"min": -3.0, "max": 3.0} if limits else {"range": [-3.0, 3.0]})
    data["designs"] = {"li2": {"scheduling": "auto"}}
    data.pop("experiment", None)
    return model_from_dict(data)


@pytest.mark.needs_cc
@pytest.mark.parametrize("limits", [False, True])
def test_compiled_and_python_references_agree(limits):
    plant = _plant(limits)
    _, real, _ = design_controller(plant, "li2", "default", check=False)
    u = plant.symbol("u")
    assert any(u in m.free_symbols for m in real.incremental.scheduling_maps)
    signals = dict(reference="step:0:0.4:0.5", disturbance=0.0, stop_time=2.0)
    a = sampled_data_reference(plant, real, step_size=1e-3, engine="compiled", **signals)
    b = sampled_data_reference(plant, real, step_size=1e-3, engine="python", **signals)
    assert a.stats["engine"] == "compiled" and b.stats["engine"] == "python"
    assert np.ptp(a.u) > 0.1 and np.ptp(a.rho_raw[:, 1]) > 0.1     # u moves, and rho with it
    for name in ("y", "u", "rho_raw"):
        assert np.max(np.abs(getattr(a, name) - getattr(b, name))) <= 1e-12, name
    if limits:
        assert np.max(np.abs(a.u)) == 3.0       # the actuator saturates: the map sees sat(u)
        return   # saturated, the continuous loop's clamp switches: LSODA gives up (a run's note)
    c = continuous_reference(plant, real, engine="compiled", **signals)
    d = continuous_reference(plant, real, engine="python", **signals)
    assert np.max(np.abs(c.y - d.y)) <= 1e-8 and np.max(np.abs(c.rho_raw - d.rho_raw)) <= 1e-7
    # the sampled-data and continuous loops are the same loop up to the hold's first order
    assert np.max(np.abs(a.y - np.interp(a.time, c.time, c.y[:, 0])[:, None])) <= 1e-2
