"""Tool-chain export (generator/export.py, generator/matexport.py): every export is run in a
consumer this project did not write (libcosim, fmpy's SSP runner, fmpy's container FMU through
`fmpy simulate`, `fmpy compile`, scipy.io.loadmat) and compared with our master or the Python
controller."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import sympy as sp

from generator import interop as ex
from generator.designs import DESIGNS
from generator.errors import LpvFmuError
from generator.experiment.scenario import PAPER
from generator.interop import matexport
from generator.lpv.affine import Affine
from generator.sim.master import cosimulate
from generator.sim.signals import parse_signal
from generator.synthesis.guarantee import guarantee_of
from generator.synthesis.realization import Decision, IncrementalController, realize

PAPER_EXPERIMENT = ex.Experiment(stop_time=PAPER.stop_time, step_size=PAPER.step_size)

H = 1e-3
Y_TOL = 1e-9          # m, the bound between importers in the matching mode


# --------------------------------------------------------------------------------------------
# fixtures: the Duffing FMUs of both designs, FMI 2 and FMI 3
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fmu_dirs(tmp_path_factory, designs, built_fmu):
    """{2: folder, 3: folder} with duffing_plant.fmu, duffing_<design>_controller.fmu/.json
    (FMI 3: li2 only): the session's FMUs (tests/conftest.py) under the names generate gives."""
    from generator.interop.controller_json import write_controller_json
    dirs = {}
    for version, names in ((2, ("li2", "l2")), (3, ("li2",))):
        d = tmp_path_factory.mktemp(f"fmus{version}")
        shutil.copyfile(built_fmu("plant", version), d / "duffing_plant.fmu")
        for name in names:
            inc, _, report = designs.get(name, check=False)
            shutil.copyfile(built_fmu(name, version), d / f"duffing_{name}_controller.fmu")
            write_controller_json(d / f"duffing_{name}_controller.json", inc, designs.plant(),
                                  report.generalized_plant, None)
        dirs[version] = d
    return dirs


_SOURCES: dict = {}


def signal_fmu(tmp_path_factory, loop: ex.LoopFmus, disturbance, version: int,
               reference=PAPER.reference) -> Path:
    key = (str(loop.plant), str(loop.controller), str(disturbance), str(reference), version)
    if key not in _SOURCES:
        path = tmp_path_factory.mktemp("signals") / "duffing_signals.fmu"
        ex.build_signal_source_fmu(path, ex.signal_channels(loop, reference, disturbance),
                                   experiment=PAPER_EXPERIMENT, fmi_version=version,
                                   model_identifier="duffing_signals")
        _SOURCES[key] = path
    return _SOURCES[key]


def master(tmp_path_factory, loop, disturbance, mode, *, stop_time=20.0, version=None,
           reference=PAPER.reference):
    """Our master (generator.sim.master) on the loop driven by the generated signal source."""
    version = version or loop.controller_fmi
    sig = signal_fmu(tmp_path_factory, loop, disturbance, version, reference)
    conns = ex.loop_connections(loop, ex.signal_channels(loop, reference, disturbance))
    fmus = {"signals": sig, "plant": loop.plant, "controller": loop.controller}
    pairs = [(f"{c.start_element}.{c.start_connector}", f"{c.end_element}.{c.end_connector}")
             for c in conns]
    result = cosimulate(fmus, pairs, stop_time=stop_time, step_size=H, mode=mode)
    return result, fmus, conns


def export_args(**kw):
    base = dict(kind="ssp", fmus=None, design="li2", model="duffing", disturbance=0.0, out=None,
                stop_time=20.0, step_size=H, reference=PAPER.reference, fmi=None)
    base.update(kw)
    return base


def run_export(args: dict) -> int:
    """`lpvfmu export` as the CLI calls it (explicit keywords)."""
    ex.export_loop(args["kind"], fmus_dir=args["fmus"], model=args["model"], design=args["design"],
                   reference=args["reference"], disturbance=args["disturbance"],
                   stop_time=args["stop_time"], step_size=args["step_size"], out=args["out"],
                   fmi_version=args["fmi"])
    return 0


