"""Building FMUs: fmpy validation (XSD and rules) for FMI 2 and 3, `fmpy.simulate_fmu` with no
options, rebuilding from the FMU's own sources with fmpy's CMake build, and clean failures
(no C compiler, a compile error) that leave no partial file."""

from __future__ import annotations

import dataclasses
import importlib.util
import shutil
import threading
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from generator.errors import BuildError
from generator.fmu.build import CACHE_ENV, build_controller_fmu, build_fmu, build_gain_fmu, build_plant_fmu
from generator.fmu.plant_sources import generate_plant_sources

KINDS = ["plant", "l2", "li2", "gain"]


@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("kind", KINDS)
def test_fmu_passes_validation_and_describes_itself(kind, fmi_version, built_fmu):
    path = built_fmu(kind, fmi_version)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.fmiVersion == f"{fmi_version}.0"
    cs = md.coSimulation
    assert cs.canHandleVariableCommunicationStepSize
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    exp = md.defaultExperiment
    assert (float(exp.startTime), float(exp.stopTime), float(exp.stepSize)) == (0.0, 20.0, 1e-3)
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    platform = fmpy.platform if fmi_version == 2 else fmpy.platform_tuple
    assert f"binaries/{platform}/{cs.modelIdentifier}{fmpy.sharedLibraryExtension}" in names
    assert {"sources/model.c", "sources/model.h", f"sources/fmi{fmi_version}Functions.c"} <= names
    if fmi_version == 3:
        assert "sources/buildDescription.xml" in names
    sources = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    kernel = ["zoh.c"] if kind in ("l2", "li2") else []
    assert sorted(sources) == sorted(["model.c", "fmi_common.c", f"fmi{fmi_version}Functions.c"] + kernel)
    assert {f"sources/{name}" for name in sources} <= names


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_variable_types_and_causalities(fmi_version, duffing, built_fmu):
    md = read_model_description(str(built_fmu("li2", fmi_version)))
    v = {x.name: x for x in md.modelVariables}
    assert v["r"].causality == v["y"].causality == "input"
    assert v["u"].causality == v["rho"].causality == v["rho_clipped"].causality == "output"
    assert v["rho_clipped"].type == ("Integer" if fmi_version == 2 else "Int32")
    assert v["u"].type == ("Real" if fmi_version == 2 else "Float64")
    assert v["xk0_1"].causality == "parameter" and float(v["xk0_1"].start) == 0.0
    assert "gamma" in md.description and "li2" in md.description
    md = read_model_description(str(built_fmu("plant", fmi_version)))
    v = {x.name: x for x in md.modelVariables}
    assert {n: float(v[n].start) for n in ("m", "k1", "k2", "d")} == duffing.parameters
    assert v["u"].causality == v["d_in"].causality == "input"
    assert v["y"].causality == v["x1"].causality == v["x2"].causality == "output"


@pytest.mark.parametrize("kind", KINDS)
def test_fmi2_omits_time_and_keeps_indices_consistent(kind, built_fmu):
    """FMI 2 needs no independent variable (importers warn about one without a start value):
    the value references stay those of FMI 3 (time = 0 there), the 1-based ModelStructure
    indices point at the right variables, and dependencies name the direct inputs."""
    md2 = read_model_description(str(built_fmu(kind, 2)))
    md3 = read_model_description(str(built_fmu(kind, 3)))
    assert all(v.causality != "independent" for v in md2.modelVariables)
    time = [v for v in md3.modelVariables if v.causality == "independent"]
    assert [(v.name, v.valueReference) for v in time] == [("time", 0)]
    assert {(v.name, v.valueReference) for v in md2.modelVariables} == \
        {(v.name, v.valueReference) for v in md3.modelVariables if v.causality != "independent"}
    for md in (md2, md3):
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        derivatives = [v.name for v in md.modelVariables if v.derivative is not None]
        assert [u.variable.name for u in md.outputs] == outputs
        assert [u.variable.name for u in md.derivatives] == derivatives
        assert [u.variable.name for u in md.initialUnknowns] == outputs + derivatives
        deps = {u.variable.name: sorted(d.name for d in (u.dependencies or [])) for u in md.outputs + md.derivatives}
        if kind in ("l2", "li2"):
            assert deps == {"u": ["r", "y"], "rho": ["y"], "rho_clipped": []}
        elif kind == "gain":
            assert deps == {"y": ["u"]}
        else:       # no direct feedthrough from the inputs; model exchange: the states
            assert deps == {"y": ["x1"], "x1": ["x1"], "x2": ["x2"],
                            "der(x1)": ["x2"], "der(x2)": ["d_in", "u", "x1", "x2"]}
            assert {v.name: v.derivative.name for v in md.modelVariables if v.derivative} == \
                {"der(x1)": "x1", "der(x2)": "x2"}


