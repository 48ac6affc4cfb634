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

import csv
import ctypes
import math
import os
import shutil
import sys
import tempfile
import time as _time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .errors import SimulationError

EXCHANGE_MODES = ("gauss-seidel", "jacobi")

#: a time within this (relative) distance of a signal's switching time counts as reached, so a
#: step placed on a grid point switches at that point whatever the rounding of t0 + k h
TIME_TOL = 1e-12

_MAX_LOG_MESSAGES = 200


# --------------------------------------------------------------------------------------------
# External signals
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Signal:
    """A scalar input signal of time, right-continuous at its jumps.

    kinds: 'constant' (value), 'step' (before, after, at), 'ramp' (v0, v1, t0, t1),
    'sine' (amplitude, frequency in Hz, offset), 'table' (times, values, interpolation
    'linear' or 'hold'; constant extrapolation; a repeated time is a jump).
    """

    kind: str
    params: tuple[float, ...] = ()
    times: np.ndarray | None = None
    samples: np.ndarray | None = None
    interpolation: str = "linear"
    description: str = ""

    def __call__(self, t):
        return self._eval(np.asarray(t, dtype=float), left=False)

    def left_limit(self, t):
        """The value just before t (differs from the value at t only at a jump)."""
        return self._eval(np.asarray(t, dtype=float), left=True)

    def _eval(self, t: np.ndarray, *, left: bool):
        p = self.params
        if self.kind == "constant":
            out = np.full_like(t, p[0])
        elif self.kind == "step":
            out = np.where(_reached(t, p[2], left), p[1], p[0])
        elif self.kind == "ramp":
            v0, v1, t0, t1 = p
            if t1 <= t0:
                out = np.where(_reached(t, t0, left), v1, v0)
            else:
                out = v0 + (v1 - v0) * np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
        elif self.kind == "sine":
            a, f, off = p
            out = off + a * np.sin(2 * np.pi * f * t)
        elif self.kind == "table":
            out = self._table(t, left)
        else:  # pragma: no cover - parse_signal builds only the kinds above
            raise SimulationError(f"unknown signal kind '{self.kind}'")
        return float(out) if out.ndim == 0 else out

    def _table(self, t: np.ndarray, left: bool) -> np.ndarray:
        ts, vs = self.times, self.samples
        tol = TIME_TOL * max(1.0, float(np.max(np.abs(ts))))
        if self.interpolation == "hold":
            # last sample at or before t (strictly before for the left limit)
            i = np.searchsorted(ts, t - tol, side="left") - 1 if left else \
                np.searchsorted(ts, t + tol, side="right") - 1
            return vs[np.clip(i, 0, len(vs) - 1)]
        # linear between samples; at a repeated time the later sample holds (right-continuous)
        i = np.searchsorted(ts, t - tol, side="left") if left else \
            np.searchsorted(ts, t + tol, side="right")
        i = np.clip(i, 1, len(ts) - 1)
        ta, tb, va, vb = ts[i - 1], ts[i], vs[i - 1], vs[i]
        width = tb - ta
        frac = np.where(width > 0, (t - ta) / np.where(width > 0, width, 1.0), 1.0)
        out = va + (vb - va) * np.clip(frac, 0.0, 1.0)
        out = np.where(t <= ts[0], vs[0], out)
        return np.where(t >= ts[-1] + (0 if not left else tol), vs[-1], out)

    def breakpoints(self, t0: float, t1: float) -> tuple[float, ...]:
        """Times in (t0, t1) where the signal or its slope jumps (where an ODE solver must stop)."""
        p = self.params
        if self.kind == "step":
            pts = [p[2]]
        elif self.kind == "ramp":
            pts = [p[2], p[3]]
        elif self.kind == "table":
            pts = list(self.times)
        else:
            pts = []
        return tuple(sorted({float(x) for x in pts if t0 < x < t1}))


def _reached(t: np.ndarray, at: float, left: bool) -> np.ndarray:
    tol = TIME_TOL * max(1.0, abs(at))
    return t > at + tol if left else t >= at - tol


def constant(value: float) -> Signal:
    return Signal("constant", (float(value),), description=f"constant:{value:g}")


