"""SSP export: SystemStructure.ssd with the three FMUs, the connections, every parameter value and
the default experiment (with libcosim's fixed-step annotation); FMI 2 only, because both
consumers here (fmpy.ssp, libcosim) are.
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Mapping, Sequence
from xml.sax.saxutils import quoteattr

from .. import __version__
from ..errors import ExportError
from ..files import write_zip
from ..sim.signals import Signal
from .loop import (
    CONTROLLER_INSTANCE,
    PLANT_INSTANCE,
    SIGNALS_INSTANCE,
    LoopFmus,
    atomic_target,
    check_target,
)
from .signal_source import Experiment, build_signal_source_fmu, signal_channels
from .wiring import Connection, loop_connections

_SSD_NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
           'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
           'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
           'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"')


def _ssc_type(fmi_type: str) -> str:
    return {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer",
            "Boolean": "Boolean", "String": "String"}.get(fmi_type, "Real")


def xml_literal(value: float) -> str:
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
                         f'<ssv:Real value="{xml_literal(float(v.start))}"/></ssv:Parameter>')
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
              f'  <ssd:DefaultExperiment startTime="{xml_literal(experiment.start_time)}" '
              f'stopTime="{xml_literal(experiment.stop_time)}">',
              '    <ssd:Annotations>',
              '      <ssc:Annotation type="com.opensimulationplatform">',
              f'        <osp:Algorithm><osp:FixedStepAlgorithm '
              f'baseStepSize="{xml_literal(experiment.step_size)}"/></osp:Algorithm>',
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
              reference: Signal | str | float,
              disturbance: Signal | str | float = 0.0,
              experiment: Experiment) -> Path:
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
        ssd = system_structure_xml(f"{loop.model}_{loop.design.name}_loop", components, connections,
                                   experiment)
        (root / "SystemStructure.ssd").write_text(ssd, encoding="utf-8")
        with atomic_target(out_path) as tmp_archive:
            write_zip(root, tmp_archive)
            _validate_ssp(tmp_archive)
    return out_path


def _validate_ssp(path: Path) -> None:
    """SystemStructure.ssd against the SSP 1.0 XSD shipped with fmpy (fmpy's SSP reader)."""
    from fmpy.ssp.ssd import read_ssd
    try:
        read_ssd(str(path), validate=True)
    except Exception as exc:  # fmpy raises plain Exceptions with the schema's messages
        raise ExportError(f"generated SystemStructure.ssd does not validate: {exc}") from None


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
