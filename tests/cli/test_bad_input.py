"""The bad-input corpus: every case goes through `generator.cli.main([...])` and must give the
user-error contract -- exit code 2, exactly one stderr line starting ``lpvfmu: error:`` that
names the field or option, no traceback, nothing written in --out (an existing --out keeps
what it had).

Classes (the ids start with the class): toml (structure of the model file), name (the naming
policy, model/names.py), inject (hostile text aimed at Python, C, XML or paths), num (numeric
traps), size (lengths and nesting), opt (every command-line option), fmu (FMUs and controller
files given to simulate/export), interrupt (Ctrl-C: exit 130, nothing half-written).

Almost every case fails before any synthesis; the few that need FMUs share one pendulum set
built once per module (`pendulum_set`).
"""

from __future__ import annotations

import json
import re
import sys
import warnings
from pathlib import Path

import pytest
from testkit import EXAMPLES

from generator import cli
from generator.cli import main
from generator.designs import DESIGNS

DUFFING = (EXAMPLES / "duffing.toml").read_text()
CHEAP = ["--design", "l2", "--lyapunov", "constant", "--points", "vertices"]


def edit(old: str, new: str, text: str = DUFFING) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def add_parameter(line: str) -> str:
    return edit("d = 0.2", f"d = 0.2\n{line}")


# MIMO variant of the Duffing: two measured outputs (for names of the reference inputs r_<y>)
MIMO = edit('[outputs.y]\nexpression = "x1"', '[outputs.y1]\nexpression = "x1"\n\n'
            '[outputs.y2]\nexpression = "x2"').replace('map = "y**2"', 'map = "y1**2"') \
    .replace('map = "y"', 'map = "y1"')


@pytest.fixture(autouse=True)
def cli_streams(monkeypatch):
    """capsys sees what a terminal would (see test_cli_synthesize.cli_streams)."""
    monkeypatch.setattr(cli.print_design, "__defaults__", (None,))

    def show(message, category, filename, lineno, file=None, line=None):
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))
    monkeypatch.setattr(warnings, "showwarning", show)


def snapshot(folder: Path) -> dict:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(folder.rglob("*"))}


#: words of sympy's own printing that no message may show (the model file's syntax only)
SYMPY_INTERNALS = re.compile(r"Integral|lambda_|Piecewise|Symbol\(")


def assert_user_error(capsys, argv, pattern: str, out_dir: Path, *, code: int = 2,
                      prefix: str = "lpvfmu: error: ") -> str:
    """Run the CLI; check the contract; return the error line."""
    before = snapshot(out_dir)
    existed = out_dir.exists()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err, err
    lines = err.strip().splitlines()
    assert rc == code, (rc, out, err)
    assert len(lines) == 1 and lines[0].startswith(prefix), err
    assert re.search(pattern, lines[0]), (pattern, lines[0])
    assert not SYMPY_INTERNALS.search(out + err), (out, err)
    assert out_dir.exists() == existed and snapshot(out_dir) == before, \
        f"{out_dir} changed: {sorted(snapshot(out_dir))}"
    return lines[0]


# ------------------------------------------------------------------------------------------
# model files: (id, TOML text or bytes, regex the error line must match)
# ------------------------------------------------------------------------------------------

MIMO_STATE_R = edit("[states.x1]", '[states.r_y1]\nderivative = "-r_y1"\n\n[states.x1]', MIMO)

