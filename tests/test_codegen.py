"""Code generation: exact C literals, the printed expressions, readable sources, and the C
evaluation of the controller matrices against Python's (<= 1e-10 relative).

Also holds the fixtures shared with test_fmu_build.py and test_fmu_behaviour.py: the Duffing
plant, designed and hand-made controllers, and FMUs built once per test process.
"""

from __future__ import annotations

import atexit
import collections
import functools
import math
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from generator import __version__
from generator.errors import BuildError
from generator.fmu.build import build_controller_fmu, build_gain_fmu, build_plant_fmu, fmi_headers_dir
from generator.fmu.controller_sources import generate_controller_sources, generate_gain_sources
from generator.fmu.plant_sources import generate_plant_sources
from generator.fmu.text import c_double, c_expression, c_local, c_string, c_value_reference
from generator.lpv.affine import Affine
from generator.synthesis.guarantee import guarantee_of
from generator.synthesis.realization import Decision, IncrementalController, realize

# ---- shared fixtures (imported by the other FMU test files) ---------------------------------

_WORK = Path(tempfile.mkdtemp(prefix="lpvfmu-tests-"))
atexit.register(shutil.rmtree, _WORK, True)


@functools.lru_cache(maxsize=None)
def duffing():
    from generator.model import builtin_model
    return builtin_model()


@functools.lru_cache(maxsize=None)
def designed(design: str):
    """(IncrementalController, RealizedController) of the default preset."""
    from generator.synthesis.design import design_controller
    inc, realized, _ = design_controller(duffing(), design, check=False)
    return inc, realized


def hand_controller(design: str, Ak0, Ak1, Bk, Ck0, Ck1, Dk, *, seed: int | None = 0,
                    lower=0.0, upper=2.0, preset="hand-made"):
    """An IncrementalController with dK(rho) = (Ak0 + rho Ak1, Bk, Ck0 + rho Ck1, Dk), rho = y**2.

    With a seed, X, Y, A, B2, C2 are random (well conditioned I - Y X) and A^, C^ are solved
    for so that the reconstruction formula returns exactly this dK: the C code then has to
    get the whole formula right, not just read off A^."""
    Ak0, Ak1, Ck0, Ck1 = (np.atleast_2d(np.asarray(M, float)) for M in (Ak0, Ak1, Ck0, Ck1))
    Bk, Dk = np.atleast_2d(np.asarray(Bk, float)), np.atleast_2d(np.asarray(Dk, float))
    n, nu, ne = Ak0.shape[0], Ck0.shape[0], Bk.shape[1]
    if seed is None:
        X, Y = np.eye(n), np.zeros((n, n))
        A0 = A1 = np.zeros((n, n))
        B2, C2 = np.zeros((n, nu)), np.zeros((ne, n))
    else:
        rng = np.random.default_rng(seed)
        Q = rng.normal(size=(n, n))
        X = np.eye(n) + 0.2 * (Q + Q.T)
        Q = rng.normal(size=(n, n))
        Y = 0.1 * (Q + Q.T)
        A0, A1 = rng.normal(size=(n, n)), 0.3 * rng.normal(size=(n, n))
        B2, C2 = rng.normal(size=(n, nu)), rng.normal(size=(ne, n))
    S = np.eye(n) - Y @ X
    Chat = [Ck0 @ S + Dk @ C2 @ X, Ck1 @ S]
    Ahat = [Ak0 @ S + Bk @ C2 @ X + Y @ B2 @ Chat[0] + Y @ A0 @ X,
            Ak1 @ S + Y @ B2 @ Chat[1] + Y @ A1 @ X]
    y = sp.Symbol("y", real=True)
    decision = Decision(X=Affine.constant(X, 1), Y=Affine.constant(Y, 1), Ahat=Affine(tuple(Ahat)),
                        Bhat=Bk + Y @ B2 @ Dk, Chat=Affine(tuple(Chat)), Dhat=Dk)
    inc = IncrementalController(
        design=design, preset=preset, gamma=1.5, guarantee=guarantee_of(design, {}),
        options={}, scheduling_names=("rho",), scheduling_maps=(y ** 2,), lower=np.array([lower]),
        upper=np.array([upper]), input_names=("y",), output_names=("u",), decision=decision,
        A=Affine((A0, A1)), B2=Affine.constant(B2, 1), C2=Affine.constant(C2, 1), Bk=Bk, Dk=Dk)
    return inc, realize(inc)