@pytest.mark.skipif(importlib.util.find_spec("libcosimpy") is None, reason="needs libcosimpy")
def test_libcosim_loads_the_fmi2_fmus_without_fmil_messages(capfd, built_fmu):
    """libcosim's FMI Library used to print 'Start attribute is required ...' twice per FMU
    for the FMI 2 time variable."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave
    log_output_level(CosimLogLevel.WARNING)
    capfd.readouterr()
    execution = CosimExecution.from_step_size(1_000_000)
    for kind in ("plant", "li2", "gain"):
        assert execution.add_local_slave(CosimLocalSlave(str(built_fmu(kind, 2)), kind)) >= 0
    assert execution.simulate_until(10_000_000)
    captured = capfd.readouterr()
    assert "FMI2XML" not in captured.err + captured.out
    assert "[error]" not in captured.err + captured.out


@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("kind", KINDS)
def test_simulate_fmu_runs_with_no_options(kind, fmi_version, built_fmu):
    result = fmpy.simulate_fmu(str(built_fmu(kind, fmi_version)))
    assert result["time"][-1] == pytest.approx(20.0)
    for name in result.dtype.names:
        assert np.all(np.isfinite(result[name]))


def _run(path, kind):
    t = np.array([0.0, 0.5, 0.5, 2.0])
    if kind == "plant":
        sig = np.array(list(zip(t, [1.0, 1.0, -3.0, -3.0], [0.0, 0.0, 6.0, 6.0])),
                       dtype=[("time", float), ("u", float), ("d_in", float)])
    else:
        sig = np.array(list(zip(t, [1.0, 1.0, 0.0, 0.0], [0.2, 0.2, 1.1, 1.1])),
                       dtype=[("time", float), ("r", float), ("y", float)])
    return fmpy.simulate_fmu(str(path), stop_time=2.0, output_interval=1e-3, input=sig)


@pytest.mark.slow
@pytest.mark.needs_cmake
@pytest.mark.parametrize("kind, fmi_version", [("li2", 2), ("plant", 2), ("l2", 3), ("plant", 3)])
def test_rebuild_from_sources_with_fmpy_gives_identical_outputs(kind, fmi_version, tmp_path, built_fmu):
    """The `fmpy compile` path: CMake over the FMU's sources/ (FMI 2 SourceFiles, FMI 3
    buildDescription.xml) with fmpy's own headers."""
    from fmpy.build import build_platform_binary
    from fmpy.util import create_zip_archive

    original = built_fmu(kind, fmi_version)
    unzipdir = tmp_path / "unzipped"
    fmpy.extract(str(original), unzipdir=str(unzipdir))
    shutil.rmtree(unzipdir / "binaries")
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipdir=unzipdir, build_dir=tmp_path / "build")
    rebuilt = tmp_path / original.name
    create_zip_archive(rebuilt, unzipdir)
    a, b = _run(original, kind), _run(rebuilt, kind)
    for name in a.dtype.names:
        scale = max(np.max(np.abs(a[name])), 1e-300)
        assert np.max(np.abs(a[name] - b[name])) <= 1e-15 * scale, name


# ---- failures leave nothing behind --------------------------------------------------------------

def test_missing_c_compiler_is_a_build_error(tmp_path, monkeypatch, duffing):
    target = tmp_path / "plant.fmu"
    monkeypatch.setenv("CC", "no-such-cc-lpvfmu")
    with pytest.raises(BuildError, match="no C compiler"):
        build_plant_fmu(duffing, target)
    monkeypatch.delenv("CC")
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(BuildError, match="no C compiler: 'cc' is not on PATH"):
        build_plant_fmu(duffing, target)
    assert list(tmp_path.iterdir()) == []


def test_compile_error_is_a_build_error_and_keeps_the_old_file(tmp_path, duffing):
    target = tmp_path / "plant.fmu"
    target.write_bytes(b"previous FMU")
    sources = generate_plant_sources(duffing, 2)
    broken = dict(sources.files)
    broken["sources/model.c"] = broken["sources/model.c"].replace("return MODEL_OK;", "return MODEL_OK", 1)
    with pytest.raises(BuildError, match=r"compiling model\.c of duffing_plant failed: .*error"):
        build_fmu(dataclasses.replace(sources, files=broken), target)
    assert target.read_bytes() == b"previous FMU"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plant.fmu"]


def test_warnings_are_errors(tmp_path, duffing):
    sources = generate_plant_sources(duffing, 3)
    files = dict(sources.files)
    files["sources/model.c"] += "\nstatic int unused_function(void) { return 0; }\n"
    with pytest.raises(BuildError, match="unused"):
        build_fmu(dataclasses.replace(sources, files=files), tmp_path / "p.fmu")
    assert list(tmp_path.iterdir()) == []


def test_invalid_model_description_is_rejected_before_writing(tmp_path, duffing):
    sources = generate_plant_sources(duffing, 2)
    files = dict(sources.files)
    files["modelDescription.xml"] = files["modelDescription.xml"].replace('causality="input"', 'causality="inptu"', 1)
    with pytest.raises(BuildError, match="validation"):
        build_fmu(dataclasses.replace(sources, files=files), tmp_path / "p.fmu")
    assert list(tmp_path.iterdir()) == []