MODEL_CASES = [
    # --- TOML structure
    ("toml-malformed", edit("k1 = 0.5", "k1 = = 0.5"), r"\.toml:\d+: malformed TOML"),
    ("toml-not-utf8", DUFFING.encode() + b"\n# \xff\xfe\n", r"not UTF-8 text"),
    ("toml-empty", "", r"field 'model': missing required field"),
    ("toml-duplicate-key", edit("k1 = 0.5", "k1 = 0.5\nk1 = 2.0"), r"malformed TOML"),
    ("toml-unknown-table", DUFFING + "\n[controller]\nx = 1\n", r"field 'controller': unknown key"),
    ("toml-model-not-table", 'model = "duffing"\n' + DUFFING[DUFFING.index("[parameters]"):],
     r"field 'model': expected a table"),
    ("toml-no-name", edit('name = "duffing"\n', ""), r"field 'model\.name': missing required field"),
    ("toml-no-derivative", edit('derivative = "x2"\n', ""),
     r"field 'states\.x1\.derivative': missing required field"),
    ("toml-derivative-list", edit('derivative = "x2"', 'derivative = ["x2"]'),
     r"field 'states\.x1\.derivative': expected an expression string"),
    ("toml-start-string", edit('derivative = "x2"', 'derivative = "x2"\nstart = "0.1"'),
     r"field 'states\.x1\.start': expected a number"),
    ("toml-start-bool", edit('derivative = "x2"', 'derivative = "x2"\nstart = true'),
     r"field 'states\.x1\.start': expected a number"),
    ("toml-state-not-table", edit('[states.x1]\nderivative = "x2"', '[states]\nx1 = "x2"'),
     r"field 'states\.x1': expected a table"),
    ("toml-unknown-key", edit('derivative = "x2"', 'derivativ = "x2"'),
     r"unknown key 'derivativ' \(did you mean 'derivative'\?\)"),
    ("toml-duplicate-name", edit("[inputs.u]", '[inputs.x1]\n\n[inputs.u]'),
     r"field 'inputs\.x1': duplicate name 'x1'"),
    ("toml-no-designs", DUFFING[:DUFFING.index("# Classical L2")], r"field 'designs': missing"),
    ("toml-unknown-design", edit("[designs.l2]", "[designs.l3]"), r"unknown design 'l3'"),
    ("toml-range-length", edit("range = [0.0, 2.0]", "range = [0.0, 1.0, 2.0]"),
     r"field 'designs\.l2\.scheduling\.rho\.range': expected \[lower, upper\]"),
    ("toml-adds-to", edit('adds_to = "u"', 'adds_to = "x1"'),
     r"field 'disturbances\.d_in\.adds_to': adds_to 'x1' is not a control input"),
    ("toml-weight-count", edit("\nW3 = 1.5", "\nW3 = [1.5, 2.0]"),
     r"field 'generalized_plant\.W3': wrong number of weights"),
    ("toml-unstable-weight", edit("den = [1.0, 2.506e-4]", "den = [1.0, -2.506e-4]"),
     r"field 'generalized_plant\.W1\.den': the weight has a pole"),
    ("toml-weight-spec-order", edit("W1 = { num = [0.5012, 2.506], den = [1.0, 2.506e-4] }",
                                    "W1 = { dc_gain = 1e4, crossover = 2.9, hf_gain = 2.0 }"),
     r"field 'generalized_plant\.W1': the gains must be strictly ordered"),
    ("toml-weight-spec-and-num", edit("W1 = { num = [0.5012, 2.506], den = [1.0, 2.506e-4] }",
                                      "W1 = { dc_gain = 1e4, crossover = 2.9, hf_gain = 0.5, "
                                      "num = [1.0] }"),
     r"field 'generalized_plant\.W1\.num': a weight is either num/den or a specification"),
    ("toml-bandwidth", edit("wiring = \"tracking\"", "wiring = \"tracking\"\nbandwidth = -3"),
     r"field 'generalized_plant\.bandwidth': the target closed-loop bandwidth must be"),
    ("toml-embedding-key", edit("[designs.l2]", '[designs.l2.embedding]\n"A(1,0)" = "rho"\n\n[designs.l2]'),
     r"is not of the form M\[i,j\]"),
    ("toml-embedding-range", edit("[designs.l2]", '[designs.l2.embedding]\n"A[5,0]" = "rho"\n\n[designs.l2]'),
     r"embedding entry 'A\[5,0\]' is out of range"),
    # --- names (model/names.py)
    ("name-c-keyword", add_parameter("int = 2.0"), r"field 'parameters\.int': name 'int' is a C keyword"),
    ("name-not-identifier", add_parameter('"k-1" = 2.0'), r"not a valid C identifier"),
    ("name-unicode", add_parameter('"k\u00e9" = 2.0'), r"not a valid C identifier"),
    ("name-digit-first", add_parameter('"1k" = 2.0'), r"not a valid C identifier"),
    ("name-prefix-fmi", add_parameter("fmi2Real = 2.0"), r"reserved prefix 'fmi'"),
    ("name-prefix-FMI", add_parameter("FMI3_Export = 2.0"), r"reserved prefix 'FMI'"),
    ("name-prefix-vr", add_parameter("vr_x1 = 2.0"), r"reserved prefix 'vr_'"),
    ("name-prefix-underscore", add_parameter("_k = 2.0"), r"reserved prefix '_'"),
    ("name-math-h", add_parameter("sqrt = 2.0"), r"reserved \(a math\.h name\)"),
    ("name-include-guard", add_parameter("LPVFMU_MODEL_H = 2.0"),
     r"'LPVFMU_MODEL_H' is reserved \(it starts with the reserved prefix 'LPVFMU_'\)"),
    ("name-python-keyword", add_parameter("lambda = 2.0"), r"'lambda' is a Python keyword"),
    ("name-numeric-module", add_parameter("numpy = 2.0"), r"'numpy' is reserved \(used by the numeric"),
    ("name-state-start", add_parameter("x1_start = 2.0"),
     r"field 'parameters\.x1_start': name 'x1_start' is reserved \(the plant FMU's parameter"),
    ("name-solver-rtol", add_parameter("solver_rtol = 2.0"), r"'solver_rtol' is reserved \(a variable"),
    ("name-xk0", add_parameter("xk0_1 = 2.0"), r"'xk0_1' is reserved \(the controller FMU"),
    ("name-rho-clipped", edit("[designs.l2]\nscheduling = { rho =", "[designs.l2]\nscheduling = { rho_clipped ="),
     r"field 'designs\.l2\.scheduling\.rho_clipped': name 'rho_clipped' is reserved"),
    ("name-time", edit("[inputs.u]", "[inputs.time]\n\n[inputs.u]"), r"'time' is reserved"),
    ("name-reference-r", edit("[disturbances.d_in]", "[disturbances.r]").replace("d_in", "r"),
     r"name 'r' is reserved"),
    ("name-mimo-r_y1", MIMO_STATE_R,
     r"\.toml:\d+: field 'states\.r_y1': name 'r_y1' is reserved \(the controller FMU's reference "
     r"input for measured output 'y1'\)"),
    ("name-siso-r_y", add_parameter("r_y = 2.0"), r"'r_y' is reserved \(the controller FMU's reference"),
    ("name-too-long", add_parameter("k" * 64 + " = 2.0"), r"longer than 63 characters"),
    # --- hostile text: Python, C, XML, paths
    ("inject-import", edit('derivative = "x2"', "derivative = \"__import__('os')\""),
     r"field 'states\.x1\.derivative': unknown function '__import__'"),
    ("inject-import-system", edit('derivative = "x2"', "derivative = \"__import__('os').system('touch PWNED')\""),
     r"field 'states\.x1\.derivative': attribute access is not allowed"),
    ("inject-eval-builtin", edit('derivative = "x2"', "derivative = \"eval('x2')\""), r"unknown function 'eval'"),
    ("inject-exec", edit('derivative = "x2"', "derivative = \"exec('import os')\""), r"unknown function 'exec'"),
    ("inject-dunder-attr", edit('derivative = "x2"', 'derivative = "x2.__class__"'),
     r"attribute access is not allowed"),
    ("inject-lambda", edit('derivative = "x2"', 'derivative = "(lambda: x2)()"'), r"lambda expressions"),
    ("inject-comprehension", edit('derivative = "x2"', 'derivative = "[x2 for _ in (1,)][0]"'),
     r"(subscripts|comprehensions|lists) .*not allowed"),
    ("inject-string", edit('derivative = "x2"', "derivative = \"'x2'\""), r"strings are not allowed"),
    ("inject-walrus", edit('derivative = "x2"', 'derivative = "(k := x2)"'), r"assignment expressions"),
    ("inject-c-statement", edit('derivative = "x2"', 'derivative = "x2; system(0)"'),
     r"invalid expression syntax"),
    ("inject-c-comment-expr", edit('derivative = "x2"', 'derivative = "x2 /* */ + 1"'),
     r"invalid expression syntax"),
    ("inject-desc-newline-c", edit('description = "position"',
                                   'description = "pos */\\n__attribute__((constructor)) void f(void){}\\n/*"'),
     r"field 'states\.x1\.description': control or non-printable character U\+000A \(line feed\)"),
    ("inject-desc-cr", edit('description = "position"', 'description = "pos\\rition"'),
     r"U\+000D \(carriage return\)"),
    ("inject-desc-nul", edit('description = "position"', 'description = "pos\\u0000"'), r"U\+0000"),
    ("inject-desc-escape", edit('description = "position"', 'description = "\\u001b[31mred"'), r"U\+001B"),
    ("inject-desc-del", edit('description = "position"', 'description = "pos\\u007f"'), r"U\+007F"),
    ("inject-desc-bidi", edit('description = "position"', 'description = "abc\\u202edef"'),
     r"U\+202E \(right-to-left override\)"),
    ("inject-desc-line-separator", edit('description = "position"', 'description = "a\\u2028b"'),
     r"U\+2028"),
    ("inject-model-desc-tab", edit('description = "Duffing', 'description = "\\tDuffing'),
     r"field 'model\.description': control or non-printable character U\+0009 \(tab\)"),
    ("inject-unit-xml", edit('unit = "m"', 'unit = "m\\n<x/>"'),
     r"field 'states\.x1\.unit': control or non-printable character U\+000A"),
    ("inject-name-xml", add_parameter('"k</ScalarVariable>" = 1.0'), r"not a valid C identifier"),
    ("inject-name-quote", add_parameter('"k\\"" = 1.0'), r"not a valid C identifier"),
    ("inject-model-name-path", edit('name = "duffing"', 'name = "../../tmp/evil"'),
     r"field 'model\.name': name '\.\./\.\./tmp/evil' is not a valid C identifier"),
    ("inject-model-name-c-comment", edit('name = "duffing"', 'name = "d*/x"'),
     r"field 'model\.name': .*not a valid C identifier"),
    # --- numeric traps (after parameter substitution and on the embedding's samples)
    ("num-k2-1e308", edit("k2 = 5.0", "k2 = 1e308"),
     r"field 'states\.x2\.derivative': .* is -?inf at x1 ="),
    ("num-sqrt-state", edit('derivative = "x2"', 'derivative = "x2 + sqrt(x1)"'),
     r"field 'states\.x1\.derivative': .*sqrt\(x1\).* is nan"),
    ("num-cube-root", edit('derivative = "x2"', 'derivative = "x2 + x1**(1/3)"'),
     r"field 'states\.x1\.derivative': .* is nan"),
    ("num-log-state", edit('derivative = "x2"', 'derivative = "x2 + log(x1)"'),
     r"field 'states\.x1\.derivative': der\(x1\) is (-oo|zoo) at x = 0"),
    ("num-mass-zero", edit("m = { value = 1.0, positive = true }", "m = 0.0"),
     r"\.toml:\d+: field 'states\.x2\.derivative': the expression is infinite, undefined or not "
     r"real with the parameter values \(m = 0\)"),
    ("num-map-sqrt", edit('map = "y**2"', 'map = "sqrt(y)"'),
     r"field 'designs\.l2\.scheduling\.rho\.map': scheduling variable rho = sqrt\(x1\) is nan"),
    ("num-map-over-zero-param", add_parameter("c0 = 0.0").replace('map = "y**2"', 'map = "y**2/c0"'),
     r"field 'designs\.l2\.scheduling\.rho\.map': .*\(c0 = 0\)"),
    ("num-pole-at-origin", edit('derivative = "x2"', 'derivative = "x2 + 1/x1"'),
     r"field 'states\.x1\.derivative': der\(x1\) is zoo at x = 0"),
    ("num-parameter-nan", edit("k1 = 0.5", "k1 = nan"), r"field 'parameters\.k1': expected a finite number"),
    ("num-parameter-inf", edit("k1 = 0.5", "k1 = inf"), r"field 'parameters\.k1': expected a finite number"),
    ("num-start-inf", edit('derivative = "x2"', 'derivative = "x2"\nstart = -inf'),
     r"field 'states\.x1\.start': expected a finite number"),
    ("num-range-inf", edit("range = [0.0, 2.0]", "range = [0.0, inf]"), r"range\[1\]': expected a finite"),
    ("num-weight-nan", edit("\nW3 = 1.5", "\nW3 = nan"), r"field 'generalized_plant\.W3': expected a finite"),
    ("num-literal-overflow", edit('derivative = "x2"', 'derivative = "1e400*x2"'), r"number out of range"),
    ("num-tower", edit('derivative = "x2"', 'derivative = "10**10**10*x2"'), r"number out of range"),
    ("num-big-exponent", edit('derivative = "x2"', 'derivative = "x2**1000"'), r"exponent 1000 is too large"),
    ("num-zero-power", edit('derivative = "x2"', 'derivative = "0**-1*x2"'), r"0 raised to a non-positive"),
    ("num-division-by-zero", edit('derivative = "x2"', 'derivative = "x2/0"'), r"division by zero"),
    ("num-negative-root", edit('derivative = "x2"', 'derivative = "(-8)**(1/3)*x2"'),
     r"negative number raised to a fractional power"),
    ("num-huge-int-literal", edit('derivative = "x2"', f'derivative = "{"9" * 400}*x2"'),
     r"number out of range"),
    ("num-huge-product", edit('derivative = "x2"', 'derivative = "10**300*10**300*x2"'),
     r"number out of range"),
    # --- sizes
    ("size-long-expression", edit('derivative = "x2"', f'derivative = "{"+".join(["x2"] * 4000)}"'),
     r"expression is longer than 10000 characters"),
    ("size-deep-nesting", edit('derivative = "x2"', f'derivative = "{"(" * 300}x2{")" * 300}"'),
     r"field 'states\.x1\.derivative': (invalid expression syntax|expression is nested too deeply)"),
    ("size-long-description", edit('description = "position"', f'description = "{"p" * 1001}"'),
     r"field 'states\.x1\.description': text is longer than 1000 characters"),
]


