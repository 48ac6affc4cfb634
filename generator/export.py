"""Tool-chain export: the closed loop for importers this project did not write.

* a generated **signal-source FMU** (`build_signal_source_fmu`): the reference r (a step by
  default) and the input disturbance d_in (constant or from a CSV file) as outputs, their
  parameters as FMI parameters, so an exported loop reproduces the paper's experiment on its own;
* **SSP** (`write_ssp`): SystemStructure.ssd with the three FMUs, the connections, every
  parameter value and the default experiment (with libcosim's fixed-step annotation), FMI 2 only
  because both consumers here (fmpy.ssp, libcosim) are;
* **one FMU of the closed loop** (`build_container_fmu`) with fmpy's container FMU facility,
  its connections ordered so that the container's exchange is Gauss-Seidel (plant y(t_k) ->
  controller -> u(t_k) -> plant), like our master's default mode;
* **controller data for MATLAB** (`export_mat`, format in generator/matexport.py);
* **libcosim** as an independent master (`simulate_libcosim`, `simulate_libcosim_ssp`), used by
  the tests and documented in docs/toolchains.md.

`export_command(args)` is the `lpvfmu export` sub-command. Every output is written to a
temporary file in the target folder and moved into place (os.replace) only when complete.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import uuid
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

from . import __version__
from .atomic import atomic_output
from .cosim import (RecordedValues, Signal, closed_loop_connections, inspect_fmu,
                    parse_signal)
from .errors import LpvFmuError

EXPORT_KINDS = ("ssp", "container", "mat")
#: the paper's experiment: reference step 0 -> 0.3 at t = 5 s, 20 s horizon, h = 1 ms
DEFAULT_REFERENCE = "step:0:0.3:5"
DEFAULT_STOP_TIME = 20.0
DEFAULT_STEP_SIZE = 1e-3

SIGNALS_INSTANCE = "signals"
PLANT_INSTANCE = "plant"
CONTROLLER_INSTANCE = "controller"


class ExportError(LpvFmuError):
    """An export that cannot be made from the given FMUs or into the given target."""


# --------------------------------------------------------------------------------------------
# The generated FMUs of one loop
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LoopFmus:
    """`<model>_plant.fmu`, `<model>_<design>_controller.fmu` and the controller's JSON."""

    model: str
    design: str
    plant: Path
    controller: Path
    controller_json: Path
    plant_fmi: int
    controller_fmi: int

    @property
    def fmi_versions(self) -> tuple[int, int]:
        return self.plant_fmi, self.controller_fmi


def find_loop_fmus(folder: str | Path, model: str = "duffing", design: str = "li2") -> LoopFmus:
    """Locate and check the generated FMUs of `model` / `design` in `folder`."""
    folder = Path(folder)
    if design not in ("l2", "li2"):
        raise ExportError(f"unknown design '{design}' (use l2 or li2)")
    if not folder.is_dir():
        raise ExportError(f"{folder}: no such folder; generate the FMUs first "
                          f"(lpvfmu generate --out {folder})")
    plant = folder / f"{model}_plant.fmu"
    controller = folder / f"{model}_{design}_controller.fmu"
    for path in (plant, controller):
        if not path.is_file():
            raise ExportError(f"{path}: not found; generate the FMUs first "
                              f"(lpvfmu generate --design {design} --out {folder})")
    versions = []
    for path, instance in ((plant, PLANT_INSTANCE), (controller, CONTROLLER_INSTANCE)):
        try:
            versions.append(inspect_fmu(path, instance).fmi_major)
        except LpvFmuError as exc:
            raise ExportError(str(exc)) from None
    return LoopFmus(model, design, plant, controller,
                    folder / f"{model}_{design}_controller.json", versions[0], versions[1])


# --------------------------------------------------------------------------------------------
# Signal source FMU
# --------------------------------------------------------------------------------------------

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