def stiff_controller(design: str):
    """A controller with a frozen pole at -1e7 rad/s next to slow ones. (Bk is moderate: a
    large Bk makes the primal state x~ = O(Bk e) cancel down to u = O(1), which no
    realization-independent tolerance survives.)"""
    Ak0 = np.array([[-1e7, 0.0, 0.0], [3e3, -2e3, 1.0], [0.0, 5.0, -1.0]])
    Ak1 = np.array([[-1e6, 0.0, 0.0], [0.0, -100.0, 0.0], [0.0, 0.0, -0.5]])
    return hand_controller(design, Ak0, Ak1, [[1e3], [0.0], [1.0]], [[1e-3, 0.5, 2.0]], [[0.0, 0.1, 0.0]],
                           [[0.25]], seed=3)


_CONTROLLERS = {"l2": lambda: designed("l2")[1], "li2": lambda: designed("li2")[1],
                "stiff_l2": lambda: stiff_controller("l2")[1], "stiff_li2": lambda: stiff_controller("li2")[1]}


@functools.lru_cache(maxsize=None)
def built_fmu(kind: str, fmi_version: int) -> Path:
    """Path of an FMU built once per process: kind is 'plant', 'gain' or a controller key."""
    path = _WORK / f"{kind}_fmi{fmi_version}.fmu"
    if kind == "plant":
        build_plant_fmu(duffing(), path, fmi_version=fmi_version)
    elif kind == "gain":
        build_gain_fmu(path, fmi_version=fmi_version)
    else:
        build_controller_fmu(_CONTROLLERS[kind](), duffing(), path, fmi_version=fmi_version)
    return path


def controller_of(kind: str):
    return _CONTROLLERS[kind]()


# ---- C literals and expressions --------------------------------------------------------------

def test_c_double_is_exact_for_awkward_values():
    values = [0.1, 1 / 3, -2.506e-4, 8e4, 5e-324, 1.7976931348623157e308, 2.0, -0.0, math.pi]
    for v in values:
        text = c_double(v)
        assert float(text) == v and ("." in text or "e" in text), text
    with pytest.raises(BuildError):
        c_double(float("nan"))


def test_c_expression_prints_powers_functions_and_constants():
    y, x1 = sp.symbols("y x1", real=True)
    assert c_expression(y ** 2, {"y": "y"}, "t") == "(y*y)"
    assert c_expression(x1 ** 3, {"x1": "x1"}, "t") == "(x1*x1*x1)"
    assert c_expression((x1 + 1) ** 2, {"x1": "x1"}, "t") == "((x1 + 1)*(x1 + 1))"
    assert "pow(y, 7)" in c_expression(y ** 7, {"y": "y"}, "t")
    assert "fabs(y)" in c_expression(sp.Abs(y), {"y": "y"}, "t")
    assert "sin(y)/y" in c_expression(sp.sinc(y), {"y": "y"}, "t")
    pi_text = c_expression(sp.pi * y, {"y": "y"}, "t")
    assert "M_PI" not in pi_text and repr(math.pi) in pi_text     # strict C99 has no M_PI
    assert c_expression(y, {"y": "y_v"}, "t") == "y_v"
    with pytest.raises(BuildError, match="unknown symbol"):
        c_expression(y + x1, {"y": "y"}, "scheduling map")


def test_generated_identifiers_are_prefixed_so_model_names_cannot_collide():
    """Value references are vr_<name> (vrn<vr>_... for names that are no C identifier: never a
    vr_ name), the equations' locals v_<name>: no model name reaches C bare."""
    assert c_value_reference("x1", 3) == "vr_x1"
    assert c_value_reference("der(x1)", 14) == "vrn14_der_x1_"
    assert c_value_reference("der(x1)", 14) != c_value_reference("n14_der_x1_", 5)
    assert c_value_reference("der x1", 7) != c_value_reference("der(x1)", 8)
    for name in ("EOF", "FP_NAN", "double", "exp", "x_", "LPVFMU_MODEL_H"):
        assert c_local(name, "t") == "v_" + name
    with pytest.raises(BuildError, match="not a C identifier"):
        c_local("a b", "t")