@pytest.mark.parametrize("case, text, pattern", MODEL_CASES, ids=[c[0] for c in MODEL_CASES])
def test_bad_model_file(capsys, tmp_path, monkeypatch, case, text, pattern):
    monkeypatch.chdir(tmp_path)          # PWNED would appear here if an expression ran
    model = tmp_path / "model.toml"
    model.write_bytes(text if isinstance(text, bytes) else text.encode())
    out_dir = tmp_path / "out"
    line = assert_user_error(capsys, ["synthesize", model, *CHEAP, "--out", out_dir], pattern,
                             out_dir)
    assert str(model) in line            # a model-file error names the file
    assert not (tmp_path / "PWNED").exists()


GENERATE_CASES = [c for c in MODEL_CASES if c[0] in (
    "name-mimo-r_y1", "inject-desc-newline-c", "num-k2-1e308", "num-mass-zero")]


@pytest.mark.parametrize("case, text, pattern", GENERATE_CASES, ids=[c[0] for c in GENERATE_CASES])
def test_generate_fails_on_the_same_models_writing_nothing(capsys, tmp_path, case, text, pattern):
    model = tmp_path / "model.toml"
    model.write_text(text)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "earlier.txt").write_text("an earlier run\n")
    assert_user_error(capsys, ["generate", model, "--no-check", "--out", out_dir], pattern, out_dir)


