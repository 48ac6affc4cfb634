"""`lpvfmu synthesize` through generator.cli.main: the acceptance commands, and bad input -- each
one line on stderr, exit code 2, no traceback, nothing written in --out."""

import json
import re
import sys
import warnings

import cvxpy as cp
import pytest
from testkit import EXAMPLES

from generator import cli
from generator.cli import main

DUFFING = (EXAMPLES / "duffing.toml").read_text()
PAPER_GAMMA = {"l2": 0.906, "li2": 0.982}
# cheap settings for the runs that only exercise the CLI (~0.5 s instead of ~1.5 s + verification)
CHEAP = ["--design", "l2", "--lyapunov", "constant", "--points", "vertices"]


def _edit(old: str, new: str, text: str = DUFFING) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.fixture(autouse=True)
def cli_streams(monkeypatch):
    """Let capsys see what a terminal would.

    * cli.print_design's default `file=sys.stdout` is bound at import time, before capsys swaps
      sys.stdout (notes/requests.md); file=None makes print() use the current sys.stdout.
    * pytest records warnings itself; show them the way Python does outside pytest (through
      warnings.formatwarning, which the CLI sets to its one-line format).
    """
    monkeypatch.setattr(cli.print_design, "__defaults__", (None,))

    def show(message, category, filename, lineno, file=None, line=None):
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))
    monkeypatch.setattr(warnings, "showwarning", show)


def run(capsys, argv):
    rc = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


# ------------------------------------------------------------------------------- good runs
@pytest.mark.parametrize("design", ["l2", "li2"])
def test_paper_preset_on_the_builtin_model(capsys, tmp_path, design):
    out_dir = tmp_path / "out"
    rc, out, err = run(capsys, ["synthesize", "--design", design, "--preset", "paper",
                                "--out", str(out_dir)])
    assert rc == 0, out + err
    assert err == ""
    gamma = float(re.search(r"gamma = ([0-9.]+)", out).group(1))
    # the eliminated, scaled LMIs reach a lower gamma than the paper's (feasible for the full LMIs,
    # verified): at most the paper's figure, and not more than 8 % below it
    assert 0.92 * PAPER_GAMMA[design] <= gamma <= PAPER_GAMMA[design]
    assert "guarantee: " in out and "verification on 41 scheduling points" in out
    assert "FAIL" not in out and re.search(r"info fastest frozen controller pole +-[0-9.e+]+ rad/s", out)
    # the printout is honest: every check line is pass, FAIL, info or warn, none reads 'ok'
    lines = out.split("scheduling points")[1].splitlines()[1:]
    states = [line.split()[0] for line in lines if line.startswith("  ")]
    assert states and set(states) <= {"pass", "info", "warn"} and " ok " not in out
    # the paper's options (no coupling margin) put a controller pole near -2.5e5 rad/s, far above
    # the 2.9 rad/s where W1 crosses 1: the verification says so (the default preset does not)
    assert re.search(r"warn controller pole within 100x the W1 crossover +fastest pole "
                     r"-2\.[56][0-9]*e\+05 rad/s = [0-9]+x the 2\.9 rad/s", out)
    path = out_dir / f"duffing_{design}_controller.json"
    assert f"wrote {path}" in out
    data = json.loads(path.read_text())
    assert data["design"] == design and data["preset"] == "paper"
    assert data["gamma"] == pytest.approx(gamma, abs=5e-5)


def test_rate_bounded_design_from_the_cli(capsys, tmp_path):
    rc, out, _ = run(capsys, ["synthesize", "--design", "l2", "--preset", "paper", "--lyapunov",
                              "affine_x", "--rate-bound", "1", "--out", str(tmp_path)])
    assert rc == 0, out
    assert "|d rho_i/dt| <= 1" in out
    data = json.loads((tmp_path / "duffing_l2_controller.json").read_text())
    assert data["options"]["rate_bound"] == 1.0 and data["options"]["lyapunov"] == "affine_x"
    assert data["gamma"] == pytest.approx(1.05, rel=0.02)


def test_model_file_argument(capsys, tmp_path):
    rc, out, _ = run(capsys, ["synthesize", str(EXAMPLES / "pendulum.toml"), *CHEAP,
                              "--out", str(tmp_path)])
    assert rc == 0, out
    assert (tmp_path / "pendulum_l2_controller.json").is_file()