@dataclass(frozen=True)
class Experiment:
    """Start, stop and communication step of an exported loop's default experiment."""

    start_time: float = 0.0
    stop_time: float = DEFAULT_STOP_TIME
    step_size: float = DEFAULT_STEP_SIZE

    def __post_init__(self):
        for label, v in (("start time", self.start_time), ("stop time", self.stop_time),
                         ("step size", self.step_size)):
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ExportError(f"{label} must be a finite number, got {v!r}")
        if self.step_size <= 0:
            raise ExportError(f"step size must be positive, got {self.step_size:g}")
        if self.stop_time <= self.start_time:
            raise ExportError(f"stop time {self.stop_time:g} must be after the start time "
                              f"{self.start_time:g}")


def signal_channels(loop: LoopFmus, reference: Signal | str | float = DEFAULT_REFERENCE,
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
    """The signal core's template context (templates/signal_core.c.j2) and its variable table:
    time, one output per channel, the channels' parameters (start = the signal's values);
    per channel its kind, the indices of its parameters and, for a table, the samples as C
    literals."""
    from .codegen import VariableTable, c_double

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
    return dict(channels=chans, parameters=parameters), table


def signal_source_sources(channels: Sequence[SignalChannel], *, experiment: Experiment,
                          fmi_version: int = 2, model_identifier: str = "signals"):
    """The rendered files of the signal-source FMU (codegen.FmuSources)."""
    from . import codegen

    context, table = signal_source_context(channels)
    ident = codegen.model_identifier(model_identifier)
    description = "signal source: " + "; ".join(
        f"{c.name} = {c.signal.description or c.signal.kind}" for c in channels)
    component = dict(
        context, title=f"{ident} (signal source)", model_identifier=ident,
        header_lines=codegen._header_lines(
            "Component: signal source (reference and disturbance of the exported loop)", None,
            [f"{c.name}: {c.signal.description or c.signal.kind}" for c in channels]),
        description=description,
        experiment=dict(start=experiment.start_time, stop=experiment.stop_time,
                        step=experiment.step_size))
    return codegen.render_component("signal_core.c.j2", component, table, fmi_version)


def build_signal_source_fmu(out_path: str | Path, channels: Sequence[SignalChannel], *,
                            experiment: Experiment = Experiment(), fmi_version: int = 2,
                            model_identifier: str = "signals") -> Path:
    """Generate, compile, validate and write the signal-source FMU (atomically, fmu.build_fmu)."""
    from .fmu import build_fmu
    sources = signal_source_sources(channels, experiment=experiment, fmi_version=fmi_version,
                                    model_identifier=model_identifier)
    return build_fmu(sources, Path(out_path))


# --------------------------------------------------------------------------------------------
# Connections of the exported loop
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Connection:
    start_element: str
    start_connector: str
    end_element: str
    end_connector: str


def loop_connections(loop: LoopFmus, channels: Sequence[SignalChannel]) -> tuple[Connection, ...]:
    """signals -> (controller r, plant d_in), plant -> controller, controller -> plant.

    This order is the Gauss-Seidel order of the closed loop (the plant's outputs have no direct
    feedthrough, checked): an importer that transfers connections one by one in this order (the
    container FMU) computes u(t_k) from y(t_k) and r(t_k), like our master's default mode."""
    try:
        conns, refs, dists = closed_loop_connections(loop.plant, loop.controller)
    except LpvFmuError as exc:
        raise ExportError(str(exc)) from None
    plant = inspect_fmu(loop.plant, PLANT_INSTANCE)
    for src, _ in conns:
        inst, name = src.split(".", 1)
        if inst == PLANT_INSTANCE and plant.variables[name].depends_on:
            raise ExportError(f"{loop.plant}: output '{name}' depends directly on the inputs "
                              f"{', '.join(plant.variables[name].depends_on)}; the exported loop "
                              f"needs a plant without direct feedthrough")
    names = {c.name for c in channels}
    out = [Connection(SIGNALS_INSTANCE, n, CONTROLLER_INSTANCE, n) for n in refs if n in names]
    out += [Connection(SIGNALS_INSTANCE, n, PLANT_INSTANCE, n) for n in dists if n in names]
    for inst_first in (PLANT_INSTANCE, CONTROLLER_INSTANCE):
        for src, dst in conns:
            (si, sn), (di, dn) = src.split(".", 1), dst.split(".", 1)
            if si == inst_first:
                out.append(Connection(si, sn, di, dn))
    return tuple(out)


# --------------------------------------------------------------------------------------------
# Atomic output
# --------------------------------------------------------------------------------------------

def check_target(path: str | Path) -> Path:
    """Fail early (before any build) on a target that cannot be written."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ExportError(f"{path}: the target folder '{folder}' does not exist")
    if path.is_dir():
        raise ExportError(f"{path}: is a folder, expected a file name")
    try:        # a real write test: permission bits do not bind root, read-only mounts do
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise ExportError(f"{path}: cannot write into '{folder}' ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)
    return path


@contextmanager
def _atomic_target(path: Path):
    """Yield a temporary path in the target's folder; move it to `path` only on success."""
    path = check_target(path)
    try:
        with atomic_output(path) as tmp:
            yield tmp
    except OSError as exc:
        raise ExportError(f"{path}: cannot write ({exc.strerror})") from None


def _zip_folder(folder: Path, archive: Path) -> None:
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as z:
        for root, _, files in os.walk(folder):
            for f in sorted(files):
                p = Path(root) / f
                z.write(p, p.relative_to(folder).as_posix())


# --------------------------------------------------------------------------------------------
# SSP
# --------------------------------------------------------------------------------------------

_SSD_NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
           'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
           'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
           'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"')