# paths: the model file's own name is hostile text too
@pytest.mark.parametrize("name", ["a*b c.toml", "*/ x.toml", "sp ace/\u00e9t\u00e9 m.toml"],
                         ids=["inject-path-star-space", "inject-path-comment", "inject-path-unicode"])
def test_model_path_with_special_characters_is_named_exactly(capsys, tmp_path, name):
    model = tmp_path / name
    model.parent.mkdir(parents=True, exist_ok=True)
    model.write_text(edit("k1 = 0.5", "k1 = = 0.5"))
    out_dir = tmp_path / "out"
    line = assert_user_error(capsys, ["synthesize", model, *CHEAP, "--out", out_dir],
                             r"malformed TOML", out_dir)
    assert line.startswith(f"lpvfmu: error: {model}:")


def test_missing_model_file_with_special_characters(capsys, tmp_path):
    model = tmp_path / "no such*model.toml"
    assert_user_error(capsys, ["synthesize", model, "--out", tmp_path / "out"],
                      re.escape(str(model)) + r": cannot read model file", tmp_path / "out")


# ------------------------------------------------------------------------------------------
# command-line options: each rejected before any work
# ------------------------------------------------------------------------------------------

@pytest.fixture
def no_work(monkeypatch):
    """Any synthesis, build or co-simulation fails the test: the options are checked first."""
    import generator.synthesis.design as design
    import generator.workflow as workflow

    def forbidden(*_a, **_k):
        raise AssertionError("work started before the options were checked")
    monkeypatch.setattr(design, "design_controller", forbidden)
    monkeypatch.setattr(workflow, "build_fmus", forbidden)
    monkeypatch.setattr("generator.experiment.runs.simulate", forbidden)
    monkeypatch.setattr("generator.interop.exports.export_loop", forbidden)