def parse_signal(text: str | float | Signal, *, name: str = "signal") -> Signal:
    """A signal from a short description.

    ``6`` or ``constant:6``; ``step:V0:V1:T`` (V0 before T, V1 from T on); ``ramp:V0:V1:T0:T1``;
    ``sine:AMPLITUDE:FREQUENCY_HZ[:OFFSET]``; ``csv:PATH[:linear|:hold]`` or ``PATH.csv[...]``:
    a CSV file with columns time,value (a header line is optional), interpolated linearly
    between samples by default or held piecewise constant with ``:hold``; constant before the
    first and after the last sample; a repeated time is a jump.
    """
    if isinstance(text, Signal):
        return text
    if isinstance(text, (int, float)):
        return constant(text)
    s = str(text).strip()
    try:
        return constant(float(s))
    except ValueError:
        pass
    interpolation = "linear"
    for suffix in (":linear", ":hold"):
        if s.endswith(suffix):
            interpolation, s = suffix[1:], s[: -len(suffix)]
            break
    if s.startswith("csv:") or s.lower().endswith(".csv"):
        path = Path(s[4:] if s.startswith("csv:") else s)
        times, values = _read_signal_csv(path, name)
        return Signal("table", (), times, values, interpolation, description=str(text))
    kind, _, rest = s.partition(":")
    arity = {"constant": (1,), "step": (3,), "ramp": (4,), "sine": (2, 3)}
    if kind not in arity:
        raise SimulationError(
            f"{name}: unknown signal '{text}' (expected a number, constant:V, step:V0:V1:T, "
            f"ramp:V0:V1:T0:T1, sine:A:F[:OFFSET] or csv:PATH[:linear|:hold])")
    try:
        params = tuple(float(v) for v in rest.split(":")) if rest else ()
    except ValueError:
        raise SimulationError(f"{name}: signal '{text}': parameters must be numbers") from None
    if len(params) not in arity[kind]:
        raise SimulationError(f"{name}: signal '{text}': '{kind}' takes "
                              f"{' or '.join(map(str, arity[kind]))} numbers, got {len(params)}")
    if not all(math.isfinite(v) for v in params):
        raise SimulationError(f"{name}: signal '{text}': parameters must be finite")
    if kind == "sine" and len(params) == 2:
        params += (0.0,)
    return Signal(kind, params, description=str(text))


