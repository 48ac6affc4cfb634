"""The compiled co-simulation engine (generator/interop/engine_c.py, templates/runner/cosim_runner.c)
against the fmpy master (generator/sim/master.py): the same trajectories bit for bit, a reset
instance that runs as a fresh one, FMU errors and crashes reported as failed runs (in the
process and on a Dask worker), and `--engine` checked.

The Duffing FMUs are generated once per module for FMI 2 and FMI 3 (both designs); the failing
FMUs are tests/drivers/faulty_fmu.c."""

from __future__ import annotations

import signal
import types
from pathlib import Path

import numpy as np
import pytest
from drivers.build import faulty_fmu

from generator.campaign.engine import Engine, Task
from generator.campaign.inputs import load_inputs
from generator.campaign.signals import random_pair
from generator.campaign.tasks import (
    RunConfig,
    compare_engines,
    fmu_digest,
    install_fmus,
    simulate_runs,
)
from generator.cli import main
from generator.errors import IncompleteSimulation, SimulationError
from generator.experiment.scenario import PAPER
from generator.interop import engine_c
from generator.sim.closed_loop import closed_loop_connections
from generator.sim.master import cosimulate as fmpy_cosimulate


@pytest.fixture(scope="module")
def loops(tmp_path_factory, designs) -> dict[int, Path]:
    """FMI version -> a folder with the Duffing plant and both controllers (FMUs and JSON):
    what `lpvfmu generate --no-check --fmi N` writes for them, by the library call it makes,
    from the session's verified designs (tests/synthesis shares them) instead of a second
    synthesis and verification per FMI version."""
    from generator.workflow import build_fmus
    designed = {d: designs.get(d) for d in ("l2", "li2")}
    out = {}
    for fmi in (2, 3):
        folder = tmp_path_factory.mktemp(f"engine_fmi{fmi}") / "fmus"
        build_fmus(designs.plant(), designed, folder, fmi_version=fmi)
        out[fmi] = folder
    return out


def _loop(folder: Path, design: str):
    plant, ctrl = folder / "duffing_plant.fmu", folder / f"duffing_{design}_controller.fmu"
    conns, refs, dists = closed_loop_connections(plant, ctrl)
    return {"plant": plant, "controller": ctrl}, conns, refs, dists


def assert_same_result(a, b) -> None:
    """Every recorded value, the time, the end readout and the step count: the same bits."""
    assert list(a.values) == list(b.values)
    np.testing.assert_array_equal(a.time, b.time)
    for key in a.values:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert a.final == b.final
    assert a.steps_done == b.steps_done and a.complete == b.complete


EXPERIMENT = [pytest.param(2, "gauss-seidel", id="fmi2-gauss-seidel"),
              pytest.param(2, "jacobi", id="fmi2-jacobi", marks=pytest.mark.slow),
              pytest.param(3, "gauss-seidel", id="fmi3-gauss-seidel", marks=pytest.mark.slow),
              pytest.param(3, "jacobi", id="fmi3-jacobi")]


@pytest.mark.slow
@pytest.mark.parametrize("fmi, mode", EXPERIMENT)
def test_engines_agree_bit_for_bit_on_the_experiment(loops, fmi, mode):
    """The Duffing experiment's four runs (l2 and li2, d_in = 0 and 6 N)."""
    for design in ("l2", "li2"):
        fmus, conns, refs, dists = _loop(loops[fmi], design)
        for d in PAPER.disturbances:
            signals = {f"controller.{n}": PAPER.reference for n in refs}
            signals.update({f"plant.{n}": f"constant:{d:g}" for n in dists})
            kw = dict(stop_time=PAPER.stop_time, step_size=PAPER.step_size, signals=signals,
                      mode=mode, progress=False)
            ref = fmpy_cosimulate(fmus, conns, **kw)
            fast = engine_c.cosimulate(fmus, conns, **kw)
            assert_same_result(ref, fast)
            assert fast.final["controller.rho_clipped"] == ref.final["controller.rho_clipped"]


def _campaign_config(folder: Path, tmp: Path):
    inputs = load_inputs(model=None, fmus_dir=folder, design="li2", stop_time=20.0,
                         step_size=1e-3)
    install_fmus(inputs.files, tmp)
    return inputs.config


