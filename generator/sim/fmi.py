"""The fmpy binding: what an FMU declares (`inspect_fmu`) and one running instance of it.
"""

from __future__ import annotations

import ctypes
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from ..errors import SimulationError

_MAX_LOG_MESSAGES = 200


@dataclass(frozen=True, eq=False)
class FmuVariableInfo:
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
class FmuInfo:
    name: str
    path: Path
    model_description: object
    fmi_major: int
    variables: Mapping[str, FmuVariableInfo]

    @property
    def fmi_version(self) -> str:
        return self.model_description.fmiVersion

    def var(self, name: str, what: str) -> FmuVariableInfo:
        v = self.variables.get(name)
        if v is None:
            outs = [n for n, x in self.variables.items() if x.causality == "output"]
            ins = [n for n, x in self.variables.items() if x.causality == "input"]
            raise SimulationError(f"{what}: '{self.name}' ({self.path.name}) has no variable "
                                  f"'{name}' (inputs: {', '.join(ins) or '-'}; outputs: "
                                  f"{', '.join(outs) or '-'})")
        return v


def inspect_fmu(path: str | Path, instance: str = "fmu") -> FmuInfo:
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
        variables[v.name] = FmuVariableInfo(instance, v.name, v.valueReference, v.causality, v.type, d)
    return FmuInfo(instance, path, md, major, variables)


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


# fmpy's FMI 2 logger proxy keeps ONE process-global pointer to the Python logger. A per-run
# closure registered there dangles once the run is over, and the next FMU that logs through
# fmpy's default callbacks jumps into freed memory. So there is one persistent logger for the
# process; it routes messages by instance name to the running instances and otherwise prints
# them the way fmpy's default logger does.
_FMI2 = {}


_FMI2_ROUTES: dict[str, "FmuInstance"] = {}


def _fmi2_callbacks():
    from fmpy import calloc, free
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
        printLogMessage,
    )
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


class FmuInstance:
    """One instantiated FMU with its fmpy object, callbacks kept alive and its log."""

    def __init__(self, comp: FmuInfo, unzip_dir: str):
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        self.comp = comp
        self.name = comp.name
        self.log: list[str] = []
        self.initialized = False
        self.failed = False           # an FMI call returned an error: free without terminate
        # fmpy's FMI 2 logger proxy is process-global (the last registered logger receives
        # every message), so messages are routed by instance name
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
            def log_message(env, status, category, message):  # noqa: ARG001 (FMI 3 callback)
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

    def read_scalar(self, var: FmuVariableInfo) -> float:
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