def _read_signal_csv(path: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    if not path.is_file():
        raise SimulationError(f"{name}: signal file '{path}' not found")
    rows = []
    with open(path, newline="") as fh:
        for lineno, row in enumerate(csv.reader(fh), start=1):
            if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            try:
                t, v = float(row[0]), float(row[1])
            except (ValueError, IndexError):
                if not rows and lineno == 1:
                    continue          # header
                raise SimulationError(f"{path}:{lineno}: expected two numbers 'time,value'") \
                    from None
            if not (math.isfinite(t) and math.isfinite(v)):
                raise SimulationError(f"{path}:{lineno}: non-finite value")
            if rows and t < rows[-1][0]:
                raise SimulationError(f"{path}:{lineno}: time {t:g} decreases")
            rows.append((t, v))
    if not rows:
        raise SimulationError(f"{path}: no samples (expected lines 'time,value')")
    if len(rows) == 1:
        rows.append((rows[0][0] + 1.0, rows[0][1]))
    arr = np.array(rows)
    return arr[:, 0].copy(), arr[:, 1].copy()


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------

class RecordedValues:
    """`result["instance.variable"]`: a recorded trajectory, with a clear error for a name that
    was not recorded (shared by our results and other importers')."""

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.values[name]
        except KeyError:
            raise KeyError(f"'{name}' was not recorded (recorded: {', '.join(self.values)})") \
                from None


@dataclass(frozen=True, eq=False)
class CoSimResult(RecordedValues):
    """Recorded trajectories ("instance.variable" -> array on `time`).

    Recorded values at t_k are those of the exchange at t_k, i.e. what every FMU's inputs were
    during [t_k, t_k+1]. `complete` is False when the run stopped early (`error` says why).
    """

    time: np.ndarray
    values: Mapping[str, np.ndarray]
    complete: bool
    error: str | None
    mode: str
    step_size: float
    start_time: float
    stop_time: float
    fmi_versions: Mapping[str, str]
    final: Mapping[str, float]           # non-Real outputs read at the end (e.g. counters)
    steps_done: int
    wall_time: float                     # the whole call (unzip, instantiate, run, free)
    loop_time: float                     # the stepping loop only
    log: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    def to_csv(self, path: str | Path, columns: Mapping[str, str] | None = None) -> None:
        """Write time and the `columns` (header -> recorded name; default: all) atomically."""
        columns = dict(columns) if columns is not None else {k: k for k in self.values}
        data = np.column_stack([self.time] + [self[v] for v in columns.values()]) \
            if len(self.time) else np.zeros((0, 1 + len(columns)))
        write_csv(Path(path), ["time", *columns], data)


def write_csv(path: Path, header: Sequence[str], data: np.ndarray) -> None:
    """Write a numeric table with full precision, atomically (temp file + os.replace)."""
    from .atomic import atomic_output
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as fh:
        fh.write(",".join(header) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.17g")


class IncompleteSimulation(SimulationError):
    """The run stopped early (an FMU error mid-run); `partial` holds what was recorded."""

    def __init__(self, message: str, partial: CoSimResult):
        super().__init__(message)
        self.partial = partial


# --------------------------------------------------------------------------------------------
# FMU inspection and the exchange plan
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _Var:
    instance: str
    name: str
    vr: int
    causality: str
    type: str                     # 'Real' (FMI 2) / 'Float64' (FMI 3) / others
    depends_on: tuple[str, ...]   # inputs with direct feedthrough (outputs only)

    @property
    def is_float(self) -> bool:
        return self.type in ("Real", "Float64")

    @property
    def key(self) -> str:
        return f"{self.instance}.{self.name}"


@dataclass(frozen=True, eq=False)
class _Component:
    name: str
    path: Path
    model_description: object
    fmi_major: int
    variables: Mapping[str, _Var]

    @property
    def fmi_version(self) -> str:
        return self.model_description.fmiVersion

    def var(self, name: str, what: str) -> _Var:
        v = self.variables.get(name)
        if v is None:
            outs = [n for n, x in self.variables.items() if x.causality == "output"]
            ins = [n for n, x in self.variables.items() if x.causality == "input"]
            raise SimulationError(f"{what}: '{self.name}' ({self.path.name}) has no variable "
                                  f"'{name}' (inputs: {', '.join(ins) or '-'}; outputs: "
                                  f"{', '.join(outs) or '-'})")
        return v


def inspect_fmu(path: str | Path, instance: str = "fmu") -> _Component:
    """Read and check an FMU's model description (co-simulation, FMI 2 or 3, this platform)."""
    import fmpy

    path = Path(path)
    if not path.is_file():
        raise SimulationError(f"{instance}: FMU '{path}' not found")
    version = _fmi_version_of(path, instance)
    if not version.startswith(("2.", "3.")):
        raise SimulationError(f"{instance}: '{path}' is FMI {version}; only FMI 2.0 and 3.0 "
                              f"co-simulation FMUs are supported")
    try:
        md = fmpy.read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for broken archives/XML
        raise SimulationError(f"{instance}: '{path}' is not a readable FMU: {exc}") from None
    major = int(str(md.fmiVersion).split(".")[0]) if md.fmiVersion else 0
    if major not in (2, 3):
        raise SimulationError(f"{instance}: '{path}' is FMI {md.fmiVersion}; only FMI 2.0 and "
                              f"3.0 co-simulation FMUs are supported")
    if md.coSimulation is None:
        raise SimulationError(f"{instance}: '{path}' has no co-simulation interface "
                              f"(model exchange only)")
    platforms = fmpy.supported_platforms(str(path))
    if fmpy.platform not in platforms:
        raise SimulationError(f"{instance}: '{path}' has no binary for {fmpy.platform} "
                              f"(has: {', '.join(platforms) or 'none'})")
    inputs = tuple(v.name for v in md.modelVariables if v.causality == "input")
    deps: dict[str, tuple[str, ...]] = {}
    for unknown in md.outputs:
        if unknown.dependencies is None:
            deps[unknown.variable.name] = inputs      # no information: all inputs
        else:
            deps[unknown.variable.name] = tuple(d.name for d in unknown.dependencies
                                                if d.causality == "input")
    variables = {}
    for v in md.modelVariables:
        d = deps.get(v.name, inputs if v.causality == "output" else ())
        variables[v.name] = _Var(instance, v.name, v.valueReference, v.causality, v.type, d)
    return _Component(instance, path, md, major, variables)


def _fmi_version_of(path: Path, instance: str) -> str:
    """fmiVersion of an FMU's modelDescription.xml (read before fmpy parses the rest)."""
    import xml.etree.ElementTree as ET

    try:
        with zipfile.ZipFile(path) as zf:
            with zf.open("modelDescription.xml") as fh:
                for _, elem in ET.iterparse(fh, events=("start",)):
                    return str(elem.get("fmiVersion", "?"))
    except KeyError:
        raise SimulationError(f"{instance}: '{path}' is not an FMU (no modelDescription.xml)") \
            from None
    except (zipfile.BadZipFile, ET.ParseError, OSError) as exc:
        raise SimulationError(f"{instance}: '{path}' is not a readable FMU: {exc}") from None
    return "?"


@dataclass(frozen=True)
class _Get:
    instance: str
    names: tuple[str, ...]


@dataclass(frozen=True)
class _Set:
    instance: str
    names: tuple[str, ...]


def exchange_plan(components: Mapping[str, _Component], sources: Mapping[str, str],
                  outputs: Mapping[str, Sequence[str]], mode: str,
                  fed: Sequence[str] = ()) -> list:
    """The ordered get/set operations of one exchange.

    sources: "inst.input" -> "inst.output" (connections); fed: inputs driven by external
    signals (always available); outputs: instance -> the Real outputs read every step. Gauss-Seidel: an output is read only once every input it depends
    on has been set from already-read outputs; inputs are set as late as possible (just before
    an output needs them, else at the end), which keeps the number of FMI calls small.
    """
    driven = set(sources) | set(fed)
    if mode == "jacobi":
        plan: list = [_Get(n, tuple(outs)) for n, outs in outputs.items() if outs]
        for name, comp in components.items():
            ins = tuple(v.name for v in sorted(comp.variables.values(), key=lambda v: v.vr)
                        if v.causality == "input" and v.key in driven)
            if ins:
                plan.append(_Set(name, ins))
        return plan

    pending = {n: list(outs) for n, outs in outputs.items()}
    read: set[str] = set()
    set_inputs: set[str] = set()
    plan = []

    def available(inp: str) -> bool:
        src = sources.get(inp)
        return src is None or src in read

    while any(pending.values()):
        progressed = False
        for name, comp in components.items():
            ready = [o for o in pending[name]
                     if all(available(f"{name}.{i}") for i in comp.variables[o].depends_on)]
            if not ready:
                continue
            needed = sorted({i for o in ready for i in comp.variables[o].depends_on
                             if f"{name}.{i}" in driven and f"{name}.{i}" not in set_inputs},
                            key=lambda i: comp.variables[i].vr)
            if needed:
                plan.append(_Set(name, tuple(needed)))
                set_inputs.update(f"{name}.{i}" for i in needed)
            plan.append(_Get(name, tuple(ready)))
            read.update(f"{name}.{o}" for o in ready)
            pending[name] = [o for o in pending[name] if o not in ready]
            progressed = True
        if not progressed:
            raise SimulationError("algebraic loop the Gauss-Seidel master cannot order: "
                                  + _find_cycle(components, sources, pending)
                                  + " (every output depends on an input fed by another)")
    for name, comp in components.items():
        rest = tuple(v.name for v in sorted(comp.variables.values(), key=lambda v: v.vr)
                     if v.causality == "input" and v.key in driven and v.key not in set_inputs)
        if rest:
            plan.append(_Set(name, rest))
    return plan


def _find_cycle(components, sources, pending) -> str:
    """A readable cycle among the outputs that could not be ordered."""
    # edge: output o -> output o2 when o feeds an input that o2 depends on
    blocked = {f"{n}.{o}" for n, outs in pending.items() for o in outs}
    succ: dict[str, list[str]] = {b: [] for b in blocked}
    via: dict[tuple[str, str], str] = {}
    for b in blocked:
        inst, name = b.split(".", 1)
        for i in components[inst].variables[name].depends_on:
            src = sources.get(f"{inst}.{i}")
            if src in blocked:
                succ[src].append(b)
                via[(src, b)] = f"{inst}.{i}"
    for start in sorted(blocked):
        path, seen = [start], {start}
        node = start
        while succ[node]:
            node = succ[node][0]
            if node in seen:
                cyc = path[path.index(node):] + [node]
                parts = []
                for a, b in zip(cyc, cyc[1:]):
                    parts += [a, via[(a, b)]]
                return " -> ".join(parts + [cyc[-1]])
            path.append(node)
            seen.add(node)
    return ", ".join(sorted(blocked))


# --------------------------------------------------------------------------------------------
# FMU instances
# --------------------------------------------------------------------------------------------

# fmpy's FMI 2 logger proxy keeps ONE process-global pointer to the Python logger. A per-run
# closure registered there dangles once the run is over, and the next FMU that logs through
# fmpy's default callbacks jumps into freed memory. So there is one persistent logger for the
# process; it routes messages by instance name to the running instances and otherwise prints
# them the way fmpy's default logger does.
_FMI2 = {}
_FMI2_ROUTES: dict[str, "_Instance"] = {}


def _fmi2_callbacks():
    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, printLogMessage)
    from fmpy.logging import addLoggerProxy

    if not _FMI2:
        def logger(env, instance_name, status, category, message):
            name = instance_name.decode("utf-8", "replace") if instance_name else ""
            inst = _FMI2_ROUTES.get(name)
            if inst is None:
                printLogMessage(env, instance_name, status, category, message)
            else:
                inst._record_log(status, category, message)

        _FMI2["logger"] = fmi2CallbackLoggerTYPE(logger)
        _FMI2["callbacks"] = cb = fmi2CallbackFunctions()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    cb = _FMI2["callbacks"]
    # addLoggerProxy stores cb.logger in the global slot and puts its C proxy into cb: reset the
    # field first so that the slot always holds our persistent logger, never the proxy itself
    cb.logger = _FMI2["logger"]
    addLoggerProxy(ctypes.byref(cb))
    return cb


class _Instance:
    """One instantiated FMU with its fmpy object, callbacks kept alive and its log."""

    def __init__(self, comp: _Component, unzip_dir: str, registry: dict[str, "_Instance"]):
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        self.comp = comp
        self.name = comp.name
        self.log: list[str] = []
        self.initialized = False
        self.failed = False           # an FMI call returned an error: free without terminate
        # fmpy's FMI 2 logger proxy is process-global (the last registered logger receives
        # every message), so messages are routed by instance name
        self.registry = registry
        registry[comp.name] = self
        _FMI2_ROUTES[comp.name] = self
        md = comp.model_description
        cls = FMU2Slave if comp.fmi_major == 2 else FMU3Slave
        self.fmu = cls(guid=md.guid, unzipDirectory=unzip_dir,
                       modelIdentifier=md.coSimulation.modelIdentifier, instanceName=comp.name)
        self.instantiated = False

    def _record_log(self, status: int, category: bytes | None, message: bytes | None) -> None:
        if len(self.log) >= _MAX_LOG_MESSAGES:
            return
        label = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"][status] \
            if 0 <= status <= 5 else str(status)
        text = message.decode("utf-8", "replace") if message else ""
        cat = category.decode("utf-8", "replace") if category else ""
        self.log.append(f"[{label}] {cat + ': ' if cat else ''}{text}")

    def instantiate(self) -> None:
        if self.comp.fmi_major == 2:
            cb = _fmi2_callbacks()
            self.fmu.instantiate(callbacks=cb, loggingOn=False)
        else:
            def log_message(env, status, category, message):
                self._record_log(status, category, message)

            self.fmu.instantiate(logMessage=log_message, loggingOn=False)
        self.instantiated = True

    def set_start(self, values: Mapping[str, float]) -> None:
        if not values:
            return
        vrs = [self.comp.variables[n].vr for n in values]
        if self.comp.fmi_major == 2:
            self.fmu.setReal(vrs, list(values.values()))
        else:
            self.fmu.setFloat64(vrs, list(values.values()))

    def initialize(self, start_time: float, stop_time: float) -> None:
        if self.comp.fmi_major == 2:
            self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time)
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=start_time, stopTime=stop_time)
            self.fmu.exitInitializationMode()
        self.initialized = True

    def read_scalar(self, var: _Var) -> float:
        """A value of any numeric type (for the end-of-run readout)."""
        f = self.fmu
        if self.comp.fmi_major == 2:
            getter = {"Real": f.getReal, "Integer": f.getInteger, "Boolean": f.getBoolean,
                      "Enumeration": f.getInteger}.get(var.type)
        else:
            getter = getattr(f, f"get{var.type}", None)
        if getter is None:
            raise SimulationError(f"cannot read {var.key} of type {var.type}")
        return float(getter([var.vr])[0])

    def close(self) -> None:
        """terminate (if initialized) and free; never raises (used on error paths too)."""
        if self.initialized and not self.failed:
            try:
                self.fmu.terminate()
            except Exception:
                pass
            self.initialized = False
        if self.instantiated:
            try:
                self.fmu.freeInstance()
            except Exception:
                pass
            self.instantiated = False
        if _FMI2_ROUTES.get(self.name) is self:
            del _FMI2_ROUTES[self.name]


