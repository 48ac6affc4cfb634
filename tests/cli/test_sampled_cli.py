"""`--sampled` on the command line: bad input is one clear line, exit 2, nothing written; a
good run writes the JSON that says it is sampled."""

import importlib.resources
import json

import pytest

from generator.cli import main


def _no_experiment_model(tmp_path):
    text = importlib.resources.files("generator.model").joinpath("duffing.toml").read_text()
    path = tmp_path / "m.toml"
    path.write_text(text.split("[experiment]")[0])
    return path


@pytest.mark.parametrize("command", ["synthesize", "generate"])
@pytest.mark.parametrize("argv, expect", [
    (["--step-size", "0"], "argument --step-size: step size must be positive"),
    (["--step-size=-1e-3"], "argument --step-size: step size must be positive"),
    (["--step-size", "nan"], "argument --step-size: expected a finite number"),
    (["--step-size", "inf"], "argument --step-size: expected a finite number"),
    (["--design", "li2x"], "--sampled: design li2x cannot be synthesized for the sampled-data loop"),
])
def test_bad_sampled_input_is_one_clear_error(capsys, tmp_path, command, argv, expect):
    out = tmp_path / "out"
    assert main([command, "--sampled", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lpvfmu: error: ") and expect in err[0], err
    assert "Traceback" not in err[0]
    assert not out.exists()


@pytest.mark.parametrize("command", ["synthesize", "generate"])
def test_sampled_without_a_step_size(capsys, tmp_path, command):
    out = tmp_path / "out"
    assert main([command, str(_no_experiment_model(tmp_path)), "--design", "li2", "--sampled",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--step-size: --sampled needs the FMU's step size" in err[0], err
    assert not out.exists()


def test_synthesize_sampled_writes_a_sampled_json(capsys, tmp_path):
    from generator import load_controller_json
    out = tmp_path / "out"
    assert main(["synthesize", "--design", "li2", "--sampled", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "velocity gain on the one-step difference" in text and "sampled-data loop at h = 1 ms" in text
    path = out / "duffing_li2_controller.json"
    data = json.loads(path.read_text())
    assert data["sampled"] is True and data["step_size"] == 1e-3
    assert data["guarantee_record"]["step"] == 1e-3 and data["verification"]["passed"]
    assert "incremental" not in data["guarantee"].lower()
    inc, realized = load_controller_json(path)
    assert inc.sha256 == data["controller_sha256"] and realized.kind == "sampled"


def test_simulate_at_another_step_is_refused_before_anything_runs(capsys, tmp_path, designs,
                                                                  duffing, built_fmu):
    from generator.fmu.build import build_controller_fmu
    from generator.interop.controller_json import write_controller_json
    inc, realized, report = designs.get("li2", sampled=True, step_size=1e-3, check=False)
    ctrl = build_controller_fmu(realized, duffing, tmp_path / "duffing_li2_controller.fmu")
    write_controller_json(ctrl.with_suffix(".json"), inc, duffing, report.generalized_plant, None)
    out = tmp_path / "run"
    assert main(["simulate", "--plant", str(built_fmu("plant", 2)), "--controller", str(ctrl),
                 "--step-size", "5e-4", "--stop-time", "1", "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["lpvfmu: error: --step-size 0.0005: the controller was synthesized for the "
                   "sampled-data loop at h = 0.001 s and runs at that step only"], err
    assert not out.exists()
