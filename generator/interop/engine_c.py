"""The compiled co-simulation engine: the master of sim/master.py run by C (``--engine c``).

The C (templates/runner/cosim_runner.c) is compiled on first use with the FMUs' compiler,
flags and object cache (fmu.build.host_library) and loaded with ctypes. It loads the FMUs'
shared libraries itself and replays the master's algorithm call for call: this module computes
what the master computes before its loop (the names resolved by `master.wire`, the exchange
plan and the value slots of `master.exchange_layout`, the time grid of `signals.time_grid`, the
signals sampled on it, the record steps) and hands it over as arrays; the stepping loop runs
without Python and without the GIL, and the trajectories come back as numpy arrays. The same
FMI calls with the same arguments in the same order give the same bits as the fmpy master
(tests/interop/test_engine_c.py checks it).

Batches (`cosimulate_batch`): several runs of one wiring in one call, on one instance per FMU
that is reset between runs (fmi2Reset / fmi3Reset). An engine session (FMUs unpacked, libraries
loaded, instances alive) is kept per wiring and thread, so the tasks of a campaign worker
reuse it and worker threads run side by side (the loop runs without the GIL). A reset is trusted only when the FMU can serialize its state and the serialized
state after the reset equals, byte for byte, the one right after instantiation; otherwise the
run gets a fresh instance (`EngineSession.counts` says which happened).

Failures are reported as the fmpy master reports them: bad input and initialization failures
are SimulationError, an FMU error mid-run is IncompleteSimulation with the partial trajectory
and the FMU's last log message. A crash inside an FMU call (SIGSEGV, SIGBUS, SIGFPE, SIGILL,
SIGABRT) is caught in the process that runs the loop and reported the same way, naming the
signal (`IncompleteSimulation.crash_signal`); the crashed instances are abandoned. With a
`timeout` (seconds of wall-clock time per run), a run over it is interrupted by the runner's
watchdog (SIGVTALRM sent to the thread that runs it, POSIX) and reported the same way: an
IncompleteSimulation naming the FMU, the call and the time it reached, `timed_out` true.

    >>> res = cosimulate({"plant": "p.fmu", "controller": "c.fmu"}, conns, stop_time=20,
    ...                  step_size=1e-3, signals={"controller.r": "step:0:1:1"})  # doctest: +SKIP
"""

from __future__ import annotations

import atexit
import collections
import ctypes
import functools
import os
import shutil
import tempfile
import threading
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from ..errors import IncompleteSimulation, SimulationError
from ..sim.fmi import FmuInfo, inspect_fmu
from ..sim.master import MAX_RUN_MEMORY, check_options, exchange_layout, last_log, wire
from ..sim.master import cosimulate as fmpy_cosimulate
from ..sim.plan import DEFAULT_MODE, SetInputs
from ..sim.results import CoSimResult
from ..sim.signals import Signal, parse_signal, step_sizes, time_grid

#: the engines of `lpvfmu simulate/campaign --engine`: the compiled one and the fmpy master
ENGINES = ("c", "fmpy")
SOURCE = "runner/cosim_runner.c"
_OUTCOMES = {0: "ok", 1: "init", 2: "failed", 3: "terminated", 4: "crashed", 5: "memory",
             6: "timed out"}
#: type codes of the values read at the end (cosim_runner.c)
_FINAL_TYPES = {(2, "Real"): 0, (2, "Integer"): 1, (2, "Enumeration"): 1, (2, "Boolean"): 2,
                (3, "Float64"): 0, (3, "Int32"): 1, (3, "Boolean"): 2, (3, "Int64"): 3,
                (3, "UInt32"): 4, (3, "UInt64"): 5}
_MAX_SESSIONS = 8
_LONG = np.dtype(f"i{ctypes.sizeof(ctypes.c_long)}")


def check_engine(engine: str) -> str:
    """`engine` if it is one of ENGINES, else SimulationError naming the choices."""
    if engine not in ENGINES:
        raise SimulationError(f"unknown engine '{engine}' (use {' or '.join(ENGINES)})")
    return engine


def cosimulator(engine: str) -> Callable[..., CoSimResult]:
    """The `cosimulate` function of an engine ('c': this module's, 'fmpy': the master's)."""
    return cosimulate if check_engine(engine) == "c" else fmpy_cosimulate