# --------------------------------------------------------------------------------------------
# The master
# --------------------------------------------------------------------------------------------

def split_key(key: str, what: str) -> tuple[str, str]:
    inst, dot, name = key.partition(".")
    if not dot or not inst or not name:
        raise SimulationError(f"{what}: '{key}' is not of the form instance.variable")
    return inst, name


def time_grid(start_time: float, stop_time: float, step_size: float) -> np.ndarray:
    """t_k = t0 + k h up to stop_time; a last, shorter step if the span is not a multiple."""
    span = stop_time - start_time
    n = int(math.floor(span / step_size + 1e-9))
    t = start_time + step_size * np.arange(n + 1)
    if stop_time - t[-1] > 1e-9 * step_size:
        t = np.append(t, stop_time)
    return t


def _check_options(fmus, mode, step_size, start_time, stop_time, record_interval) -> int:
    """Validate the run options; returns the number of steps between records."""
    if mode not in EXCHANGE_MODES:
        raise SimulationError(f"unknown exchange mode '{mode}' (use {' or '.join(EXCHANGE_MODES)})")
    for label, v in (("step size", step_size), ("stop time", stop_time),
                     ("start time", start_time)):
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SimulationError(f"{label} must be a finite number, got {v!r}")
    if step_size <= 0:
        raise SimulationError(f"step size must be positive, got {step_size:g}")
    if stop_time <= start_time:
        raise SimulationError(f"stop time {stop_time:g} must be after start time {start_time:g}")
    record_every = 1
    if record_interval is not None:
        ratio = record_interval / step_size
        record_every = int(round(ratio))
        if record_every < 1 or abs(ratio - record_every) > 1e-6 * ratio:
            raise SimulationError(f"record interval {record_interval:g} must be a positive "
                                  f"multiple of the step size {step_size:g}")
    if not fmus:
        raise SimulationError("no FMUs given")
    for name in fmus:
        if not name or "." in name:
            raise SimulationError(f"instance name '{name}' must be non-empty without dots")
    return record_every