# --------------------------------------------------------------------------------------------
# the signal source
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("version", [2, 3])
def test_signal_source_outputs_equal_the_masters_signals(tmp_path, version):
    """Every kind of signal, evaluated by the FMU at the communication points, equals
    generator.sim.signals.Signal there (tables: a jump, off-grid samples, extrapolation)."""
    csv = tmp_path / "d.csv"
    csv.write_text("time,d\n0,0\n0.5,2\n1.0,2\n1.0,6\n1.234,5\n2,-1\n")
    specs = {"s_step": "step:0:0.3:0.25", "s_const": "6", "s_ramp": "ramp:1:-2:0.3:1.7",
             "s_sine": "sine:0.5:1.3:0.1", "s_lin": f"csv:{csv}", "s_hold": f"csv:{csv}:hold"}
    channels = [ex.SignalChannel(n, parse_signal(s)) for n, s in specs.items()]
    path = ex.build_signal_source_fmu(tmp_path / "s.fmu", channels, fmi_version=version,
                                      experiment=ex.Experiment(stop_time=2.5, step_size=0.01))
    res = cosimulate({"s": path}, [], stop_time=2.5, step_size=0.01)
    # the FMU's own time: the start, then t_k + h after doStep(t_k, h) (the master passes the
    # same h every step, so this differs from the grid's t_k+1 = (k + 1) h in the last bits)
    fmu_time = np.concatenate([[0.0], res.time[:-1] + 0.01])
    for ch in channels:
        expected = ch.signal(fmu_time)
        tol = 1e-14 if ch.signal.kind == "sine" else 0.0
        np.testing.assert_allclose(res[f"s.{ch.name}"], expected, rtol=0, atol=tol,
                                   err_msg=ch.name)
    # the step's and the table's jumps fall on the grid point (t = 0.25 and t = 1.0)
    k = int(round(0.25 / 0.01))
    assert res["s.s_step"][k - 1] == 0.0 and res["s.s_step"][k] == 0.3
    k = int(round(1.0 / 0.01))
    assert res["s.s_hold"][k - 1] == 2.0 and res["s.s_hold"][k] == 6.0


def test_signal_source_runs_from_its_default_experiment(tmp_path, fmu_dirs):
    import fmpy
    loop = ex.find_loop_fmus(fmu_dirs[2], "duffing", "li2")
    path = ex.build_signal_source_fmu(tmp_path / "s.fmu",
                                      ex.signal_channels(loop, PAPER.reference, disturbance=6),
                                      experiment=PAPER_EXPERIMENT)
    md = fmpy.read_model_description(str(path))
    assert (float(md.defaultExperiment.stopTime), float(md.defaultExperiment.stepSize)) == (20, H)
    params = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    assert params == {"r_before": 0.0, "r_after": 0.3, "r_time": 5.0, "d_in_value": 6.0}
    res = fmpy.simulate_fmu(str(path))          # no options
    assert res["time"][-1] == pytest.approx(20.0)
    assert np.all(res["r"] == np.where(res["time"] >= 5.0, 0.3, 0.0))
    assert np.all(res["d_in"] == 6.0)


# --------------------------------------------------------------------------------------------
# libcosim runs the plant and controller FMUs in closed loop
# --------------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("design,disturbance", [("li2", 6.0), ("l2", 0.0), ("l2", 6.0)])
def test_libcosim_closed_loop_equals_jacobi_master(tmp_path_factory, fmu_dirs, design,
                                                   disturbance):
    loop = ex.find_loop_fmus(fmu_dirs[2], "duffing", design)
    ref, fmus, conns = master(tmp_path_factory, loop, disturbance, "jacobi")
    lc = ex.simulate_libcosim(fmus, conns, stop_time=20.0, step_size=H,
                              record=["plant.y", "controller.u", "signals.r"])
    # libcosim records after every step: t_1 ... t_N
    np.testing.assert_allclose(lc.time, ref.time[1:], rtol=0, atol=1e-12)
    assert np.max(np.abs(lc["plant.y"] - ref["plant.y"][1:])) <= Y_TOL
    u_scale = np.max(np.abs(ref["controller.u"]))
    assert np.max(np.abs(lc["controller.u"] - ref["controller.u"][1:])) <= 1e-9 * u_scale
    assert np.array_equal(lc["signals.r"], ref["signals.r"][1:])
    # the run did something: the reference is tracked at the end
    assert abs(ref["plant.y"][-1] - 0.3) < (0.05 if (design, disturbance) == ("l2", 6.0) else 1e-3)


