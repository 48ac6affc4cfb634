"""The FMI call-sequence fuzzer (tests/drivers/fmi_fuzz.c) on the generated FMUs.

The plant and both controllers, FMI 2 and 3: the FMU's own sources/ compiled with ASan +
UBSan, 10 seeds x 10^4 random (valid and invalid) calls each: no sanitizer report, no crash;
every Float64 output returned with status OK finite; no getter/setter OK for a value reference
the model description does not list; no Set OK outside a variable's documented min/max (the
plant's solver tolerances, `-range`); no doStep OK that ends at a non-finite time or starts off the
FMU's time (start times near DBL_MAX, huge h: issue 15). The shipped (stripped, -O2) binaries get the same calls.
A FreeInstance with FMU states still allocated must free them (LeakSanitizer). The fuzzer
itself: reproducible from its seed, and it finds each kind of planted bug in a small FMU of its
own (tests/drivers/planted_bugs_fmu.c). Longer runs: `python bench/fuzz_fmus.py`.
"""

from __future__ import annotations

import functools
import subprocess
import tempfile
import zipfile
from pathlib import Path

import pytest
from drivers.build import (
    DRIVERS,
    SANITIZE,
    WARNINGS,
    compile_driver,
    fuzz_arguments,
    instrumented_library,
    range_arguments,
    run_fuzzer,
)

from generator.fmu.build import fmi_headers_dir
from generator.fmu.platforms import system_compiler

# the sanitized builds and 10^5 calls per FMU: the full run (and CI), not a developer's run
pytestmark = [pytest.mark.slow, pytest.mark.needs_cc]

SEEDS = tuple(range(1, 11))
CALLS = 10_000                 # per seed: 10^5 calls per FMU
#: the plant and every controller class: l2/li2 (the LPV core), li2x (the injection core) and
#: li2 with --sampled (the sampled-data core), each in FMI 2 and FMI 3
FMUS = [(kind, v) for v in (2, 3) for kind in ("plant", "l2", "li2", "li2x", "li2_sampled")]
#: the sampled-data design's step (the FMU runs at this h only)
SAMPLED_STEP = 1e-3

class Fuzz:
    """The sanitized fuzzer and its runs on the session's FMUs, each built or run once per module."""

    def __init__(self, work: Path, built_fmu, designs):
        self.work, self._session_fmu, self.designs = work, built_fmu, designs
        self._runs = {}
        self._libraries = {}
        self._own = {}

    def built_fmu(self, kind: str, fmi_version: int) -> Path:
        """The session's FMU of `kind`, or (li2x, li2_sampled) one built here from the
        session's design."""
        if kind not in ("li2x", "li2_sampled"):
            return self._session_fmu(kind, fmi_version)
        key = (kind, fmi_version)
        if key not in self._own:
            from generator.fmu.build import build_controller_fmu
            if kind == "li2x":
                realized = self.designs.get("li2x", check=False)[1]
            else:
                realized = self.designs.get("li2", sampled=True, step_size=SAMPLED_STEP,
                                            check=False)[1]
            self._own[key] = build_controller_fmu(realized, self.designs.plant(),
                                                  self.work / f"{kind}_fmi{fmi_version}.fmu",
                                                  fmi_version=fmi_version)
        return self._own[key]

    def library(self, kind: str, fmi_version: int) -> Path:
        """The FMU's sources compiled with ASan + UBSan (~1.7 s), once for all its runs."""
        key = (kind, fmi_version)
        if key not in self._libraries:
            self._libraries[key] = instrumented_library(self.built_fmu(kind, fmi_version), self.work)
        return self._libraries[key]

    @functools.cached_property
    def fuzzer(self) -> Path:
        """fmi_fuzz built with ASan + UBSan (skips when the compiler has no sanitizers)."""
        try:
            return compile_driver("fmi_fuzz", self.work, extra_flags=SANITIZE)
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"the C compiler cannot build with -fsanitize=address,undefined: {exc.stderr.strip()[:200]}")

    def runs(self, kind: str, fmi_version: int, *extra: str, instrumented: bool = True):
        key = (kind, fmi_version, extra, instrumented)
        if key not in self._runs:
            fmu = self.built_fmu(kind, fmi_version)
            if instrumented:
                library = self.library(kind, fmi_version)
            else:                              # the binary as shipped in the FMU
                with zipfile.ZipFile(fmu) as zf:
                    name, = [n for n in zf.namelist() if n.startswith("binaries/")]
                    library = self.work / f"shipped-{kind}-{fmi_version}{Path(name).suffix}"
                    library.write_bytes(zf.read(name))
            seeds = SEEDS if instrumented and not extra else SEEDS[:1]
            ranged = range_arguments(fmu) + extra        # the plant's solver tolerances: [DBL_MIN, 0.1]
            self._runs[key] = [run_fuzzer(self.fuzzer, library, fuzz_arguments(fmu), seed, CALLS, *ranged)
                               for seed in seeds]
        return self._runs[key]


