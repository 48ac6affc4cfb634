"""Faults of a campaign's runs: the per-run watchdog, worker deaths in the fmpy engine, the check
of the FMUs before any run, and the rule that no verdict is given without enough completed runs.

* **Watchdog.** Every run has a wall-clock limit (`RunGuard.timeout`). The compiled engine
  interrupts a run over it inside its own loop (cosim_runner.c's watchdog thread); the fmpy
  engine runs in worker processes, where a timer thread kills its own process (SIGKILL) after
  writing why into the run's journal entry. Default: `default_run_timeout`, from the run's
  number of steps and the step cost measured before the campaign (`check_fmus`).
* **Worker deaths (fmpy).** Python cannot survive a crash inside an FMU, so the worker dies;
  Dask's nanny replaces it and the scheduler retries the task (`allowed-failures`, set by
  engine.Engine). Before each run the worker writes a journal entry (`RunJournal`), with
  Python's faulthandler pointed at it; a retry that finds the entry of a dead process does not
  run that co-simulation again but records it as failed, with the signal read from the
  faulthandler's text (or the watchdog's note). So a crashing or looping FMU costs one worker
  restart per run, never an endless retry.
* **Evidence.** `evidence_gap`: a verdict needs at least MIN_COMPLETED_SHARE of the runs
  completed and at least one completed run of every kind the guarantee bounds; else the
  campaign is "not judged" (exit 1, the first error named).
"""

from __future__ import annotations

import faulthandler
import hashlib
import json
import math
import os
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import numpy as np

from ..errors import CampaignError, CampaignOptionError, SimulationError
from ..interop.engine_c import name_fmus

__all__ = ["RunGuard", "RunJournal", "check_fmus", "check_run_timeout", "default_run_timeout",
           "evidence_gap", "name_fmus", "run_id"]

#: share of the runs that must complete for a verdict (fewer: "not judged"); a tenth of the
#: runs lost would already bias the sample towards the signals the FMUs survive
MIN_COMPLETED_SHARE = 0.9
#: the default watchdog: this many times the run's expected wall-clock time, at least
#: MIN_RUN_TIMEOUT seconds (a loaded machine, a worker's first run, the garbage collector)
TIMEOUT_FACTOR = 50.0
MIN_RUN_TIMEOUT = 10.0
MAX_RUN_TIMEOUT = 24 * 3600.0
#: the check before the campaign: this many steps at rest through the compiled engine, at most
#: PROBE_TIMEOUT seconds
PROBE_STEPS = 200
PROBE_TIMEOUT = 30.0
#: what the faulthandler writes first for each signal it handles
_FATAL_NAMES = {"Segmentation fault": "SIGSEGV", "Floating point exception": "SIGFPE",
                "Aborted": "SIGABRT", "Bus error": "SIGBUS", "Illegal instruction": "SIGILL"}


@dataclass(frozen=True)
class RunGuard:
    """How a worker guards each run: the watchdog's limit (s, None: none) and the folder of the
    run journal (fmpy engine; None: no journal, a crash kills the worker as before)."""

    timeout: float | None = None
    journal: str | None = None


