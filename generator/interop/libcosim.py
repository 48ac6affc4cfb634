"""libcosim (Open Simulation Platform) as an independent co-simulation master, for checking our
FMUs and SSP archives in a tool this project did not write (used by the tests; see
docs/toolchains.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import ExportError
from ..sim.fmi import inspect_fmu
from ..sim.results import RecordedValues
from .ssp import read_ssp_default_experiment
from .wiring import Connection


@dataclass(frozen=True, eq=False)
class ImporterResult(RecordedValues):
    """Trajectories recorded by another importer: "instance.variable" -> array on `time`.

    libcosim records after every step, so time starts at t0 + h (values after the first step);
    `importer` names the tool."""

    importer: str
    time: np.ndarray
    values: Mapping[str, np.ndarray] = field(default_factory=dict)


def _to_ns(seconds: float, what: str) -> int:
    """libcosim counts time in integer nanoseconds."""
    ns = int(round(seconds * 1e9))
    if abs(ns * 1e-9 - seconds) > 1e-12 * max(1.0, abs(seconds)):
        raise ExportError(f"libcosim: {what} {seconds!r} s is not a whole number of nanoseconds")
    return ns


def _libcosim():
    try:
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise ExportError(f"libcosim is not installed (pip install libcosimpy): {exc}") from None
    log_output_level(CosimLogLevel.ERROR)
    return CosimExecution


def _libcosim_error(what: str) -> ExportError:
    from libcosimpy._internal import get_last_error_message
    return ExportError(f"libcosim: {what}: {get_last_error_message() or 'no message'}")


def _libcosim_record(execution, record: Sequence[str], n_steps: int):
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimObserver import CosimObserver

    # the unbuffered observer keeps only the last 10000 samples; keep every step
    observer = CosimObserver.create_time_series(buffer_size=n_steps + 1)
    execution.add_observer(observer)
    keys = []
    for key in record:
        inst, _, name = key.partition(".")
        index = execution.slave_index_from_instance_name(inst)
        if index is None:
            raise ExportError(f"libcosim: no instance '{inst}' to record '{key}'")
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        if name not in refs:
            raise ExportError(f"libcosim: instance '{inst}' has no variable '{name}'")
        if not observer.start_time_series(index, refs[name], CosimVariableType.REAL):
            raise _libcosim_error(f"cannot observe {key}")
        keys.append((key, index, refs[name]))
    return observer, keys


def _n_steps(start_ns: int, stop_ns: int, step_ns: int) -> int:
    if (stop_ns - start_ns) % step_ns:
        raise ExportError(f"libcosim: the run {(stop_ns - start_ns) * 1e-9:g} s is not a whole "
                          f"number of steps {step_ns * 1e-9:g} s")
    return (stop_ns - start_ns) // step_ns


def _libcosim_run(execution, observer, keys, start_ns: int, stop_ns: int, step_ns: int,
                  importer: str) -> ImporterResult:
    if not execution.simulate_until(stop_ns):
        raise _libcosim_error(f"the run stopped at t = {execution.status().current_time * 1e-9:g} s")
    n_steps = _n_steps(start_ns, stop_ns, step_ns)
    values, time = {}, None
    for key, index, ref in keys:
        t, _, v = observer.time_series_real_samples(index, ref, 1, n_steps)
        if len(v) != n_steps:
            raise ExportError(f"libcosim: {len(v)} samples of {key}, expected {n_steps}")
        values[key] = np.array(v, dtype=float)
        time = np.array(t, dtype=float) * 1e-9 if time is None else time
    return ImporterResult(importer, time if time is not None else np.zeros(0), values)


def simulate_libcosim(fmus: Mapping[str, str | Path], connections: Sequence[Connection], *,
                      stop_time: float, step_size: float, record: Sequence[str],
                      initial_values: Mapping[str, float] | None = None) -> ImporterResult:
    """Run FMI 2 FMUs with libcosim's fixed-step master (start time 0).

    libcosim initializes with iterated exchanges (inputs consistent with outputs at t0), then
    every step: doStep on every FMU, read the outputs, transfer them to the inputs (Jacobi: an
    output with direct feedthrough reflects the inputs of the previous step). `record`:
    "instance.variable" (Real); `initial_values`: "instance.variable" -> value before
    initialization."""
    CosimExecution = _libcosim()
    from libcosimpy.CosimSlave import CosimLocalSlave

    for inst, path in fmus.items():
        major = inspect_fmu(path, inst).fmi_major
        if major != 2:
            raise ExportError(f"libcosim imports FMI 2.0 only; {Path(path).name} ({inst}) is "
                              f"FMI {major}.0")
    step_ns, stop_ns = _to_ns(step_size, "step size"), _to_ns(stop_time, "stop time")
    execution = CosimExecution.from_step_size(step_ns)
    index, refs = {}, {}
    for inst, path in fmus.items():
        index[inst] = execution.add_local_slave(CosimLocalSlave(str(Path(path).resolve()), inst))
        if index[inst] < 0:
            raise _libcosim_error(f"cannot load {path}")
        refs[inst] = {v.name.decode(): v.reference for v in execution.slave_variables(index[inst])}

    def ref(inst: str, name: str) -> int:
        if name not in refs.get(inst, {}):
            raise ExportError(f"libcosim: instance '{inst}' has no variable '{name}'")
        return refs[inst][name]

    for c in connections:
        ok = execution.connect_real_variables(index[c.start_element],
                                              ref(c.start_element, c.start_connector),
                                              index[c.end_element],
                                              ref(c.end_element, c.end_connector))
        if ok != 0:                      # libcosimc: 0 success, -1 failure
            raise _libcosim_error(f"cannot connect {c.start_element}.{c.start_connector} -> "
                                  f"{c.end_element}.{c.end_connector}")
    for key, value in (initial_values or {}).items():
        inst, _, name = key.partition(".")
        if not execution.real_initial_value(index[inst], ref(inst, name), float(value)):
            raise _libcosim_error(f"cannot set the initial value of {key}")
    observer, keys = _libcosim_record(execution, record, _n_steps(0, stop_ns, step_ns))
    return _libcosim_run(execution, observer, keys, 0, stop_ns, step_ns, "libcosim")


def simulate_libcosim_ssp(ssp_path: str | Path, *, record: Sequence[str],
                          stop_time: float | None = None,
                          step_size: float | None = None) -> ImporterResult:
    """Run an .ssp with libcosim (its SSP loader); stop time and step default to the SSD's
    DefaultExperiment (stopTime, osp:FixedStepAlgorithm baseStepSize)."""
    CosimExecution = _libcosim()
    ssp_path = Path(ssp_path)
    experiment = read_ssp_default_experiment(ssp_path)
    stop_time = experiment.stop_time if stop_time is None else stop_time
    step_size = experiment.step_size if step_size is None else step_size
    step_ns = _to_ns(step_size, "step size")
    try:
        execution = CosimExecution.from_ssp_file(str(ssp_path.resolve()), step_ns)
    except AssertionError:
        raise _libcosim_error(f"cannot load {ssp_path}") from None
    start_ns, stop_ns = _to_ns(experiment.start_time, "start time"), _to_ns(stop_time, "stop time")
    observer, keys = _libcosim_record(execution, record, _n_steps(start_ns, stop_ns, step_ns))
    return _libcosim_run(execution, observer, keys, start_ns, stop_ns, step_ns, "libcosim (SSP)")