# ---- generated sources -----------------------------------------------------------------------

@pytest.mark.parametrize("fmi_version", [2, 3])
def test_plant_sources_are_readable_and_use_model_names(fmi_version):
    src = generate_plant_sources(duffing(), fmi_version, model_source="models/duffing.toml")
    core = src.files["sources/model.c"]
    assert f"Generated by lpvfmu {__version__} (generator.fmu.plant_sources)" in core
    assert "Model file: duffing.toml" in core and "models/" not in core    # the name only
    for name in ("m", "k1", "k2", "d", "x1", "x2"):
        assert f"const double v_{name} = " in core
    assert "(v_x1*v_x1*v_x1)" in core and "der(x2)" in core
    expected = {"modelDescription.xml", f"sources/fmi{fmi_version}Functions.c", "sources/model.c",
                "sources/model.h", "sources/model_interface.h", "sources/fmi_common.c", "sources/fmi_common.h"} | \
        ({"sources/buildDescription.xml"} if fmi_version == 3 else set())
    assert set(src.files) == expected
    names = [v.name for v in src.variables]
    assert {"u", "d_in", "y", "x1", "x2", "m", "k1", "k2", "d", "x1_start", "solver_rtol", "der(x1)"} <= set(names)
    # one core for both versions: only the wrapper differs
    other = generate_plant_sources(duffing(), 5 - fmi_version, model_source="models/duffing.toml")
    assert other.files["sources/model.c"] == core


@pytest.mark.parametrize("design", ["l2", "li2"])
def test_controller_sources_name_matrices_as_in_the_paper(design):
    inc, realized = designed(design)
    src = generate_controller_sources(realized, duffing(), 2, model_source="duffing.toml")
    core = src.files["sources/model.c"]
    for name in ("X0", "Y0", "Ahat0", "Chat0", "Bk", "Dk", "A0", "B2_0", "C2_0"):
        assert f"static const double {name}[" in core
    assert f"Design: {design}, preset: default, gamma = {c_double(inc.gamma)}" in core
    assert "rho_[0] = (v_y*v_y);" in core
    assert ("PRIMAL_FORM 1" in core) == (design == "li2")
    xml = src.files["modelDescription.xml"]
    assert f"gamma = {inc.gamma:.6g}" in xml and "guarantee" in xml
    names = [v.name for v in src.variables]
    assert names[:6] == ["time", "r", "y", "u", "rho", "rho_clipped"]
    assert sum(n.startswith("xk0_") for n in names) == realized.n_states


def test_generated_sources_are_deterministic():
    _, realized = designed("li2")
    a = generate_controller_sources(realized, duffing(), 3)
    b = generate_controller_sources(realized, duffing(), 3)
    assert a.files == b.files and a.instantiation_token == b.instantiation_token
    assert generate_controller_sources(designed("l2")[1], duffing(), 3).instantiation_token != a.instantiation_token


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_wrapper_is_the_same_for_every_component(fmi_version):
    """The FMI adapter, the shared FMI logic and the headers they include do not depend on the
    component (the build reuses their objects); the controllers' zoh.c depends on their size only."""
    wrapper = f"fmi{fmi_version}Functions.c"
    rng = np.random.default_rng(3)
    other_li2 = hand_controller("li2", rng.normal(size=(4, 4)) - 3 * np.eye(4), rng.normal(size=(4, 4)),
                                rng.normal(size=(4, 1)), rng.normal(size=(1, 4)), rng.normal(size=(1, 4)),
                                [[0.1]], seed=5)[1]
    sources = {"plant": generate_plant_sources(duffing(), fmi_version), "gain": generate_gain_sources(fmi_version),
               "l2": generate_controller_sources(designed("l2")[1], duffing(), fmi_version),
               "li2": generate_controller_sources(designed("li2")[1], duffing(), fmi_version),
               "other_li2": generate_controller_sources(other_li2, duffing(), fmi_version)}
    for name in (f"sources/{wrapper}", "sources/fmi_common.c", "sources/fmi_common.h", "sources/model_interface.h"):
        assert len({src.files[name] for src in sources.values()}) == 1, name
    for kind, src in sources.items():
        shared = (wrapper, "fmi_common.c")
        assert src.shared_sources == (shared if kind in ("plant", "gain") else shared + ("zoh.c",))
        assert src.model_identifier not in src.files[f"sources/{wrapper}"] + src.files["sources/fmi_common.c"]
        assert f'fmu_instantiation_token[] = "{src.instantiation_token}"' in src.files["sources/model.c"]
    assert designed("li2")[1].n_states == other_li2.n_states == 5
    assert sources["li2"].files["sources/zoh.c"] == sources["other_li2"].files["sources/zoh.c"]
    assert sources["li2"].files["sources/zoh.h"] == sources["other_li2"].files["sources/zoh.h"]
    assert sources["l2"].files["sources/zoh.h"] != sources["li2"].files["sources/zoh.h"]   # 4 states


