"""Shared test setup: the tool markers and the ONE session cache of designs and FMUs.

Layout (issue 15): the test files mirror the packages (tests/model, lpv, synthesis, fmu, sim,
interop, experiment, campaign) plus tests/cli and tests/e2e for the end-to-end ones;
tests/test_architecture.py stays at the root, it is about the whole tree. pytest runs with
``--import-mode=importlib`` (pyproject.toml) and ``pythonpath = ["tests"]``:

* importlib mode puts no test folder on sys.path, so a test file *cannot* import another test
  file (``from test_codegen import ...`` fails): shared code is a fixture here, or a helper in
  ``tests/testkit`` (not a test file) -- test_architecture.py checks it as well;
* the one explicit import root, tests/, keeps ``testkit`` and ``drivers`` (the C drivers of
  tests/drivers, also used by bench/) importable from every folder;
* basenames stay unique across the tree all the same (``-k`` and ``--durations`` read better).

The cache: every synthesis and every FMU build of the suite's shared objects runs once per
session (measured: a Duffing design 0.1-0.3 s, an li2 verification 0.3 s, a sampled-data design
3 s, the 10-state chain's 2-3 s, one FMU 0.05-0.9 s with the object cache warm): tests ask the
`designs` fixture for a controller by model, design, preset and option overrides, and the
`built_fmu` fixture for the Duffing plant, gain and controller FMUs (FMI 2 and 3).

pytest-xdist (pyproject.toml: ``-n auto --dist loadfile``): one worker process per core, each
test file whole on one worker, so a file's module fixtures are built once. Each worker has its
own session and so its own cache: what both workers' files use is built once per worker (a few
seconds), and files that share an expensive one run as one unit (XDIST_GROUPS below). The
longest files start first (XDIST_FIRST): the first Windows cross-compile of zig's MinGW C
library (~2 min of one core with a cold cache, as in CI) overlaps the other worker's tests.
``-n 0`` runs in one process (a debugger, ``-x``). The campaign tests start their own Dask
workers on the same cores.

Markers: ``needs_cc``, ``needs_cmake``, ``needs_wine``, ``needs_qemu`` skip a test, with the
reason printed (``-rs``), when the tool is absent; ``slow`` marks what a developer's run
``python -m pytest -m "not slow"`` leaves out (the full run and CI run everything).
"""

import os

# every matrix in this project is tiny: a multi-threaded BLAS is only overhead (and 10x slower
# under load on 2 cores); set before numpy is imported
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import dataclasses  # noqa: E402  (after the BLAS settings)
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
from testkit import load_example  # noqa: E402
from testkit.tools import NEEDS  # noqa: E402

#: --dist loadfile with two amendments (pytest_xdist_make_scheduler below):
#: * test files that share an expensive session fixture run as one unit, on one worker, so it
#:   is built once (each worker has its own session): tests/report's `generate` + campaign
#:   (~10 s), the sampled li2 design of the sampled-data files (~3 s);
#: * the files measured to take longest start first (longest processing time first), so that
#:   no long file starts last while the other worker idles; then xdist's own order (the most
#:   tests first). test_platforms.py leads: with a cold zig cache its first Windows build
#:   compiles zig's MinGW C library (~2 min of one core), which the other worker overlaps.
XDIST_GROUPS = {"tests/report/": "tests/report",
                "tests/fmu/test_sampled_fmu.py": "sampled", "tests/cli/test_sampled_cli.py": "sampled",
                "tests/experiment/test_sampled_reference.py": "sampled",
                "tests/synthesis/test_sampled_design.py": "sampled"}
XDIST_FIRST = ("tests/fmu/test_platforms.py", "tests/e2e/test_examples.py", "tests/campaign/test_campaign.py",
               "tests/fmu/test_fuzz.py", "tests/interop/test_engine_c.py", "tests/interop/test_export.py",
               "tests/fmu/test_fmu_behaviour.py", "tests/report", "tests/experiment/test_reference.py",
               "tests/interop/test_export_c.py", "tests/experiment/test_saturation_runs.py",
               "tests/fmu/test_fmu_build.py", "tests/experiment/test_experiment.py")


class _LongestFirst(dict):
    """xdist's work queue (scope -> tests); its scheduler takes the next unit with
    popitem(last=False): here the first of XDIST_FIRST still queued, else the oldest."""

    def popitem(self, last=True):
        if last or not self:
            return super().popitem()
        ranked = [k for k in XDIST_FIRST if k in self]
        key = ranked[0] if ranked else next(iter(self))
        return key, self.pop(key)


@pytest.hookimpl(optionalhook=True)        # a pytest-xdist hook: no error without xdist
def pytest_xdist_make_scheduler(config, log):
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class Scheduling(LoadFileScheduling):
        def __init__(self, config, log=None):
            super().__init__(config, log)
            # xdist 3.5-3.9 keep the queue in `workqueue` (an OrderedDict); another layout keeps
            # xdist's own order (slower, never wrong)
            if isinstance(getattr(self, "workqueue", None), dict) and not self.workqueue:
                self.workqueue = _LongestFirst()

        def _split_scope(self, nodeid):
            path = nodeid.split("::", 1)[0]
            return next((group for prefix, group in XDIST_GROUPS.items() if path.startswith(prefix)), path)

    return Scheduling(config, log)


def pytest_configure(config):
    for name, (_, reason) in NEEDS.items():
        config.addinivalue_line("markers", f"{name}: skip unless present ({reason})")


