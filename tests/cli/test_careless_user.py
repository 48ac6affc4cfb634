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
    """duffing_plant.fmu, duffing_{l2,li2}_controller.fmu + .json (FMI 2), built once."""
    from generator.workflow import build_fmus
    designed = {d: designs.get(d, check=False) for d in ("l2", "li2")}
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
    ("parameter", edit("k1 = 0.5", f"k1 = {BIG}"), r"field 'parameters\.k1': number out of range"),
    ("expression", edit('derivative = "x2"', f"derivative = {BIG}"),
     r"field 'states\.x1\.derivative': number out of range"),
    ("range", edit("range = [0.0, 2.0]", f"range = [0, {BIG}]"),
     r"field 'designs\.l2\.scheduling\.rho\.range\[1\]': number out of range"),
    ("weight", edit("\nW3 = 1.5", f"\nW3 = {BIG}"), r"field 'generalized_plant\.W3': number out of"),
    ("start", edit('derivative = "x2"', f'derivative = "x2"\nstart = -{BIG}'),
     r"field 'states\.x1\.start': number out of range"),
    ("5000-digits", edit("k1 = 0.5", "k1 = " + "9" * 5000),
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


# ---- FMUs paired across models or designs (simulate compared variable names only) ------------

@pytest.fixture(scope="module")
def pendulum_plant_fmu(designs, tmp_path_factory):
    from generator.fmu.build import build_plant_fmu
    path = tmp_path_factory.mktemp("pendulum") / "pendulum_plant.fmu"
    build_plant_fmu(designs.plant("pendulum"), path, fmi_version=2)
    return path


def test_plant_fmu_of_another_model_is_refused(capsys, tmp_path, duffing_set, pendulum_plant_fmu):
    """Before: exit 0 and "deviation 0.235 m" reported as data (same variable names)."""
    argv = _sim(duffing_set, tmp_path / "out", "step:0:0.3:0.2")
    argv[argv.index("--plant") + 1] = pendulum_plant_fmu
    user_error(capsys, argv, r"'.*pendulum_plant\.fmu' \(plant\) and '.*duffing_li2_controller"
               r"\.fmu' \(controller\) were generated from different models \(model 'pendulum', "
               r"sha256 [0-9a-f]{12} / model 'duffing', sha256 [0-9a-f]{12}\)", tmp_path / "out")


def _fmus_with_json(tmp_path: Path, built, json_of: str) -> Path:
    """A copy of the Duffing set where duffing_li2_controller.json is `json_of`'s JSON."""
    import shutil
    folder = tmp_path / "fmus"
    shutil.copytree(Path(built.plant_fmu).parent, folder)
    shutil.copy(folder / f"duffing_{json_of}_controller.json", folder / "duffing_li2_controller.json")
    return folder


def test_controller_json_of_another_design_is_refused_by_simulate(capsys, tmp_path, duffing_set):
    folder = _fmus_with_json(tmp_path, duffing_set, "l2")
    argv = ["simulate", "--plant", folder / "duffing_plant.fmu", "--controller",
            folder / "duffing_li2_controller.fmu", "--stop-time", "0.2", "--no-progress",
            "--out", tmp_path / "out"]
    user_error(capsys, argv, r"duffing_li2_controller\.json is the l2 controller [0-9a-f]{12}, but "
               r"'.*duffing_li2_controller\.fmu' is the li2 controller", tmp_path / "out")


def test_controller_json_of_another_design_is_refused_by_export_and_campaign(capsys, tmp_path,
                                                                               duffing_set):
    folder = _fmus_with_json(tmp_path, duffing_set, "l2")
    # the JSON says design l2: export mat refuses it by its identity (the campaign by its
    # design field already)
    user_error(capsys, ["export", "mat", "--fmus", folder, "--design", "li2", "--out",
                        tmp_path / "c.mat"], r"is the l2 controller .* is the li2 controller",
               tmp_path / "nothing")
    assert not (tmp_path / "c.mat").exists()
    # a JSON of the right design whose numbers are another controller's: the campaign
    data = json.loads((Path(duffing_set.plant_fmu).parent / "duffing_li2_controller.json").read_text())
    data["controller_sha256"] = "0" * 64
    (folder / "duffing_li2_controller.json").write_text(json.dumps(data))
    user_error(capsys, ["campaign", "--fmus", folder, "--design", "li2", "--pairs", "1",
                        "--out", tmp_path / "camp"],
               r"duffing_li2_controller\.json is the li2 controller 000000000000, but .* is the "
               r"li2 controller", tmp_path / "camp")


def test_simulate_without_the_model_file_uses_the_model_the_json_holds(capsys, tmp_path,
                                                                       duffing_set, monkeypatch):
    """The JSON records the model file's name only; the model itself is in model_definition."""
    monkeypatch.chdir(tmp_path)
    data = json.loads(Path(duffing_set.controller_fmus["li2"]).with_suffix(".json").read_text())
    assert "/" not in data["source"] and data["model_definition"]["model"]["name"] == "duffing"
    assert main([str(a) for a in _sim(duffing_set, tmp_path / "run", "step:0:0.3:0.2")]) == 0
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["deviation"]["sampled_data"]["max_abs_dy"] < 1e-9


# ---- sizes: every size has a limit, checked before any work -----------------------------------

def _campaign(folder, out, *extra):
    return ["campaign", "--fmus", folder, "--design", "li2", "--no-progress", "--out", out, *extra]


@pytest.fixture
def no_engine(monkeypatch):
    """A campaign that starts its Dask engine fails the test: the options are checked first."""
    from generator.campaign import engine

    def forbidden(*_a, **_k):
        raise AssertionError("the campaign started before its options were checked")
    monkeypatch.setattr(engine.Engine, "start", classmethod(forbidden))


@pytest.mark.parametrize("extra, pattern", [
    (["--stop-time", "1e9"], r"--stop-time 1e\+09: 1e\+12 steps per run at step size 0\.001 s, more "
                             r"than the limit 2000000"),
    (["--pairs", "1000000000"], r"--pairs: 1000000000 is more than the limit 100000"),
    (["--samples", "1000000000", "--parameters", "k1=±10%"], r"--samples: 1000000000 is more than"),
    (["--search", "--search-budget", "1000000000"], r"--search-budget: 1000000000 is more than"),
    (["--seed", str(2**64)], r"--seed: 18446744073709551616 is more than the limit"),
    (["--scheduler", "tcp://127.0.0.1:99999"], r"--scheduler tcp://127\.0\.0\.1:99999: port 99999 is "
                                              r"out of range \(a TCP port is 1 to 65535\)"),
    # non-physical ranges: the built-in Duffing declares m positive
    (["--parameters", "m=0:1e-9"], r"--parameters: 'm=0:1e-9' reaches m = 0, but m must be positive "
                                   r"\(parameters\.m of the model file\)"),
    (["--parameters", "m=-2:-1"], r"'m=-2:-1' reaches m = -2, but m must be positive"),
    (["--parameters", "m=±200%"], r"reaches m = -1, but m must be positive"),
], ids=["stop-1e9", "pairs-1e9", "samples-1e9", "budget-1e9", "seed-2^64", "port-99999",
        "m-zero", "m-negative", "m-pm-200%"])
def test_campaign_limits_before_any_work(capsys, tmp_path, duffing_set, no_engine, extra, pattern):
    folder = Path(duffing_set.plant_fmu).parent
    user_error(capsys, _campaign(folder, tmp_path / "camp", *extra), pattern, tmp_path / "camp")


@pytest.mark.parametrize("content, pattern", [
    (b'{"model": "duffing", "design": "li2", "x": "\xb0"}', r"not UTF-8 text \(byte \d+\): not a "
                                                          r"controller JSON"),
    (b"[1, 2, 3]", r"not a controller JSON of lpvfmu \(expected a JSON object, got list\)"),
    (b"null", r"not a controller JSON of lpvfmu \(expected a JSON object, got null\)"),
], ids=["latin1", "array", "null"])
def test_campaign_controller_json_that_is_no_object(capsys, tmp_path, duffing_set, no_engine,
                                                    content, pattern):
    import shutil
    folder = tmp_path / "fmus"
    shutil.copytree(Path(duffing_set.plant_fmu).parent, folder)
    (folder / "duffing_li2_controller.json").write_bytes(content)
    user_error(capsys, _campaign(folder, tmp_path / "camp"),
               r"duffing_li2_controller\.json: " + pattern, tmp_path / "camp")


def test_experiment_case_count_has_a_limit(capsys, tmp_path):
    from generator.model.experiment import MAX_EXPERIMENT_CASES
    cases = "".join(f'\n[experiment.cases.c{i}]\ndisturbance = "constant:{i % 7}"\n'
                    for i in range(MAX_EXPERIMENT_CASES + 1))
    model = tmp_path / "many.toml"
    model.write_text(DUFFING + cases.replace("[experiment.cases.c", "[experiment.cases.x"))
    user_error(capsys, ["synthesize", model, "--out", tmp_path / "out"],
               rf"many\.toml:\d+: field 'experiment\.cases': {MAX_EXPERIMENT_CASES + 3} cases, more "
               rf"than the limit of {MAX_EXPERIMENT_CASES}", tmp_path / "out")
    # at the limit the file loads (the loading is linear in the cases: bench/bench_model_loading.py)
    model.write_text(DUFFING + "".join(f'\n[experiment.cases.x{i}]\ndisturbance = "constant:1"\n'
                                       for i in range(MAX_EXPERIMENT_CASES - 2)))
    assert len(load_model(model).experiment.cases) == MAX_EXPERIMENT_CASES


def test_the_step_limit_names_the_model_file_and_field(capsys, tmp_path):
    model = tmp_path / "long.toml"
    model.write_text(edit("stop_time = 20.0", "stop_time = 1e9"))
    user_error(capsys, ["generate", model, "--no-check", "--out", tmp_path / "out"],
               r"long\.toml:\d+: field 'experiment\.stop_time': stop time 1e\+09 s at step size "
               r"0\.001 s is 1e\+12 communication steps, more than the limit", tmp_path / "out")


# ---- messages: where and why, before the work ---------------------------------------------------

@pytest.mark.parametrize("err, text", [("ENOSPC", "no space left on device"),
                                       ("EROFS", "read-only file system"),
                                       ("EACCES", "permission denied")])
def test_an_output_folder_that_takes_no_files_is_named_before_the_synthesis(
        capsys, tmp_path, monkeypatch, err, text):
    import errno
    import os

    import generator.synthesis.design as design

    def fsync(_fd):          # the probe file's data cannot reach the disk
        raise OSError(getattr(errno, err), os.strerror(getattr(errno, err)))

    def forbidden(*_a, **_k):
        raise AssertionError("the synthesis started before --out was checked")
    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(design, "design_controller", forbidden)
    out = tmp_path / "out"
    user_error(capsys, ["generate", "--out", out],
               rf"--out .*out: cannot write into '{re.escape(str(tmp_path))}' \({text}\)", out)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".lpvfmu-probe")]