def check_run_timeout(value) -> float | None:
    """A user's `run_timeout`: None or a finite number of seconds > 0 (CampaignOptionError)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value <= 0:
        raise CampaignOptionError("run_timeout", f"must be a number of seconds > 0, got {value!r}")
    if value > MAX_RUN_TIMEOUT:
        raise CampaignOptionError("run_timeout", f"{value:g} s is more than the limit "
                                                 f"{MAX_RUN_TIMEOUT:g} s")
    return float(value)


def default_run_timeout(n_steps: int, step_cost: float) -> float:
    """The watchdog of a run of n_steps communication steps at step_cost s each."""
    return min(MAX_RUN_TIMEOUT, max(MIN_RUN_TIMEOUT, TIMEOUT_FACTOR * n_steps * step_cost))


# ---- the check before the campaign ---------------------------------------------------------

def check_fmus(fmus: Mapping[str, str | Path], connections, inputs: Sequence[str], *,
               step_size: float, engine: str) -> float:
    """The FMUs loaded, instantiated and run at rest once in this process
    (engine_c.check_fmus_at_rest: a crash or a loop is caught there); CampaignError naming
    the FMU if that fails. Returns the measured wall-clock cost of one step in `engine`."""
    from ..interop.engine_c import check_fmus_at_rest
    from ..sim.master import cosimulate as fmpy_cosimulate

    try:
        cost = check_fmus_at_rest(fmus, connections, inputs, step_size=step_size,
                                  steps=PROBE_STEPS, timeout=PROBE_TIMEOUT)
        if engine == "fmpy":
            # the same calls already ran at rest through the compiled engine: safe here
            t0 = time.perf_counter()
            fmpy_cosimulate(fmus, connections, stop_time=PROBE_STEPS * step_size,
                            step_size=step_size, signals={k: 0.0 for k in inputs},
                            progress=False)
            cost = (time.perf_counter() - t0) / PROBE_STEPS
    except SimulationError as exc:
        raise CampaignError(str(exc).replace("before their runs", "before the campaign", 1)) \
            from None
    return cost


# ---- the fmpy engine's journal -------------------------------------------------------------

def run_id(*parts) -> str:
    """A run's identity across the attempts of its task (the same inputs, the same id)."""
    h = hashlib.sha256()
    for p in parts:
        h.update(np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray)
                 else repr(p).encode())
    return h.hexdigest()[:32]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class RunJournal:
    """One entry per run in progress: `<id>.json` (who runs it, the watchdog's note) and
    `<id>.fault` (the faulthandler's text if the process crashed)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def previous_death(self, ident: str) -> str | None:
        """Why an earlier attempt of this run died (a fault inside the FMU, the watchdog), or
        None: no entry, the entry of a live process (the same run on another worker at the
        same time), or a process killed from outside without a fault of its own."""
        entry = self.folder / f"{ident}.json"
        try:
            note = json.loads(entry.read_text())
        except (OSError, ValueError):
            return None
        pid = note.get("pid")
        if not isinstance(pid, int) or pid == os.getpid() or _alive(pid):
            return None
        if note.get("timed_out"):
            at = note.get("reached")
            where = f"at t = {at:.10g} s " if isinstance(at, (int, float)) else ""
            return (f"timed out {where}(stopped by the watchdog after {note['timeout']:g} s of "
                    f"wall-clock time; its worker process killed with SIGKILL and replaced)")
        try:
            text = (self.folder / f"{ident}.fault").read_text(errors="replace")
        except OSError:
            text = ""
        sig = next((s for k, s in _FATAL_NAMES.items() if k in text), None)
        if sig:
            return f"crashed with {sig}: its worker process died and was replaced"
        # killed from outside (SIGKILL, a lost machine): not the run's fault, so it runs again;
        # a run that keeps killing its worker ends in the engine's bounded resubmission
        return None

    @contextmanager
    def running(self, ident: str, timeout: float | None) -> Iterator[None]:
        """The entry of a run for the time it runs, the faulthandler writing beside it and the
        watchdog (a timer that notes the timeout and kills this process)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        entry, fault = self.folder / f"{ident}.json", self.folder / f"{ident}.fault"
        note = {"pid": os.getpid(), "started": time.time(), "timeout": timeout}
        entry.write_text(json.dumps(note))
        was_enabled = faulthandler.is_enabled()
        fh = open(fault, "w")
        faulthandler.enable(file=fh, all_threads=False)
        timer = None
        if timeout:
            def expire():
                entry.write_text(json.dumps(note | {"timed_out": True,
                                                    "reached": _time_reached()}))
                os.kill(os.getpid(), signal.SIGKILL)
            timer = threading.Timer(timeout, expire)
            timer.daemon = True
            timer.start()
        try:
            yield
        finally:
            if timer is not None:
                timer.cancel()
            faulthandler.disable()
            if was_enabled:
                faulthandler.enable()
            fh.close()
            for p in (entry, fault):
                try:
                    p.unlink()
                except OSError:
                    pass


def _time_reached() -> float | None:
    """The communication point the fmpy master's loop is at (sim/master.py: its `run` closure's
    step k on its time grid), read from the running thread's frame; None if not found."""
    import sys

    for frame in sys._current_frames().values():
        while frame is not None:
            code = frame.f_code
            if code.co_name == "run" and code.co_filename.endswith("master.py"):
                k, times = frame.f_locals.get("k"), frame.f_locals.get("times")
                try:
                    return float(times[k])
                except (TypeError, IndexError, KeyError, ValueError):
                    return None
            frame = frame.f_back
    return None


# ---- no verdict without evidence -----------------------------------------------------------

def evidence_gap(rows: Sequence[Mapping], guarantee_kinds: Sequence[str]) -> dict | None:
    """None when the runs support a verdict; else the facts of the "not judged" verdict: how
    many runs failed, the first error, and the text."""
    # the runs: the gain rows (one per run of a pair) and one velocity row per smooth run (its
    # rows per shift share the run); an incremental row repeats its pair's two runs
    seen, runs = set(), []
    for r in rows:
        if r.get("kind") == "gain" or (r.get("kind") == "velocity" and r.get("key") not in seen):
            seen.add(r.get("key"))
            runs.append(r)
    failed = [r for r in runs if not r.get("complete")]
    done = len(runs) - len(failed)
    missing = [k for k in guarantee_kinds
               if not any(r.get("kind") == k and r.get("complete") for r in rows)]
    share = done / len(runs) if runs else 0.0
    if share >= MIN_COMPLETED_SHARE and not missing:
        return None
    first = next((r.get("error") for r in failed if r.get("error")), None)
    why = (f"{len(failed)} of {len(runs)} runs failed (at least {MIN_COMPLETED_SHARE:.0%} must "
           f"complete)" if share < MIN_COMPLETED_SHARE else
           f"no completed run of the {', '.join(missing)} kind the guarantee bounds")
    text = f"not judged: {why}" + (f"; first error: {first}" if first else "")
    return {"text": text, "passed": None, "respects_gamma": None, "judged": False,
            "runs": len(runs), "failed_runs": len(failed), "first_error": first,
            "exceeded": []}