@pytest.mark.slow
def test_engines_agree_on_twenty_random_campaign_runs(loops, tmp_path):
    cfg = _campaign_config(loops[2], tmp_path)
    for i in range(10):
        samples = list(random_pair(cfg.signals, 11, i).signals(cfg.signals))
        fast = simulate_runs(cfg, samples, engine="c")
        ref = simulate_runs(cfg, samples, engine="fmpy")
        for a, b in zip(fast, ref):
            assert a.complete and b.complete
            for k in ("y", "u", "rho"):
                np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
            assert a.clipped == b.clipped


@pytest.mark.slow
def test_compare_engines_task_on_a_campaign_pair(loops, tmp_path):
    """The check every campaign runs on its worst case (FMI 3 here: the campaign tests use 2)."""
    cfg = _campaign_config(loops[3], tmp_path)
    out = compare_engines(cfg, random_pair(cfg.signals, 3, 0))
    assert out["runs"] == 2 and out["complete"]
    assert out["identical"] and out["max_abs_difference"] == 0.0


@pytest.mark.slow
def test_reset_restores_the_initial_state(loops):
    """A run on a reset instance equals the run of a fresh instance, bit for bit; the reset
    was used (and its serialized state checked), not silently replaced by an instantiation."""
    fmus, conns, refs, dists = _loop(loops[2], "li2")
    r = {f"controller.{n}": "step:0:0.3:5" for n in refs}
    other = {f"controller.{n}": "sine:0.2:0.5" for n in refs}
    for sig in (r, other):
        sig.update({f"plant.{n}": "step:0:6:10" for n in dists})
    kw = dict(stop_time=12.0, step_size=1e-3)
    engine_c.close_sessions()
    fresh = engine_c.cosimulate(fmus, conns, signals=r, **kw)          # a fresh instance
    batch = engine_c.cosimulate_batch(fmus, conns, [(other, {}), (r, {}), (other, {})], **kw)
    assert_same_result(fresh, batch[1])                                # after one reset
    assert_same_result(batch[0], batch[2])
    assert not np.array_equal(batch[0]["plant.y"], fresh["plant.y"])   # the runs do differ
    (session,) = engine_c._SESSIONS.values()
    for name, c in session.counts().items():
        assert c == {"resets": 3, "instantiations": 1, "reset_mismatches": 0,
                     "resets_used": True}, name


@pytest.mark.slow
def test_threads_running_batches_at_once_give_the_serial_bits(loops, tmp_path):
    """A campaign's worker threads (engine.Engine.start(processes=False)): each thread has its
    own session, the loops run side by side without the GIL, and every run equals the serial
    run bit for bit (also a crash-catching installation shared by the threads)."""
    import threading

    cfg = _campaign_config(loops[2], tmp_path)
    batches = [list(random_pair(cfg.signals, 5, i).signals(cfg.signals)) for i in range(4)]
    serial = [simulate_runs(cfg, b, engine="c") for b in batches]
    parallel: dict[int, list] = {}
    barrier = threading.Barrier(len(batches))

    def work(i):
        barrier.wait()
        parallel[i] = simulate_runs(cfg, batches[i], engine="c")

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(batches))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, runs in enumerate(serial):
        for a, b in zip(runs, parallel[i]):
            assert a.complete and b.complete
            for k in ("y", "u", "rho"):
                np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    idents = {key[-1] for key in engine_c._SESSIONS}
    assert len(idents) >= len(batches)               # a session per thread


def _pair(tmp_path: Path, fault: int):
    return {"a": faulty_fmu(tmp_path, fault, f"faulty{fault}"),
            "b": faulty_fmu(tmp_path, 0, "follower")}


KW = dict(stop_time=1.0, step_size=0.1, signals={"a.u": "ramp:0:1:0:1"})


def test_an_fmu_without_serialization_gets_a_fresh_instance_per_run(tmp_path):
    fmus = _pair(tmp_path, 0)
    runs = engine_c.cosimulate_batch(fmus, [("a.y", "b.u")], [(KW["signals"], {})] * 3,
                                     stop_time=1.0, step_size=0.1)
    for res in runs:
        assert_same_result(runs[0], res)
    session = next(s for s in engine_c._SESSIONS.values() if "a" in s.layout.comps)
    assert session.counts()["a"] == {"resets": 0, "instantiations": 3, "reset_mismatches": 0,
                                     "resets_used": False}