SIM = ["simulate", "--plant", "p.fmu", "--controller", "c.fmu", "--no-progress"]

OPTION_CASES = [
    ("opt-no-command", [], r"the following arguments are required: COMMAND"),
    ("opt-unknown-command", ["frobnicate"], r"invalid choice: 'frobnicate'"),
    ("opt-unknown-option", ["synthesize", "--frobnicate"], r"unrecognized arguments: --frobnicate"),
    ("opt-design", ["synthesize", "--design", "h2"], r"argument --design: invalid choice: 'h2'"),
    ("opt-preset", ["synthesize", "--preset", "fast"], r"argument --preset: invalid choice"),
    ("opt-lyapunov", ["synthesize", "--lyapunov", "affine_z"], r"argument --lyapunov: invalid choice"),
    ("opt-points", ["synthesize", "--points", "random"], r"argument --points: invalid choice"),
    ("opt-rate-bound-nan", ["synthesize", "--rate-bound", "nan"],
     r"argument --rate-bound: expected a finite number, got 'nan'"),
    ("opt-rate-bound-inf", ["synthesize", "--rate-bound", "inf"], r"argument --rate-bound: expected a finite"),
    ("opt-rate-bound-text", ["synthesize", "--rate-bound", "fast"], r"argument --rate-bound: expected a number"),
    ("opt-coupling-nan", ["synthesize", "--coupling", "nan"], r"argument --coupling: expected a finite"),
    ("opt-coupling-overflow", ["synthesize", "--coupling", "1e999"], r"argument --coupling: expected a finite"),
    ("opt-grid-points-zero", ["synthesize", "--grid-points", "0"], r"argument --grid-points: expected a positive"),
    ("opt-grid-points-float", ["synthesize", "--grid-points", "2.5"], r"argument --grid-points: expected a whole"),
    ("opt-synthesize-out-file", ["synthesize", "--out", "FILE"], r"--out .*FILE: is a file"),
    ("opt-generate-out-file", ["generate", "--out", "FILE"], r"--out .*FILE: is a file"),
    ("opt-generate-out-below-file", ["generate", "--out", "FILE/sub"], r"--out .*'.*FILE' is not a folder"),
    ("opt-generate-step-zero", ["generate", "--step-size", "0"], r"argument --step-size: step size must be positive"),
    ("opt-generate-step-negative", ["generate", "--step-size=-1e-3"], r"step size must be positive"),
    ("opt-generate-stop-negative", ["generate", "--stop-time", "-1"], r"argument --stop-time: stop time must be positive"),
    ("opt-generate-stop-nan", ["generate", "--stop-time", "nan"], r"argument --stop-time: expected a finite"),
    ("opt-generate-stop-1e9", ["generate", "--stop-time", "1e9"],
     r"--stop-time 1e\+09 / --step-size 0\.001: .* communication steps, more than the limit"),
    ("opt-generate-fmi", ["generate", "--fmi", "4"], r"argument --fmi: invalid choice: 4"),
    ("opt-generate-design", ["generate", "--design", "every"], r"argument --design: invalid choice"),
    ("opt-simulate-no-plant", ["simulate", "--controller", "c.fmu", "--out", "o"],
     r"the following arguments are required: --plant"),
    ("opt-simulate-no-out", ["simulate", "--plant", "p.fmu", "--controller", "c.fmu"],
     r"the following arguments are required: --out"),
    ("opt-simulate-mode", [*SIM, "--mode", "newton"], r"argument --mode: invalid choice"),
    ("opt-simulate-step-zero", [*SIM, "--step-size", "0"], r"step size must be positive"),
    ("opt-simulate-stop-1e9", [*SIM, "--stop-time", "1e9"], r"more than the limit"),
    ("opt-simulate-reference", [*SIM, "--reference", "wobble:1"], r"--reference: unknown signal 'wobble:1'"),
    ("opt-simulate-reference-arity", [*SIM, "--reference", "step:0:1"], r"--reference: .*'step' takes 3"),
    ("opt-simulate-reference-nan", [*SIM, "--reference", "step:0:nan:5"], r"--reference: .*must be finite"),
    ("opt-simulate-reference-plain-nan", [*SIM, "--reference", "nan"], r"--reference: signal 'nan': must be finite"),
    ("opt-simulate-disturbance-inf", [*SIM, "--disturbance=-inf"], r"--disturbance: signal '-inf': must be finite"),
    ("opt-simulate-reference-csv", [*SIM, "--reference", "csv:missing.csv"], r"--reference: signal file"),
    ("opt-simulate-disturbance", [*SIM, "--disturbance", "sine:1"], r"--disturbance: .*'sine' takes 2 or 3"),
    ("opt-simulate-out-file", [*SIM, "--out", "FILE"], r"--out .*FILE: is a file"),
    ("opt-export-kind", ["export", "fmu"], r"argument kind: invalid choice: 'fmu'"),
    ("opt-export-stop-zero", ["export", "ssp", "--stop-time", "0"], r"stop time must be positive"),
    ("opt-export-reference", ["export", "ssp", "--reference", "ramp:1"], r"--reference: .*'ramp' takes 4"),
    ("opt-export-out-missing-folder", ["export", "mat", "--out", "nowhere/x.mat"],
     r"--out .*the target folder 'nowhere' does not exist"),
    ("opt-export-out-folder", ["export", "ssp", "--out", "."], r"--out .*is a folder"),
]


