"""Campaigns under faults (generator/campaign/faults.py): a controller FMU whose doStep loops
forever or crashes (built from the generated one by patching its C source before compiling,
tests/testkit/faulty.py) through both engines: the watchdog stops a looping run, a crash is a
failed run, the campaign ends, exit 1, the failed runs named, summary.json "not judged"; a
campaign in which one run of many loops is judged on the others."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest
from testkit.faulty import faulty_controller_fmu

from generator.campaign.faults import MIN_COMPLETED_SHARE, default_run_timeout, evidence_gap
from generator.cli import main

CONTROLLER = "duffing_li2_controller.fmu"
#: s: --run-timeout of the tests per engine (a run takes ~0.01 s in C, ~0.3 s through fmpy
#: here; the margin is for a loaded machine)
WATCHDOG = {"c": 1.0, "fmpy": 5.0}
#: s: --run-timeout where good runs must complete beside a looping one: a run of a freshly
#: replaced fmpy worker on a loaded machine (its import, the FMUs' extraction and loading, two
#: cores shared) has taken more than WATCHDOG; a loop exceeds any limit
GENEROUS = {"c": 10.0, "fmpy": 60.0}


@pytest.fixture(scope="module")
def good(designs, tmp_path_factory) -> Path:
    """What `lpvfmu generate --design li2 --no-check` writes (FMI 2), from the session's design."""
    from generator.workflow import build_fmus
    out = tmp_path_factory.mktemp("faults") / "fmus"
    build_fmus(designs.plant(), {"li2": designs.get("li2")}, out)
    return out


def _faulty(good: Path, designs, controller_of, tmp_path: Path, fault: str, **kw) -> Path:
    folder = tmp_path / f"fmus_{fault}"
    shutil.copytree(good, folder)
    faulty_controller_fmu(controller_of("li2"), designs.plant(), folder / CONTROLLER, fault, **kw)
    return folder


def _campaign(fmus: Path, out: Path, engine: str, pairs: int, capsys, watchdog=WATCHDOG):
    t0 = time.perf_counter()
    code = main(["campaign", "--fmus", str(fmus), "--design", "li2", "--stop-time", "2",
                 "--pairs", str(pairs), "--workers", "2", "--engine", engine, "--no-progress",
                 "--run-timeout", str(watchdog[engine]), "--out", str(out)])
    elapsed = time.perf_counter() - t0
    captured = capsys.readouterr()
    return code, elapsed, captured, json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("engine", ["c", pytest.param("fmpy", marks=pytest.mark.slow)])
@pytest.mark.parametrize("fault", ["loop", "crash"])
def test_a_faulty_controller_ends_the_campaign_not_judged(good, designs, controller_of, tmp_path,
                                                          capsys, engine, fault):
    fmus = _faulty(good, designs, controller_of, tmp_path, fault)
    code, elapsed, captured, s = _campaign(fmus, tmp_path / "out", engine, 1, capsys)
    assert code == 1
    v = s["verdict"]
    assert v["judged"] is False and v["text"].startswith("not judged")
    assert v["respects_gamma"] is None and v["passed"] is None
    assert v["failed_runs"] == v["runs"] == 3          # a pair's two runs and one smooth run
    assert CONTROLLER in v["first_error"]
    expected = {"loop": "watchdog", "crash": "SIGSEGV"}[fault]
    assert expected in v["first_error"], v["first_error"]
    if engine == "c" or fault == "loop":     # where the run was (fmpy: not after a crash)
        assert "at t = 0.5" in v["first_error"], v["first_error"]
    err = captured.err.strip().splitlines()
    assert err[-1].startswith("lpvfmu: campaign not judged: 3 of 3 runs failed")
    assert "Traceback" not in captured.err
    # the table prints the failed runs
    gain = next(line for line in captured.out.splitlines() if line.startswith("gain "))
    assert gain.split()[1:3] == ["2", "2"]
    # ends within twice the watchdog per run a worker ran in turn (+ start-up: the cluster,
    # the check before the runs, the figures); the fmpy engine also restarts a worker per run
    per_worker = 2 if engine == "c" else 3
    assert elapsed < 2 * WATCHDOG[engine] * per_worker + (15 if engine == "c" else 40), elapsed


