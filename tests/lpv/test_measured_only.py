"""Measured-only outputs (`tracked = false`): loaded, fed back, a measurement of the generalized
plant and not a performance output; the controller FMU has no reference input for them."""

import numpy as np
import pytest
from testkit import EXAMPLES

from generator.errors import ModelError
from generator.lpv.embedding import resolve_design
from generator.lpv.genplant import generalized_plant
from generator.model import load_model, model_from_dict

RTOL = 1e-12


def _reactor():
    return load_model(EXAMPLES / "reactor.toml")


def test_the_reactor_loads_with_its_measured_only_output():
    plant = _reactor()
    assert [(o.name, o.tracked) for o in plant.outputs] == [("T", True), ("c", False)]
    assert [o.name for o in plant.tracked_outputs] == ["T"]
    assert len(plant.wiring.W1) == 1                 # one W1 per tracked output
    assert len(plant.experiment.cases[0].reference) == 1
    assert plant.to_dict()["outputs"]["c"]["tracked"] is False
    assert "tracked" not in plant.to_dict()["outputs"]["T"]
    assert model_from_dict(plant.to_dict(), source="<dict>").sha256 == plant.sha256


def test_the_generalized_plant_measures_it_and_does_not_weigh_it():
    plant = _reactor()
    gp = generalized_plant(plant, *resolve_design(plant, "li2"))
    assert gp.w_names == ("r_T", "n_c", "d_i_u")
    assert gp.z_names == ("W1_e_T", "W2_u")
    rho = np.array([3.0, 2.0])
    P = {k: getattr(gp, k)(rho) for k in ("A", "B1", "C1", "C2", "D11", "D21")}
    # e = [r_T - T; n_c - c]: the measured-only output is fed back with its noise channel
    assert P["C2"].shape[0] == 2 and np.allclose(P["D21"][:, :2], np.eye(2), rtol=RTOL)
    # no performance output and no filter state sees c or its noise channel
    nx = len(plant.states)
    c_row = -P["C2"][1, :nx]                          # c = x1
    assert np.allclose(c_row, [1.0, 0.0])
    assert np.all(P["B1"][:, 1] == 0.0) and np.all(P["D11"][:, 1] == 0.0)
    W1_states = [i for i, s in enumerate(gp.state_names) if s.startswith("x_W1_")]
    assert np.all(P["A"][np.ix_(W1_states, range(nx))] @ np.array([1.0, 0.0]) == 0.0)


def test_tracked_must_be_a_boolean_and_one_output_tracked():
    data = _reactor().to_dict()
    data["outputs"]["c"]["tracked"] = "no"
    with pytest.raises(ModelError, match=r"outputs\.c\.tracked.*expected true or false"):
        model_from_dict(data)
    data["outputs"]["c"]["tracked"] = False
    data["outputs"]["T"]["tracked"] = False
    with pytest.raises(ModelError, match=r"at least one output must be tracked"):
        model_from_dict(data)


def test_w1_and_references_count_the_tracked_outputs_only():
    data = _reactor().to_dict()
    data["generalized_plant"]["W1"] = [data["generalized_plant"]["W1"][0]] * 2
    with pytest.raises(ModelError, match=r"expected one per tracked output \(1\)"):
        model_from_dict(data)