@pytest.mark.parametrize("case, argv, pattern", OPTION_CASES, ids=[c[0] for c in OPTION_CASES])
def test_bad_option(capsys, tmp_path, monkeypatch, no_work, case, argv, pattern):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("a regular file\n")
    argv = list(argv)
    if argv and argv[0] in ("synthesize", "generate", "simulate") and "--out" not in argv \
            and case not in ("opt-simulate-no-out",):
        argv += ["--out", "out"]
    out_dir = tmp_path / "out"
    before = snapshot(tmp_path)
    assert_user_error(capsys, argv, pattern, out_dir)
    assert snapshot(tmp_path) == before          # nothing written anywhere


# ------------------------------------------------------------------------------------------
# FMUs and controller files given to simulate / export
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pendulum_set(designs, tmp_path_factory):
    """pendulum_plant.fmu, pendulum_li2_controller.fmu + .json (FMI 2), built once."""
    from generator.workflow import build_fmus
    plant = designs.plant("pendulum")
    designed = {"li2": designs.get("li2", model="pendulum", check=False)}
    folder = tmp_path_factory.mktemp("pendulum")
    return build_fmus(plant, designed, folder, fmi_version=2)


def _sim(built, out, *extra, plant=None, controller=None):
    return ["simulate", "--plant", plant or built.plant_fmu,
            "--controller", controller or built.controller_fmus["li2"],
            "--reference", "step:0:0.3:5", "--stop-time", "0.3", "--no-progress", "--out", out,
            *extra]


def test_fmu_swapped_plant_and_controller(capsys, tmp_path, pendulum_set):
    b = pendulum_set
    assert_user_error(capsys, _sim(b, tmp_path / "out", plant=b.controller_fmus["li2"],
                                   controller=b.plant_fmu),
                      r"given as the plant is a controller FMU \(modelIdentifier "
                      r"'pendulum_li2_controller'\), so the two FMUs do not form a loop "
                      r"\(--plant and --controller swapped\?\)", tmp_path / "out")


def test_fmu_plant_twice(capsys, tmp_path, pendulum_set):
    b = pendulum_set
    assert_user_error(capsys, _sim(b, tmp_path / "out", controller=b.plant_fmu),
                      r"given as the controller is a plant FMU", tmp_path / "out")


def test_fmu_not_an_fmu(capsys, tmp_path, pendulum_set):
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    assert_user_error(capsys, _sim(pendulum_set, tmp_path / "out", plant=junk),
                      r"plant: '.*junk\.fmu' is not a readable FMU", tmp_path / "out")


def test_fmu_missing(capsys, tmp_path, pendulum_set):
    assert_user_error(capsys, _sim(pendulum_set, tmp_path / "out", plant=tmp_path / "nope.fmu"),
                      r"plant: FMU '.*nope\.fmu' not found", tmp_path / "out")


def test_fmu_wrong_model_for_the_controller(capsys, tmp_path, pendulum_set):
    assert_user_error(capsys, _sim(pendulum_set, tmp_path / "out", "--model",
                                   EXAMPLES / "duffing.toml"),
                      r"--model .*duffing\.toml: the model 'duffing', but "
                      r"pendulum_li2_controller\.json was synthesized for 'pendulum'",
                      tmp_path / "out")


def test_fmu_model_of_another_shape(capsys, tmp_path, pendulum_set):
    # same name, other signals: not the model of the JSON (its sha256 differs)
    other = tmp_path / "pendulum.toml"
    other.write_text((EXAMPLES / "pendulum.toml").read_text()
                     .replace("[outputs.y]", "[outputs.theta]").replace('map = "sinc(y)"', 'map = "sinc(theta)"')
                     .replace('map = "cos(y)"', 'map = "cos(theta)"'))
    assert_user_error(capsys, _sim(pendulum_set, tmp_path / "out", "--model", other),
                      r"--model .*pendulum\.toml: differs from the model 'pendulum' that "
                      r"pendulum_li2_controller\.json was synthesized from \(sha256 [0-9a-f]{12}, "
                      r"the JSON records [0-9a-f]{12}\)", tmp_path / "out")


def test_fmu_controller_json_with_nan(capsys, tmp_path, pendulum_set):
    import shutil
    b = pendulum_set
    ctrl = tmp_path / "pendulum_li2_controller.fmu"
    shutil.copy(b.controller_fmus["li2"], ctrl)
    data = json.loads(b.controller_jsons["li2"].read_text())
    data["decision"]["Bk"][0][0] = float("nan")
    (tmp_path / "pendulum_li2_controller.json").write_text(json.dumps(data))
    assert_user_error(capsys, _sim(b, tmp_path / "out", controller=ctrl),
                      r"field 'decision\.Bk': not finite", tmp_path / "out")


def test_fmu_controller_json_with_code_in_a_map(capsys, tmp_path, pendulum_set, monkeypatch):
    import shutil
    monkeypatch.chdir(tmp_path)
    b = pendulum_set
    ctrl = tmp_path / "pendulum_li2_controller.fmu"
    shutil.copy(b.controller_fmus["li2"], ctrl)
    data = json.loads(b.controller_jsons["li2"].read_text())
    data["scheduling"]["maps"][0] = "__import__('os').system('touch PWNED')"
    (tmp_path / "pendulum_li2_controller.json").write_text(json.dumps(data))
    assert_user_error(capsys, _sim(b, tmp_path / "out", controller=ctrl),
                      r"field 'scheduling\.maps\[0\]': attribute access is not allowed", tmp_path / "out")
    assert not (tmp_path / "PWNED").exists()