def _ssc_type(fmi_type: str) -> str:
    return {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer",
            "Boolean": "Boolean", "String": "String"}.get(fmi_type, "Real")


def _literal(value: float) -> str:
    return repr(float(value))


def _component_xml(name: str, source: str, fmu: Path, connectors_of: set[str]) -> str:
    """One ssd:Component: a connector for every input and output, a parameter binding with the
    start value of every parameter."""
    import fmpy
    md = fmpy.read_model_description(str(fmu), validate=False)
    lines = [f'      <ssd:Component name={quoteattr(name)} '
             f'type="application/x-fmu-sharedlibrary" source={quoteattr(source)}>',
             '        <ssd:Connectors>']
    for v in md.modelVariables:
        if v.causality in ("input", "output") and (v.type in ("Real", "Float64")
                                                    or v.name in connectors_of):
            kind = v.causality
            lines.append(f'          <ssd:Connector name={quoteattr(v.name)} kind="{kind}">'
                         f'<ssc:{_ssc_type(v.type)}/></ssd:Connector>')
    lines.append('        </ssd:Connectors>')
    params = [v for v in md.modelVariables
              if v.causality == "parameter" and v.type in ("Real", "Float64")
              and v.start is not None]
    if params:
        lines += ['        <ssd:ParameterBindings>',
                  '          <ssd:ParameterBinding>',
                  '            <ssd:ParameterValues>',
                  f'              <ssv:ParameterSet version="1.0" name={quoteattr(name)}>',
                  '                <ssv:Parameters>']
        for v in params:
            lines.append(f'                  <ssv:Parameter name={quoteattr(v.name)}>'
                         f'<ssv:Real value="{_literal(float(v.start))}"/></ssv:Parameter>')
        lines += ['                </ssv:Parameters>', '              </ssv:ParameterSet>',
                  '            </ssd:ParameterValues>', '          </ssd:ParameterBinding>',
                  '        </ssd:ParameterBindings>']
    lines.append('      </ssd:Component>')
    return "\n".join(lines)


