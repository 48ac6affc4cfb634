"""Issue 15's defects found by trying lpvfmu as a careless or hostile user would: each case
reproduces one defect (it failed before the fix) and checks the user-error contract -- exit 2,
one stderr line ``lpvfmu: error: ...`` naming the file, field or option, no traceback, nothing
written in --out -- or, for valid input that used to crash, the right result.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from generator.cli import main
from generator.model import load_model

ROOT = Path(__file__).resolve().parents[2]
DUFFING = (ROOT / "examples" / "duffing.toml").read_text()


def _snapshot(folder: Path) -> dict:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(folder.rglob("*"))}


def user_error(capsys, argv, pattern: str, out_dir: Path) -> str:
    """Run the CLI; check exit 2, one 'lpvfmu: error:' line matching `pattern`, no traceback,
    `out_dir` unchanged; return the line."""
    before, existed = _snapshot(out_dir), out_dir.exists()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err, err
    lines = err.strip().splitlines()
    assert rc == 2, (rc, out, err)
    assert len(lines) == 1 and lines[0].startswith("lpvfmu: error: "), err
    assert re.search(pattern, lines[0]), (pattern, lines[0])
    assert out_dir.exists() == existed and _snapshot(out_dir) == before
    return lines[0]


def edit(old: str, new: str, text: str = DUFFING) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.fixture(scope="module")
def duffing_set(designs, tmp_path_factory):
    """duffing_plant.fmu, duffing_li2_controller.fmu + .json (FMI 2), built once."""
    from generator.workflow import build_fmus
    designed = {"li2": designs.get("li2", check=False)}
    return build_fmus(designs.plant("duffing"), designed, tmp_path_factory.mktemp("duffing"),
                      fmi_version=2)


def _sim(built, out, reference, *extra):
    return ["simulate", "--plant", built.plant_fmu, "--controller", built.controller_fmus["li2"],
            "--reference", reference, "--stop-time", "1", "--no-progress", "--out", out, *extra]


# ---- references that are not a step (IndexError in experiment/metrics.py before) ------------

def _csv(path: Path, text: str | bytes) -> Path:
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


@pytest.mark.parametrize("kind", ["constant", "ramp", "sine", "csv-repeated-time", "csv-latin1"])
def test_references_that_are_not_a_step_run_and_report(capsys, tmp_path, duffing_set, kind):
    reference = {
        "constant": "constant:0.2", "ramp": "ramp:0:0.3:0.2:0.6", "sine": "sine:0.2:0.5",
        # a repeated time is a jump (sim/signals.py); a Latin-1 degree sign in the header
        "csv-repeated-time": str(_csv(tmp_path / "r.csv", "t,r\n0,0\n0.5,0.1\n0.5,0.2\n1,0.2\n")),
        "csv-latin1": str(_csv(tmp_path / "r.csv", b"t [s],r [\xb0]\n0,0\n1,0.2\n")),
    }[kind]
    out = tmp_path / "run"
    assert main([str(a) for a in _sim(duffing_set, out, reference)]) == 0
    assert "Traceback" not in capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
    metrics = report["metrics"]
    assert metrics["step_height"] is None and metrics["overshoot_percent"] is None
    span = {"constant": 0.0, "ramp": 0.3, "sine": 0.2}.get(kind, 0.2)   # max r - min r
    assert metrics["reference_span"] == pytest.approx(span, abs=1e-4)
    assert metrics["max_abs_e_last"] > 0 and metrics["u_max"] > metrics["u_min"]
    assert (out / "trajectory.csv").stat().st_size > 0


# ---- CSV signal files -----------------------------------------------------------------------

def test_csv_field_longer_than_the_csv_limit(capsys, tmp_path, duffing_set):
    long = _csv(tmp_path / "long.csv", "t,r\n0," + "1" * 200_000 + "\n")
    user_error(capsys, _sim(duffing_set, tmp_path / "out", long),
               r"long\.csv:2: not a CSV signal \(field larger than field limit", tmp_path / "out")


def test_device_as_csv_is_not_a_regular_file(capsys, tmp_path, duffing_set):
    user_error(capsys, _sim(duffing_set, tmp_path / "out", "csv:/dev/zero"),
               r"--reference: signal file '/dev/zero' is not a regular file", tmp_path / "out")


# ---- numbers: TOML integers are unbounded (OverflowError in model/loader.py before) ----------

BIG = "1" + "0" * 400

@pytest.mark.parametrize("case, text, pattern", [
    ("parameter", edit("m = 1.0", f"m = {BIG}"), r"field 'parameters\.m': number out of range"),
    ("expression", edit('derivative = "x2"', f"derivative = {BIG}"),
     r"field 'states\.x1\.derivative': number out of range"),
    ("range", edit("range = [0.0, 2.0]", f"range = [0, {BIG}]"),
     r"field 'designs\.l2\.scheduling\.rho\.range\[1\]': number out of range"),
    ("weight", edit("\nW3 = 1.5", f"\nW3 = {BIG}"), r"field 'generalized_plant\.W3': number out of"),
    ("start", edit('derivative = "x2"', f'derivative = "x2"\nstart = -{BIG}'),
     r"field 'states\.x1\.start': number out of range"),
    ("5000-digits", edit("m = 1.0", "m = " + "9" * 5000),
     r"number out of range \(an integer literal of more than \d+ digits\)"),
], ids=lambda v: v if isinstance(v, str) and len(v) < 20 else None)
def test_integer_beyond_the_double_range(capsys, tmp_path, case, text, pattern):
    model = tmp_path / "model.toml"
    model.write_text(text)
    line = user_error(capsys, ["synthesize", model, "--out", tmp_path / "out"], pattern,
                      tmp_path / "out")
    assert str(model) in line


# ---- names: only what can clash is reserved ---------------------------------------------------

@pytest.mark.parametrize("name", ["Instance", "M_SQRT2", "ModelData", "EOF", "int"])
def test_model_name_that_only_prefixes_identifiers_is_accepted(tmp_path, name):
    model = tmp_path / "m.toml"
    model.write_text(edit('name = "duffing"', f'name = "{name}"'))
    assert load_model(model).name == name


def test_variable_names_the_generated_c_prefixes_are_accepted(tmp_path):
    model = tmp_path / "m.toml"
    text = edit("d = 0.2", "d = 0.2\nInstance = 1.0\nM_SQRT2 = 2.0\nEOF = 0.0\nN_STATES = 0.0")
    model.write_text(text.replace("- d*x2 + u)/m", "- d*x2 + u)/m + EOF*Instance*M_SQRT2*N_STATES"))
    plant = load_model(model)
    assert {"Instance", "M_SQRT2", "EOF", "N_STATES"} <= set(plant.parameters)


@pytest.mark.parametrize("name, pattern", [("_x", r"reserved prefix '_'"),
                                           ("fmi2x", r"reserved prefix 'fmi'"),
                                           ("a-b", r"not a valid C identifier")])
def test_model_names_that_can_clash_stay_refused(capsys, tmp_path, name, pattern):
    model = tmp_path / "m.toml"
    model.write_text(edit('name = "duffing"', f'name = "{name}"'))
    user_error(capsys, ["synthesize", model, "--out", tmp_path / "out"],
               r"field 'model\.name': .*" + pattern, tmp_path / "out")