def test_size_run_memory_is_bounded_before_the_first_step(capsys, tmp_path, pendulum_set):
    """4e7 steps pass the step limit, but their tables would take ~5 GiB: refused before any
    FMU is loaded."""
    args = _sim(pendulum_set, tmp_path / "out")
    args[args.index("--stop-time") + 1] = "40000"
    assert_user_error(capsys, args, r"a run of 4e\+07 communication steps recording \d+ values "
                                    r"needs about \d+\.\d GiB, more than the limit 2 GiB",
                      tmp_path / "out")


def test_fmu_export_without_fmus(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_user_error(capsys, ["export", "ssp", "--fmus", tmp_path / "none", "--out", tmp_path / "x.ssp"],
                      r"none: no such folder", tmp_path / "none")
    assert not (tmp_path / "x.ssp").exists()


# ------------------------------------------------------------------------------------------
# interrupted runs: Ctrl-C leaves the output folder as it was (exit 130, one line)
# ------------------------------------------------------------------------------------------

def _interrupt_after_the_plant(monkeypatch):
    """build_fmus with a fake plant build (writes the file) and a controller build that is
    interrupted, after a (cheap) fake synthesis."""
    import generator.synthesis.design as design
    import generator.workflow as workflow
    built = []

    def plant_fmu(plant, path, **_):
        Path(path).write_bytes(b"PK fake plant")
        built.append(path)
        return path

    def controller_fmu(*_a, **_k):
        assert built, "the plant is built first"
        raise KeyboardInterrupt

    class Report:
        verification = type("V", (), {"passed": True, "checks": lambda _self: []})()
        synthesis = type("S", (), {"status": "optimal"})()
        synthesis_time = verification_time = 0.0
        generalized_plant = None

    class Inc:
        design = DESIGNS["li2"]
        preset = "default"
        gamma = 1.0
        guarantee = "-"

    monkeypatch.setattr(design, "design_controller", lambda *_a, **_k: (Inc(), None, Report()))
    monkeypatch.setattr(workflow, "build_plant_fmu", plant_fmu)
    monkeypatch.setattr(workflow, "build_controller_fmu", controller_fmu)
    monkeypatch.setattr(cli, "print_design", lambda *_a, **_k: None)
    return built


def test_interrupt_after_the_plant_fmu_leaves_no_folder(capsys, tmp_path, monkeypatch):
    built = _interrupt_after_the_plant(monkeypatch)
    out_dir = tmp_path / "new" / "out"
    assert_user_error(capsys, ["generate", "--design", "li2", "--no-check", "--out", out_dir],
                      r"^lpvfmu: interrupted$", out_dir, code=130, prefix="lpvfmu: interrupted")
    assert built and not (tmp_path / "new").exists()


def test_interrupt_after_the_plant_fmu_keeps_the_earlier_set(capsys, tmp_path, monkeypatch):
    _interrupt_after_the_plant(monkeypatch)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "duffing_plant.fmu").write_bytes(b"the earlier plant")
    assert_user_error(capsys, ["generate", "--design", "li2", "--no-check", "--out", out_dir],
                      r"^lpvfmu: interrupted$", out_dir, code=130, prefix="lpvfmu: interrupted")


def test_interrupt_of_a_simulation_before_its_report(capsys, tmp_path, monkeypatch, pendulum_set):
    """Ctrl-C while the references are computed: no trajectory without its report."""
    import generator.experiment.reference as reference

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt
    # runs.py picks the reference of the controller's class at call time (reference_injection)
    monkeypatch.setattr(reference, "sampled_data_reference", interrupted)
    out_dir = tmp_path / "run"
    out_dir.mkdir()
    (out_dir / "report.json").write_text('{"earlier": true}\n')
    assert_user_error(capsys, _sim(pendulum_set, out_dir), r"^lpvfmu: interrupted$", out_dir,
                      code=130, prefix="lpvfmu: interrupted")


def test_interrupt_while_the_files_are_moved_into_place(tmp_path, monkeypatch):
    """staged_folder: Ctrl-C between two renames puts the first file back."""
    import os

    from generator import files
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("old a\n")
    (out / "b.txt").write_text("old b\n")
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(src, dst)
    monkeypatch.setattr(files.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        with files.staged_folder(out) as stage:
            (stage / "a.txt").write_text("new a\n")
            (stage / "b.txt").write_text("new b\n")
    monkeypatch.setattr(files.os, "replace", real)
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "b.txt"]
    assert (out / "a.txt").read_text() == "old a\n" and (out / "b.txt").read_text() == "old b\n"


# ------------------------------------------------------------------------------------------
# what is accepted: the same corpus must not reject good input
# ------------------------------------------------------------------------------------------

def test_printable_hostile_descriptions_are_kept_verbatim():
    """`*/`, `</`, quotes and non-ASCII letters are printable: the model check keeps them (each
    output language escapes them: fmu/codegen.py); only control characters are rejected."""
    from generator.model.loader import _load_text
    text = '*/ int evil(void) { return 1; } /* </ScalarVariable> "q" & \u00e9 \u00b5 \u2014'
    plant = _load_text(edit('description = "position"', f"description = '{text}'").encode(), "m.toml")
    assert plant.states[0].description == text