# ---- the library ---------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def runner_library() -> ctypes.CDLL:
    """The compiled runner (compiled into the object cache on first use), loaded once."""
    import sys

    from ..fmu.build import host_library
    from ..fmu.codegen import template_path

    libs = ["-ldl", "-lpthread"] if sys.platform.startswith("linux") else []
    lib = ctypes.CDLL(str(host_library(template_path(SOURCE), "cosim_runner", libs)))
    vp, i, l, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_long, ctypes.c_double
    ip, up, dp, lp = (ctypes.POINTER(t) for t in (ctypes.c_int, ctypes.c_uint, ctypes.c_double,
                                                  ctypes.c_long))
    s = ctypes.c_char_p
    sigs = {
        "lpv_runner_new": (vp, [i, i]),
        "lpv_runner_error": (s, [vp]),
        "lpv_runner_fmu": (i, [vp, i, i, s, s, s, s, i]),
        "lpv_runner_plan": (i, [vp, i, ip, ip, ip, ip, up, ip, ip, ip]),
        "lpv_runner_io": (i, [vp, i, ip, i, ip, up, i, ip, up, ip]),
        "lpv_runner_run": (i, [vp, i, l, dp, dp, d, d, dp, dp, l, lp, dp, dp, lp, d]),
        "lpv_runner_message": (s, [vp, i]),
        "lpv_runner_log": (s, [vp, i, i]),
        "lpv_runner_counts": (None, [vp, i, lp]),
        "lpv_runner_free": (None, [vp]),
    }
    for name, (res, args) in sigs.items():
        fun = getattr(lib, name)
        fun.restype, fun.argtypes = res, args
    return lib


def _ints(values, ctype=ctypes.c_int):
    values = list(values)
    return (ctype * max(1, len(values)))(*values)


def _ptr(a: np.ndarray, ctype):
    return a.ctypes.data_as(ctypes.POINTER(ctype))


# ---- a session: the FMUs loaded for one wiring ----------------------------------------------

@dataclass(frozen=True)
class _Layout:
    comps: Mapping[str, FmuInfo]
    feed_keys: tuple[str, ...]
    start_keys: tuple[tuple[str, str], ...]     # (instance, variable) in the master's set order
    rec_keys: tuple[str, ...]
    end_vars: tuple
    slot: Mapping[str, int]