def test_a_disk_that_fills_during_the_writes_is_named(tmp_path, monkeypatch):
    import errno

    from generator.errors import LpvFmuError
    from generator.files import staged_folder
    out = tmp_path / "out"
    with pytest.raises(LpvFmuError, match=rf"{re.escape(str(out))}: writing the outputs failed "
                                          r"\(no space left on device\); nothing was written"):
        with staged_folder(out) as stage:
            (stage / "a.txt").write_text("partial")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert not out.exists()


@pytest.mark.parametrize("package", ["sympy", "numpy"])
def test_a_missing_dependency_is_one_line_naming_it_and_its_install(tmp_path, package):
    """`python -m generator` without a dependency gave an ImportError traceback; it is one
    error line with the package and the pip command, exit 2 (numpy: while the CLI loads,
    sympy: in the command)."""
    import subprocess
    import sys
    run = ("import runpy, sys\n"
           f"sys.modules[{package!r}] = None     # import {package} raises ModuleNotFoundError\n"
           "sys.argv = ['lpvfmu', 'check']\n"
           "runpy.run_module('generator', run_name='__main__')\n")
    result = subprocess.run([sys.executable, "-c", run], cwd=ROOT, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith("lpvfmu: error: the Python package") and "Traceback" not in line
    assert f"'{package}' is not installed" in line and f"python -m pip install {package}`" in line


def test_a_missing_module_of_lpvfmu_itself_keeps_its_traceback():
    """Only third-party packages are the environment's problem; a missing generator module is
    a bug, reported as one."""
    from generator.errors import MissingDependencyError
    assert MissingDependencyError.of(ModuleNotFoundError("x", name="generator.lpv.gone")) is None
    assert MissingDependencyError.of(ModuleNotFoundError("x")) is None
    dask = MissingDependencyError.of(ModuleNotFoundError("x", name="distributed.client"))
    assert 'pip install "dask[distributed]"' in str(dask)