def test_signal_source_loop_equals_master_with_external_signals(tmp_path_factory, fmu_dirs):
    """The generated source drives the loop exactly like the master's own signals."""
    from generator.sim.closed_loop import simulate_closed_loop
    loop = ex.find_loop_fmus(fmu_dirs[2], "duffing", "li2")
    ref, _, _ = master(tmp_path_factory, loop, 6.0, "gauss-seidel", stop_time=8.0)
    ext = simulate_closed_loop(loop.plant, loop.controller, reference=PAPER.reference,
                               disturbance=6.0, stop_time=8.0, step_size=H)
    assert np.max(np.abs(ref["plant.y"] - ext["plant.y"])) == 0.0
    assert np.max(np.abs(ref["plant.y"])) > 0.1


def test_libcosim_rejects_fmi3(fmu_dirs):
    loop = ex.find_loop_fmus(fmu_dirs[3], "duffing", "li2")
    with pytest.raises(LpvFmuError, match="FMI 2.0 only"):
        ex.simulate_libcosim({"plant": loop.plant, "controller": loop.controller}, [],
                             stop_time=1.0, step_size=H, record=["plant.y"])


# --------------------------------------------------------------------------------------------
# SSP
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ssp_files(tmp_path_factory, fmu_dirs):
    loop = ex.find_loop_fmus(fmu_dirs[2], "duffing", "li2")
    d = tmp_path_factory.mktemp("ssp")
    return loop, {dist: ex.write_ssp(d / f"loop_d{dist:g}.ssp", loop, reference=PAPER.reference,
                                 disturbance=dist, experiment=PAPER_EXPERIMENT)
                  for dist in (0.0, 6.0)}


def test_ssp_archive_holds_fmus_connections_parameters_and_experiment(ssp_files):
    import xml.etree.ElementTree as ET

    from fmpy.ssp.ssd import read_ssd
    loop, files = ssp_files
    path = files[6.0]
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    assert names == {"SystemStructure.ssd", "resources/duffing_signals.fmu",
                     "resources/duffing_plant.fmu", "resources/duffing_li2_controller.fmu"}
    read_ssd(str(path), validate=True)          # SSP 1.0 XSD
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
          "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
    conns = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
              c.get("endConnector")) for c in root.iterfind(".//ssd:Connection", ns)}
    assert conns == {("signals", "r", "controller", "r"), ("signals", "d_in", "plant", "d_in"),
                     ("plant", "y", "controller", "y"), ("controller", "u", "plant", "u")}
    params = {(comp.get("name"), p.get("name")): float(p.find("ssv:Real", ns).get("value"))
              for comp in root.iterfind(".//ssd:Component", ns)
              for p in comp.iterfind(".//ssv:Parameter", ns)}
    assert params[("signals", "d_in_value")] == 6.0
    assert params[("signals", "r_time")] == 5.0
    assert params[("plant", "k2")] == 5.0 and params[("plant", "m")] == 1.0
    de = root.find("ssd:DefaultExperiment", ns)
    assert (float(de.get("startTime")), float(de.get("stopTime"))) == (0.0, 20.0)
    assert float(root.find(".//osp:FixedStepAlgorithm", ns).get("baseStepSize")) == H


@pytest.mark.slow
@pytest.mark.parametrize("disturbance", [0.0, 6.0])
def test_ssp_in_libcosim_equals_jacobi_master(tmp_path_factory, ssp_files, disturbance):
    loop, files = ssp_files
    ref, _, _ = master(tmp_path_factory, loop, disturbance, "jacobi")
    lc = ex.simulate_libcosim_ssp(files[disturbance], record=["plant.y", "controller.u"])
    assert len(lc.time) == 20000 and lc.time[-1] == pytest.approx(20.0)   # default experiment
    assert np.max(np.abs(lc["plant.y"] - ref["plant.y"][1:])) <= Y_TOL


@pytest.mark.slow
def test_ssp_in_fmpy_equals_jacobi_master(tmp_path_factory, ssp_files):
    """fmpy.ssp (FMI 2; connectors start at 0; a row labelled t_k holds the values after the
    step t_k -> t_k+1). With d_in = 0 the loop starts at rest, so the zero start is exact."""
    from fmpy.ssp.simulation import simulate_ssp
    loop, files = ssp_files
    ref, _, _ = master(tmp_path_factory, loop, 0.0, "jacobi", stop_time=8.0)
    res = simulate_ssp(str(files[0.0]), stop_time=8.0, step_size=H)
    n = len(ref.time) - 1
    assert np.max(np.abs(res["plant.y"][:n] - ref["plant.y"][1:])) <= Y_TOL
    assert np.max(np.abs(ref["plant.y"])) > 0.2


