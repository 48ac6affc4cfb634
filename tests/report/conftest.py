"""Fixtures of the report tests: one `lpvfmu generate` output (both designs, a short run of the
paper's experiment) and one small campaign on it, made once per session."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest

from generator.cli import main

#: the paper's experiment, shortened (the step at 5 s, 3 s after it; a coarser step): the
#: report shows whatever the runs measured, which is what these tests compare
GENERATE_ARGS = ("--stop-time", "8", "--step-size", "2e-3")


@pytest.fixture(scope="session")
def generated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report_generate")
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(["generate", "--out", str(out), *GENERATE_ARGS])
    assert code in (0, 1), code          # 1: the shortened experiment may miss the paper's claim
    assert (out / "report.html").is_file()
    return out


@pytest.fixture(scope="session")
def campaigned(generated, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report_campaign") / "camp"
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(["campaign", "--fmus", str(generated), "--design", "li2", "--pairs", "2",
                     "--workers", "1", "--stop-time", "4", "--no-progress", "--out", str(out)])
    assert code in (0, 1), code
    return out