def test_error_status_mid_run_reads_as_through_fmpy(tmp_path):
    fmus = _pair(tmp_path, 1)
    errors = {}
    for name, run in (("fmpy", fmpy_cosimulate), ("c", engine_c.cosimulate)):
        with pytest.raises(IncompleteSimulation) as info:
            run(fmus, [("a.y", "b.u")], **KW)
        errors[name] = info.value
    assert str(errors["c"]) == str(errors["fmpy"])
    assert "fmi2DoStep failed with status 3 (error)" in str(errors["c"])
    assert "planted failure at t = 0.5 s" in str(errors["c"])
    assert_same_result(errors["fmpy"].partial, errors["c"].partial)
    assert errors["c"].partial.time[-1] == pytest.approx(0.5)


def test_crash_inside_an_fmu_is_a_failed_run_and_the_process_goes_on(tmp_path):
    fmus = _pair(tmp_path, 2)
    with pytest.raises(IncompleteSimulation) as info:
        engine_c.cosimulate(fmus, [("a.y", "b.u")], **KW)
    assert info.value.crash_signal == signal.SIGSEGV
    assert "a crashed at t = 0.5 s" in str(info.value) and "SIGSEGV" in str(info.value)
    assert info.value.partial.time[-1] == pytest.approx(0.5)
    # the next run of the same FMUs instantiates afresh and fails the same way, not worse
    with pytest.raises(IncompleteSimulation):
        engine_c.cosimulate(fmus, [("a.y", "b.u")], **KW)
    good = engine_c.cosimulate(_pair(tmp_path, 0), [("a.y", "b.u")], **KW)
    assert good.complete


@pytest.fixture
def forked_workers():
    """Dask worker processes forked from one forkserver that has imported distributed and the
    campaign's task module (as dask's own test suite does): a new worker costs ~0.1 s instead
    of the ~2.8 s of a fresh interpreter importing them (spawn, the default). The kill test
    below starts five workers. What is tested (the task's outcome, the worker's death and the
    resubmissions) does not depend on how the process was started."""
    import multiprocessing

    import dask
    from distributed.utils import get_mp_context
    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        get_mp_context()           # distributed sets its own preload list once: extend it after
        multiprocessing.get_context("forkserver").set_forkserver_preload(
            ["distributed", "generator.campaign.tasks", "generator.campaign.engine"])
        yield


@pytest.mark.slow
@pytest.mark.usefixtures("forked_workers")
def test_failed_tasks_on_a_dask_worker_report_the_fmu_and_the_signal(tmp_path):
    """Through the campaign's task function and engine: an FMU error and an FMU crash on a
    worker give finished tasks with failed runs (the FMU's message, the signal); the worker
    survives (nothing resubmitted) and runs the next task."""
    names = {fault: faulty_fmu(tmp_path, fault, f"faulty{fault}") for fault in (0, 1, 2)}
    files = {fmu_digest(p.read_bytes()): (p.name, p.read_bytes()) for p in names.values()}
    sha = {fault: fmu_digest(p.read_bytes()) for fault, p in names.items()}

    def config(fault):
        return RunConfig(plant_fmu=sha[fault], controller_fmu=sha[0],
                         connections=(("plant.y", "controller.u"),), reference_inputs=(),
                         disturbance_inputs=("plant.u",), outputs=("plant.y",),
                         controls=("controller.y",), scheduling=(), rho_lower=(), rho_upper=(),
                         signals=types.SimpleNamespace(step_size=0.1), norms=None)

    samples = [(np.zeros((11, 0)), np.linspace(0.0, 1.0, 11)[:, None])]
    engine = Engine.start(workers=1, scheduler=None, files=files)
    try:
        tasks = [Task(f"engine-c-test-{fault}", simulate_runs, (config(fault), samples))
                 for fault in (1, 2, 0)]
        out = engine.run(tasks, None, progress=False, label="faults")
        assert engine.resubmitted == 0
    finally:
        engine.close()
    error, crash, good = (out[t.key][0] for t in tasks)
    assert not error.complete and "planted failure at t = 0.5 s" in error.error
    assert not crash.complete and "SIGSEGV" in crash.error and "fmi2DoStep" in crash.error
    assert good.complete and good.error is None