@pytest.mark.parametrize("engine", ["c", pytest.param("fmpy", marks=pytest.mark.slow)])
def test_one_looping_run_of_many_is_failed_and_the_rest_judged(good, designs, controller_of,
                                                               tmp_path, capsys, engine):
    claim = tmp_path / "claim"
    claim.write_text("the first run past t = 0.5 s that renames this file loops")
    fmus = _faulty(good, designs, controller_of, tmp_path, "loop", claim=claim)
    code, elapsed, captured, s = _campaign(fmus, tmp_path / "out", engine, 6, capsys,
                                           watchdog=GENEROUS)
    assert not claim.exists()                 # one run took it
    v = s["verdict"]
    assert v.get("judged", True) is not False and v["respects_gamma"] is True, v["text"]
    assert code == 0
    failed = sum(k["count"] - k["complete"] for kind, k in s["kinds"].items()
                 if kind in ("gain", "velocity"))
    assert failed in (1, 2), s["kinds"]      # one run: a gain row, or a velocity run's rows
    assert "Traceback" not in captured.err


def _rows(*states, kind="gain"):
    return [{"kind": kind, "key": f"k{i}", "complete": ok, "error": None if ok else f"e{i}"}
            for i, ok in enumerate(states)]


def test_evidence_rule():
    """At least MIN_COMPLETED_SHARE of the runs completed and one of each guaranteed kind."""
    n = 20
    fail = round(n * (1 - MIN_COMPLETED_SHARE))
    assert evidence_gap(_rows(*([True] * (n - fail) + [False] * fail)), ("gain",)) is None
    gap = evidence_gap(_rows(*([True] * (n - fail - 1) + [False] * (fail + 1))), ("gain",))
    assert gap["failed_runs"] == fail + 1 and gap["first_error"] == f"e{n - fail - 1}"
    # enough gain runs, but the guarantee bounds the velocity ratio and none completed
    gap = evidence_gap(_rows(*[True] * n) + _rows(False, kind="velocity"), ("velocity",))
    assert gap is not None and "velocity" in gap["text"]
    # a velocity run's rows (one per shift, the same key) count once
    vel = [dict(r, key="v") for r in _rows(False, False, kind="velocity")]
    assert evidence_gap(_rows(*[True] * 8) + vel, ("gain",))["runs"] == 9


def test_default_watchdog_from_the_run_length_and_step_cost():
    assert default_run_timeout(10_000, 1e-6) == 10.0                 # the floor
    assert default_run_timeout(10_000, 1e-4) == pytest.approx(50.0)  # 50 x 1 s


def test_a_campaign_into_a_generate_folder_is_refused_and_the_folder_kept(good, tmp_path,
                                                                         capsys):
    """--out = --fmus (or any folder holding a generate output) would put the campaign's page
    in place of the generate report: refused before any run, nothing written."""
    folder = tmp_path / "gen"
    shutil.copytree(good, folder)
    (folder / "report.html").write_text("<html>the generate page</html>")
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    capsys.readouterr()
    code = main(["campaign", "--fmus", str(folder), "--design", "li2", "--pairs", "1",
                 "--no-progress", "--out", str(folder)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("lpvfmu: error: --out"), err
    assert "output of 'lpvfmu generate'" in err[0] and "duffing_li2_controller.json" in err[0]
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before


def test_a_controller_whose_binary_is_a_text_file_is_one_error_before_any_run(good, tmp_path,
                                                                              capsys):
    import zipfile
    folder = tmp_path / "fmus"
    shutil.copytree(good, folder)
    fmu = folder / CONTROLLER
    with zipfile.ZipFile(fmu) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    binary = next(n for n in entries if n.startswith("binaries/"))
    entries[binary] = b"not a shared library\n"
    with zipfile.ZipFile(fmu, "w") as zf:
        for n, data in entries.items():
            zf.writestr(n, data)
    capsys.readouterr()
    code = main(["campaign", "--fmus", str(folder), "--design", "li2", "--pairs", "1",
                 "--no-progress", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("lpvfmu: error: "), err
    assert "check before the campaign" in err[0] and f"controller ({CONTROLLER})" in err[0], err
    assert not (tmp_path / "out" / "summary.json").exists()