@pytest.mark.slow
def test_ssp_in_fmpy_with_disturbance_differs_only_in_the_first_step(tmp_path_factory,
                                                                     ssp_files):
    """With d_in = 6 N from t = 0, fmpy's zero start feeds d_in = 0 during the first step:
    the result equals the loop whose disturbance starts at t = h, and starting fmpy one step
    early (start_time = -h, the loop at rest) gives the exported experiment exactly."""
    from fmpy.ssp.simulation import simulate_ssp
    loop, files = ssp_files
    stop = 8.0
    exact, _, _ = master(tmp_path_factory, loop, 6.0, "jacobi", stop_time=stop)
    late, _, _ = master(tmp_path_factory, loop, f"step:0:6:{H}", "jacobi", stop_time=stop)
    n = len(exact.time) - 1
    plain = simulate_ssp(str(files[6.0]), stop_time=stop, step_size=H)
    assert np.max(np.abs(plain["plant.y"][:n] - late["plant.y"][1:])) <= Y_TOL
    assert np.max(np.abs(plain["plant.y"][:n] - exact["plant.y"][1:])) > 1e-6
    early = simulate_ssp(str(files[6.0]), start_time=-H, stop_time=stop, step_size=H)
    assert np.max(np.abs(early["plant.y"][1:n + 1] - exact["plant.y"][1:])) <= Y_TOL


def test_ssp_export_rejects_fmi3(tmp_path, fmu_dirs):
    loop = ex.find_loop_fmus(fmu_dirs[3], "duffing", "li2")
    with pytest.raises(LpvFmuError, match="FMI 2.0"):
        ex.write_ssp(tmp_path / "x.ssp", loop, reference=PAPER.reference, disturbance=0.0,
                     experiment=PAPER_EXPERIMENT)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------------
# one FMU of the closed loop (fmpy's container FMU)
# --------------------------------------------------------------------------------------------

def _container_vs_master(tmp_path_factory, loop, path, disturbance, version):
    import fmpy
    assert fmpy.validation.validate_fmu(str(path)) == []
    res = fmpy.simulate_fmu(str(path))       # the default experiment, no options
    ref, _, _ = master(tmp_path_factory, loop, disturbance, "gauss-seidel", version=version)
    k = np.round(res["time"] / H).astype(int)
    assert res["time"][-1] == pytest.approx(20.0)
    assert np.max(np.abs(res["y"] - ref["plant.y"][k])) <= Y_TOL
    u_scale = np.max(np.abs(ref["controller.u"]))
    assert np.max(np.abs(res["u"] - ref["controller.u"][k])) <= 1e-9 * u_scale
    return res


@pytest.mark.slow
@pytest.mark.parametrize("version,design", [(2, "li2"), (3, "li2"), (2, "l2")])
def test_container_fmu_equals_gauss_seidel_master(tmp_path_factory, fmu_dirs, version, design):
    loop = ex.find_loop_fmus(fmu_dirs[version], "duffing", design)
    path = ex.build_container_fmu(tmp_path_factory.mktemp("c") / "loop.fmu", loop,
                                  reference=PAPER.reference, disturbance=6.0,
                                  experiment=PAPER_EXPERIMENT)
    res = _container_vs_master(tmp_path_factory, loop, path, 6.0, version)
    # the paper's claim, visible in the container's own outputs
    if design == "li2":
        assert res["rho_clipped"][-1] == 0 and abs(res["y"][-1] - 0.3) < 1e-3
    else:
        assert res["rho_clipped"][-1] > 0


@pytest.mark.slow
def test_container_fmu_mixes_fmi2_and_fmi3(tmp_path_factory, fmu_dirs):
    d = tmp_path_factory.mktemp("mixed")
    shutil.copy(fmu_dirs[2] / "duffing_plant.fmu", d)
    shutil.copy(fmu_dirs[3] / "duffing_li2_controller.fmu", d)
    loop = ex.find_loop_fmus(d, "duffing", "li2")
    assert loop.fmi_versions == (2, 3)
    path = ex.build_container_fmu(d / "loop.fmu", loop, reference=PAPER.reference,
                                  disturbance=6.0, experiment=PAPER_EXPERIMENT)
    import fmpy
    assert fmpy.read_model_description(str(path)).fmiVersion == "3.0"
    _container_vs_master(tmp_path_factory, loop, path, 6.0, 3)