def _wire(comps, connections, signals, parameters, record, read_at_end):
    """Resolve every name: (sources: input -> output, feeds: input -> Signal, start values per
    instance, recorded variables, variables read at the end)."""
    def resolve(key: str, what: str) -> _Var:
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


def cosimulate(fmus: Mapping[str, str | Path], connections: Sequence[tuple[str, str]], *,
               stop_time: float, step_size: float, start_time: float = 0.0,
               signals: Mapping[str, Signal | str | float] | None = None,
               parameters: Mapping[str, float] | None = None,
               mode: str = "gauss-seidel", record_interval: float | None = None,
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

    Raises SimulationError for bad input, IncompleteSimulation (with `.partial`) when an FMU
    fails mid-run. Every instance is terminated and freed in any case.
    """
    wall0 = _time.perf_counter()
    record_every = _check_options(fmus, mode, step_size, start_time, stop_time, record_interval)
    comps = {name: inspect_fmu(path, name) for name, path in fmus.items()}
    sources, feeds, starts, rec_vars, end_vars = _wire(comps, connections, signals, parameters,
                                                       record, read_at_end)

    # outputs read every exchange: connection sources and recorded outputs, in vr order
    read_keys = set(sources.values()) | {v.key for v in rec_vars if v.causality == "output"}
    outputs = {n: [v.name for v in sorted(c.variables.values(), key=lambda v: v.vr)
                   if v.key in read_keys] for n, c in comps.items()}
    plan = exchange_plan(comps, sources, outputs, mode, fed=list(feeds))

    # slots in the shared value array: every read output, every driven input, recorded inputs
    slot: dict[str, int] = {}
    for op in plan:
        for name in op.names:
            slot.setdefault(f"{op.instance}.{name}", len(slot))
    for key in list(feeds) + [v.key for v in rec_vars]:
        slot.setdefault(key, len(slot))
    values = (ctypes.c_double * max(1, len(slot)))()

    grid = time_grid(float(start_time), float(stop_time), float(step_size))
    n_steps = len(grid) - 1
    times = grid[:-1].tolist()
    steps = np.diff(grid).tolist()
    record_steps = list(range(0, n_steps + 1, record_every))
    if record_steps[-1] != n_steps:
        record_steps.append(n_steps)
    rec = np.zeros((len(record_steps), len(slot) or 1))
    feed_samples = [(slot[k], s(grid).tolist()) for k, s in feeds.items()]
    if progress is None:
        progress = n_steps > 20000 and sys.stderr.isatty()

    unzip_root = tempfile.mkdtemp(prefix="lpvfmu_cosim_")
    where = [0, 0]   # (records written, step reached) when a step raises
    instances: dict[str, _Instance] = {}
    registry: dict[str, _Instance] = {}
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
                instances[name] = _Instance(comp, udir, registry)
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
                                      f"{_last_log(inst)}") from None

        stages, dosteps, term_flags = _bind_plan(plan, instances, comps, sources, slot, values)
        run = _compile_loop(stages, dosteps, term_flags, feed_samples, values=values,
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
    except _TerminateRequested as exc:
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
                 f"{_last_log(inst) if inst else ''}")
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


class _TerminateRequested(Exception):
    def __init__(self, who: str):
        super().__init__(who)
        self.who = who


def _last_log(inst: _Instance | None) -> str:
    if inst is None or not inst.log:
        return ""
    errors = [m for m in inst.log if not m.startswith(("[OK]", "[WARNING]"))]
    return f" (FMU log: {(errors or inst.log)[-1]})"


def _failing_instance(exc: BaseException, instances: Mapping[str, _Instance]) -> str | None:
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


def _bind_plan(plan, instances, comps, sources, slot, values):
    """Prebind the fmpy low-level calls of the plan to ctypes arrays (views of `values`)."""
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
        if isinstance(op, _Get):
            call, args = ((f.fmi2GetReal, (c, vrs, n, view)) if comp.fmi_major == 2 else
                          (f.fmi3GetFloat64, (c, vrs, n, view, n)))
            copies = ()
        else:
            call, args = ((f.fmi2SetReal, (c, vrs, n, view)) if comp.fmi_major == 2 else
                          (f.fmi3SetFloat64, (c, vrs, n, view, n)))
            copies = tuple((slot[k], slot[sources[k]]) for k in keys if k in sources)
        stages.append((copies, call, args))
    dosteps, flags = [], []
    for name, inst in instances.items():
        f = inst.fmu
        if comps[name].fmi_major == 2:
            dosteps.append((f.fmi2DoStep, f.component, (1,)))
        else:
            event, term, early, last = fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64()
            inst._step_out = (event, term, early, last)    # keep them alive
            dosteps.append((f.fmi3DoStep, f.component,
                            (fmi3Boolean(True), ctypes.byref(event), ctypes.byref(term),
                             ctypes.byref(early), ctypes.byref(last))))
            flags.append((term, name))
    return stages, dosteps, flags


def _compile_loop(stages, dosteps, term_flags, feed_samples, *, values, rec, record_steps,
                  times, steps, where):
    """The stepping loop as straight-line Python generated from the plan.

    Interpreting the plan every step (loops over stages, argument tuples, star-calls) costs about
    as much as the FMI calls themselves; the generated body makes exactly the calls a hand-written
    loop would, with every object bound to a local name. Only integer indices and generated local
    names enter the source: no user-controlled text. Returns
    run(k0, k1, n_rec, last) -> records written: steps k0..k1-1 (exchange, record, doStep),
    then with `last` the exchange at k1 without doStep; on an exception `where` holds
    (records written, step) and the exception propagates.
    """
    env = {"values": values, "record_steps": record_steps, "times": times, "steps": steps,
           "where": where, "memmove": ctypes.memmove, "rec_addr": rec.ctypes.data,
           "row_bytes": rec.shape[1] * 8, "val_addr": ctypes.addressof(values),
           "_TerminateRequested": _TerminateRequested}
    exchange = []
    for i, (slot_idx, samples) in enumerate(feed_samples):
        env[f"feed{i}"] = samples
        exchange.append(f"values[{int(slot_idx)}] = feed{i}[k]")
    for i, (copies, call, args) in enumerate(stages):
        for dst, src in copies:
            exchange.append(f"values[{int(dst)}] = values[{int(src)}]")
        env[f"call{i}"] = call
        names = []
        for j, arg in enumerate(args):
            env[f"a{i}_{j}"] = arg
            names.append(f"a{i}_{j}")
        exchange.append(f"call{i}({', '.join(names)})")
    stepping = ["t = times[k]", "h = steps[k]"]
    for i, (fn, comp, extra) in enumerate(dosteps):
        env[f"step{i}"], env[f"comp{i}"] = fn, comp
        names = []
        for j, arg in enumerate(extra):
            env[f"x{i}_{j}"] = arg
            names.append(f"x{i}_{j}")
        stepping.append(f"step{i}(comp{i}, t, h{''.join(', ' + n for n in names)})")
    for i, (flag, who) in enumerate(term_flags):
        env[f"flag{i}"], env[f"who{i}"] = flag, who
        stepping.append(f"if flag{i}.value: raise _TerminateRequested(who{i})")
    record = ["memmove(rec_addr + n_rec * row_bytes, val_addr, row_bytes)", "n_rec += 1"]

    def block(lines, indent):
        return "".join(" " * indent + line + "\n" for line in lines) or " " * indent + "pass\n"

    source = (
        f"def run(k0, k1, n_rec, last, {', '.join(f'{n}={n}' for n in env)}):\n"
        "    next_rec = record_steps[n_rec]\n"
        "    k = k0\n"
        "    try:\n"
        "        for k in range(k0, k1):\n"
        + block(exchange, 12)
        + "            if k == next_rec:\n"
        + block(record, 16)
        + "                next_rec = record_steps[n_rec]\n"
        + block(stepping, 12)
        + "        if last:\n"
        "            k = k1\n"
        + block(exchange + record, 12)
        + "    except BaseException:\n"
        "        where[0] = n_rec\n"
        "        where[1] = k\n"
        "        raise\n"
        "    return n_rec\n")
    namespace = dict(env)
    exec(compile(source, "<cosim step loop>", "exec"), namespace)   # noqa: S102 (see docstring)
    return namespace["run"]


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


# --------------------------------------------------------------------------------------------
# The closed loop of the project's plant and controller FMUs
# --------------------------------------------------------------------------------------------

def closed_loop_connections(plant_fmu: str | Path, controller_fmu: str | Path
                            ) -> tuple[list[tuple[str, str]], list[str], list[str]]:
    """Connections by matching names: plant outputs -> controller inputs of the same name,
    controller outputs -> plant inputs of the same name. Returns (connections, the controller's
    unconnected inputs (the references), the plant's unconnected inputs (disturbances))."""
    plant = inspect_fmu(plant_fmu, "plant")
    ctrl = inspect_fmu(controller_fmu, "controller")
    p_in = [v.name for v in plant.variables.values() if v.causality == "input"]
    p_out = {v.name for v in plant.variables.values() if v.causality == "output"}
    c_in = [v.name for v in ctrl.variables.values() if v.causality == "input"]
    c_out = {v.name for v in ctrl.variables.values() if v.causality == "output"}
    conns = [(f"plant.{n}", f"controller.{n}") for n in c_in if n in p_out]
    conns += [(f"controller.{n}", f"plant.{n}") for n in p_in if n in c_out]
    if not any(d.startswith("plant.") for _, d in conns) or \
            not any(d.startswith("controller.") for _, d in conns):
        raise SimulationError(
            f"'{plant.path}' (plant) and '{ctrl.path}' (controller) do not form a loop: "
            f"controller outputs {', '.join(sorted(c_out)) or '-'} must feed plant inputs "
            f"{', '.join(p_in) or '-'} and plant outputs {', '.join(sorted(p_out)) or '-'} "
            f"controller inputs {', '.join(c_in) or '-'} (matched by name)")
    refs = [n for n in c_in if n not in p_out]
    dists = [n for n in p_in if n not in c_out]
    return conns, refs, dists


def simulate_closed_loop(plant_fmu: str | Path, controller_fmu: str | Path, *,
                         reference: Signal | str | float, disturbance: Signal | str | float = 0.0,
                         stop_time: float, step_size: float, mode: str = "gauss-seidel",
                         record_interval: float | None = None, progress: bool | None = None,
                         parameters: Mapping[str, float] | None = None) -> CoSimResult:
    """The plant FMU and the controller FMU in closed loop (names matched, see
    `closed_loop_connections`); `reference` drives every unconnected controller input (r),
    `disturbance` every unconnected plant input (d_in)."""
    conns, refs, dists = closed_loop_connections(plant_fmu, controller_fmu)
    signals: dict[str, Signal] = {}
    ref_sig = parse_signal(reference, name="reference")
    dist_sig = parse_signal(disturbance, name="disturbance")
    signals.update({f"controller.{n}": ref_sig for n in refs})
    signals.update({f"plant.{n}": dist_sig for n in dists})
    return cosimulate({"plant": plant_fmu, "controller": controller_fmu}, conns,
                      stop_time=stop_time, step_size=step_size, signals=signals, mode=mode,
                      record_interval=record_interval, progress=progress,
                      parameters=parameters)
