"""li2x, scheduled output injection (generator/synthesis/injection.py): the integrable channels,
the alternating LMIs' gamma against the frozen closed loops, the controller's structure, and the
error for a map whose gain cannot be integrated."""

import re
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from generator.cli import main
from generator.errors import ModelError
from generator.model import builtin_model, load_model
from generator.synthesis.hinf import closed_loop, hinf_norm
from generator.synthesis.injection import integrable_channels, measurement

ROOT = Path(__file__).resolve().parents[2]
DUFFING = (ROOT / "generator" / "model" / "duffing.toml").read_text()

# two outputs and a map of both that is not a function of one combination c'y
TWO_OUTPUTS = DUFFING.replace('''[outputs.y]
expression = "x1"''', '''[outputs.y]
expression = "x1"

[outputs.yv]
expression = "x2"''').replace('''[designs.li2x]
scheduling = { rho = { map = "y**2", range = [0.0, 2.0] } }''', '''[designs.li2x]
scheduling = { rho = { map = "y*yv", range = [-2.0, 2.0] } }''')


def test_duffing_channel_is_the_cubic():
    (ch,) = integrable_channels(builtin_model(), "li2x")
    y = sp.Symbol("y", real=True)
    assert ch.direction.tolist() == [1.0]
    assert sp.simplify(ch.antiderivative.subs({s: y for s in ch.antiderivative.free_symbols}) - y ** 3 / 3) == 0


def test_channels_of_a_combination_of_outputs(tmp_path):
    """rho = (y - yv)^2 is a function of c'y with c = (1, -1): G = (y - yv)^3 / 3."""
    model = tmp_path / "m.toml"
    model.write_text(TWO_OUTPUTS.replace('map = "y*yv"', 'map = "(y - yv)**2"'))
    (ch,) = integrable_channels(load_model(model), "li2x")
    assert ch.direction.tolist() == [1.0, -1.0]
    y, yv = sp.symbols("y yv", real=True)
    G = ch.antiderivative.subs({s: {"y": y, "yv": yv}[s.name] for s in ch.antiderivative.free_symbols})
    assert sp.simplify(sp.diff(G, y) - (y - yv) ** 2) == 0
    assert sp.simplify(sp.diff(G, yv) + (y - yv) ** 2) == 0


def test_non_integrable_map_is_refused_naming_it(tmp_path):
    model = tmp_path / "m.toml"
    model.write_text(TWO_OUTPUTS)
    with pytest.raises(ModelError, match=r"designs\.li2x\.scheduling\.rho\.map.*cannot be integrated"):
        integrable_channels(load_model(model), "li2x")


def test_cli_non_integrable_map_one_line_exit_2(tmp_path, capsys):
    model = tmp_path / "m.toml"
    model.write_text(TWO_OUTPUTS)
    rc = main(["synthesize", str(model), "--design", "li2x", "--out", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in out + err, err
    assert re.search(r"field 'designs\.li2x\.scheduling\.rho\.map'.*y\*yv.*cannot be integrated", lines[0])
    assert not (tmp_path / "out").exists()


def test_li2x_gamma_bounds_every_frozen_loop_and_beats_the_any_rate_li2(designs):
    inc, realized, report = designs.get("li2x")
    ver = report.verification
    assert ver.passed, [c for c in ver.checks() if c.state == "fail"]
    gp = report.generalized_plant
    Cm, D21m = measurement(gp)
    # the frozen H-infinity norm on a grid finer than the verification's, independently
    worst = 0.0
    for rho in np.linspace(inc.lower[0], inc.upper[0], 57):
        P = dict(gp.at([rho]))
        P["C2"], P["D21"] = Cm, D21m
        h, _ = hinf_norm(*closed_loop(P, *inc.matrices([rho])))
        worst = max(worst, h)
    assert worst <= inc.gamma * (1 + 1e-3)
    # the alternation ends below its start (the LPV design of the preset) ...
    s = inc.synthesis
    assert s.gamma <= s.gamma_lpv and s.iterations >= 2
    # ... and below the any-rate li2 design's gamma (same Lyapunov class: constant)
    any_rate, _, _ = designs.get("li2", lyapunov="constant", points="vertices", check=False)
    assert inc.gamma < any_rate.gamma


def test_li2x_structure_reference_channel_constant(designs):
    inc, realized, _ = designs.get("li2x", check=False)
    A0, B0, C0, D0 = inc.matrices([0.0])
    A1, B1, C1, D1 = inc.matrices([1.7])
    ny = len(inc.input_names)
    assert np.array_equal(A0, A1) and np.array_equal(C0, C1)
    assert np.array_equal(B0[:, :ny], B1[:, :ny]) and np.array_equal(D0[:, :ny], D1[:, :ny])
    # the primal K's input map: dv/dy times the injection gains is B_y(psi(y)) exactly
    Ak, Bv, Ck, Dv = realized.gains()
    for y in (-1.3, 0.2, 0.9):
        Jv = realized.input_jacobian(np.array([y]))
        _, Bk, _, Dk = inc.matrices([y ** 2])
        assert np.allclose(Bv @ Jv, Bk[:, ny:], rtol=1e-13, atol=1e-13 * np.abs(Bk).max())
        assert np.allclose(Dv @ Jv, Dk[:, ny:], rtol=1e-13, atol=1e-13 * np.abs(Dk).max())


def test_antiderivative_outside_the_grammar_is_refused_naming_the_map(tmp_path):
    """rho = sqrt(1 + y^2) integrates to asinh, which the generated C cannot compute."""
    model = tmp_path / "m.toml"
    model.write_text(DUFFING.replace('''[designs.li2x]
scheduling = { rho = { map = "y**2", range = [0.0, 2.0] } }''', '''[designs.li2x]
scheduling = { rho = { map = "sqrt(1 + y**2)", range = [1.0, 2.0] } }'''))
    with pytest.raises(ModelError, match=r"designs\.li2x\.scheduling\.rho\.map.*asinh"):
        integrable_channels(load_model(model), "li2x")