@pytest.mark.slow
@pytest.mark.usefixtures("forked_workers")
def test_a_task_that_keeps_killing_its_worker_stops_the_campaign(tmp_path):
    """SIGKILL cannot be caught: the worker dies, the task is resubmitted a bounded number of
    times, then one CampaignError names it (no endless loop)."""
    import dask

    from generator.campaign.engine import MAX_RESUBMISSIONS
    from generator.errors import CampaignError

    names = {fault: faulty_fmu(tmp_path, fault, f"faulty{fault}") for fault in (0, 3)}
    files = {fmu_digest(p.read_bytes()): (p.name, p.read_bytes()) for p in names.values()}
    sha = {fault: fmu_digest(p.read_bytes()) for fault, p in names.items()}
    cfg = RunConfig(plant_fmu=sha[3], controller_fmu=sha[0],
                    connections=(("plant.y", "controller.u"),), reference_inputs=(),
                    disturbance_inputs=("plant.u",), outputs=("plant.y",),
                    controls=("controller.y",), scheduling=(), rho_lower=(), rho_upper=(),
                    signals=types.SimpleNamespace(step_size=0.1), norms=None)
    samples = [(np.zeros((11, 0)), np.linspace(0.0, 1.0, 11)[:, None])]
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        engine = Engine.start(workers=1, scheduler=None, files=files)
        try:
            with pytest.raises(CampaignError, match="task engine-c-kill killed its worker"):
                engine.run([Task("engine-c-kill", simulate_runs, (cfg, samples))], None,
                           progress=False, label="kill")
            assert engine.resubmitted == MAX_RESUBMISSIONS
        finally:
            engine.close()


@pytest.mark.slow
def test_simulate_with_either_engine_writes_the_same_trajectory(loops, tmp_path):
    folder = loops[2]
    texts = {}
    for engine in ("fmpy", "c"):
        out = tmp_path / engine
        assert main(["simulate", "--plant", str(folder / "duffing_plant.fmu"), "--controller",
                     str(folder / "duffing_li2_controller.fmu"), "--stop-time", "6",
                     "--reference", "step:0:0.3:1", "--disturbance", "constant:6",
                     "--engine", engine, "--out", str(out), "--no-progress"]) == 0
        texts[engine] = (out / "trajectory.csv").read_text()
    assert texts["c"] == texts["fmpy"]


def test_unknown_engine_is_one_clear_error(capsys, tmp_path):
    with pytest.raises(SimulationError, match="unknown engine 'gpu' .use c or fmpy."):
        engine_c.check_engine("gpu")
    for argv in (["simulate", "--plant", "p.fmu", "--controller", "c.fmu"],
                 ["campaign", "--fmus", str(tmp_path)]):
        out_dir = tmp_path / argv[0]
        assert main(argv + ["--engine", "gpu", "--out", str(out_dir)]) == 2
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "--engine" in lines[0] and "'gpu'" in lines[0], err
        assert not out_dir.exists()


def test_runner_compiles_for_windows_with_its_loadlibrary_branch(tmp_path):
    """The runner's Windows side (LoadLibrary, no pthread or signal handlers) is C that compiles:
    cross-compiled with zig for x86_64-windows-gnu, as strictly as on the host (it is not run:
    the tests have no Windows Python to load it)."""
    import subprocess

    from generator.fmu.build import fmi_headers_dir
    from generator.fmu.codegen import template_path
    from generator.fmu.platforms import zig_executable

    zig = zig_executable()
    if zig is None:
        pytest.skip("needs zig (pip install ziglang)")
    source = template_path(engine_c.SOURCE)
    assert "LoadLibrary" in Path(source).read_text()
    out = tmp_path / "cosim_runner.o"
    proc = subprocess.run([zig, "cc", "-target", "x86_64-windows-gnu", "-std=c99", "-O2", "-Wall",
                           "-Wextra", "-Werror", "-I", str(fmi_headers_dir()), "-c", str(source),
                           "-o", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:2] == b"\x64\x86"        # a COFF object for x86-64 (IMAGE_FILE_MACHINE_AMD64)
