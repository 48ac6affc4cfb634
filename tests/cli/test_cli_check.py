"""`lpvfmu check`: the analysis printed (and as JSON), exit 0 / 2, nothing written; the same
analysis refuses a synthesis with every reason in one line."""

import json
import resource
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from testkit import EXAMPLES

from generator.cli import main

ROOT = Path(__file__).resolve().parents[2]

WALLS = """
[model]
name = "walls"
[parameters]
k = 0.072
[states.x1]
derivative = "k*(1 - x1)*exp(x2) - x1"
[states.x2]
derivative = "-x2 + 0.5*x1*exp(x2) + u**3 + u"
[inputs.u]
[outputs.y]
expression = "x2"
[generalized_plant]
W1 = 1.0
W2 = 1.0
[designs.l2]
scheduling = { rho = { map = "y**2", range = [0.0, 2.0] } }
[designs.li2]
scheduling = { rho = { map = "exp(y)", range = [0.5, 2.0] } }
"""


def test_check_of_the_builtin_model(capsys):
    assert main(["check"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    for design in ("l2", "li2", "li2x"):
        assert f"design {design} " in out
    assert out.count(": applies") == 3 and "depends on: measured outputs y" in out
    # the primal design's entries are the Jacobian's, which its factorization integrates: said
    assert out.count("(entries of the Jacobian; the l2 factorization integrates each") == 1


def test_check_lists_every_reason_at_once(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    model = tmp_path / "walls.toml"
    model.write_text(WALLS)
    assert main(["check", str(model)]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lpvfmu: error: ") and str(model) in lines[0]
    assert "x1 is not measured" in out and "control input u enters nonlinearly" in out
    assert "needs an equilibrium at the origin" in out and "operating_point = {" in out
    assert out.count("fix: ") >= 5
    for word in ("Integral", "lambda_", "Piecewise", "Symbol("):
        assert word not in out + err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walls.toml"]    # nothing written


def test_check_json(capsys, tmp_path):
    model = tmp_path / "walls.toml"
    model.write_text(WALLS)
    assert main(["check", str(model), "--json"]) == 2
    data = json.loads(capsys.readouterr().out)
    assert data["applies"] is False
    l2 = next(d for d in data["designs"] if d["design"] == "l2")
    assert l2["dependencies"]["unmeasured_states"] == ["x1"]
    assert l2["dependencies"]["control_inputs"] == ["u"]
    assert len(l2["reasons"]) == 5 and all(r["fix"] for r in l2["reasons"])
    assert l2["operating_point"]["declared"] is False


def test_synthesize_refuses_with_every_reason_in_one_line(capsys, tmp_path):
    model = tmp_path / "walls.toml"
    model.write_text(WALLS)
    out_dir = tmp_path / "out"
    assert main(["synthesize", str(model), "--design", "li2", "--out", str(out_dir)]) == 2
    _, err = capsys.readouterr()
    (line,) = err.strip().splitlines()
    assert "design 'li2' does not apply: (1) field 'states.x1': x1 is not measured" in line
    assert "(2) field 'inputs.u': control input u" in line and not out_dir.exists()


def test_check_of_every_example_passes(capsys):
    for model in sorted(EXAMPLES.glob("*.toml")):
        if model.name == "two_link_arm.toml":
            # the automatic scheduling's minimal 8 variables: refused, with the count
            # (examples/README.md); it shows the choice before the reason
            assert main(["check", str(model)]) == 2
            out = capsys.readouterr().out
            assert "scheduling chosen automatically (8 variables" in out
            assert "needs 8 scheduling variables" in out
            continue
        assert main(["check", str(model)]) == 0, capsys.readouterr()
        tomllib.loads(model.read_text())


def _cpu_seconds(argv) -> tuple[float, str]:
    """User + system CPU time of a child process (a loaded machine stretches the wall time)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), done.stdout


def test_check_is_fast():
    """The whole process on the built-in model (imports included; no cvxpy, no synthesis, no
    LMI stack): about 1.0 s of CPU (0.9 s wall on an idle machine), the target 1.5 s."""
    cpu, out = min((_cpu_seconds([sys.executable, "-m", "generator", "check"]) for _ in range(2)),
                   key=lambda r: r[0])
    assert "applies" in out
    probe = subprocess.run([sys.executable, "-c", "import sys; from generator.cli import main; "
                            "main(['check']); print('cvxpy' in sys.modules, "
                            "'generator.synthesis.lmi' in sys.modules)"], cwd=ROOT,
                           capture_output=True, text=True, check=True)
    assert probe.stdout.strip().endswith("False False")
    assert cpu < 1.5, cpu


def test_generate_refuses_before_any_synthesis_writing_nothing(capsys, tmp_path):
    model = tmp_path / "walls.toml"
    model.write_text(WALLS)
    out_dir = tmp_path / "out"
    assert main(["generate", str(model), "--no-check", "--out", str(out_dir)]) == 2
    out, err = capsys.readouterr()
    (line,) = err.strip().splitlines()
    assert "design 'l2' does not apply" in line and "design 'li2' does not apply" in line
    assert "synthesis" not in out and not out_dir.exists()


BALL = """
[model]
name = "ball"
[parameters]
g = 9.81
c = 4.9989e-3
z0 = 0.01
R = 2.0
L = 0.1
[states.z]
derivative = "v"
[states.v]
derivative = "g - c*i**2/(z + z0)**2"
[states.i]
derivative = "(u - R*i)/L"
[inputs.u]
[outputs.y]
expression = "z"
[outputs.i_m]
expression = "i"
tracked = false
[generalized_plant]
W1 = 1.0
W2 = 1.0
[designs.l2]
scheduling = { rho = { map = "y", range = [-0.005, 0.005] } }
"""


def _proposed_point(capsys, tmp_path, text: str) -> dict:
    path = tmp_path / "ball.toml"
    path.write_text(text)
    assert main(["check", "--json", str(path)]) == 2
    return json.loads(capsys.readouterr().out)["designs"][0]["operating_point"]


def test_check_proposes_the_equilibrium_at_the_experiments_reference(capsys, tmp_path):
    """A levitated ball: the equilibrium nearest the origin is the ball at the magnet
    (z = -z0 + a few um, i ~ 0), which `check` proposed; with an [experiment] it is the one at
    the reference's final value, z = 0.002 (i = sqrt(g/c)*(z + z0), the positive root)."""
    op = _proposed_point(capsys, tmp_path, BALL + '[experiment]\nstop_time = 5.0\n'
                                                  'reference = "step:0:0.002:1"\n')
    assert op["states"]["z"] == pytest.approx(0.002, abs=1e-7)
    assert op["states"]["i"] == pytest.approx((9.81 / 4.9989e-3) ** 0.5 * 0.012, rel=1e-5)
    assert op["inputs"]["u"] == pytest.approx(2.0 * op["states"]["i"], rel=1e-6)
    assert "final reference y = 0.002" in op["chosen"]
    # without an [experiment]: the nearest to the origin, and it says so
    near = _proposed_point(capsys, tmp_path, BALL)
    assert near["states"]["z"] == pytest.approx(-0.01, abs=1e-4)
    assert "nearest the origin" in near["chosen"]