@pytest.fixture(scope="module")
def fuzz(built_fmu, work_dir, designs) -> Fuzz:
    return Fuzz(Path(tempfile.mkdtemp(prefix="lpvfmu-fuzz-", dir=work_dir)), built_fmu, designs)


def _no_sanitizer_report(runs):
    for run in runs:
        assert run.sanitizer_reports == 0, run.stderr[:4000]
        assert run.returncode in (0, 3), (run.returncode, run.stderr[-2000:])   # 3: findings, reported apart
        assert run.summary["calls"] >= CALLS


@pytest.mark.parametrize("kind, fmi_version", FMUS)
def test_fuzzed_calls_cause_no_sanitizer_report_or_crash(kind, fmi_version, fuzz):
    runs = fuzz.runs(kind, fmi_version)
    _no_sanitizer_report(runs)
    assert sum(r.summary["calls"] for r in runs) >= 10 ** 5
    # the sequences reach every stage: instances, steps that succeed, refused calls, logging
    total = {key: sum(r.summary[key] for r in runs) for key in ("ok", "error", "log_messages")}
    assert total["ok"] > 10 ** 4 and total["error"] > 10 ** 4 and total["log_messages"] > 0, total


@pytest.mark.parametrize("kind, fmi_version", FMUS)
def test_every_output_returned_with_status_ok_is_finite(kind, fmi_version, fuzz):
    runs = fuzz.runs(kind, fmi_version)
    found = [r.stdout[r.stdout.index("FINDING"):][:3000] for r in runs if r.summary.get("findings")]
    assert not found, found[0]


@pytest.mark.parametrize("kind, fmi_version", FMUS)
def test_fmu_states_still_allocated_at_free_instance_are_freed(kind, fmi_version, fuzz):
    run, = fuzz.runs(kind, fmi_version, "-keepstates")
    assert "LeakSanitizer" not in run.stderr, run.stderr[:3000]
    assert run.sanitizer_reports == 0, run.stderr[:3000]


@pytest.mark.parametrize("kind, fmi_version", FMUS)
def test_shipped_binaries_survive_the_fuzzer(kind, fmi_version, fuzz):
    _no_sanitizer_report(fuzz.runs(kind, fmi_version, instrumented=False))


def test_fuzzer_is_reproducible_from_its_seed(built_fmu, fuzz):
    fmu = built_fmu("li2", 3)
    library = fuzz.library("li2", 3)
    a, b = (run_fuzzer(fuzz.fuzzer, library, fuzz_arguments(fmu), 5, 3000) for _ in range(2))
    c = run_fuzzer(fuzz.fuzzer, library, fuzz_arguments(fmu), 6, 3000)
    assert a.stdout == b.stdout and a.summary["checksum"] == b.summary["checksum"]
    assert c.summary["checksum"] != a.summary["checksum"]


# what fmi_fuzz must report for each planted bug of planted_bugs_fmu.c: (exit code, text)
PLANTED = {0: (0, None), 1: (70, "AddressSanitizer: heap-buffer-overflow"),
           2: (3, "returned OK with output vr 2 = nan"), 3: (70, "LeakSanitizer: detected memory leaks"),
           4: (71, "runtime error: signed integer overflow"),
           5: (3, "returned OK for value reference"),
           6: (3, "returned OK for the communication point"),
           7: (3, "which ends at inf"),
           8: (3, "returned OK for vr 3 = ")}


@pytest.mark.parametrize("bug", sorted(PLANTED))
def test_fuzzer_finds_each_kind_of_planted_bug(bug, tmp_path, fuzz):
    library = tmp_path / f"planted{bug}.so"
    subprocess.run(system_compiler() + list(WARNINGS) + list(SANITIZE) + [
        "-fPIC", "-shared", f"-DPLANTED_BUG={bug}", "-I", str(fmi_headers_dir()),
        str(DRIVERS / "planted_bugs_fmu.c"), "-o", str(library), "-lm"], check=True)
    run = run_fuzzer(fuzz.fuzzer, library, (2, "{planted}", "1:ri,2:ro,3:rp"), 1, CALLS,   # u, y, tol
                     "-range", "3:2.2250738585072014e-308:0.1")
    code, text = PLANTED[bug]
    assert run.returncode == code, (run.stdout[-1500:], run.stderr[:1500])
    if text:
        assert text in run.stdout + run.stderr
