"""The CLI alone names flags: a library option error (field) is printed with its flag."""

from __future__ import annotations

import pytest

from generator import cli
from generator.cli import main
from generator.errors import OptionError, RunOptionError


@pytest.mark.parametrize("argv, line", [
    (["simulate", "--plant", "p.fmu", "--controller", "c.fmu", "--stop-time", "1.0005"],
     "lpvfmu: error: --stop-time 1.0005 / --step-size 0.001: stop time 1.0005 s must be a "
     "multiple (>= 10) of the step size 0.001 s"),
    (["export", "ssp", "--stop-time", "0.005"],
     "lpvfmu: error: --stop-time 0.005 / --step-size 0.001: stop time 0.005 s must be a "
     "multiple (>= 10) of the step size 0.001 s"),
])
def test_the_cli_names_the_flag_and_writes_nothing(capsys, tmp_path, argv, line):
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [line]
    assert not out.exists()


def test_the_cli_maps_a_library_field_to_its_flag():
    assert cli._message(RunOptionError("step_size", "step size must be positive, got -1")) == \
        "--step-size: step size must be positive, got -1"
    assert cli._message(OptionError("fmus_dir", "'x' is not a folder")) == "--fmus: 'x' is not a folder"
    assert cli._message(OptionError("fmi_version", "FMI 4")) == "--fmi: FMI 4"
