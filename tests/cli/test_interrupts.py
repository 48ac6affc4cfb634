"""SIGINT and SIGTERM at any moment of a command (generator/cores.py's handlers, cli.main): the
command stops with one line and exit status 130 / 143, no traceback, no process left behind,
and every output file is either absent or complete (staged or atomic writes: no partial file,
no staging folder left).

`generate` is driven at 20 points spread over its run: synthesis, FMU builds, the experiment's
worker processes starting and running, the figures, the report."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from testkit import ROOT

GENERATE = ["generate", "--design", "li2", "--stop-time", "6", "--step-size", "2e-3"]
POINTS = 20


def _start(out: Path, *extra: str, stdout=subprocess.DEVNULL) -> subprocess.Popen:
    # unbuffered, so that a line the command prints is readable when it is printed
    return subprocess.Popen([sys.executable, "-m", "generator", *GENERATE, *extra, "--out", str(out)],
                            cwd=ROOT, stdout=stdout, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"})


def _complete(path: Path) -> bool:
    """A whole file of its kind (what a partial write would not be)."""
    if path.suffix == ".fmu":
        with zipfile.ZipFile(path) as zf:
            return zf.testzip() is None and "modelDescription.xml" in zf.namelist()
    if path.suffix == ".json":
        json.loads(path.read_text())
        return True
    if path.suffix == ".html":
        return path.read_text().rstrip().endswith("</html>")
    if path.suffix == ".png":
        return path.read_bytes()[-8:-4] == b"IEND"
    return True


def _files(out: Path) -> dict[str, Path]:
    return {str(p.relative_to(out)): p for p in out.rglob("*")} if out.exists() else {}


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT])
def test_generate_interrupted_at_twenty_points(tmp_path, sig):
    t0 = time.perf_counter()
    proc = _start(tmp_path / "whole")
    _, err = proc.communicate(timeout=600)
    duration = time.perf_counter() - t0
    assert proc.returncode in (0, 1), err
    whole = set(_files(tmp_path / "whole"))
    interrupted = 0
    for i in range(POINTS):
        out = tmp_path / f"run{i}"
        # after the interpreter's start (before it, Python's own handler would print a
        # traceback: no code of ours has run yet) up to near the end; the scale is the
        # shortest run seen so far, so a machine that became faster moves the later points in
        at = 0.4 + (0.85 * duration - 0.4) * i / (POINTS - 1)
        started = time.perf_counter()
        proc = _start(out)
        time.sleep(at)
        running = proc.poll() is None         # a machine faster than for the first run: ended
        if running:
            proc.send_signal(sig)
        sent = time.perf_counter()
        try:
            _, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f"point {i} ({at:.2f} s): the command did not end within 120 s")
        lines = [line for line in err.splitlines() if not line.startswith("lpvfmu: warning:")]
        assert "Traceback" not in err and "Exception ignored" not in err, (i, at, err)
        if not running or proc.returncode in (0, 1):
            # ended before the signal, or it landed after the command's work (its exit):
            # never a signal that let the command run on (a swallowed one would leave the
            # rest of the run, up to the whole run, to go; a loaded machine's exit takes
            # well under half of it)
            assert time.perf_counter() - sent < max(2.0, 0.5 * duration), \
                (i, at, "the interrupt was swallowed")
            assert proc.returncode in (0, 1) and set(_files(out)) == whole, (i, at)
            if not running:
                duration = min(duration, time.perf_counter() - started)
            continue
        interrupted += 1
        assert proc.returncode == 128 + sig, (i, at, proc.returncode, err)
        assert len(lines) == 1 and lines[0].startswith("lpvfmu: interrupted"), (i, at, err)
        files = _files(out)
        assert set(files) <= whole, (i, at, sorted(set(files) - whole))   # no staging, no .tmp
        for name, path in files.items():
            if path.is_file():
                assert _complete(path), (i, at, name)
    # every signal sent to a running command stopped it (asserted above); most points did
    # (a point is lost only when the machine sped up by more than its share of the run)
    assert interrupted >= POINTS // 2, interrupted


@pytest.mark.slow
def test_sigterm_is_one_line_and_status_143(tmp_path):
    out = tmp_path / "out"
    # a horizon of 300 s: the experiment takes several seconds on any machine; the signal
    # goes when the command announces it, so it lands inside the run, not after it
    proc = _start(out, "--stop-time", "300", stdout=subprocess.PIPE)
    for line in proc.stdout:
        if line.startswith("paper's experiment:"):
            break
    else:
        proc.kill()
        pytest.fail("the command ended without starting its experiment")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().splitlines() == ["lpvfmu: terminated"], err
    for path in _files(out).values():
        if path.is_file():
            assert _complete(path), path


@pytest.fixture(scope="module")
def fmus(designs, tmp_path_factory) -> Path:
    from generator.workflow import build_fmus
    out = tmp_path_factory.mktemp("interrupts") / "fmus"
    build_fmus(designs.plant(), {"li2": designs.get("li2")}, out)
    return out


def _campaign(fmus: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "generator", "campaign", "--fmus", str(fmus), "--design", "li2",
         "--pairs", "6", "--stop-time", "3", "--workers", "2", "--engine", "fmpy",
         "--no-progress", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.slow
def test_campaign_interrupted_ends_in_one_line(fmus, tmp_path):
    """SIGINT to a campaign of the fmpy engine (worker processes) at three points of its run:
    the check before the runs, the cluster's start, the runs: one line, 130, the files
    complete."""
    t0 = time.perf_counter()
    whole = _campaign(fmus, tmp_path / "whole")
    _, err = whole.communicate(timeout=600)
    duration = time.perf_counter() - t0
    assert whole.returncode in (0, 1), err
    interrupted = 0
    for i, share in enumerate((0.1, 0.3, 0.5)):
        out = tmp_path / f"camp{i}"
        proc = _campaign(fmus, out)
        time.sleep(share * duration)
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f"{share:.0%} of the run: the campaign did not end within 90 s of SIGINT")
        assert "Traceback" not in err, err
        if proc.returncode in (0, 1):         # it had finished (a machine faster than before)
            continue
        interrupted += 1
        assert proc.returncode == 130, (proc.returncode, err)
        lines = [line for line in err.splitlines() if not line.startswith("lpvfmu: warning:")]
        assert lines == ["lpvfmu: interrupted"], err
        for path in _files(out).values():
            if path.is_file() and path.suffix in (".json", ".png", ".html"):
                assert _complete(path), path
    assert interrupted >= 2, interrupted


def test_a_signal_in_a_finalizer_is_raised_in_ordinary_code():
    """A signal that lands in a __del__ (a ZipFile collected mid-generate) cannot be raised there:
    the interpreter would print "Exception ignored in ..." with a traceback and lose the interrupt.
    The handlers send it again, to land in ordinary code."""
    code = (
        "import os, signal, sys, time\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from generator.cores import install_interrupt_handlers\n"
        "install_interrupt_handlers()\n"
        "class Finalized:\n"
        "    def __del__(self):\n"
        "        os.kill(os.getpid(), signal.SIGINT)\n"
        "        time.sleep(0.05)\n"
        "try:\n"
        "    f = Finalized(); del f\n"
        "    for _ in range(200):\n"
        "        time.sleep(0.01)\n"
        "    print('not interrupted')\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "interrupted", (done.stdout, done.stderr)
    assert "Exception ignored" not in done.stderr and "Traceback" not in done.stderr, done.stderr