class EngineSession:
    """The FMUs of one wiring unpacked, their libraries loaded and one instance each (kept
    between calls, reset between runs); one run at a time."""

    def __init__(self, fmus: Mapping[str, str | Path], connections, signals, parameters,
                 record, read_at_end, mode: str):
        import fmpy

        comps = {name: inspect_fmu(path, name) for name, path in fmus.items()}
        sources, feeds, starts, rec_vars, end_vars = wire(comps, connections, signals, parameters,
                                                          record, read_at_end)
        plan, slot = exchange_layout(comps, sources, feeds, rec_vars, mode)
        for v in end_vars:
            if (comps[v.instance].fmi_major, v.type) not in _FINAL_TYPES:
                raise SimulationError(f"cannot read {v.key} of type {v.type}")
        order = list(comps)
        self.layout = _Layout(comps, tuple(feeds), tuple((n, k) for n in comps for k in starts[n]),
                              tuple(v.key for v in rec_vars), tuple(end_vars), slot)
        self.mode = mode
        self.lock = threading.Lock()
        self.lib = runner_library()
        self.unzip_root = tempfile.mkdtemp(prefix="lpvfmu_engine_c_")
        self.ptr = self.lib.lpv_runner_new(len(comps), max(1, len(slot)))
        if not self.ptr:
            raise SimulationError("the compiled engine cannot allocate its runner")
        try:
            for i, (name, comp) in enumerate(comps.items()):
                udir = os.path.join(self.unzip_root, name)
                md = comp.model_description
                try:
                    fmpy.extract(str(comp.path), udir)
                except Exception as exc:
                    raise SimulationError(f"{name}: cannot load '{comp.path}': {exc}") from None
                ident = md.coSimulation.modelIdentifier
                folder = fmpy.platform if comp.fmi_major == 2 else fmpy.platform_tuple
                library = os.path.join(udir, "binaries", folder, ident + fmpy.sharedLibraryExtension)
                resource = (Path(udir, "resources").as_uri() if comp.fmi_major == 2
                            else os.path.join(udir, "resources") + os.path.sep)
                cs = md.coSimulation
                can_serialize = bool(cs.canGetAndSetFMUstate and cs.canSerializeFMUstate)
                if not self.lib.lpv_runner_fmu(self.ptr, i, comp.fmi_major, library.encode(),
                                               name.encode(), str(md.guid).encode(),
                                               resource.encode(), int(can_serialize)):
                    raise SimulationError(f"{name}: cannot load '{comp.path}': "
                                          f"{self.lib.lpv_runner_error(self.ptr).decode()}")
            stages = []
            for op in plan:
                comp = comps[op.instance]
                keys = [f"{op.instance}.{x}" for x in op.names]
                first = slot[keys[0]]
                assert [slot[k] for k in keys] == list(range(first, first + len(keys)))
                copies = ([(slot[k], slot[sources[k]]) for k in keys if k in sources]
                          if isinstance(op, SetInputs) else [])
                stages.append((isinstance(op, SetInputs), order.index(op.instance), len(keys),
                               first, [comp.variables[x].vr for x in op.names], copies))
            ok = self.lib.lpv_runner_plan(
                self.ptr, len(stages), _ints(s[0] for s in stages), _ints(s[1] for s in stages),
                _ints(s[2] for s in stages), _ints(s[3] for s in stages),
                _ints((vr for s in stages for vr in s[4]), ctypes.c_uint),
                _ints(len(s[5]) for s in stages), _ints(c[0] for s in stages for c in s[5]),
                _ints(c[1] for s in stages for c in s[5]))
            lay = self.layout
            ok = ok and self.lib.lpv_runner_io(
                self.ptr, len(lay.feed_keys), _ints(slot[k] for k in lay.feed_keys),
                len(lay.start_keys), _ints(order.index(n) for n, _ in lay.start_keys),
                _ints((comps[n].variables[k].vr for n, k in lay.start_keys), ctypes.c_uint),
                len(end_vars), _ints(order.index(v.instance) for v in end_vars),
                _ints((v.vr for v in end_vars), ctypes.c_uint),
                _ints(_FINAL_TYPES[(comps[v.instance].fmi_major, v.type)] for v in end_vars))
            if not ok:
                raise SimulationError("the compiled engine ran out of memory")
        except BaseException:
            self.close()
            raise

    def counts(self) -> dict[str, dict[str, int | bool]]:
        """Per instance: resets that restored the initial state, fresh instantiations, resets
        whose serialized state differed from the initial one, whether resets are used."""
        out = {}
        buf = (ctypes.c_long * 4)()
        for i, name in enumerate(self.layout.comps):
            self.lib.lpv_runner_counts(self.ptr, i, buf)
            out[name] = {"resets": buf[0], "instantiations": buf[1], "reset_mismatches": buf[2],
                         "resets_used": bool(buf[3])}
        return out

    def close(self) -> None:
        if getattr(self, "ptr", None):
            self.lib.lpv_runner_free(self.ptr)
            self.ptr = None
        shutil.rmtree(self.unzip_root, ignore_errors=True)

    def run(self, runs: Sequence[tuple[Mapping, Mapping]], *, stop_time: float, step_size: float,
            start_time: float, record_every: int, timeout: float | None = None) -> list:
        """Every run (signals, parameters) -> CoSimResult or the exception the master would
        raise (SimulationError, IncompleteSimulation)."""
        lay = self.layout
        wall0 = _time.perf_counter()
        grid = time_grid(float(start_time), float(stop_time), float(step_size))
        n_steps = len(grid) - 1
        record_steps = list(range(0, n_steps + 1, record_every))
        if record_steps[-1] != n_steps:
            record_steps.append(n_steps)
        n_runs, n_slots = len(runs), max(1, len(lay.slot))
        memory = 8 * n_runs * ((n_steps + 1) * len(lay.feed_keys) + len(record_steps) * n_slots)
        if memory > MAX_RUN_MEMORY:
            raise SimulationError(
                f"{n_runs} runs of {n_steps:.3g} communication steps recording {n_slots} values "
                f"need about {memory / 1024**3:.1f} GiB, more than the limit "
                f"{MAX_RUN_MEMORY / 1024**3:.0f} GiB: shorten the runs, enlarge the step, record "
                f"less often or run fewer at a time")
        feeds = np.zeros((n_runs, len(lay.feed_keys), n_steps + 1))
        starts = np.zeros((n_runs, len(lay.start_keys)))
        for j, (signals, parameters) in enumerate(runs):
            for i, key in enumerate(lay.feed_keys):
                feeds[j, i] = parse_signal(signals[key], name=key)(grid)
            for i, (inst, name) in enumerate(lay.start_keys):
                starts[j, i] = float(parameters[f"{inst}.{name}"])
        times = np.ascontiguousarray(grid[:-1])
        steps = step_sizes(grid, float(step_size))
        rec_steps = np.asarray(record_steps, dtype=_LONG)
        rec = np.zeros((n_runs, len(record_steps), n_slots))
        finals = np.zeros((n_runs, max(1, len(lay.end_vars))))
        status = np.zeros((n_runs, 6), dtype=_LONG)
        dbl, lng = ctypes.c_double, ctypes.c_long
        loop0 = _time.perf_counter()
        self.lib.lpv_runner_run(self.ptr, n_runs, n_steps, _ptr(times, dbl), _ptr(steps, dbl),
                                float(start_time), float(stop_time), _ptr(feeds, dbl),
                                _ptr(starts, dbl), len(record_steps), _ptr(rec_steps, lng),
                                _ptr(rec, dbl), _ptr(finals, dbl), _ptr(status, lng),
                                float(timeout or 0.0))
        loop_time = (_time.perf_counter() - loop0) / max(1, n_runs)
        names = list(lay.comps)
        out = []
        for j in range(n_runs):
            outcome, n_rec, k, who_i, code = (int(x) for x in status[j, :5])
            who = names[who_i] if 0 <= who_i < len(names) else "FMU"
            message = self.lib.lpv_runner_message(self.ptr, j).decode("utf-8", "replace")
            logs = {n: tuple(self.lib.lpv_runner_log(self.ptr, j, i).decode("utf-8", "replace")
                             .splitlines()) for i, n in enumerate(names)}
            kind = _OUTCOMES.get(outcome, "memory")
            if kind == "init":
                out.append(SimulationError(message + last_log(logs[who])))
                continue
            if kind in ("crashed", "timed out") and not status[j, 5]:
                out.append(SimulationError(f"{who}: initialization failed: {message}"))
                continue
            if kind == "memory":
                out.append(SimulationError("the compiled engine ran out of memory"))
                continue
            error = None
            k_done = n_steps
            if kind == "failed":
                error = f"{who} failed at t = {grid[k]:.10g} s: {message}{last_log(logs[who])}"
                k_done = k
            elif kind == "terminated":
                error = f"{who} requested termination at t = {grid[k + 1]:.10g} s"
                k_done = k + 1
            elif kind == "crashed":
                error = (f"{who} crashed at t = {grid[min(k, n_steps)]:.10g} s: {message}"
                         f"{last_log(logs[who])}")
                k_done = k
            elif kind == "timed out":
                error = f"{who} timed out at t = {grid[min(k, n_steps)]:.10g} s: {message}"
                k_done = k
            values = {key: rec[j, :n_rec, lay.slot[key]].copy() for key in lay.rec_keys}
            final = {v.key: float(finals[j, i]) for i, v in enumerate(lay.end_vars)} \
                if kind == "ok" else {}
            result = CoSimResult(
                time=grid[record_steps[:n_rec]], values=values, complete=error is None,
                error=error, mode=self.mode, step_size=float(step_size),
                start_time=float(start_time), stop_time=float(stop_time),
                fmi_versions={n: c.fmi_version for n, c in lay.comps.items()}, final=final,
                steps_done=k_done, wall_time=(_time.perf_counter() - wall0) / max(1, n_runs),
                loop_time=loop_time, log=logs)
            if error is None:
                out.append(result)
            else:
                out.append(IncompleteSimulation(
                    error, result, crash_signal=code if kind in ("crashed", "timed out") else None,
                    timed_out=kind == "timed out"))
        return out


