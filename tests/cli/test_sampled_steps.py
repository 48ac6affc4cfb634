"""`--sampled-steps` (the step sizes of the sampled-data step-size advice): a non-positive or
non-numeric entry is one clear line, exit 2, before any synthesis, nothing written."""

import pytest

from generator.cli import main


@pytest.mark.parametrize("command", ["synthesize", "generate"])
@pytest.mark.parametrize("steps, bad", [("1e-3,0", "'0'"), ("1e-3,-3e-4", "'-3e-4'"),
                                         ("1e-3,inf", "'inf'"), ("1e-3,fast", "'fast'")])
def test_bad_step_list_is_one_clear_error(capsys, tmp_path, command, steps, bad):
    out = tmp_path / "out"
    assert main([command, "--sampled-steps", steps, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lpvfmu: error: argument --sampled-steps")
    assert bad in err[0] and "Traceback" not in err[0]
    assert not out.exists()
