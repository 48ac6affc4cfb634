"""Every combination of design, options and model features that cannot run is refused before
any synthesis, with every reason and its fix: li2x (or --sampled) with actuator limits."""

from __future__ import annotations

import copy
import time

import pytest
from testkit import EXAMPLES

from generator.cli import main
from generator.errors import SynthesisError
from generator.model import builtin_model, model_from_dict
from generator.synthesis.design import design_controller, design_controllers, unsupported


def _limited():
    data = copy.deepcopy(builtin_model().to_dict())
    data["inputs"]["u"].update(max=8.0)
    return model_from_dict(data, source="duffing u <= 8")


def test_li2x_with_limits_is_refused_before_synthesis():
    plant = _limited()
    t0 = time.perf_counter()
    with pytest.raises(SynthesisError) as err:
        design_controller(plant, "li2x")
    elapsed = time.perf_counter() - t0
    assert elapsed < 2.0, elapsed            # no LMI was solved (li2x's alone take ~10 s)
    text = str(err.value)
    assert "field 'inputs.u.max'" in text and "li2x" in text and "fix: --design li2" in text


def test_every_reason_at_once():
    plant = _limited()
    with pytest.raises(SynthesisError) as err:
        design_controllers(plant, ["li2", "li2x"], workers=1, sampled=True, step_size=1e-3)
    assert "--sampled" in str(err.value)
    with pytest.raises(SynthesisError) as err:
        design_controllers(plant, ["l2", "li2x"], workers=1)
    assert "li2x" in str(err.value)


def test_supported_combinations_have_no_reason():
    plant, plain = _limited(), builtin_model()
    from generator.designs import DESIGNS
    assert unsupported(plant, DESIGNS["li2"]) == [] and unsupported(plant, DESIGNS["l2"]) == []
    assert all(unsupported(plain, d) == [] for d in DESIGNS.values())
    assert unsupported(plant, DESIGNS["li2"], sampled=True)


def test_cli_refuses_li2x_with_limits(tmp_path, capsys):
    text = (EXAMPLES / "duffing.toml").read_text().replace('[inputs.u]\n', '[inputs.u]\nmax = 8.0\n', 1)
    assert "max = 8.0" in text
    model = tmp_path / "limited.toml"
    model.write_text(text)
    t0 = time.perf_counter()
    code = main(["generate", str(model), "--design", "li2x", "--out", str(tmp_path / "out")])
    assert time.perf_counter() - t0 < 2.0
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("lpvfmu: error:"), err
    assert "inputs.u.max" in err[0] and "fix:" in err[0]
    assert not (tmp_path / "out").exists()


def test_generate_all_skips_li2x_with_limits_and_both_is_an_alias(tmp_path, capsys):
    """--design all (the default) on a model with limits that declares li2x: li2x is left out
    with a warning naming the reason, the others are built; 'both' says it means 'all'."""
    import warnings as _warnings
    text = (EXAMPLES / "duffing.toml").read_text().replace('[inputs.u]\n', '[inputs.u]\nmax = 8.0\n', 1)
    model = tmp_path / "limited.toml"
    model.write_text(text)
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always")
        code = main(["generate", str(model), "--design", "both", "--no-check", "--out", str(tmp_path / "out"),
                     "--lyapunov", "constant", "--points", "vertices"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "note: --design both means every design the model declares: --design all" in out
    assert any("design li2x skipped" in str(w.message) and "inputs.u.max" in str(w.message) for w in caught)
    written = sorted(p.name for p in (tmp_path / "out").glob("*_controller.fmu"))
    assert written == ["duffing_l2_controller.fmu", "duffing_li2_controller.fmu"]
