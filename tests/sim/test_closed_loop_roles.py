"""The roles of the two FMUs and the one wiring rule of the closed loop (sim/closed_loop.py), on
model descriptions built here (the generated FMUs: test_bad_input, test_cosim)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from generator.errors import SimulationError
from generator.sim import closed_loop
from generator.sim.fmi import FmuInfo, FmuVariableInfo


def fmu(ident: str, inputs=(), outputs=(), tool="lpvfmu 0.1") -> FmuInfo:
    md = SimpleNamespace(generationTool=tool, fmiVersion="2.0", modelName=ident,
                         coSimulation=SimpleNamespace(modelIdentifier=ident))
    variables = {n: FmuVariableInfo("x", n, i, "input", "Real", ()) for i, n in enumerate(inputs)}
    variables.update({n: FmuVariableInfo("x", n, 100 + i, "output", "Real", ())
                      for i, n in enumerate(outputs)})
    return FmuInfo("x", Path(f"{ident}.fmu"), md, 2, variables)


PLANT = fmu("m_plant", inputs=("u", "d_in"), outputs=("y", "x1", "x2"))
CONTROLLER = fmu("m_li2_controller", inputs=("r", "y"), outputs=("u", "rho"))
MIMO_PLANT = fmu("m_plant", inputs=("u", "d_in"), outputs=("y1", "y2", "x1", "x2"))
MIMO_CONTROLLER = fmu("m_li2_controller", inputs=("r_y1", "r_y2", "y1", "y2"), outputs=("u", "rho"))


def connect(monkeypatch, plant: FmuInfo, controller: FmuInfo):
    infos = {"plant.fmu": plant, "controller.fmu": controller}
    monkeypatch.setattr(closed_loop, "inspect_fmu", lambda path, _instance: infos[str(path)])
    return closed_loop.closed_loop_connections("plant.fmu", "controller.fmu")


def test_siso_and_mimo_wiring(monkeypatch):
    conns, refs, dists = connect(monkeypatch, PLANT, CONTROLLER)
    assert conns == [("plant.y", "controller.y"), ("controller.u", "plant.u")]
    assert refs == ["r"] and dists == ["d_in"]
    conns, refs, dists = connect(monkeypatch, MIMO_PLANT, MIMO_CONTROLLER)
    assert sorted(conns) == [("controller.u", "plant.u"), ("plant.y1", "controller.y1"),
                             ("plant.y2", "controller.y2")]
    assert refs == ["r_y1", "r_y2"] and dists == ["d_in"]


def test_swapped_fmus_are_an_error(monkeypatch):
    with pytest.raises(SimulationError, match=r"given as the plant is a controller FMU .*swapped"):
        connect(monkeypatch, CONTROLLER, PLANT)


def test_another_generated_fmu_in_a_role_is_an_error(monkeypatch):
    signals = fmu("m_signals", outputs=("r", "d_in"))
    with pytest.raises(SimulationError, match=r"given as the controller is not a controller FMU "
                                              r"\(modelIdentifier 'm_signals'\)"):
        connect(monkeypatch, PLANT, signals)


def test_a_plant_output_named_like_a_reference_input_is_an_error(monkeypatch):
    # what a state r_y1 would give (the model check refuses it first: model/names.py)
    plant = fmu("m_plant", inputs=("u",), outputs=("y1", "y2", "r_y1"))
    with pytest.raises(SimulationError, match=r"the plant output r_y1 would feed the controller's "
                                              r"reference input"):
        connect(monkeypatch, plant, MIMO_CONTROLLER)


def test_an_output_without_reference_input_is_measured_only(monkeypatch):
    # y2 measured, not tracked (`tracked = false`): fed back, no reference input
    controller = fmu("m_li2_controller", inputs=("r_y1", "y1", "y2"), outputs=("u",))
    conns, refs, _ = connect(monkeypatch, MIMO_PLANT, controller)
    assert refs == ["r_y1"] and ("plant.y2", "controller.y2") in conns


def test_a_controller_without_any_reference_input_is_an_error(monkeypatch):
    controller = fmu("m_li2_controller", inputs=("y1", "y2"), outputs=("u",))
    with pytest.raises(SimulationError, match=r"reference inputs are -, expected r_y1, r_y2"):
        connect(monkeypatch, MIMO_PLANT, controller)


def test_a_measured_input_the_plant_does_not_have_is_an_error(monkeypatch):
    controller = fmu("m_li2_controller", inputs=("r", "z"), outputs=("u",))
    with pytest.raises(SimulationError, match=r"the controller input z is no plant output"):
        connect(monkeypatch, PLANT, controller)


def test_fmus_of_other_tools_have_no_role_but_the_same_wiring(monkeypatch):
    plant = fmu("Anything", inputs=("u",), outputs=("y",), tool="OpenModelica")
    controller = fmu("Whatever", inputs=("r", "y"), outputs=("u",), tool="Dymola")
    assert closed_loop.fmu_role(plant) is None
    conns, refs, dists = connect(monkeypatch, plant, controller)
    assert refs == ["r"] and dists == [] and len(conns) == 2
