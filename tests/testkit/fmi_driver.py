"""Drive one FMU instance through fmpy's low-level API, the same calls for FMI 2 and FMI 3
(shared by the FMU behaviour, garbage and model-exchange tests)."""

from __future__ import annotations

import ctypes

import fmpy
import numpy as np
from fmpy import read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import FMU3Slave

_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


class Driver:
    """One FMU instance through fmpy's low-level API, the same calls for FMI 2 and FMI 3.
    Log messages are collected in `messages` as (status, category, text)."""

    def __init__(self, path, name="instance"):
        self.md = read_model_description(str(path))
        self.version = 2 if self.md.fmiVersion == "2.0" else 3
        self.unzipdir = fmpy.extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages = []
        kw = dict(unzipDirectory=self.unzipdir, modelIdentifier=self.md.coSimulation.modelIdentifier,
                  instanceName=name)
        if self.version == 2:
            self.fmu = FMU2Slave(guid=self.md.guid, **kw)
            self._logger = fmi2CallbackLoggerTYPE(self._log2)
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = self._logger
            self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(lambda n, s: _libc.calloc(n, s))
            self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(lambda p: _libc.free(p))
            self.fmu.instantiate(callbacks=self._callbacks)
        else:
            self.fmu = FMU3Slave(guid=self.md.guid, **kw)
            self.fmu.instantiate(logMessage=self._log3)

    def _log2(self, env, instance, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))

    def _log3(self, env, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))

    def initialize(self, start_time=0.0, **start):
        if self.version == 2:
            self.fmu.setupExperiment(startTime=start_time)
            self.set(**start)
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
        else:
            self.set(**start)
            self.fmu.enterInitializationMode(startTime=start_time)
            self.fmu.exitInitializationMode()
        return self

    def set(self, **values):
        if values:
            vrs, vals = [self.vr[k] for k in values], [float(v) for v in values.values()]
            (self.fmu.setReal if self.version == 2 else self.fmu.setFloat64)(vrs, vals)

    def get(self, *names):
        vrs = [self.vr[n] for n in names]
        return (self.fmu.getReal if self.version == 2 else self.fmu.getFloat64)(vrs)

    def get_int(self, name):
        return (self.fmu.getInteger if self.version == 2 else self.fmu.getInt32)([self.vr[name]])[0]

    def step(self, t, h):
        self.fmu.doStep(t, h)

    def get_state(self):
        return self.fmu.getFMUstate() if self.version == 2 else self.fmu.getFMUState()

    def set_state(self, s):
        (self.fmu.setFMUstate if self.version == 2 else self.fmu.setFMUState)(s)

    def free_state(self, s):
        (self.fmu.freeFMUstate if self.version == 2 else self.fmu.freeFMUState)(s)

    def serialize(self, s):
        return (self.fmu.serializeFMUstate if self.version == 2 else self.fmu.serializeFMUState)(s)

    def deserialize(self, data):
        return (self.fmu.deSerializeFMUstate if self.version == 2 else self.fmu.deserializeFMUState)(data)

    def errors(self):
        return [m for m in self.messages if m[1] == "logStatusError"]

    def close(self):
        try:
            self.fmu.freeInstance()
        finally:
            import shutil
            shutil.rmtree(self.unzipdir, ignore_errors=True)


def step_signal(times, values, names):
    """Piecewise-constant signals switching at `times` (fmpy input format)."""
    t = np.repeat(times, 2)[1:]
    sig = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in names])
    sig["time"] = t
    for n, v in zip(names, values):
        sig[n] = np.repeat(v, 2)[:-1]
    return sig
