"""Actuator limits in the closed loop: the Duffing with u <= 8 N, a 0.5 m step and the 6 N
disturbance (saturation active after the step). The co-simulation of the FMUs agrees with the
sampled-data reference (same limits, same anti-windup) to 1e-7 m, u stays within the limit in
trajectory.csv while u_unsat exceeds it, the time saturated is recorded; the plant FMU alone
saturates its input; models without limits keep the FMUs of before."""

from __future__ import annotations

import copy
import csv
import warnings

import numpy as np
import pytest

from generator.model import builtin_model, model_from_dict
from generator.sim.options import RunOptions

U_MAX = 8.0
STOP, H = 8.0, 1e-3
REF_TOL = 1e-7      # m, the bound between the references and the co-simulation


def _limited(law: str):
    data = copy.deepcopy(builtin_model().to_dict())
    data["inputs"]["u"].update(max=U_MAX, anti_windup=law)
    return model_from_dict(data, source=f"duffing u <= 8 ({law})")


@pytest.fixture(scope="module")
def limited_fmus(tmp_path_factory):
    """law -> (plant, {design: realized}, GeneratedSet) for the laws and designs run here."""
    from generator.synthesis.design import design_controller
    from generator.workflow import build_fmus
    out = {}
    for law, designs in (("clamp", ("li2", "l2")), ("back_calculation", ("li2", "l2")), ("none", ("li2",))):
        plant = _limited(law)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            designed = {d: design_controller(plant, d, check=False) for d in designs}
        built = build_fmus(plant, designed, tmp_path_factory.mktemp(law))
        out[law] = (plant, {d: designed[d][1] for d in designs}, built)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("law, design", [("clamp", "li2"), ("clamp", "l2"), ("back_calculation", "li2"),
                                         ("back_calculation", "l2"), ("none", "li2")])
def test_saturated_loop_agrees_with_the_reference(limited_fmus, law, design, tmp_path):
    from generator.experiment.runs import run_closed_loop
    plant, controllers, built = limited_fmus[law]
    report, result = run_closed_loop(
        built.plant_fmu, built.controller_fmus[design], tmp_path / "run", reference="step:0:0.5:5",
        disturbance=6.0, options=RunOptions(stop_time=STOP, step_size=H), plant=plant, controller=controllers[design],
        progress=False, continuous=False)
    assert report["complete"]
    with open(tmp_path / "run" / "trajectory.csv") as fh:
        rows = list(csv.DictReader(fh))
    u = np.array([float(r["u"]) for r in rows])
    u_unsat = np.array([float(r["u_unsat"]) for r in rows])
    assert np.max(u) <= U_MAX < np.max(u_unsat)      # saturation was active
    assert np.array_equal(u, np.minimum(u_unsat, U_MAX))
    saturated = report["metrics"]["time_saturated"]
    assert saturated == pytest.approx(H * np.count_nonzero(u[:-1] != u_unsat[:-1]), abs=1e-12) and saturated > 0
    dev = report["deviation"]["sampled_data"]
    assert dev["max_abs_dy"] <= REF_TOL, dev
    from generator.experiment.runner import add_checks
    add_checks(report, result, plant, H)
    assert report["checks"]["u_within_limits"] is True


def test_plant_fmu_saturates_its_input(limited_fmus, tmp_path):
    """The plant FMU alone: u = 100 N acts as u = 8 N."""
    import fmpy
    _, _, built = limited_fmus["clamp"]
    runs = [fmpy.simulate_fmu(str(built.plant_fmu), stop_time=1.0, output_interval=0.01,
                              start_values={"u": value}, output=["y"]) for value in (100.0, U_MAX, 7.0)]
    assert np.array_equal(runs[0]["y"], runs[1]["y"])
    assert not np.array_equal(runs[1]["y"], runs[2]["y"])


def test_controller_fmu_of_a_model_without_limits_is_unchanged():
    """No limit in the model: the controller's C and variables are those without the feature."""
    from generator.fmu.controller_sources import generate_controller_sources
    from generator.synthesis.design import design_controller
    plant = builtin_model()
    _, realized, _ = design_controller(plant, "li2", check=False)
    plain = generate_controller_sources(realized, plant)
    assert "u_unsat" not in {v.name for v in plain.variables}
    model_c = plain.files["sources/model.c"]
    assert "saturated_output" not in model_c and "anti_windup" not in model_c
    limited = generate_controller_sources(realized, _limited("clamp"))
    assert "u_unsat" in {v.name for v in limited.variables}


@pytest.mark.slow
@pytest.mark.parametrize("law, design", [("clamp", "li2"), ("back_calculation", "l2")])
def test_reference_engines_agree_with_limits(limited_fmus, law, design):
    """The compiled kernel and the Python engine apply the same limits and laws."""
    from generator.experiment.reference import continuous_reference, sampled_data_reference
    plant, controllers, _ = limited_fmus[law]
    kw = dict(reference="step:0:0.5:5", disturbance=6.0, stop_time=6.0)
    fast = sampled_data_reference(plant, controllers[design], step_size=H, engine="compiled", **kw)
    slow = sampled_data_reference(plant, controllers[design], step_size=H, engine="python", **kw)
    assert fast.stats["engine"] == "compiled" and np.max(fast.u) == U_MAX
    assert np.max(np.abs(fast.y - slow.y)) <= 1e-9
    fast = continuous_reference(plant, controllers[design], engine="compiled", **kw)
    slow = continuous_reference(plant, controllers[design], engine="python", **kw)
    assert np.max(fast.u) == U_MAX and np.max(np.abs(fast.y - slow.y)) <= 1e-6


@pytest.mark.slow
def test_rate_limit(tmp_path):
    """rate_max: |u_k - u_k-1| <= rate_max h in the co-simulation (the controller FMU), and the
    sampled-data reference (same rule) agrees to 1e-7 m."""
    from generator.experiment.runs import run_closed_loop
    from generator.synthesis.design import design_controller
    from generator.workflow import build_fmus
    data = copy.deepcopy(builtin_model().to_dict())
    rate = 100.0
    data["inputs"]["u"].update(max=U_MAX, rate_max=rate, anti_windup="clamp")
    plant = model_from_dict(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        designed = {"li2": design_controller(plant, "li2", check=False)}
    built = build_fmus(plant, designed, tmp_path / "fmus")
    report, result = run_closed_loop(
        built.plant_fmu, built.controller_fmus["li2"], tmp_path / "run", reference="step:0:0.5:5",
        disturbance=6.0, options=RunOptions(stop_time=7.0, step_size=H), plant=plant, controller=designed["li2"][1],
        progress=False, continuous=False)
    du = np.abs(np.diff(result["controller.u"]))
    assert np.max(du[1:]) <= rate * H * (1 + 1e-9) and np.max(du[1:]) >= 0.99 * rate * H   # active
    assert np.max(result["controller.u"]) <= U_MAX
    assert report["deviation"]["sampled_data"]["max_abs_dy"] <= REF_TOL
