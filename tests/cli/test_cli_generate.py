"""`lpvfmu generate`: a failed verification writes no FMUs unless --force, which labels them."""

from __future__ import annotations

import json

import pytest

from generator.cli import main
from generator.synthesis.verify import Verification


@pytest.fixture
def failing_verification(monkeypatch):
    monkeypatch.setattr(Verification, "passed", property(lambda self: False))


def test_failed_verification_writes_nothing(tmp_path, capsys, failing_verification):
    out = tmp_path / "out"
    code = main(["generate", "--design", "l2", "--no-check", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1
    assert "verification of l2 failed" in err and "no FMUs written" in err
    assert not out.exists() or list(out.iterdir()) == []


@pytest.mark.slow
def test_force_writes_the_unverified_set_labelled(tmp_path, capsys, failing_verification):
    out = tmp_path / "out"
    code = main(["generate", "--design", "l2", "--no-check", "--force", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "--force" in err and "unverified" in err
    # the FMUs, the JSON and the report page with its frozen-rho figures (design/)
    assert sorted(p.name for p in out.iterdir()) == [
        "design", "duffing_l2_controller.fmu", "duffing_l2_controller.json", "duffing_plant.fmu",
        "report.html"]
    data = json.loads((out / "duffing_l2_controller.json").read_text())
    assert data["verification"]["passed"] is False
