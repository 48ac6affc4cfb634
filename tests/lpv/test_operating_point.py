"""The L2 design about an operating point ([model] operating_point): loaded and checked, the
primal embedding in x - x*, u - u*, the controller's output offset u*, and the loop that holds
the plant at the operating point and tracks about it (FMUs in physical units)."""

import csv

import numpy as np
import pytest
import sympy as sp

from generator.errors import ModelError
from generator.experiment.cases import experiment_plan
from generator.experiment.job import run_model_experiment
from generator.interop.controller_json import load_controller_json
from generator.interop.matexport import load_incremental_controller, write_controller_mat
from generator.lpv.analysis import analyze_plant
from generator.lpv.embedding import control_offset, embed, resolve_design
from generator.model import model_from_dict
from generator.synthesis.design import design_controller
from generator.workflow import build_fmus

#: x1'' = -2 x1 - x1^3 - 0.5 x1' + u + 1: no equilibrium at the origin (der(x2) = 1), one at
#: x1 = 1, u = 2; in x~ = x - x*: A[1,0] = -3 - (y^2 + y) with y = x~1 + 1
OFFSET = {
    "model": {"name": "offset", "operating_point": {"x1": 1.0, "u": 2.0}},
    "parameters": {"k": 2.0},
    "states": {"x1": {"derivative": "x2", "start": 1.0},
               "x2": {"derivative": "-k*x1 - x1**3 - 0.5*x2 + u + 1"}},
    "inputs": {"u": {}},
    "outputs": {"y": {"expression": "x1"}},
    "generalized_plant": {"W1": {"num": [0.5012, 2.506], "den": [1.0, 2.506e-4]},
                          "W2": {"num": [10.0, 800.0], "den": [1.0, 8.0e4]}},
    "designs": {"l2": {"scheduling": {"rho": {"map": "y**2 + y", "range": [-0.25, 12.0]}}},
                "li2": {"scheduling": {"rho": {"map": "y**2", "range": [0.0, 9.0]}}}},
    "experiment": {"stop_time": 6.0, "step_size": 1e-3, "reference": "step:1:1.3:1"},
}


def _without_point() -> dict:
    return {**OFFSET, "model": {"name": "offset"}}


def test_the_operating_point_is_loaded_and_kept():
    plant = model_from_dict(OFFSET)
    assert plant.operating_point == {"x1": 1.0, "u": 2.0}
    assert model_from_dict(plant.to_dict()).sha256 == plant.sha256
    assert model_from_dict(_without_point()).sha256 != plant.sha256
    bad = {**OFFSET, "model": {"name": "offset", "operating_point": {"y": 1.0}}}
    with pytest.raises(ModelError, match=r"model\.operating_point\.y.*neither a state nor a control"):
        model_from_dict(bad)


def test_without_it_the_analysis_computes_the_point_to_declare():
    l2 = analyze_plant(model_from_dict(_without_point())).of("l2")
    (eq,) = [r for r in l2.reasons if "equilibrium" in r.problem]
    assert "der(x2) = 1 at x = 0, u = 0" in eq.problem
    op = dict(l2.operating_point.states + l2.operating_point.inputs)
    plant = model_from_dict(_without_point())
    f = np.array(plant.f.subs(dict(zip(plant.x + plant.u, [op["x1"], op["x2"], op["u"]]))),
                 dtype=float)
    assert np.max(np.abs(f)) < 1e-9
    # declared as printed, it applies
    declared = {**OFFSET, "model": {"name": "offset", "operating_point": op}}
    declared_plant = model_from_dict(declared)
    analysis = analyze_plant(declared_plant, ("l2",))
    assert analysis.of("l2").operating_point.declared
    # (its y**2 + y map is of the point x1 = 1; the computed one is the nearest to the origin)
    assert analysis.of("l2").reasons == () or all("not affine" in r.problem
                                                  for r in analysis.of("l2").reasons)


def test_a_declared_point_that_is_no_equilibrium_is_refused():
    data = {**OFFSET, "model": {"name": "offset", "operating_point": {"x1": 1.0, "u": 1.0}}}
    l2 = analyze_plant(model_from_dict(data)).of("l2")
    (reason,) = l2.reasons
    assert "declared operating point is not an equilibrium: der(x2) = -1" in reason.problem
    assert reason.field == "model.operating_point"


def test_the_primal_embedding_reproduces_the_plant_in_shifted_coordinates():
    plant = model_from_dict(OFFSET)
    assert analyze_plant(plant).applies
    design, decl = resolve_design(plant, "l2")
    lpv = embed(plant, design, decl)
    rng = np.random.default_rng(5)
    f = sp.lambdify(plant.x + plant.u, list(plant.f), modules="numpy")
    psi = sp.lambdify(plant.y, plant.numeric(decl.scheduling[0].map), modules="numpy")
    x_star, u_star = np.array([1.0, 0.0]), np.array([2.0])
    for _ in range(50):
        dx, du = rng.uniform(-1.5, 1.5, 2), rng.uniform(-2, 2, 1)
        x, u = x_star + dx, u_star + du
        rho = np.array([psi(x[0])])        # the physical output's map
        want = np.array(f(*x, *u), dtype=float)
        got = lpv.A(rho) @ dx + lpv.B2(rho) @ du
        assert np.allclose(got, want, rtol=1e-9, atol=1e-9)
    assert np.allclose(control_offset(plant, design), [2.0])
    assert np.allclose(control_offset(plant, resolve_design(plant, "li2")[0]), [0.0])


@pytest.mark.slow
def test_the_l2_loop_holds_the_operating_point_and_tracks_about_it(tmp_path):
    plant = model_from_dict(OFFSET)
    designed = {"l2": design_controller(plant, "l2", "default")}
    inc, _, report = designed["l2"]
    assert report.verification.passed and inc.u_offset == (2.0,)
    built = build_fmus(plant, designed, tmp_path)
    loaded, realized = load_controller_json(tmp_path / "offset_l2_controller.json")
    assert loaded.u_offset == (2.0,) and loaded.sha256 == inc.sha256
    mat = write_controller_mat(tmp_path / "k.mat", loaded, model="offset", realized=realized)
    assert load_incremental_controller(mat).u_offset == (2.0,)
    summary = run_model_experiment(plant, experiment_plan(plant), built.fmus(), built.controllers,
                                   tmp_path, progress=False)
    assert summary["passed"]
    run = summary["runs"][0]
    assert run["verdicts"]["tracks"] and run["verdicts"]["rho_inside_P"]
    # physical units: before the step the plant rests at x1 = 1 with u = u* = 2
    rows = list(csv.DictReader((tmp_path / "experiment" / "l2_nominal" / "trajectory.csv").open()))
    before = [r for r in rows if float(r["time"]) < 0.9]
    assert max(abs(float(r["y"]) - 1.0) for r in before) < 1e-9
    assert max(abs(float(r["u"]) - 2.0) for r in before) < 1e-9