def test_unwritable_target_folder_is_a_build_error(tmp_path, duffing):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(BuildError):
        build_plant_fmu(duffing, blocker / "plant.fmu")


# ---- the object cache (the component-independent sources, and the components' cores) ---------------

def _cache_entries(cache, *, cores: bool = False):
    """The cached objects: of the component-independent sources, or (cores) of the components'
    model.c (cached by content: one per distinct component)."""
    names = sorted(p.name for p in cache.iterdir()) if cache.is_dir() else []
    return [n for n in names if n.startswith("model-") == cores]


@pytest.mark.slow
def test_wrapper_and_kernel_objects_are_cached_and_reused(tmp_path, monkeypatch, duffing, controller_of):
    cache = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(cache))
    build_plant_fmu(duffing, tmp_path / "plant.fmu", fmi_version=2)
    entries = _cache_entries(cache)
    assert [e.split("-")[0] for e in entries] == ["fmi2Functions", "fmi_common"]
    assert all(e.endswith(".o") for e in entries)
    build_gain_fmu(tmp_path / "gain.fmu", fmi_version=2)                  # same adapter and FMI logic
    assert _cache_entries(cache) == entries
    for kind in ("l2", "li2", "stiff_li2"):                              # zoh.c per controller size
        build_controller_fmu(controller_of(kind), duffing, tmp_path / f"{kind}.fmu", fmi_version=2)
    sizes = {controller_of(kind).n_states for kind in ("l2", "li2", "stiff_li2")}
    assert len([e for e in _cache_entries(cache) if e.startswith("zoh-")]) == len(sizes)
    assert len(_cache_entries(cache)) == 2 + len(sizes)                  # no temporary files left
    build_gain_fmu(tmp_path / "gain3.fmu", fmi_version=3)                 # the FMI logic is version-independent
    assert [e.split("-")[0] for e in _cache_entries(cache) if not e.startswith("zoh-")] == \
        ["fmi2Functions", "fmi3Functions", "fmi_common"]
    # one core object per distinct model.c (its key is its content), none for a repeated build
    cores = len(_cache_entries(cache, cores=True))
    assert 5 <= cores <= 6         # plant, gain (FMI 2; FMI 3 if its core differs), 3 controllers
    build_controller_fmu(controller_of("li2"), duffing, tmp_path / "li2_again.fmu", fmi_version=2)
    assert len(_cache_entries(cache, cores=True)) == cores
    assert (tmp_path / "li2_again.fmu").read_bytes() == (tmp_path / "li2.fmu").read_bytes()
    for name in ("plant", "gain", "l2", "li2", "stiff_li2"):
        assert validate_fmu(str(tmp_path / f"{name}.fmu")) == []


@pytest.mark.slow
def test_damaged_cache_entry_is_rebuilt(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(cache))
    build_gain_fmu(tmp_path / "a.fmu", fmi_version=3)
    entry, = (cache / e for e in _cache_entries(cache) if e.startswith("fmi_common-"))
    entry.write_bytes(b"not an object file")
    build_gain_fmu(tmp_path / "b.fmu", fmi_version=3)
    assert entry.read_bytes() != b"not an object file"
    result = fmpy.simulate_fmu(str(tmp_path / "b.fmu"), stop_time=0.01)
    assert result["time"][-1] == pytest.approx(0.01)


@pytest.mark.slow
def test_unusable_or_disabled_cache_still_builds(tmp_path, monkeypatch):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    monkeypatch.setenv(CACHE_ENV, str(blocker / "cache"))
    build_gain_fmu(tmp_path / "a.fmu", fmi_version=2)
    monkeypatch.setenv(CACHE_ENV, "")                     # empty: no cache at all
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    build_gain_fmu(tmp_path / "b.fmu", fmi_version=2)
    assert not (tmp_path / "xdg").exists() and not (tmp_path / "home").exists()
    for name in ("a", "b"):
        assert validate_fmu(str(tmp_path / f"{name}.fmu")) == []


@pytest.mark.slow
def test_concurrent_builds_share_an_empty_cache(tmp_path, monkeypatch):
    """Builds racing to fill the cache: each writes its own temporary object and os.replace's
    it, so every build links a whole object and nothing partial stays behind."""
    cache = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(cache))
    errors = []

    def build(i):
        try:
            build_gain_fmu(tmp_path / f"gain{i}.fmu", fmi_version=2)
        except Exception as exc:           # collected for the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=build, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert len(_cache_entries(cache)) == 2              # the adapter and the FMI logic
    assert len(_cache_entries(cache, cores=True)) == 1  # the four builds' one core
    for i in range(4):
        assert validate_fmu(str(tmp_path / f"gain{i}.fmu")) == []
