"""The closed loop of an li2 controller scheduled on its own control input (`scheduling =
"auto"` on a plant whose Jacobian depends on u): the co-simulated FMUs agree with the
reference simulations, which form u before rho as the FMU does."""

import tomllib

import pytest
from testkit import EXAMPLES

from generator.cli_tables import format_experiment_summary
from generator.experiment.cases import experiment_plan
from generator.experiment.job import run_model_experiment
from generator.model import model_from_dict
from generator.synthesis.design import design_controller
from generator.workflow import build_fmus


@pytest.mark.needs_cc
@pytest.mark.slow
def test_input_scheduled_loop_agrees_with_its_references(tmp_path):
    data = tomllib.loads((EXAMPLES / "duffing.toml").read_text())
    data["model"]["name"] = "duffing_u"
    data["states"]["x2"]["derivative"] = "(-k1*x1 - k2*x1**3 - d*x2 + u + 0.2*x1*u)/m"
    data["outputs"]["y"]["range"] = [-1.0, 1.0]
    data["inputs"]["u"]["range"] = [-3.0, 3.0]
    data["designs"] = {"li2": {"scheduling": "auto"}}
    data["experiment"] = {"stop_time": 2.0, "step_size": 1e-3, "reference": "step:0:0.1:0.5",
                          "cases": {"d0": {"disturbance": "constant:0"}}}
    plant = model_from_dict(data)
    designed = {"li2": design_controller(plant, "li2", "default")}
    assert designed["li2"][2].verification.passed
    built = build_fmus(plant, designed, tmp_path)
    summary = run_model_experiment(plant, experiment_plan(plant), built.fmus(), built.controllers,
                                   tmp_path, progress=False)
    assert summary["passed"], format_experiment_summary(summary)
    (run,) = summary["runs"]
    assert run["verdicts"]["rho_inside_P"] and run["checks"]      # checked, not only reported
    # the FMU's u and y are the sampled-data reference's to round-off (a reference that drops u
    # from the map fails the comparison: the map's u term is not negligible here)
    dev = run["deviation"]["sampled_data"]
    assert dev["max_abs_dy"] <= 1e-10 and dev["max_abs_du"] <= 1e-9