@pytest.mark.slow
def test_fmpy_simulate_command_runs_the_container(tmp_path, fmu_dirs):
    """`fmpy simulate duffing_li2_loop.fmu` exactly as in docs/toolchains.md."""
    out = tmp_path / "loop.fmu"
    assert run_export(export_args(kind="container", fmus=str(fmu_dirs[2]), out=str(out),
                                         disturbance=6.0)) == 0
    proc = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(out), "--output-file",
                           str(tmp_path / "out.csv")], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = np.genfromtxt(tmp_path / "out.csv", delimiter=",", names=True)
    assert data["time"][-1] == pytest.approx(20.0)
    assert abs(data["y"][-1] - 0.3) < 1e-3 and np.all(data["d_in"] == 6.0)


# --------------------------------------------------------------------------------------------
# source FMUs: a third-party build path (fmpy compile: CMake, SourceFiles / buildDescription)
# --------------------------------------------------------------------------------------------

def _strip_binaries(src: Path, dst: Path) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item))
    return dst


@pytest.mark.slow
@pytest.mark.needs_cmake
@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_compile_rebuilds_identical_fmus(tmp_path, tmp_path_factory, fmu_dirs, version):
    loop = ex.find_loop_fmus(fmu_dirs[version], "duffing", "li2")
    ref, fmus, conns = master(tmp_path_factory, loop, 6.0, "gauss-seidel", stop_time=8.0)
    rebuilt = {}
    for inst, path in fmus.items():
        target = _strip_binaries(Path(path), tmp_path / Path(path).name)
        proc = subprocess.run([sys.executable, "-m", "fmpy", "compile", str(target)],
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        with zipfile.ZipFile(target) as z:
            assert any(n.startswith("binaries/") and n.endswith(".so") for n in z.namelist())
        rebuilt[inst] = target
    pairs = [(f"{c.start_element}.{c.start_connector}", f"{c.end_element}.{c.end_connector}")
             for c in conns]
    again = cosimulate(rebuilt, pairs, stop_time=8.0, step_size=H)
    for key in ("plant.y", "controller.u"):
        assert np.array_equal(again[key], ref[key]), key


# --------------------------------------------------------------------------------------------
# controller data for MATLAB (.mat)
# --------------------------------------------------------------------------------------------

def _affine_from_matlab(M, rho):
    """docs/toolchains.md: M(rho) = M(:,:,1) + sum_i rho(i) M(:,:,1+i)."""
    M = M if M.ndim == 3 else M[:, :, None]
    return M[:, :, 0] + sum(r * M[:, :, 1 + i] for i, r in enumerate(rho))


def _reconstruct_from_matlab(c, rho):
    """The documented reconstruction, evaluated on the raw loadmat fields."""
    dec, gp = c["decision"][0, 0], c["genplant"][0, 0]
    X, Y = _affine_from_matlab(dec["X"], rho), _affine_from_matlab(dec["Y"], rho)
    Ahat, Chat = _affine_from_matlab(dec["Ahat"], rho), _affine_from_matlab(dec["Chat"], rho)
    A, B2, C2 = (_affine_from_matlab(gp[k], rho) for k in ("A", "B2", "C2"))
    Dk, Bk = dec["Dhat"], c["Bk"]          # Bk = Bhat - Y B2 Dk, constant (stored)
    S = np.eye(X.shape[0]) - Y @ X
    Ck = np.linalg.solve(S.T, (Chat - Dk @ C2 @ X).T).T
    Ak = np.linalg.solve(S.T, (Ahat - Bk @ C2 @ X - Y @ B2 @ Chat - Y @ A @ X).T).T
    return Ak, Bk, Ck, Dk


def _rel(a, b):
    return np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b)))