def test_help(capsys):
    with pytest.raises(SystemExit) as info:
        main(["synthesize", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for option in ("--design", "--preset", "--out", "--lyapunov", "--rate-bound", "--points",
                   "--grid-points", "--coupling"):
        assert option in out


# -------------------------------------------------------------------------------- bad input
BAD_MODELS = {
    "malformed TOML": (_edit("k1 = 0.5", "k1 = = 0.5"), r"malformed TOML"),
    "unknown key": (_edit('derivative = "x2"', 'derivativ = "x2"'),
                    r"unknown key 'derivativ' \(did you mean 'derivative'\?\)"),
    "missing field": (_edit("W1 = { num = [0.5012, 2.506], den = [1.0, 2.506e-4] }\n", ""),
                      r"generalized_plant\.W1'?: missing required field"),
    "undeclared symbol": (_edit("k2*x1**3", "k9*x1**3"), r"undeclared symbol 'k9'"),
    "__import__": (_edit('derivative = "x2"', "derivative = \"__import__('os')\""),
                   r"states\.x1\.derivative': unknown function '__import__'"),
    "attribute access": (_edit('derivative = "x2"', 'derivative = "x2.real"'),
                         r"attribute access is not allowed"),
    "lambda": (_edit('derivative = "x2"', 'derivative = "(lambda: x2)()"'),
               r"lambda expressions are not allowed"),
    "C keyword": (_edit("k1 = 0.5", "k1 = 0.5\nint = 2.0"), r"'int' is a C keyword"),
    "not a C identifier": (_edit("k1 = 0.5", 'k1 = 0.5\n"k-1" = 2.0'), r"not a valid C identifier"),
    "reserved prefix": (_edit("k1 = 0.5", "k1 = 0.5\nfmi2Value = 2.0"), r"reserved prefix 'fmi'"),
    "math.h name": (_edit("k1 = 0.5", "k1 = 0.5\nsqrt = 2.0"), r"reserved \(a math\.h name\)"),
    "unmeasured scheduling map": (_edit('map = "y**2"', 'map = "x2**2"'),
                                  r"scheduling map uses 'x2', which is not a measured output"),
    "inverted range": (_edit("range = [0.0, 2.0]", "range = [2.0, 0.0]"), r"inverted range"),
    "empty range": (_edit("range = [0.0, 2.0]", "range = [1.0, 1.0]"), r"empty range"),
    "improper weight": (_edit("W2 = { num = [10.0, 800.0], den = [1.0, 8.0e4] }",
                              "W2 = { num = [1.0, 10.0, 800.0], den = [1.0, 8.0e4] }"),
                        r"improper weight: numerator degree 2 > denominator degree 1"),
    "unschedulable Jacobian": (_edit("- d*x2 + u", "- d*x2 - x2**3 + u"),
                               r"x2 is not measured, but the l2 embedding's A\[1,1\] depends on it: "
                               r"declare an output that reads it"),
    "infeasible": (_edit('[inputs.u]', '[states.x3]\nderivative = "x3"\n\n[inputs.u]'),
                   r"not stabilizable at rho = \[0\]: its mode at s = 1 \(mostly state 'x3'\)"),
}


@pytest.mark.parametrize("case", list(BAD_MODELS))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(capsys, tmp_path, case):
    text, pattern = BAD_MODELS[case]
    model = tmp_path / "model.toml"
    model.write_text(text)
    out_dir = tmp_path / "out"
    rc, out, err = run(capsys, ["synthesize", str(model), *CHEAP, "--out", str(out_dir)])
    assert rc == 2, (case, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lpvfmu: error: "), err
    assert re.search(pattern, lines[0]), lines[0]
    # a model-file error names the file
    if case not in ("infeasible",):
        assert str(model) in lines[0]
    assert not out_dir.exists()


def test_bad_option_combination_is_one_line_exit_2(capsys, tmp_path):
    out_dir = tmp_path / "out"
    rc, _, err = run(capsys, ["synthesize", "--rate-bound", "1", "--out", str(out_dir)])
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "supports nu = 0 only" in err and not out_dir.exists()


def test_missing_model_file(capsys, tmp_path):
    rc, _, err = run(capsys, ["synthesize", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "cannot read model file" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- solver 'inaccurate' status
def _inaccurate_solver(monkeypatch, gamma_factor=1.0):
    """clarabel's solution, reported as 'optimal_inaccurate' (optionally with gamma lowered)."""
    original = cp.Problem.solve

    def solve(self, *args, **kwargs):
        value = original(self, *args, **kwargs)
        self._status = cp.OPTIMAL_INACCURATE
        for v in self.variables():
            if v.name() == "z":              # the decision vector; z[0] is gamma
                z = v.value.copy()
                z[0] *= gamma_factor
                v.value = z
        return value
    monkeypatch.setattr(cp.Problem, "solve", solve)


def test_inaccurate_status_warns_and_the_verification_accepts(capsys, tmp_path, monkeypatch):
    _inaccurate_solver(monkeypatch)
    rc, out, err = run(capsys, ["synthesize", *CHEAP, "--out", str(tmp_path)])
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lpvfmu: warning: ")
    assert "optimal_inaccurate" in lines[0] and "verification decides" in lines[0]
    assert rc == 0 and "FAIL" not in out
    assert (tmp_path / "duffing_l2_controller.json").is_file()


def test_inaccurate_status_warns_and_the_verification_rejects(capsys, tmp_path, monkeypatch):
    _inaccurate_solver(monkeypatch, gamma_factor=0.9)
    rc, out, err = run(capsys, ["synthesize", *CHEAP, "--out", str(tmp_path)])
    assert len(err.strip().splitlines()) == 1 and "optimal_inaccurate" in err
    assert rc == 1
    assert re.search(r"FAIL frozen Hinf <= gamma", out)