def system_structure_xml(name: str, components: Mapping[str, tuple[str, Path]],
                         connections: Sequence[Connection], experiment: Experiment) -> str:
    """SystemStructure.ssd (SSP 1.0); components: instance -> (source in the .ssp, FMU)."""
    connected = {c.start_connector for c in connections} | {c.end_connector for c in connections}
    parts = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<!-- closed loop exported by lpvfmu {__version__} -->',
             f'<ssd:SystemStructureDescription {_SSD_NS} version="1.0" name={quoteattr(name)} '
             f'generationTool="lpvfmu {__version__}">',
             f'  <ssd:System name={quoteattr(name)} description="signal source, plant and '
             f'controller in closed loop">',
             '    <ssd:Elements>']
    parts += [_component_xml(inst, src, fmu, connected) for inst, (src, fmu) in components.items()]
    parts += ['    </ssd:Elements>', '    <ssd:Connections>']
    parts += [f'      <ssd:Connection startElement={quoteattr(c.start_element)} '
              f'startConnector={quoteattr(c.start_connector)} '
              f'endElement={quoteattr(c.end_element)} endConnector={quoteattr(c.end_connector)}/>'
              for c in connections]
    parts += ['    </ssd:Connections>', '  </ssd:System>',
              f'  <ssd:DefaultExperiment startTime="{_literal(experiment.start_time)}" '
              f'stopTime="{_literal(experiment.stop_time)}">',
              '    <ssd:Annotations>',
              '      <ssc:Annotation type="com.opensimulationplatform">',
              f'        <osp:Algorithm><osp:FixedStepAlgorithm '
              f'baseStepSize="{_literal(experiment.step_size)}"/></osp:Algorithm>',
              '      </ssc:Annotation>',
              '    </ssd:Annotations>',
              '  </ssd:DefaultExperiment>',
              '</ssd:SystemStructureDescription>', '']
    return "\n".join(parts)


def _require_fmi2(loop: LoopFmus, what: str) -> None:
    bad = [f"{p.name} is FMI {v}.0" for p, v in ((loop.plant, loop.plant_fmi),
                                                 (loop.controller, loop.controller_fmi)) if v != 2]
    if bad:
        raise ExportError(f"{what} needs FMI 2.0 FMUs (fmpy's SSP runner and libcosim import FMI "
                          f"2.0 only): {'; '.join(bad)}; generate them with --fmi 2")


def write_ssp(out_path: str | Path, loop: LoopFmus, *,
              reference: Signal | str | float = DEFAULT_REFERENCE,
              disturbance: Signal | str | float = 0.0,
              experiment: Experiment = Experiment()) -> Path:
    """The closed loop as an SSP archive: SystemStructure.ssd and resources/ with the signal
    source (generated here, its start values = this experiment), the plant and the controller."""
    out_path = check_target(out_path)
    _require_fmi2(loop, "the SSP export")
    channels = signal_channels(loop, reference, disturbance)
    connections = loop_connections(loop, channels)
    with tempfile.TemporaryDirectory(prefix="lpvfmu_ssp_") as tmp:
        root = Path(tmp) / "ssp"
        (root / "resources").mkdir(parents=True)
        signals = root / "resources" / f"{loop.model}_signals.fmu"
        build_signal_source_fmu(signals, channels, experiment=experiment, fmi_version=2,
                                model_identifier=f"{loop.model}_signals")
        shutil.copyfile(loop.plant, root / "resources" / loop.plant.name)
        shutil.copyfile(loop.controller, root / "resources" / loop.controller.name)
        components = {
            SIGNALS_INSTANCE: (f"resources/{signals.name}", signals),
            PLANT_INSTANCE: (f"resources/{loop.plant.name}", loop.plant),
            CONTROLLER_INSTANCE: (f"resources/{loop.controller.name}", loop.controller),
        }
        ssd = system_structure_xml(f"{loop.model}_{loop.design}_loop", components, connections,
                                   experiment)
        (root / "SystemStructure.ssd").write_text(ssd, encoding="utf-8")
        with _atomic_target(out_path) as tmp_archive:
            _zip_folder(root, tmp_archive)
            _validate_ssp(tmp_archive)
    return out_path