@pytest.mark.parametrize("design", ["li2", "l2"])
def test_mat_export_loads_back_and_matches_the_python_controller(tmp_path, fmu_dirs, designs,
                                                                  design):
    from generator.synthesis.verify import verification_grid
    inc, realized, report = designs.get(design, check=False)
    out = tmp_path / "c.mat"
    assert run_export(export_args(kind="mat", fmus=str(fmu_dirs[2]), design=design,
                                         out=str(out))) == 0
    c = scipy.io.loadmat(out)["controller"][0, 0]
    assert c["format"][0] == "lpvfmu-controller-mat" and c["design"][0] == design
    assert float(c["gamma"][0, 0]) == inc.gamma and c["guarantee"][0] == inc.guarantee.text()
    sch = c["scheduling"][0, 0]
    assert [str(n[0]) for n in sch["names"][0]] == ["rho"]
    assert [str(m[0]) for m in sch["maps_matlab"][0]] == ["y.^2"]
    assert (sch["lower"][0, 0], sch["upper"][0, 0]) == (0.0, 2.0)
    # the decision data reproduce dK(rho) exactly, off the grid too
    for rho in ([0.0], [0.3712], [1.0], [2.0], [2.5]):
        for got, want in zip(_reconstruct_from_matlab(c, rho), inc.matrices(rho)):
            assert _rel(got, want) <= 1e-10
    # the samples are dK (and K for li2) on the verification grid
    grid = c["grid"][0, 0]
    axis = grid["axes"][0, 0].ravel()
    np.testing.assert_array_equal(axis, verification_grid(report.generalized_plant)[:, 0])
    dk = grid["dK"][0, 0]
    for i, rho in enumerate(axis):
        for name, want in zip(("Ak", "Bk", "Ck", "Dk"), inc.matrices([rho])):
            np.testing.assert_array_equal(dk[name][:, :, i], want)
        if design == "li2":
            K = grid["K"][0, 0]
            for name, want in zip("ABCD", realized.state_space([rho])):
                np.testing.assert_array_equal(K[name][:, :, i], want)
    assert ("K" in grid.dtype.names) == (design == "li2")
    assert bool(c["realized"][0, 0]["primal_form"][0, 0]) == (design == "li2")
    # read back into Python: the same controller
    back = matexport.load_incremental_controller(out)
    for rho in ([0.0], [1.3], [2.0]):
        for got, want in zip(back.matrices(rho), inc.matrices(rho)):
            np.testing.assert_array_equal(got, want)
    assert back.scheduling_maps == inc.scheduling_maps and back.options == json.loads(
        json.dumps(inc.options, default=str))


def _hand_made(n_rho: int, seed: int = 3) -> IncrementalController:
    """X, Y != I, 0 so that the reconstruction's inverse matters; two scheduling variables."""
    rng = np.random.default_rng(seed)
    n = 3

    def aff(r, c, scale=1.0, base=None):
        terms = [scale * rng.standard_normal((r, c)) for _ in range(n_rho + 1)]
        if base is not None:
            terms[0] = terms[0] + base
        return Affine(tuple(terms))
    sym = lambda M: Affine(tuple(0.5 * (T + T.T) for T in M.terms))  # noqa: E731
    X, Y = sym(aff(n, n, 0.1, np.eye(n))), sym(aff(n, n, 0.1))
    dec = Decision(X=X, Y=Y, Ahat=aff(n, n), Bhat=rng.standard_normal((n, 1)), Chat=aff(1, n),
                   Dhat=rng.standard_normal((1, 1)))
    y = sp.Symbol("y", real=True)
    B2 = aff(n, 1)
    return IncrementalController(
        design=DESIGNS["li2"], preset="default", gamma=1.5, guarantee=guarantee_of(DESIGNS["li2"], {}), options={"k": [1, 2]},
        scheduling_names=tuple(f"rho{i}" for i in range(n_rho)),
        scheduling_maps=tuple(y ** (i + 1) for i in range(n_rho)),
        lower=np.zeros(n_rho), upper=np.arange(1, n_rho + 1, dtype=float),
        input_names=("y",), output_names=("u",), decision=dec, A=aff(n, n), B2=B2,
        C2=aff(1, n), Bk=dec.Bhat - Y.terms[0] @ B2.terms[0] @ dec.Dhat, Dk=dec.Dhat)