def test_c_string_escapes():
    assert c_string('rho"1\\') == '"rho\\"1\\\\"'
    assert c_string("a?b\n") == '"a\\?b\\012"'
    assert c_string("a*/b/*c") == '"a*\\057b\\057*c"'        # no comment delimiter in a literal


# ---- C evaluation of the controller matrices == Python ---------------------------------------

_HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "model.c"
/* print Ar, Br, Cr, Dr of the controller that runs at each rho given on the command line
 * (N_RHO numbers per point) */
int main(int argc, char **argv) {
    static ModelData m;
    double rho[N_RHO_DIM];
    int i, k;
    for (k = 1; k + N_RHO - 1 < argc; k += N_RHO) {
        for (i = 0; i < N_RHO; i++) rho[i] = strtod(argv[k + i], NULL);
        if (!controller_state_space(&m, rho)) { printf("fail\n"); continue; }
        for (i = 0; i < N_X * N_X; i++) printf("%.17g ", (&m.Ar[0][0])[i]);
        for (i = 0; i < N_X * N_E; i++) printf("%.17g ", (&m.Br[0][0])[i]);
        for (i = 0; i < N_U * N_X; i++) printf("%.17g ", (&m.Cr[0][0])[i]);
        for (i = 0; i < N_U * N_E; i++) printf("%.17g ", (&m.Dr[0][0])[i]);
        printf("\n");
    }
    return 0;
}
"""


def c_state_space(realized, rhos, tmp_path: Path, plant=None):
    """(A, B, C, D) evaluated by the generated C at each rho (rows of `rhos`, or scalars)."""
    src = generate_controller_sources(realized, plant or duffing(), 2)
    for rel, text in src.files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    (tmp_path / "harness.c").write_text(_HARNESS)
    exe = tmp_path / "harness"
    subprocess.run(["cc", "-std=c99", "-O2", "-I", str(tmp_path / "sources"), "-I", str(fmi_headers_dir()),
                    str(tmp_path / "harness.c"), str(tmp_path / "sources" / "zoh.c"), "-o", str(exe), "-lm"],
                   check=True)
    rhos = np.asarray(rhos, float).reshape(len(rhos), -1)
    out = subprocess.run([str(exe)] + [repr(float(r)) for r in rhos.ravel()], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert len(out) == len(rhos) and "fail" not in out
    nx, ne, nu = realized.n_states, len(realized.incremental.input_names), len(realized.incremental.output_names)
    result = []
    for line in out:
        v = np.array(line.split(), float)
        sizes = np.cumsum([nx * nx, nx * ne, nu * nx])
        A, B, C, D = np.split(v, sizes)
        result.append((A.reshape(nx, nx), B.reshape(nx, ne), C.reshape(nu, nx), D.reshape(nu, ne)))
    return result


def worst_relative_error(realized, rhos, got) -> float:
    """max over rho and the four matrices of max|C - Python| / max|Python|"""
    worst = 0.0
    for rho, matrices in zip(rhos, got):
        for g, ref in zip(matrices, realized.state_space(rho)):
            scale = max(np.max(np.abs(ref)), 1e-300)
            worst = max(worst, np.max(np.abs(g - ref)) / scale)
    return worst


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
@pytest.mark.parametrize("kind", ["l2", "li2", "random_li2"])
def test_c_controller_matrices_match_python(kind, tmp_path):
    if kind == "random_li2":
        rng = np.random.default_rng(7)
        realized = hand_controller("li2", rng.normal(size=(4, 4)) - 3 * np.eye(4), rng.normal(size=(4, 4)),
                                   rng.normal(size=(4, 1)), rng.normal(size=(1, 4)), rng.normal(size=(1, 4)),
                                   [[0.3]], seed=11)[1]
    else:
        realized = designed(kind)[1]
    inc = realized.incremental
    rhos = np.concatenate([np.linspace(inc.lower[0], inc.upper[0], 13), [0.123456789, 1.987654321]])
    assert worst_relative_error(realized, rhos, c_state_space(realized, rhos, tmp_path)) <= 1e-10


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
@pytest.mark.parametrize("design", ["l2", "li2"])
@pytest.mark.parametrize("model", ["pendulum", "cubic_pendulum"])
def test_c_controller_matrices_match_python_for_the_examples(model, design, designs, tmp_path):
    """Other plants: sinc in the scheduling map (pendulum l2), two scheduling variables (cubic
    pendulum); random rho in P and its corners."""
    _, realized, _ = designs.get(design, model=model, check=False)
    inc = realized.incremental
    rng = np.random.default_rng(11)
    corners = np.array(np.meshgrid(*zip(inc.lower, inc.upper))).reshape(inc.n_rho, -1).T
    rhos = np.vstack([rng.uniform(inc.lower, inc.upper, size=(40, inc.n_rho)), corners])
    got = c_state_space(realized, rhos, tmp_path, plant=designs.plant(model))
    assert worst_relative_error(realized, rhos, got) <= 1e-10


def _version_neutral_lines(path: Path) -> collections.Counter:
    """The non-trivial lines of a template (at least three letters or digits: no blank lines,
    braces or punctuation alone), stripped, with fmi2 / fmi3 replaced by one token."""
    lines = (re.sub(r"fmi[23]", "fmiX", line.strip(), flags=re.IGNORECASE) for line in path.read_text().splitlines())
    return collections.Counter(line for line in lines if sum(ch.isalnum() for ch in line) >= 3)


def test_fmi_adapters_share_their_logic_in_one_c_file():
    """The FMI 2 and FMI 3 adapters only adapt signatures: after replacing fmi2 / fmi3 by one
    token, at most 60 non-trivial lines are identical between them (193 before the shared
    fmi_common.c); the logic they forward to is in common/."""
    templates = Path(__file__).resolve().parent.parent / "templates"
    fmi2 = _version_neutral_lines(templates / "fmi2" / "fmi2Functions.c.j2")
    fmi3 = _version_neutral_lines(templates / "fmi3" / "fmi3Functions.c.j2")
    identical = sum((fmi2 & fmi3).values())
    assert identical <= 60, sorted((fmi2 & fmi3).elements())
    common = (templates / "common" / "fmi_common.c.j2").read_text()
    for function in ("fmu_do_step", "fmu_deserialize", "fmu_set_float64", "fmu_instantiate"):
        assert f"FmuStatus {function}(" in common or f"Instance *{function}(" in common
        assert function in (templates / "fmi2" / "fmi2Functions.c.j2").read_text()
        assert function in (templates / "fmi3" / "fmi3Functions.c.j2").read_text()


def test_one_variable_table_and_one_folder_of_cores():
    """model_variables[] is emitted by one template (common/identity.c.j2), every core is in cores/."""
    templates = Path(__file__).resolve().parent.parent / "templates"
    emitting = sorted(str(p.relative_to(templates)) for p in templates.rglob("*.j2")
                      if "VariableInfo model_variables[N_VARIABLES]" in p.read_text())
    assert emitting == ["common/identity.c.j2"]
    assert sorted(p.name for p in templates.glob("*.j2")) == []
    assert {"plant.c.j2", "controller.c.j2", "gain.c.j2", "signal.c.j2"} <= {p.name for p in (templates / "cores").iterdir()}


def test_no_binary_or_header_copies_in_the_repository():
    """The FMI headers come from fmpy at build time; the repository holds only templates."""
    repo = Path(__file__).resolve().parent.parent
    assert not list((repo / "templates").rglob("fmi2Functions.h"))
    assert not list((repo / "templates").rglob("fmi3Functions.h"))