_SESSIONS: collections.OrderedDict = collections.OrderedDict()
_SESSIONS_LOCK = threading.Lock()


def _session(fmus, connections, signals, parameters, record, read_at_end, mode) -> EngineSession:
    """This thread's session of this wiring (created on first use; at most _MAX_SESSIONS in
    the process): threads (a campaign's worker threads) run their loops concurrently, each on
    its own instances and its own unpacked copy of the FMUs' libraries."""
    def stamp(path):
        try:
            st = os.stat(path)
        except OSError:
            return (str(path), None)
        return (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)

    key = (tuple((n, stamp(p)) for n, p in fmus.items()), tuple(map(tuple, connections)),
           tuple(signals or ()), tuple(parameters or ()),
           None if record is None else tuple(record),
           None if read_at_end is None else tuple(read_at_end), mode, threading.get_ident())
    with _SESSIONS_LOCK:
        session = _SESSIONS.get(key)
        if session is not None:
            _SESSIONS.move_to_end(key)
            return session
    session = EngineSession(fmus, connections, signals, parameters, record, read_at_end, mode)
    with _SESSIONS_LOCK:
        _SESSIONS[key] = session
        while len(_SESSIONS) > _MAX_SESSIONS:
            _, old = _SESSIONS.popitem(last=False)
            with old.lock:
                old.close()
    return session