def test_mat_with_two_scheduling_variables_is_an_lpvtools_grid(tmp_path):
    inc = _hand_made(2)
    out = matexport.write_controller_mat(tmp_path / "c.mat", inc, model="toy")
    c = scipy.io.loadmat(out)["controller"][0, 0]
    dk = c["grid"][0, 0]["dK"][0, 0]
    axes = [a.ravel() for a in c["grid"][0, 0]["axes"][0]]
    assert [len(a) for a in axes] == [11, 11]                 # verification grid: 11 per axis
    assert dk["Ak"].shape == (3, 3, 11, 11) and c["decision"][0, 0]["X"].shape == (3, 3, 3)
    for i, j in ((0, 0), (3, 7), (10, 10)):
        rho = [axes[0][i], axes[1][j]]
        np.testing.assert_array_equal(dk["Ak"][:, :, i, j], inc.matrices(rho)[0])
        for got, want in zip(_reconstruct_from_matlab(c, rho), inc.matrices(rho)):
            assert _rel(got, want) <= 1e-10
    K = c["grid"][0, 0]["K"][0, 0]
    np.testing.assert_array_equal(K["A"][:, :, 2, 5], realize(inc).state_space(
        [axes[0][2], axes[1][5]])[0])


# --------------------------------------------------------------------------------------------
# the command: bad input is a clear LpvFmuError (exit 2) and leaves nothing behind
# --------------------------------------------------------------------------------------------

def test_export_command_writes_each_kind(tmp_path, fmu_dirs):
    for kind, name in (("ssp", "a.ssp"), ("container", "a.fmu"), ("mat", "a.mat")):
        out = tmp_path / name
        assert run_export(export_args(kind=kind, fmus=str(fmu_dirs[2]), out=str(out),
                                             stop_time=5.0)) == 0
        assert out.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.fmu", "a.mat", "a.ssp"]
    assert ex.read_ssp_default_experiment(tmp_path / "a.ssp").stop_time == 5.0


def test_cli_export_exit_code_2_without_fmus(tmp_path, capsys):
    from generator.cli import main
    out = tmp_path / "x.ssp"
    code = main(["export", "ssp", "--fmus", str(tmp_path / "none"), "--out", str(out)])
    assert code == 2
    assert "no such folder" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("case", ["no_fmus", "missing_controller", "fmi3_ssp", "mixed_ssp",
                                  "no_folder", "readonly", "target_is_dir", "bad_step",
                                  "bad_kind", "no_json"])
def test_export_bad_input_is_a_clear_error(tmp_path, fmu_dirs, case):
    src = tmp_path / "fmus"
    src.mkdir()
    target_dir = tmp_path / "out"
    target_dir.mkdir()
    kind, out = "ssp", target_dir / "x.ssp"
    if case in ("missing_controller", "no_json"):
        shutil.copy(fmu_dirs[2] / "duffing_plant.fmu", src)
    if case == "no_json":
        shutil.copy(fmu_dirs[2] / "duffing_li2_controller.fmu", src)
        kind, out = "mat", target_dir / "x.mat"
    if case in ("fmi3_ssp", "readonly", "target_is_dir", "bad_step", "bad_kind", "no_folder"):
        src = fmu_dirs[3] if case == "fmi3_ssp" else fmu_dirs[2]
    if case == "mixed_ssp":
        shutil.copy(fmu_dirs[2] / "duffing_plant.fmu", src)
        shutil.copy(fmu_dirs[3] / "duffing_li2_controller.fmu", src)
    if case == "no_folder":
        out = tmp_path / "missing" / "x.ssp"
    if case == "readonly":
        if os.geteuid() == 0:
            target_dir = Path("/proc")            # root ignores permission bits
            out = target_dir / "x.ssp"
        else:
            target_dir.chmod(0o500)
    if case == "target_is_dir":
        out = target_dir
    args = export_args(kind=kind, fmus=str(src), out=str(out))
    if case == "bad_step":
        args["step_size"] = -1.0
    if case == "bad_kind":
        args["kind"] = "zip"
    expected = {"no_fmus": "not found", "missing_controller": "controller.fmu: not found",
                "fmi3_ssp": "FMI 2.0", "mixed_ssp": "FMI 2.0", "no_folder": "does not exist",
                "readonly": "cannot write", "target_is_dir": "is a folder",
                "bad_step": "step size", "bad_kind": "unknown export kind",
                "no_json": "controller.json: not found"}[case]
    before = sorted(p.name for p in target_dir.iterdir()) if case != "readonly" else None
    with pytest.raises(LpvFmuError, match=expected) as info:
        run_export(args)
    assert info.value.exit_code == 2
    assert "\n" not in str(info.value)
    if before is not None:
        assert sorted(p.name for p in target_dir.iterdir()) == before   # nothing half-written