def _validate_ssp(path: Path) -> None:
    """SystemStructure.ssd against the SSP 1.0 XSD shipped with fmpy (fmpy's SSP reader)."""
    from fmpy.ssp.ssd import read_ssd
    try:
        read_ssd(str(path), validate=True)
    except Exception as exc:  # fmpy raises plain Exceptions with the schema's messages
        raise ExportError(f"generated SystemStructure.ssd does not validate: {exc}") from None


# --------------------------------------------------------------------------------------------
# Container FMU (fmpy.container_fmu)
# --------------------------------------------------------------------------------------------

def build_container_fmu(out_path: str | Path, loop: LoopFmus, *,
                        reference: Signal | str | float = DEFAULT_REFERENCE,
                        disturbance: Signal | str | float = 0.0,
                        experiment: Experiment = Experiment(),
                        fmi_version: int | None = None) -> Path:
    """One FMU holding signal source, plant and controller (fmpy's container FMU).

    The container steps its components with the fixed step `experiment.step_size`, transferring
    the connections after every step in the order of `loop_connections` (Gauss-Seidel). Its
    default experiment is `experiment`; any communication step that is a multiple of the fixed
    step works (fmpy simulate doubles the step until at most 1000 steps, the container still
    exchanges every fixed step). The outputs are every output of the components (names prefixed
    'instance.' only where two components use the same name); the parameters are every
    parameter with its start value. FMI version: `fmi_version`, else 3 if a component is FMI 3,
    else 2 (the container mixes FMI 2 and 3 components)."""
    import attrs
    import fmpy
    from fmpy.container_fmu.cli import create_container_fmu
    from fmpy.container_fmu.config import Component, Configuration
    from fmpy.container_fmu.config import Connection as ContainerConnection
    from fmpy.model_description import (CoSimulation, DefaultExperiment, ModelDescription,
                                        ModelVariable, Unit, Unknown)

    out_path = check_target(out_path)
    if fmi_version is None:
        fmi_version = 3 if 3 in loop.fmi_versions else 2
    if fmi_version not in (2, 3):
        raise ExportError(f"container FMU: FMI version must be 2 or 3, got {fmi_version}")
    channels = signal_channels(loop, reference, disturbance)
    connections = loop_connections(loop, channels)
    with tempfile.TemporaryDirectory(prefix="lpvfmu_container_") as tmp:
        tmp = Path(tmp)
        signals = tmp / f"{loop.model}_signals.fmu"
        build_signal_source_fmu(signals, channels, experiment=experiment,
                                fmi_version=fmi_version, model_identifier=f"{loop.model}_signals")
        files = {SIGNALS_INSTANCE: signals, PLANT_INSTANCE: loop.plant,
                 CONTROLLER_INSTANCE: loop.controller}
        comps, mds = {}, {}
        for inst, path in files.items():
            mds[inst] = fmpy.read_model_description(str(path), validate=False)
            comps[inst] = Component(name=inst, filename=Path(path), modelDescription=mds[inst])
        variables = {inst: {v.name: v for v in md.modelVariables} for inst, md in mds.items()}

        exposed = [(inst, v) for inst, md in mds.items() for v in md.modelVariables
                   if v.causality == "output"]
        exposed += [(inst, v) for inst, md in mds.items() for v in md.modelVariables
                    if v.causality == "parameter" and v.start is not None]
        counts: dict[str, int] = {}
        for _, v in exposed:
            counts[v.name] = counts.get(v.name, 0) + 1
        real = "Real" if fmi_version == 2 else "Float64"
        integer = "Integer" if fmi_version == 2 else "Int32"
        time_var = ModelVariable(name="time", type=real, causality="independent",
                                 variability="continuous", description="time")
        model_variables, mappings, outputs = [time_var], {}, []
        for inst, v in exposed:
            if v.type not in ("Real", "Float64", "Integer", "Int32"):
                continue
            name = v.name if counts[v.name] == 1 else f"{inst}.{v.name}"
            is_real = v.type in ("Real", "Float64")
            cv = ModelVariable(name=name, type=real if is_real else integer,
                               causality=v.causality,
                               variability=v.variability if v.causality == "parameter" else
                               ("continuous" if is_real else "discrete"),
                               description=f"{inst}: {v.description or v.name}")
            cv.unit = v.unit if is_real else None
            if v.causality == "parameter":
                cv.initial = "exact"
                cv.start = str(v.start)
            else:
                cv.initial = "calculated"
            model_variables.append(cv)
            mappings[cv] = [(comps[inst], v)]
            if v.causality == "output":
                outputs.append(cv)
        signals_text = "; ".join(f"{c.name} = {c.signal.description}" for c in channels)
        # the same components and experiment give the same token
        token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "lpvfmu-container:" + "|".join(
            [md_.instantiationToken or "" for md_ in mds.values()]
            + [signals_text, repr(experiment), str(fmi_version)]))) + "}"
        md = ModelDescription(
            fmiVersion=f"{fmi_version}.0", modelName=f"{loop.model}_{loop.design}_loop",
            instantiationToken=token,
            description=(f"closed loop of {loop.plant.name} and {loop.controller.name} with a "
                         f"signal source ({signals_text}); Gauss-Seidel exchange every "
                         f"{experiment.step_size:g} s"),
            generationTool=f"lpvfmu {__version__} (fmpy container FMU)",
            defaultExperiment=DefaultExperiment(startTime=_literal(experiment.start_time),
                                                stopTime=_literal(experiment.stop_time),
                                                stepSize=_literal(experiment.step_size)),
            coSimulation=CoSimulation(modelIdentifier="container_fmu",
                                      fixedInternalStepSize=experiment.step_size),
            modelVariables=model_variables)
        md.unitDefinitions = [Unit(name=u) for u in
                              sorted({v.unit for v in model_variables if v.unit})]
        md.outputs = [Unknown(variable=v, dependencies=[]) for v in outputs]
        md.initialUnknowns = [Unknown(variable=v, dependencies=[]) for v in outputs]
        def typed(v):
            # fmpy writes a connection's type as the FMI 2 name ('Real'), which the container
            # binary does not know: hand it the FMI 3 name
            return attrs.evolve(v, type={"Real": "Float64", "Integer": "Int32"}.get(v.type, v.type))

        container_connections = [
            ContainerConnection(comps[c.start_element],
                                [typed(variables[c.start_element][c.start_connector])],
                                comps[c.end_element],
                                [typed(variables[c.end_element][c.end_connector])])
            for c in connections]
        config = Configuration(parallelDoStep=False, modelDescription=md,
                               components=list(comps.values()),
                               connections=container_connections, variableMappings=mappings)
        unzip = tmp / "container"
        unzip.mkdir()
        built = tmp / "container.fmu"
        create_container_fmu(config, unzip, built)
        problems = fmpy.validation.validate_fmu(str(built))
        if problems:
            raise ExportError(f"the container FMU does not validate: {'; '.join(problems)}")
        with _atomic_target(out_path) as tmp_fmu:
            shutil.copyfile(built, tmp_fmu)
    return out_path


