"""Numeric synthesis options through `lpvfmu synthesize` (issue 9): non-finite or out-of-range
values and a grid too large to solve are one error line, exit code 2, before any synthesis and
with nothing written."""

import time

import pytest

from generator.cli import main


@pytest.mark.parametrize("argv, message", [
    # non-finite numbers stop at the command line (the library's own check: test_synthesis_failures)
    (["--lyapunov", "affine_x", "--rate-bound", "nan"], "argument --rate-bound: expected a finite number, got 'nan'"),
    (["--lyapunov", "affine_x", "--rate-bound", "inf"], "argument --rate-bound: expected a finite number, got 'inf'"),
    (["--rate-bound", "nan"], "argument --rate-bound: expected a finite number, got 'nan'"),
    (["--coupling", "nan"], "argument --coupling: expected a finite number, got 'nan'"),
    (["--coupling=-inf"], "argument --coupling: expected a finite number, got '-inf'"),
    (["--lyapunov", "affine_x", "--rate-bound", "1e9"], "rate bound"),
    (["--coupling", "1000"], "coupling"),
    (["--grid-points", "100000"], "100000 LMI points, more than the limit of 1000"),
])
def test_bad_numeric_option(capsys, tmp_path, argv, message):
    out_dir = tmp_path / "out"
    t = time.perf_counter()
    rc = main(["synthesize", "--design", "l2", *argv, "--out", str(out_dir)])
    elapsed = time.perf_counter() - t
    out, err = capsys.readouterr()
    assert rc == 2 and "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lpvfmu: error: ") and message in lines[0]
    assert not out_dir.exists()
    assert elapsed < 5.0          # refused before any LMI is built (model loading included)
