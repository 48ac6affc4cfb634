"""`lpvfmu synthesize` with `scheduling = "auto"`: the choice printed and written, and a choice
too large to synthesize refused in one line before any LMI work, nothing written."""

import json

import pytest
from testkit import EXAMPLES

from generator import cli
from generator.cli import main

DUFFING = (EXAMPLES / "duffing.toml").read_text()


@pytest.fixture(autouse=True)
def cli_streams(monkeypatch):
    # print_design binds sys.stdout at import; None lets capsys see the output
    monkeypatch.setattr(cli.print_design, "__defaults__", (None,))


def test_synthesize_prints_and_writes_the_automatic_choice(tmp_path, capsys):
    text = DUFFING.replace('expression = "x1"', 'expression = "x1"\nrange = [-1.0, 1.0]', 1)
    start = text.index("[designs.l2]")
    text = text[:start] + '[designs.li2]\nscheduling = "auto"\n\n' + text[text.index("[experiment]"):]
    model = tmp_path / "auto.toml"
    model.write_text(text)
    code = main(["synthesize", str(model), "--design", "li2", "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert code == 0
    assert "design li2: scheduling chosen automatically (1 variable" in out
    assert "rho1 = y**2  in [-0.05, 1.05]" in out
    data = json.loads((tmp_path / "out" / "duffing_li2_controller.json").read_text())
    assert data["auto_scheduling"]["variables"][0]["map"] == "y**2"


def test_a_choice_beyond_the_synthesis_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["synthesize", str(EXAMPLES / "two_link_arm.toml"), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lpvfmu: error: ")
    assert "needs 8 scheduling variables" in lines[0] and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())