# --------------------------------------------------------------------------------------------
# libcosim (the Open Simulation Platform's master) as an independent importer
# --------------------------------------------------------------------------------------------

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


def read_ssp_default_experiment(ssp_path: str | Path) -> Experiment:
    """startTime, stopTime and the OSP baseStepSize of an .ssp's SystemStructure.ssd."""
    import xml.etree.ElementTree as ET
    ssp_path = Path(ssp_path)
    try:
        with zipfile.ZipFile(ssp_path) as z:
            root = ET.fromstring(z.read("SystemStructure.ssd"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as exc:
        raise ExportError(f"{ssp_path}: not an SSP archive with SystemStructure.ssd ({exc})") \
            from None
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
    de = root.find("ssd:DefaultExperiment", ns)
    step = root.find(".//osp:FixedStepAlgorithm", ns)
    kwargs = {}
    if de is not None and de.get("startTime") is not None:
        kwargs["start_time"] = float(de.get("startTime"))
    if de is not None and de.get("stopTime") is not None:
        kwargs["stop_time"] = float(de.get("stopTime"))
    if step is not None:
        kwargs["step_size"] = float(step.get("baseStepSize"))
    return Experiment(**kwargs)


# --------------------------------------------------------------------------------------------
# Controller data for MATLAB
# --------------------------------------------------------------------------------------------

def export_mat(out_path: str | Path, loop: LoopFmus) -> Path:
    """The controller's .mat file (generator/matexport.py), built from the controller JSON
    beside the controller FMU (the decision data there are exact; see controller_json)."""
    from .controller_json import load_controller_json
    from .matexport import write_controller_mat
    check_target(out_path)
    if not loop.controller_json.is_file():
        raise ExportError(f"{loop.controller_json}: not found; the .mat export reads the "
                          f"controller JSON written by 'lpvfmu generate'")
    incremental, realized = load_controller_json(loop.controller_json)
    return write_controller_mat(out_path, incremental, model=loop.model, realized=realized)


# --------------------------------------------------------------------------------------------
# lpvfmu export
# --------------------------------------------------------------------------------------------

def default_target(kind: str, model: str, design: str) -> Path:
    suffix = {"ssp": "_loop.ssp", "container": "_loop.fmu", "mat": "_controller.mat"}[kind]
    return Path(f"{model}_{design}{suffix}")


def export_command(args) -> int:
    """`lpvfmu export KIND`. args: kind (ssp|container|mat), fmus (folder, default fmus/),
    design (l2|li2), model (default duffing), disturbance (N or a signal description, default 0),
    out (target file; default <model>_<design>_loop.ssp / _loop.fmu / _controller.mat in the
    current folder), stop_time, step_size; optional: reference (signal description, default
    step:0:0.3:5), fmi (container FMI version). Raises LpvFmuError (exit 2) on bad input;
    returns 0 on success."""
    kind = getattr(args, "kind", None)
    if kind not in EXPORT_KINDS:
        raise ExportError(f"unknown export kind '{kind}' (use {', '.join(EXPORT_KINDS)})")
    model = getattr(args, "model", None) or "duffing"
    design = getattr(args, "design", None) or "li2"
    loop = find_loop_fmus(getattr(args, "fmus", None) or "fmus", model, design)
    out = Path(getattr(args, "out", None) or default_target(kind, model, design))
    if kind == "mat":
        export_mat(out, loop)
    else:
        stop_time = getattr(args, "stop_time", None)
        step_size = getattr(args, "step_size", None)
        experiment = Experiment(stop_time=DEFAULT_STOP_TIME if stop_time is None else stop_time,
                                step_size=DEFAULT_STEP_SIZE if step_size is None else step_size)
        reference = getattr(args, "reference", None) or DEFAULT_REFERENCE
        disturbance = getattr(args, "disturbance", None)
        disturbance = 0.0 if disturbance is None else disturbance
        if kind == "ssp":
            write_ssp(out, loop, reference=reference, disturbance=disturbance,
                      experiment=experiment)
        else:
            build_container_fmu(out, loop, reference=reference, disturbance=disturbance,
                                experiment=experiment, fmi_version=getattr(args, "fmi", None))
    print(f"wrote {out}")
    return 0
