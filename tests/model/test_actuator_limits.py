"""Actuator limits in the model file ([inputs.<name>] min, max, rate_max, anti_windup,
tracking_time): parsing, the errors naming the field, the steady-state warning, the guarantee."""

from __future__ import annotations

import copy
import math

import pytest

from generator.cli import main as cli_main
from generator.errors import ModelError
from generator.model import builtin_model, model_from_dict
from generator.model.loader import BUILTIN_MODEL_NAME


def _duffing(**limits):
    data = copy.deepcopy(builtin_model().to_dict())
    data["inputs"]["u"].update(limits)
    return data


def test_limits_parsed_with_defaults():
    plant = model_from_dict(_duffing(max=8.0))
    lim = plant.input_limits["u"]
    # no law given: each controller class applies its own default (designs.py)
    assert (lim.min, lim.max, lim.rate_max, lim.anti_windup) == (-math.inf, 8.0, None, None)
    from generator.designs import DESIGNS
    assert lim.law(DESIGNS["li2"]) == "back_calculation" and lim.law(DESIGNS["l2"]) == "clamp"
    assert model_from_dict(_duffing(max=8.0, anti_windup="clamp")).input_limits["u"].law(DESIGNS["li2"]) == "clamp"
    both = model_from_dict(_duffing(min=-3, max=8, rate_max=100, anti_windup="back_calculation",
                                    tracking_time=0.2)).input_limits["u"]
    assert (both.min, both.max, both.rate_max, both.anti_windup, both.tracking_time) == \
        (-3.0, 8.0, 100.0, "back_calculation", 0.2)
    # the dict round trip keeps them; a model without limits has none (and its dict no key)
    assert model_from_dict(model_from_dict(_duffing(max=8.0)).to_dict()).input_limits["u"] == lim
    assert builtin_model().input_limits == {}
    assert set(builtin_model().to_dict()["inputs"]["u"]) == {"unit", "description"}


@pytest.mark.parametrize("limits, field, words", [
    (dict(min=8.0, max=8.0), "inputs.u.min", "must be below max"),
    (dict(min=9.0, max=8.0), "inputs.u.min", "must be below max"),
    (dict(max=math.inf), "inputs.u.max", "finite"),
    (dict(min=math.nan), "inputs.u.min", "finite"),
    (dict(max="8"), "inputs.u.max", "expected a number"),
    (dict(max=8.0, anti_windup="windup"), "inputs.u.anti_windup", "unknown value 'windup'"),
    (dict(max=8.0, rate_max=0.0), "inputs.u.rate_max", "positive"),
    (dict(anti_windup="clamp"), "inputs.u.anti_windup", "needs a limit"),
    (dict(max=8.0, anti_windup="clamp", tracking_time=0.1), "inputs.u.tracking_time", "back_calculation"),
    (dict(max=8.0, anti_windup="back_calculation", tracking_time=-1.0), "inputs.u.tracking_time", "positive"),
])
def test_bad_limits_name_the_field(limits, field, words):
    with pytest.raises(ModelError) as err:
        model_from_dict(_duffing(**limits))
    text = str(err.value)
    assert field in text and words in text and "\n" not in text


def test_limit_on_an_unknown_input():
    data = _duffing()
    data["inputs"]["v"] = {"max": 1.0}
    with pytest.raises(ModelError) as err:
        model_from_dict(data)
    assert "inputs.v.max" in str(err.value) and "unknown input" in str(err.value)


def test_cli_one_line_exit_2(tmp_path, capsys):
    import importlib.resources
    text = importlib.resources.files("generator.model").joinpath(f"{BUILTIN_MODEL_NAME}.toml").read_text()
    text = text.replace('[inputs.u]\n', '[inputs.u]\nmin = 9.0\nmax = 8.0\n')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert cli_main(["synthesize", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "inputs.u.min" in err[0] and "bad.toml" in err[0]
    assert not (tmp_path / "out").exists()


def test_steady_state_warning():
    from generator.experiment.cases import experiment_plan
    from generator.experiment.saturation import saturation_warnings, steady_state_input
    data = _duffing(max=8.0)
    data["experiment"] = {"stop_time": 20.0, "step_size": 1e-3, "reference": "step:0:1.5:5",
                          "cases": {"d0": {"disturbance": "constant:0"}, "d6": {"disturbance": "constant:6"}}}
    plant = model_from_dict(data)
    # u_ss = k1 r + k2 r^3 - d (Duffing at rest at y = r)
    assert steady_state_input(plant, [1.5], [0.0])[0] == pytest.approx(0.5 * 1.5 + 5 * 1.5 ** 3, rel=1e-9)
    messages = saturation_warnings(plant, experiment_plan(plant))
    assert len(messages) == 2 and "case d0" in messages[0] and "inputs.u.max" in messages[0]
    assert "u = 17.62" in messages[0] and "u = 11.62" in messages[1]
    data["experiment"]["reference"] = "step:0:0.5:5"       # u_ss = -5.1 and 0.875: within
    assert saturation_warnings(model_from_dict(data), experiment_plan(model_from_dict(data))) == []


def test_guarantee_says_not_while_saturated():
    from generator.synthesis.design import design_controller
    inc, _, _ = design_controller(model_from_dict(_duffing(max=8.0)), "li2", check=False)
    saturation = ("u <= 8 N, anti-windup back_calculation (the li2 default: the integrated output "
                  "pulled back to the limit with time constant T_t, T_t = 0.05 s)")
    assert f"not while an actuator saturates ({saturation})" in inc.guarantee.text()
    assert inc.guarantee.to_json()["saturation"] == saturation
    clamp, _, _ = design_controller(model_from_dict(_duffing(max=8.0, anti_windup="clamp")), "li2", check=False)
    assert clamp.guarantee.to_json()["saturation"].startswith("u <= 8 N, anti-windup clamp (the integrator's")
    plain, _, _ = design_controller(builtin_model(), "li2", check=False)
    assert "saturates" not in plain.guarantee.text() and "saturation" not in plain.guarantee.to_json()
