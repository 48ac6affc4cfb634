"""Co-simulation master over fmpy's FMU2Slave / FMU3Slave (fmpy runs one FMU at a time;
connecting several is ours).

Variables are addressed as "instance.variable" (the instance name must not contain a dot).
Every communication step k, at t_k = t0 + k h, runs one exchange and then doStep(t_k, h_k) on
every instance, with h_k = t_{k+1} - t_k (so an FMU that accumulates its time lands exactly
on t_{k+1}; h_k varies in its last bits).

Exchange modes:

* ``gauss-seidel`` (default): outputs and inputs are exchanged in an order that respects direct
  feedthrough, taken from modelDescription's ModelStructure (an output without a
  ``dependencies`` attribute depends on every input). For the closed loop: plant y(t_k) ->
  controller y -> controller u(t_k) = C x_k + D e_k -> plant u. An algebraic loop that no order
  resolves is a SimulationError naming the cycle.
* ``jacobi``: every output is read right after doStep (at t_0: right after initialization),
  before any new input is set; then all inputs are set. This is what libcosim and SSP importers
  do: an output with direct feedthrough reflects the inputs of the previous step.

External signals (`Signal`, `parse_signal`) drive unconnected inputs; they are sampled at t_k
and held over the step (zero-order hold), like every exchanged value.

The inner loop uses fmpy's low-level wrappers (fmi2GetReal / fmi3GetFloat64, ...) on ctypes
arrays built once; every exchanged value lives in one ctypes array `values` (getReal writes into
views of it, setReal reads from views of it), and a record is one memmove of that array.
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import sys
import tempfile
import time as _time
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import IncompleteSimulation, SimulationError, TerminateRequested
from .fmi import FmuInstance, FmuVariableInfo, inspect_fmu
from .options import RunOptions
from .plan import DEFAULT_MODE, GetOutputs, exchange_plan, split_key
from .results import CoSimResult
from .signals import Signal, parse_signal, step_sizes, time_grid

#: the most memory the step tables and the record of one run may take (bytes): per step the
#: time, the step and one sample per signal as Python floats (~32 bytes each), per record one
#: double per recorded value
MAX_RUN_MEMORY = 2 * 1024**3
_PY_FLOAT_BYTES = 32


def check_options(fmus, mode, step_size, start_time, stop_time, record_interval) -> int:
    """The loose options of a run validated into one `RunOptions` (the one rule of a run) and
    the instance names checked; returns the steps between records (the compiled engine's edge,
    interop/engine_c.py)."""
    record_every = RunOptions(stop_time=stop_time, step_size=step_size, mode=mode,
                              start_time=start_time, record_interval=record_interval).record_every
    check_instances(fmus)
    return record_every


def check_instances(fmus) -> None:
    if not fmus:
        raise SimulationError("no FMUs given")
    for name in fmus:
        if not name or "." in name:
            raise SimulationError(f"instance name '{name}' must be non-empty without dots")


def wire(comps, connections, signals, parameters, record, read_at_end):
    """Resolve every name: (sources: input -> output, feeds: input -> Signal, start values per
    instance, recorded variables, variables read at the end)."""
    def resolve(key: str, what: str) -> FmuVariableInfo:
        inst, name = split_key(key, what)
        if inst not in comps:
            raise SimulationError(f"{what}: unknown instance '{inst}' "
                                  f"(instances: {', '.join(comps)})")
        return comps[inst].var(name, what)

    sources: dict[str, str] = {}
    for src, dst in connections:
        what = f"connection {src} -> {dst}"
        s, d = resolve(src, what), resolve(dst, what)
        if s.causality != "output":
            raise SimulationError(f"{what}: '{src}' is {_a(s.causality)}, not an output")
        if d.causality != "input":
            raise SimulationError(f"{what}: '{dst}' is {_a(d.causality)}, not an input")
        if not (s.is_float and d.is_float):
            raise SimulationError(f"{what}: only Real/Float64 variables can be connected "
                                  f"({s.type} -> {d.type})")
        if d.key in sources:
            raise SimulationError(f"{what}: '{dst}' is already driven by {sources[d.key]}")
        sources[d.key] = s.key
    feeds: dict[str, Signal] = {}
    for key, sig in (signals or {}).items():
        v = resolve(key, f"signal for {key}")
        if v.causality != "input" or not v.is_float:
            raise SimulationError(f"signal for {key}: not a Real input ({v.causality} {v.type})")
        if v.key in sources:
            raise SimulationError(f"signal for {key}: input already driven by {sources[v.key]}")
        feeds[v.key] = parse_signal(sig, name=key)
    starts: dict[str, dict[str, float]] = {n: {} for n in comps}
    for key, value in (parameters or {}).items():
        v = resolve(key, f"parameter {key}")
        if not v.is_float or v.causality in ("output", "independent"):
            raise SimulationError(f"parameter {key}: cannot set a {v.causality} {v.type}")
        starts[v.instance][v.name] = float(value)

    if record is None:
        record = [v.key for c in comps.values() for v in c.variables.values()
                  if v.causality == "output" and v.is_float] + list(feeds)
    rec_vars = [resolve(k, f"record {k}") for k in record]
    for v in rec_vars:
        if not v.is_float or v.causality not in ("output", "input"):
            raise SimulationError(f"record {v.key}: only Real inputs and outputs can be recorded")
    if read_at_end is None:
        read_at_end = [v.key for c in comps.values() for v in c.variables.values()
                       if v.causality == "output" and not v.is_float]
    end_vars = [resolve(k, f"read {k}") for k in read_at_end]

    return sources, feeds, starts, rec_vars, end_vars


def exchange_layout(comps, sources, feeds, rec_vars, mode) -> tuple[list, dict[str, int]]:
    """The exchange plan and the slots of the shared value array (every read output, every
    driven input, recorded inputs); one stage's values have consecutive slots. Shared with the
    compiled engine (interop/engine_c.py), which replays the same plan on the same slots."""
    # outputs read every exchange: connection sources and recorded outputs, in vr order
    read_keys = set(sources.values()) | {v.key for v in rec_vars if v.causality == "output"}
    outputs = {n: [v.name for v in sorted(c.variables.values(), key=lambda v: v.vr)
                   if v.key in read_keys] for n, c in comps.items()}
    plan = exchange_plan(comps, sources, outputs, mode, fed=list(feeds))
    slot: dict[str, int] = {}
    for op in plan:
        for name in op.names:
            slot.setdefault(f"{op.instance}.{name}", len(slot))
    for key in list(feeds) + [v.key for v in rec_vars]:
        slot.setdefault(key, len(slot))
    return plan, slot


def cosimulate(fmus: Mapping[str, str | Path], connections: Sequence[tuple[str, str]],
               options: RunOptions | None = None, *,
               stop_time: float | None = None, step_size: float | None = None,
               start_time: float = 0.0,
               signals: Mapping[str, Signal | str | float] | None = None,
               parameters: Mapping[str, float] | None = None,
               mode: str = DEFAULT_MODE, record_interval: float | None = None,
               record: Sequence[str] | None = None, progress: bool | None = None,
               read_at_end: Sequence[str] | None = None) -> CoSimResult:
    """Co-simulate FMUs connected by name with a fixed communication step.

    fmus: instance name -> FMU path; connections: ("plant.y", "controller.y") pairs, output ->
    input; signals: "instance.input" -> Signal or description (see `parse_signal`); parameters:
    "instance.variable" -> start value set before initialization. `record`: what to record
    (default: every Real output and every signal-driven input), every `record_interval`
    (a multiple of step_size; default every step) and at the end. `progress`: a progress bar on
    stderr (None: only when stderr is a terminal and the run has more than 20000 steps).
    `read_at_end`: outputs of other types (e.g. a counter) read once at the end (default: every
    non-Real output).

    `options`: the run's `RunOptions`, validated where they were built; without them, the loose
    `stop_time`, `step_size`, `start_time`, `mode`, `record_interval` are validated into one
    here (this function is then the API edge).

    Raises SimulationError for bad input, IncompleteSimulation (with `.partial`) when an FMU
    fails mid-run. Every instance is terminated and freed in any case.
    """
    wall0 = _time.perf_counter()
    if options is None:
        options = RunOptions(stop_time=stop_time, step_size=step_size, mode=mode,
                             start_time=start_time, record_interval=record_interval)
    check_instances(fmus)
    mode, record_every = options.mode, options.record_every
    start_time, stop_time, step_size = options.start_time, options.stop_time, options.step_size
    comps = {name: inspect_fmu(path, name) for name, path in fmus.items()}
    sources, feeds, starts, rec_vars, end_vars = wire(comps, connections, signals, parameters,
                                                       record, read_at_end)

    plan, slot = exchange_layout(comps, sources, feeds, rec_vars, mode)
    values = (ctypes.c_double * max(1, len(slot)))()

    n_estimate = int(math.ceil((stop_time - start_time) / step_size))
    n_records = n_estimate // record_every + 2
    memory = (n_estimate * _PY_FLOAT_BYTES * (2 + len(feeds)) + n_records * 8 * max(1, len(slot)))
    if memory > MAX_RUN_MEMORY:
        raise SimulationError(
            f"a run of {n_estimate:.3g} communication steps recording {len(slot)} values needs "
            f"about {memory / 1024**3:.1f} GiB, more than the limit "
            f"{MAX_RUN_MEMORY / 1024**3:.0f} GiB: shorten the run, enlarge the step or record "
            f"less often")
    grid = time_grid(float(start_time), float(stop_time), float(step_size))
    n_steps = len(grid) - 1
    times = grid[:-1].tolist()
    steps = step_sizes(grid, float(step_size)).tolist()
    record_steps = list(range(0, n_steps + 1, record_every))
    if record_steps[-1] != n_steps:
        record_steps.append(n_steps)
    rec = np.zeros((len(record_steps), len(slot) or 1))
    feed_samples = [(slot[k], s(grid).tolist()) for k, s in feeds.items()]
    if progress is None:
        progress = n_steps > 20000 and sys.stderr.isatty()

    unzip_root = tempfile.mkdtemp(prefix="lpvfmu_cosim_")
    where = [0, 0]   # (records written, step reached) when a step raises
    instances: dict[str, FmuInstance] = {}
    n_rec = 0
    k_done = 0
    loop_time = math.nan
    final: dict[str, float] = {}
    error: str | None = None
    try:
        import fmpy

        for name, comp in comps.items():
            udir = os.path.join(unzip_root, name)
            try:
                fmpy.extract(str(comp.path), udir)
                instances[name] = FmuInstance(comp, udir)
            except Exception as exc:
                raise SimulationError(f"{name}: cannot load '{comp.path}': {exc}") from None
        for name, inst in instances.items():
            try:
                inst.instantiate()
                inst.set_start(starts[name])
                inst.initialize(float(start_time), float(stop_time))
            except SimulationError:
                raise
            except Exception as exc:
                inst.failed = True
                raise SimulationError(f"{name}: initialization failed: {exc}"
                                      f"{last_log(inst.log)}") from None

        stages, dosteps, term_flags = _bind_plan(plan, instances, comps, sources, slot, values)
        run = _stepping_loop(stages, dosteps, term_flags, feed_samples, values=values,
                              rec=rec, record_steps=record_steps, times=times, steps=steps,
                              where=where)

        chunk = max(1, n_steps // 100) if progress else n_steps
        bar = _Progress(n_steps) if progress else None
        loop0 = _time.perf_counter()
        try:
            k = 0
            while True:
                k1 = min(n_steps, k + chunk)
                n_rec = run(k, k1, n_rec, last=k1 == n_steps)
                k = k1
                if bar:
                    bar.update(k)
                if k == n_steps:
                    break
            loop_time = _time.perf_counter() - loop0
            where[:] = [n_rec, n_steps]
            for v in end_vars:
                final[v.key] = instances[v.instance].read_scalar(v)
        finally:
            if bar:
                bar.close()
    except TerminateRequested as exc:
        n_rec, k_done = where
        error = f"{exc.who} requested termination at t = {grid[k_done + 1]:.10g} s"
        k_done += 1
    except SimulationError:
        raise
    except Exception as exc:
        n_rec, k_done = where
        who = _failing_instance(exc, instances)
        inst = instances.get(who)
        if inst is not None:
            inst.failed = True
        error = (f"{who or 'FMU'} failed at t = {grid[k_done]:.10g} s: {exc}"
                 f"{last_log(inst.log) if inst else ''}")
    finally:
        for inst in instances.values():
            inst.close()
        shutil.rmtree(unzip_root, ignore_errors=True)

    rec_times = grid[record_steps[:n_rec]]
    values_out = {v.key: rec[:n_rec, slot[v.key]].copy() for v in rec_vars}
    result = CoSimResult(
        time=rec_times, values=values_out, complete=error is None, error=error, mode=mode,
        step_size=float(step_size), start_time=float(start_time), stop_time=float(stop_time),
        fmi_versions={n: c.fmi_version for n, c in comps.items()}, final=final,
        steps_done=n_steps if error is None else k_done,
        wall_time=_time.perf_counter() - wall0, loop_time=loop_time,
        log={n: tuple(i.log) for n, i in instances.items()})
    if error is not None:
        raise IncompleteSimulation(error, result)
    return result


def _a(word: str) -> str:
    return ("an " if word[:1] in "aeiou" else "a ") + word


def last_log(log: Sequence[str]) -> str:
    """The first error (else the last message) of an instance's log, as the master appends it
    to a failure's message: the first says why (a non-finite rho, a solver that gave up), the
    later ones only that the instance is in the error state since."""
    if not log:
        return ""
    errors = [m for m in log if not m.startswith(("[OK]", "[WARNING]"))]
    return f" (FMU log: {errors[0] if errors else log[-1]})"


def _failing_instance(exc: BaseException, instances: Mapping[str, FmuInstance]) -> str | None:
    """The instance whose fmpy call raised (from the traceback's `self`)."""
    by_id = {id(i.fmu): n for n, i in instances.items()}
    tb = exc.__traceback__
    who = None
    while tb is not None:
        obj = tb.tb_frame.f_locals.get("self")
        if obj is not None and id(obj) in by_id:
            who = by_id[id(obj)]
        tb = tb.tb_next
    return who


def _direct(fmu, name: str):
    """The FMI function `name` of an fmpy FMU object as the loop calls it: fmpy's ctypes
    function itself, without its two Python frames per call (about half of a step's cost), when
    no FMI call logger is set (fmpy's method otherwise). The loop checks the status as fmpy does
    (`_status_error`)."""
    raw = getattr(fmu, "_functions", {}).get(name)
    if raw is None or getattr(fmu, "fmiCallLogger", None) is not None:
        return getattr(fmu, name)
    return raw


def _status_error(self, name: str, status: int):  # noqa: ARG001 (self: see below)
    """fmpy's error for an FMI status above warning. `self`, the fmpy FMU object, is a local
    of this frame: `_failing_instance` finds the instance in the traceback, as for fmpy's own."""
    from fmpy.fmi1 import FMICallException

    raise FMICallException(function=name, status=status)


def _bind_plan(plan, instances, comps, sources, slot, values):
    """Prebind the FMI calls of the plan (fmpy's ctypes functions, `_direct`) to ctypes arrays
    (views of `values`)."""
    from fmpy.fmi3 import fmi3Boolean, fmi3Float64

    dbl = ctypes.c_double
    stages = []
    for op in plan:
        inst = instances[op.instance]
        comp = comps[op.instance]
        n = len(op.names)
        vrs = (ctypes.c_uint * n)(*[comp.variables[x].vr for x in op.names])
        keys = [f"{op.instance}.{x}" for x in op.names]
        first = slot[keys[0]]
        # consecutive slots by construction: a view of `values` starting at the first one
        assert [slot[k] for k in keys] == list(range(first, first + n))
        view = (dbl * n).from_buffer(values, first * ctypes.sizeof(dbl))
        f = inst.fmu
        c = f.component
        if isinstance(op, GetOutputs):
            fname, args = (("fmi2GetReal", (c, vrs, n, view)) if comp.fmi_major == 2 else
                           ("fmi3GetFloat64", (c, vrs, n, view, n)))
            copies = ()
        else:
            fname, args = (("fmi2SetReal", (c, vrs, n, view)) if comp.fmi_major == 2 else
                           ("fmi3SetFloat64", (c, vrs, n, view, n)))
            copies = tuple((slot[k], slot[sources[k]]) for k in keys if k in sources)
        stages.append((copies, _direct(f, fname), args, f, fname))
    dosteps, flags = [], []
    for name, inst in instances.items():
        f = inst.fmu
        if comps[name].fmi_major == 2:
            dosteps.append((_direct(f, "fmi2DoStep"), f.component, (1,), f, "fmi2DoStep"))
        else:
            event, term, early, last = fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64()
            inst._step_out = (event, term, early, last)    # keep them alive
            dosteps.append((_direct(f, "fmi3DoStep"), f.component,
                            (fmi3Boolean(True), ctypes.byref(event), ctypes.byref(term),
                             ctypes.byref(early), ctypes.byref(last)), f, "fmi3DoStep"))
            flags.append((term, name))
    return stages, dosteps, flags


def _stepping_loop(stages, dosteps, term_flags, feed_samples, *, values, rec, record_steps,
                   times, steps, where):
    """The stepping loop over the plan's pre-bound calls.

    Returns run(k0, k1, n_rec, last) -> records written: steps k0..k1-1 (exchange, record,
    doStep), then with `last` the exchange at k1 without doStep; on an exception `where` holds
    (records written, step) and the exception propagates. Every FMI call and its ctypes
    arguments are bound once here; a step is one pass over these lists.
    """
    memmove = ctypes.memmove
    rec_addr, row_bytes = rec.ctypes.data, rec.shape[1] * 8
    val_addr = ctypes.addressof(values)
    # in plan order: signal feeds, then per stage the copies of connected values followed by
    # the stage's get/set call
    calls = [(call, args, fmu, fname) for _, call, args, fmu, fname in stages]
    copy_groups = [cs for cs, *_ in stages]

    def exchange(k):
        for slot_idx, samples in feed_samples:
            values[slot_idx] = samples[k]
        for group, (call, args, fmu, fname) in zip(copy_groups, calls):
            for dst, src in group:
                values[dst] = values[src]
            status = call(*args)
            if status > 1:                  # above fmiWarning (FMI 2 and 3)
                _status_error(fmu, fname, status)

    def run(k0, k1, n_rec, last):
        next_rec = record_steps[n_rec]
        k = k0
        try:
            for k in range(k0, k1):
                exchange(k)
                if k == next_rec:
                    memmove(rec_addr + n_rec * row_bytes, val_addr, row_bytes)
                    n_rec += 1
                    next_rec = record_steps[n_rec]
                t, h = times[k], steps[k]
                for fn, comp, extra, fmu, fname in dosteps:
                    status = fn(comp, t, h, *extra)
                    if status > 1:
                        _status_error(fmu, fname, status)
                for flag, who in term_flags:
                    if flag.value:
                        raise TerminateRequested(who)
            if last:
                k = k1
                exchange(k)
                memmove(rec_addr + n_rec * row_bytes, val_addr, row_bytes)
                n_rec += 1
        except BaseException:
            where[0] = n_rec
            where[1] = k
            raise
        return n_rec

    return run


class _Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, n_steps: int):
        self.n, self.t0 = n_steps, _time.perf_counter()

    def update(self, k: int) -> None:
        frac = k / self.n
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\rco-simulation [{bar:<30}] {100 * frac:5.1f}% "
                         f"({_time.perf_counter() - self.t0:.1f} s)")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")
        sys.stderr.flush()