@pytest.hookimpl(tryfirst=True)      # before the fixtures are set up
def pytest_runtest_setup(item):
    for marker in item.iter_markers():
        if marker.name in NEEDS:
            present, reason = NEEDS[marker.name]
            if not present():
                pytest.skip(reason)


class SessionCache:
    """The suite's shared, expensive objects, each built once per session:

    * designs: (IncrementalController, RealizedController, DesignReport) per (model, design,
      preset, overrides), synthesized once; verified once if a test asks (check=True: the
      verified report and the guarantee record carrying its figure; check=False: the design);
    * FMUs: the Duffing plant, the gain and the controllers 'l2', 'li2' (the default-preset
      designs above), 'stiff_l2', 'stiff_li2' (testkit.controllers.stiff_controller), FMI 2
      and 3, in one session folder. Tests read these FMUs, they never modify them."""

    def __init__(self, work: Path):
        self.work = work
        self._plants = {}
        self._designs = {}
        self._verified = {}
        self._controllers = {}
        self._fmus = {}

    def plant(self, model: str = "duffing"):
        if model not in self._plants:
            self._plants[model] = load_example(model)
        return self._plants[model]

    def get(self, design: str, preset: str = "default", *, model: str = "duffing",
            check: bool = True, **overrides):
        from generator.synthesis.design import design_controller, with_verification
        from generator.synthesis.verify import verify

        key = (model, design, preset, tuple(sorted(overrides.items())))
        if key not in self._designs:
            with warnings.catch_warnings():
                # 'optimal_inaccurate' is a warning by design; the verification decides
                warnings.simplefilter("ignore", RuntimeWarning)
                self._designs[key] = design_controller(self.plant(model), design, preset,
                                                       check=False, **overrides)
        if not check:
            # always the unverified design (what design_controller(check=False) returns): the
            # session's FMUs do not depend on whether a test verified it first
            return self._designs[key]
        if key not in self._verified:
            inc, realized, report = self._designs[key]
            # DesignReport is frozen: the verified report is a second entry
            report = dataclasses.replace(report, verification=verify(report.generalized_plant,
                                                                     realized))
            inc, realized = with_verification(inc, report.verification)   # the record's figure
            self._verified[key] = (inc, realized, report)
        return self._verified[key]

    def controller(self, kind: str):
        """The RealizedController of an FMU kind: 'l2', 'li2', 'stiff_l2', 'stiff_li2'."""
        if kind not in self._controllers:
            if kind.startswith("stiff_"):
                from testkit.controllers import stiff_controller
                self._controllers[kind] = stiff_controller(kind.removeprefix("stiff_"))[1]
            elif kind in ("l2", "li2"):
                self._controllers[kind] = self.get(kind, check=False)[1]
            else:
                raise KeyError(f"no controller kind {kind!r}")
        return self._controllers[kind]

    def fmu(self, kind: str, fmi_version: int, model: str = "duffing") -> Path:
        """Path of the session's FMU: kind is 'plant', 'gain' or a controller kind (of the
        Duffing; an example model's: 'plant', 'l2', 'li2', its default-preset designs)."""
        from generator.fmu.build import build_controller_fmu, build_gain_fmu, build_plant_fmu

        key = (model, kind, fmi_version)
        if key not in self._fmus:
            prefix = "" if model == "duffing" else f"{model}_"
            path = self.work / f"{prefix}{kind}_fmi{fmi_version}.fmu"
            if kind == "plant":
                build_plant_fmu(self.plant(model), path, fmi_version=fmi_version)
            elif kind == "gain":
                build_gain_fmu(path, fmi_version=fmi_version)
            elif model == "duffing":
                build_controller_fmu(self.controller(kind), self.plant(), path, fmi_version=fmi_version)
            else:
                realized = self.get(kind, model=model, check=False)[1]
                build_controller_fmu(realized, self.plant(model), path, fmi_version=fmi_version)
            self._fmus[key] = path
        return self._fmus[key]


@pytest.fixture(scope="session")
def session_cache(tmp_path_factory) -> SessionCache:
    return SessionCache(tmp_path_factory.mktemp("session"))


@pytest.fixture(scope="session")
def designs(session_cache) -> SessionCache:
    """designs.get(design, preset, model=..., check=..., **overrides), designs.plant(model)."""
    return session_cache


@pytest.fixture(scope="session")
def duffing(session_cache):
    """The built-in Duffing plant (one object for the session)."""
    return session_cache.plant("duffing")


@pytest.fixture(scope="session")
def built_fmu(session_cache):
    """built_fmu(kind, fmi_version, model="duffing") -> Path of the session's FMU (see
    SessionCache.fmu)."""
    return session_cache.fmu


@pytest.fixture(scope="session")
def controller_of(session_cache):
    """controller_of(kind) -> the RealizedController inside built_fmu(kind, v)."""
    return session_cache.controller


@pytest.fixture(scope="session")
def work_dir(session_cache) -> Path:
    """The session's scratch folder (FMUs and compiled drivers that several tests share)."""
    return session_cache.work


@pytest.fixture(scope="session")
def artifacts(session_cache):
    """(plant, {design: RealizedController}, {name: FMU path}) for the co-simulation tests.
    FMU names: plant2, plant3, l2_2, l2_3, li2_2, li2_3, gain2, gain3 (2/3: FMI version)."""
    c = session_cache
    fmus = {}
    for v in (2, 3):
        fmus[f"plant{v}"] = c.fmu("plant", v)
        for d in ("l2", "li2"):
            fmus[f"{d}_{v}"] = c.fmu(d, v)
        fmus[f"gain{v}"] = c.fmu("gain", v)
    return c.plant(), {d: c.controller(d) for d in ("l2", "li2")}, fmus
