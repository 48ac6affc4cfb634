"""A generated signal-source FMU: the reference r and the input disturbance d_in as outputs, their
parameters as FMI parameters, so an exported loop reproduces an experiment on its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import ExportError, LpvFmuError
from ..fmu.versions import DEFAULT_FMI_VERSION
from ..sim.closed_loop import closed_loop_connections
from ..sim.options import RunOptions
from ..sim.signals import TIME_TOL, Signal, parse_signal
from .loop import LoopFmus

#: parameter names per signal kind, suffixed to the output's name (e.g. r_before, r_after, r_time)
SIGNAL_PARAMETERS = {
    "constant": ("value",),
    "step": ("before", "after", "time"),
    "ramp": ("start_value", "end_value", "start_time", "end_time"),
    "sine": ("amplitude", "frequency", "offset"),
    "table": (),
}


_PARAMETER_UNITS = {"time": "s", "start_time": "s", "end_time": "s", "frequency": "Hz"}


@dataclass(frozen=True)
class SignalChannel:
    """One output of the signal source: `signal` (a cosim.Signal) under the name `name`."""

    name: str
    signal: Signal
    unit: str = ""
    description: str = ""

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(f"{self.name}_{p}" for p in SIGNAL_PARAMETERS[self.signal.kind])


#: start, stop and communication step of an exported loop's default experiment: the options of
#: a run, validated by the one rule of a run
Experiment = RunOptions


def signal_channels(loop: LoopFmus, reference: Signal | str | float,
                    disturbance: Signal | str | float = 0.0) -> tuple[SignalChannel, ...]:
    """The reference drives every controller input no plant output feeds (r), the disturbance
    every plant input no controller output feeds (d_in); names, units and descriptions from the
    FMUs."""
    try:
        _, refs, dists = closed_loop_connections(loop.plant, loop.controller)
        ref = parse_signal(reference, name="reference")
        dist = parse_signal(disturbance, name="disturbance")
    except LpvFmuError as exc:
        raise ExportError(str(exc)) from None
    ctrl_md = _model_variables(loop.controller)
    plant_md = _model_variables(loop.plant)
    channels = [SignalChannel(n, ref, ctrl_md[n].unit or "", f"reference for {n}: "
                              f"{ref.description or ref.kind}") for n in refs]
    channels += [SignalChannel(n, dist, plant_md[n].unit or "", f"input disturbance {n}: "
                               f"{dist.description or dist.kind}") for n in dists]
    return tuple(channels)


def _model_variables(fmu: Path) -> dict:
    import fmpy
    md = fmpy.read_model_description(str(fmu), validate=False)
    return {v.name: v for v in md.modelVariables}


def signal_source_context(channels: Sequence[SignalChannel]):
    """The signal core's template context (templates/cores/signal.c.j2) and its variable table:
    time, one output per channel, the channels' parameters (start = the signal's values);
    per channel its kind, the indices of its parameters and, for a table, the samples as C
    literals."""
    from ..fmu.codegen import VariableTable
    from ..fmu.text import c_double

    if not channels:
        raise ExportError("the signal source needs at least one output")
    names = [c.name for c in channels]
    if len(set(names)) != len(names):
        raise ExportError(f"signal source: duplicate output names {names}")
    table = VariableTable()
    outputs = {ch.name: table.add(ch.name, causality="output", variability="continuous",
                                  initial="calculated", unit=ch.unit,
                                  description=ch.description)
               for ch in channels}
    parameters, chans = [], []
    for ch in channels:
        idx = []
        for pname, suffix, value in zip(ch.parameter_names, SIGNAL_PARAMETERS[ch.signal.kind],
                                        ch.signal.params):
            if not math.isfinite(value):
                raise ExportError(f"signal {ch.name}: parameter {suffix} = {value!r} is not finite")
            var = table.add(pname, causality="parameter", variability="fixed", initial="exact",
                            start=float(value), unit=_PARAMETER_UNITS.get(suffix, ch.unit),
                            description=f"{ch.name}: {suffix.replace('_', ' ')}")
            idx.append(len(parameters))
            parameters.append(dict(name=var.name, c_name=var.c_name,
                                   start_literal=c_double(float(value))))
        chan = dict(name=ch.name, c_name=outputs[ch.name].c_name, kind=ch.signal.kind, p=idx,
                    source=(ch.signal.description or ch.signal.kind).replace("*/", "* /"))
        if ch.signal.kind == "table":
            if not (np.all(np.isfinite(ch.signal.times)) and np.all(np.isfinite(ch.signal.samples))):
                raise ExportError(f"signal {ch.name}: the table has non-finite samples")
            chan.update(n_samples=len(ch.signal.times),
                        times_literal="{ " + ", ".join(c_double(float(t)) for t in ch.signal.times) + " }",
                        values_literal="{ " + ", ".join(c_double(float(v)) for v in ch.signal.samples) + " }",
                        interpolation=ch.signal.interpolation)
        chans.append(chan)
    return dict(channels=chans, parameters=parameters, time_tol=c_double(TIME_TOL)), table


def signal_source_sources(channels: Sequence[SignalChannel], *, experiment: Experiment,
                          fmi_version: int = DEFAULT_FMI_VERSION, model_identifier: str = "signals"):
    """The rendered files of the signal-source FMU (codegen.FmuSources)."""
    from ..fmu import codegen
    from ..fmu.text import model_identifier as c_model_identifier

    context, table = signal_source_context(channels)
    ident = c_model_identifier(model_identifier)
    description = "signal source: " + "; ".join(
        f"{c.name} = {c.signal.description or c.signal.kind}" for c in channels)
    component = dict(
        context, title=f"{ident} (signal source)", model_identifier=ident,
        header_lines=codegen.header_lines(
            "Component: signal source (reference and disturbance of the exported loop)", None,
            [f"{c.name}: {c.signal.description or c.signal.kind}" for c in channels],
            module=__name__),
        description=description,
        experiment=dict(start=experiment.start_time, stop=experiment.stop_time,
                        step=experiment.step_size))
    return codegen.render_component("signal.c.j2", component, table, fmi_version)


def build_signal_source_fmu(out_path: str | Path, channels: Sequence[SignalChannel], *,
                            experiment: Experiment, fmi_version: int = DEFAULT_FMI_VERSION,
                            model_identifier: str = "signals") -> Path:
    """Generate, compile, validate and write the signal-source FMU (atomically, fmu.build_fmu)."""
    from ..fmu.build import build_fmu
    sources = signal_source_sources(channels, experiment=experiment, fmi_version=fmi_version,
                                    model_identifier=model_identifier)
    return build_fmu(sources, Path(out_path))