def test_mimo_names_that_do_not_collide_are_accepted():
    from generator.model.loader import _load_text
    plant = _load_text(edit("[states.x1]", '[states.ry1]\nderivative = "-ry1"\n\n[states.x1]', MIMO)
                       .encode(), "m.toml")
    assert [o.name for o in plant.outputs] == ["y1", "y2"] and plant.states[0].name == "ry1"


def test_integer_literals_beyond_int64_become_doubles():
    """No C integer holds 2^63: such a number is read as the nearest double (what C would do
    with a double literal), not printed as an integer constant."""
    import sympy as sp

    from generator.fmu.text import c_expression
    from generator.model.expressions import parse_expression
    x = sp.Symbol("x", real=True)
    for text, value in (("9223372036854775808*x", 2.0**63), ("1e20*x", 1e20),
                        ("10**19*3*x", 3e19), ("x/1e-20", 1e20)):
        expr = parse_expression(text, {"x": x}, source="s", field="f")
        coeff = expr.coeff(x)
        assert isinstance(coeff, sp.Float) and float(coeff) == value, (text, expr)
        c = c_expression(expr, {"x": "x"}, "test")
        assert not re.search(r"\d{19,}", c), c          # no integer constant of 19+ digits
    # below the limit numbers stay exact
    assert parse_expression("9223372036854775807*x", {"x": x}, source="s", field="f").coeff(x) \
        == sp.Integer(2**63 - 1)
    assert parse_expression("0.1*x", {"x": x}, source="s", field="f").coeff(x) == sp.Rational(1, 10)


@pytest.mark.slow
def test_pendulum_fmus_without_model_use_the_pendulum(capsys, tmp_path, pendulum_set):
    """simulate takes the model from the controller's JSON: the references are the pendulum's
    (the sampled-data reference agrees with the FMUs to the plant solver's tolerance)."""
    out_dir = tmp_path / "run"
    rc = main([str(a) for a in _sim(pendulum_set, out_dir)])
    out, err = capsys.readouterr()
    assert rc == 0 and err == "", err
    report = json.loads((out_dir / "report.json").read_text())
    assert report["complete"] and report["deviation"]["sampled_data"]["max_abs_dy"] <= 1e-7
    import hashlib
    assert report["trajectory_sha256"] == hashlib.sha256(
        (out_dir / "trajectory.csv").read_bytes()).hexdigest()
    # and the explicit, right model gives the same run
    out2 = tmp_path / "run2"
    assert main([str(a) for a in _sim(pendulum_set, out2, "--model", EXAMPLES / "pendulum.toml")]) == 0
    capsys.readouterr()
    assert (out2 / "trajectory.csv").read_bytes() == (out_dir / "trajectory.csv").read_bytes()


def test_mat_file_maps_are_parsed_not_evaluated(designs, tmp_path, monkeypatch):
    """A .mat file's scheduling map is text from a file: the whitelisted parser reads it, so
    code in it is an error naming the file and the field, and never runs."""
    from generator.errors import LpvFmuError
    from generator.interop import matexport
    monkeypatch.chdir(tmp_path)
    inc = designs.get("l2", check=False)[0]
    path = matexport.write_controller_mat(tmp_path / "c.mat", inc, model="duffing")
    assert matexport.load_incremental_controller(path).scheduling_maps == inc.scheduling_maps
    real = matexport.read_controller_mat(path)
    for text, pattern in (("__import__('os').system('touch PWNED')", r"attribute access"),
                          ("exec('open(\"PWNED\", \"w\")')", r"unknown function 'exec'"),
                          ("y**2 if 1 else 0", r"conditional expressions")):
        hostile = dict(real, scheduling=dict(real["scheduling"], maps=text))
        monkeypatch.setattr(matexport, "read_controller_mat", lambda _p, s=hostile: s)
        with pytest.raises(LpvFmuError, match=r"c\.mat: field 'scheduling\.maps\[0\]': " + pattern):
            matexport.load_incremental_controller(path)
    assert not (tmp_path / "PWNED").exists()
    broken = dict(real)
    del broken["decision"]
    monkeypatch.setattr(matexport, "read_controller_mat", lambda _p: broken)
    with pytest.raises(LpvFmuError, match=r"c\.mat: not a controller \.mat file of lpvfmu"):
        matexport.load_incremental_controller(path)


# the plant analysis: a model whose Jacobian depends on an unmeasured state and on a control
# input, with no equilibrium at the origin -- refused by check, synthesize and generate alike
WALLS = edit('derivative = "(-k1*x1 - k2*x1**3 - d*x2 + u)/m"',
             'derivative = "(-k1*x1 - k2*x1**3 - d*x2**3 + u**3 + 1)/m"')


@pytest.mark.parametrize("command", [["check"], ["synthesize", *CHEAP], ["generate", "--no-check"]])
def test_analysis_refusal_is_one_line_in_the_model_files_words(capsys, tmp_path, command):
    model = tmp_path / "model.toml"
    model.write_text(WALLS)
    out_dir = tmp_path / "out"
    argv = [command[0], model, *command[1:]] + (["--out", out_dir] if command[0] != "check" else [])
    line = assert_user_error(capsys, argv, r"do not apply|does not apply", out_dir)
    assert str(model) in line