@atexit.register
def close_sessions() -> None:
    """Free every instance and remove the unpacked FMUs (at exit, or to start afresh)."""
    with _SESSIONS_LOCK:
        while _SESSIONS:
            _, s = _SESSIONS.popitem()
            with s.lock:
                s.close()


# ---- the API: the master's signature ---------------------------------------------------------

def cosimulate_batch(fmus: Mapping[str, str | Path], connections: Sequence[tuple[str, str]],
                     runs: Sequence[tuple[Mapping[str, Signal | str | float],
                                          Mapping[str, float]]], *,
                     stop_time: float, step_size: float, start_time: float = 0.0,
                     mode: str = DEFAULT_MODE, record_interval: float | None = None,
                     record: Sequence[str] | None = None,
                     read_at_end: Sequence[str] | None = None,
                     timeout: float | None = None) -> list:
    """Several runs of one wiring, each (signals, parameters) with the same keys: a list of
    CoSimResult, or for a run that fails the exception the master raises for it
    (SimulationError, IncompleteSimulation), in the order of `runs`. Raises SimulationError for
    bad input (before anything runs). `timeout`: wall-clock seconds per run (the watchdog;
    None: none)."""
    record_every = check_options(fmus, mode, step_size, start_time, stop_time, record_interval)
    if not runs:
        return []
    sig0, par0 = runs[0]
    for signals, parameters in runs[1:]:
        if list(signals or ()) != list(sig0 or ()) or list(parameters or ()) != list(par0 or ()):
            raise SimulationError("the runs of a batch must drive the same inputs and set the "
                                  "same parameters")
    session = _session(fmus, connections, sig0, par0, record, read_at_end, mode)
    with session.lock:
        return session.run([(s or {}, p or {}) for s, p in runs], stop_time=stop_time,
                           step_size=step_size, start_time=start_time, record_every=record_every,
                           timeout=timeout)


def cosimulate(fmus: Mapping[str, str | Path], connections: Sequence[tuple[str, str]], *,
               stop_time: float, step_size: float, start_time: float = 0.0,
               signals: Mapping[str, Signal | str | float] | None = None,
               parameters: Mapping[str, float] | None = None,
               mode: str = DEFAULT_MODE, record_interval: float | None = None,
               record: Sequence[str] | None = None, progress: bool | None = None,
               read_at_end: Sequence[str] | None = None,
               timeout: float | None = None) -> CoSimResult:
    """`sim.master.cosimulate` run by the compiled engine (same arguments, same result, same
    errors); `progress` is accepted and ignored (a run takes milliseconds); `timeout`: the
    run's wall-clock limit in seconds (the watchdog; None: none)."""
    del progress
    res = cosimulate_batch(fmus, connections, [(signals or {}, parameters or {})],
                           stop_time=stop_time, step_size=step_size, start_time=start_time,
                           mode=mode, record_interval=record_interval, record=record,
                           read_at_end=read_at_end, timeout=timeout)[0]
    if isinstance(res, Exception):
        raise res
    return res


# ---- the check of FMUs before their runs -----------------------------------------------------

#: steps at rest of `check_fmus_at_rest`, and its wall-clock limit (s)
CHECK_STEPS = 200
CHECK_TIMEOUT = 30.0


def name_fmus(message: str, names: Mapping[str, str]) -> str:
    """A run's error with the FMU's file name after its instance name ('controller crashed' ->
    'controller (duffing_li2_controller.fmu) crashed')."""
    for inst, name in names.items():
        if message.startswith(f"{inst} ") or message.startswith(f"{inst}:"):
            return f"{inst} ({name}){message[len(inst):]}"
    return message


def check_fmus_at_rest(fmus: Mapping[str, str | Path], connections, inputs: Sequence[str], *,
                       step_size: float, steps: int = CHECK_STEPS,
                       timeout: float = CHECK_TIMEOUT) -> float:
    """Load, instantiate and run the FMUs of a wiring once in this process, at rest (every
    input in `inputs` 0) for `steps` steps, through this engine (a crash or a loop inside an
    FMU is caught, not fatal): a broken binary, a binary of another platform or a model
    description that does not match is a SimulationError naming the FMU file. Returns the
    measured wall-clock cost of one step."""
    names = {k: Path(v).name for k, v in fmus.items()}
    t0 = _time.perf_counter()
    try:
        cosimulate(fmus, connections, stop_time=steps * step_size, step_size=step_size,
                   signals={k: 0.0 for k in inputs}, timeout=timeout)
    except SimulationError as exc:
        raise SimulationError(f"the FMUs fail the check before their runs ({steps} steps at "
                              f"rest): {name_fmus(str(exc), names)}") from None
    return (_time.perf_counter() - t0) / steps
