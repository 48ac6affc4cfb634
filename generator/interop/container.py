"""One FMU of the closed loop, with fmpy's container FMU facility; its connections are ordered so
that the container's exchange is Gauss-Seidel (plant y(t_k) -> controller -> u(t_k) -> plant),
like our master's default mode.
"""

from __future__ import annotations

import shutil
import tempfile
import uuid
from pathlib import Path

from .. import __version__
from ..errors import ExportError
from ..fmu.versions import FMI_VERSIONS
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
from .ssp import xml_literal
from .wiring import loop_connections


def build_container_fmu(out_path: str | Path, loop: LoopFmus, *,
                        reference: Signal | str | float,
                        disturbance: Signal | str | float = 0.0,
                        experiment: Experiment,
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
    from fmpy.model_description import (
        CoSimulation,
        DefaultExperiment,
        ModelDescription,
        ModelVariable,
        Unit,
        Unknown,
    )

    out_path = check_target(out_path)
    if fmi_version is None:
        fmi_version = 3 if 3 in loop.fmi_versions else 2
    if fmi_version not in FMI_VERSIONS:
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
            fmiVersion=f"{fmi_version}.0", modelName=f"{loop.model}_{loop.design.name}_loop",
            instantiationToken=token,
            description=(f"closed loop of {loop.plant.name} and {loop.controller.name} with a "
                         f"signal source ({signals_text}); Gauss-Seidel exchange every "
                         f"{experiment.step_size:g} s"),
            generationTool=f"lpvfmu {__version__} (fmpy container FMU)",
            defaultExperiment=DefaultExperiment(startTime=xml_literal(experiment.start_time),
                                                stopTime=xml_literal(experiment.stop_time),
                                                stepSize=xml_literal(experiment.step_size)),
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
        with atomic_target(out_path) as tmp_fmu:
            shutil.copyfile(built, tmp_fmu)
    return out_path
