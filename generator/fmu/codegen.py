"""Stage 8: rendering. The variables of an FMU, the jinja2 environments (one per output
language) and `render_component`, which turns a core template and its context into the FMU's
files.

The templates (`templates/`) receive a small context computed by `plant_sources.py`,
`controller_sources.py` (and `interop/signal_source.py`): names, value references, C literals and
C expressions (`text.py`). The FMI logic is one plain-C file shared by both FMI versions
(common/fmi_common.c) behind thin FMI 2 and FMI 3 adapters; each kind of component (LPV
controller, nonlinear plant, the trivial gain used by the benchmark, the signal source) has one
model core in cores/ whose source is the same for both FMI versions.

    >>> sources = generate_plant_sources(plant, fmi_version=2)      # doctest: +SKIP
    >>> sorted(sources.files)                                       # doctest: +SKIP
    ['modelDescription.xml', 'sources/fmi2Functions.c', 'sources/fmi_common.c',
     'sources/fmi_common.h', 'sources/model.c', 'sources/model.h', 'sources/model_interface.h']
"""

from __future__ import annotations

import functools
import hashlib
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import jinja2

from .. import __version__
from ..errors import BuildError
from ..model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME
from ..model.plant import Plant, source_name
from .text import c_checked, c_comment, c_string, c_value_reference, xml_comment, xml_number, xml_text
from .versions import DEFAULT_FMI_VERSION, FMI_VERSIONS

__all__ = ["DEFAULT_FMI_VERSION", "FMI_VERSIONS"]   # re-exported: the sources' modules use them


@dataclass(frozen=True)
class FmuVariable:
    """One scalar variable of the FMU (value reference = its position)."""

    name: str
    c_name: str                  # its value reference in C (c_value_reference)
    vr: int
    type: str                    # 'float64' | 'int32'
    causality: str               # independent | parameter | input | output | local
    variability: str             # fixed | tunable | discrete | continuous
    initial: str | None = None   # exact | calculated | None (attribute omitted)
    start: float | int | None = None
    description: str = ""
    unit: str = ""
    dependencies: tuple[str, ...] = ()   # outputs, derivatives: names of the knowns they depend on
    nominal: float | None = None         # continuous states
    derivative_of: str | None = None     # a state derivative: the name of its state
    min: float | None = None             # the documented range (modelDescription min/max)
    max: float | None = None

    @property
    def start_xml(self) -> str:
        return xml_number(self.start)


class VariableTable:
    """The FMU's variables in value-reference order (0: the independent variable time)."""

    def __init__(self):
        self.variables: list[FmuVariable] = []
        self.add("time", causality="independent", variability="continuous", unit="s",
                 description="simulation time")

    def add(self, name: str, **kw) -> FmuVariable:
        if any(v.name == name for v in self.variables):
            raise BuildError(f"two FMU variables would be named '{name}'; rename one in the model")
        kw.setdefault("type", "float64")
        vr = len(self.variables)
        v = FmuVariable(name=name, c_name=c_value_reference(name, vr), vr=vr, **kw)
        self.variables.append(v)
        return v


@dataclass(frozen=True)
class FmuSources:
    """The rendered files of one FMU (paths inside the FMU archive) and its identity."""

    model_identifier: str
    fmi_version: int
    instantiation_token: str
    files: Mapping[str, str]
    source_files: tuple[str, ...]        # the .c files under sources/ (compile all of them)
    variables: tuple[FmuVariable, ...]
    # the .c files among source_files that do not depend on the component (the FMI wrapper; the
    # controllers' zoh.c, which depends on their size only): the build may reuse their objects
    shared_sources: tuple[str, ...] = ()


def _templates_dir() -> Path:
    try:
        from importlib.resources import files
        path = Path(str(files("generator.templates")))
        if (path / "common").is_dir():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parents[2] / "templates"


def template_path(name: str) -> Path:
    """A file of templates/ used as it is (e.g. runner/cosim_runner.c, plain C)."""
    return _templates_dir() / name


@functools.lru_cache(maxsize=None)
def _environments() -> dict[str, jinja2.Environment]:
    """One jinja2 environment per output language (jinja2 then compiles each template once per
    process): C templates check every interpolation (c_checked), XML templates escape it
    (xml_text)."""
    loader = jinja2.FileSystemLoader(str(_templates_dir()))
    options = dict(loader=loader, undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                   trim_blocks=False, lstrip_blocks=False, autoescape=False)
    c_env = jinja2.Environment(finalize=c_checked, **options)
    c_env.filters.update(c_comment=c_comment, c_string=c_string)
    xml_env = jinja2.Environment(finalize=xml_text, **options)
    xml_env.filters.update(xml_comment=xml_comment)
    return {"c": c_env, "xml": xml_env}


def template(name: str) -> jinja2.Template:
    return _environments()["xml" if name.endswith(".xml.j2") else "c"].get_template(name)


def render_kind(kind: str, component: dict, table: VariableTable, fmi_version: int) -> FmuSources:
    return render_component(f"{kind}.c.j2", component, table, fmi_version)


def _core_template(name: str) -> str:
    return "cores/" + name.rsplit("/", 1)[-1]


def render_component(core_template: str, component: dict, table: "VariableTable",
                     fmi_version: int, *, shared_files: Mapping[str, str] | None = None) -> FmuSources:
    """Render one FMU's files: the model core `core_template` (its file name under
    templates/cores/, e.g. 'signal.c.j2', honouring the contract of common/model_interface.h.j2
    and common/model.h.j2) with the FMI logic (common/fmi_common.c) and the FMI 2 or FMI 3
    adapter.

    fmi_common.c, the adapter and model_interface.h are the same for every component; the
    component's identity, its variable table and whether it has a model-exchange form
    (`component['model_exchange']`, default False) are appended to the core's model.c.
    `shared_files` (name under sources/ -> text) are further files the core uses that do not
    depend on the component itself; their .c files are compiled with it.
    FMI 2's modelDescription omits the independent variable `time` (value reference 0)."""
    if fmi_version not in FMI_VERSIONS:
        raise BuildError(f"FMI version must be {' or '.join(map(str, FMI_VERSIONS))}, not {fmi_version!r}")
    core_template = _core_template(core_template)
    adapter = f"fmi{fmi_version}Functions.c"
    shared_files = dict(shared_files or {})
    kernels = tuple(name for name in shared_files if name.endswith(".c"))
    source_files = (adapter, "fmi_common.c", "model.c") + kernels
    variables = tuple(table.variables)
    component = dict(component, variables=variables, source_files=source_files, generator_version=__version__,
                     experiment=_experiment_xml(component["experiment"]), instantiation_token="",
                     identity=component.get("identity"))   # model (and controller) identity, or None
    component.setdefault("model_exchange", False)
    component.update(description_context(variables, fmi_version))
    core = template(core_template).render(component=component)
    digest = hashlib.sha256("\0".join([core_template, component["model_identifier"], core,
                                       repr([(v.name, v.vr, v.type, v.causality, v.variability)
                                             for v in variables])]).encode()).hexdigest()
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "lpvfmu:" + digest)) + "}"
    component["instantiation_token"] = token
    core += template("common/identity.c.j2").render(component=component)
    shared = dict(generator_version=__version__)
    files = {
        "modelDescription.xml": template(f"fmi{fmi_version}/modelDescription.xml.j2").render(component=component),
        f"sources/{adapter}": template(f"fmi{fmi_version}/{adapter}.j2").render(**shared),
        "sources/fmi_common.c": template("common/fmi_common.c.j2").render(**shared),
        "sources/fmi_common.h": template("common/fmi_common.h.j2").render(**shared),
        "sources/model_interface.h": template("common/model_interface.h.j2").render(**shared),
        "sources/model.h": template("common/model.h.j2").render(component=component),
        "sources/model.c": core,
    }
    files.update({f"sources/{name}": text for name, text in shared_files.items()})
    if fmi_version == 3:
        files["sources/buildDescription.xml"] = template("fmi3/buildDescription.xml.j2").render(component=component)
    return FmuSources(component["model_identifier"], fmi_version, token, files, source_files, variables,
                      shared_sources=(adapter, "fmi_common.c") + kernels)


def description_context(variables: Sequence[FmuVariable], fmi_version: int) -> dict:
    """The modelDescription's variables (FMI 2 without time; `index` is their 1-based position)
    and model structure (outputs, state derivatives, initial unknowns; dependencies as indices
    for FMI 2, value references for FMI 3, ascending)."""
    described = [v for v in variables if fmi_version == 3 or v.causality != "independent"]
    index = {v.name: i + 1 for i, v in enumerate(described)}
    vr = {v.name: v.vr for v in variables}

    def optional(value):
        return None if value is None else xml_number(value)

    xml_variables = [dict(name=v.name, vr=v.vr, index=index[v.name], type=v.type, causality=v.causality,
                          variability=v.variability, initial=v.initial, start=optional(v.start), unit=v.unit,
                          description=v.description, nominal=optional(v.nominal),
                          min=optional(v.min), max=optional(v.max),
                          derivative_index=index[v.derivative_of] if v.derivative_of else None,
                          derivative_vr=vr[v.derivative_of] if v.derivative_of else None)
                     for v in described]

    def unknown(v):
        return dict(index=index[v.name], vr=v.vr, dependencies_index=sorted(index[d] for d in v.dependencies),
                    dependencies_vr=sorted(vr[d] for d in v.dependencies))

    outputs = [unknown(v) for v in described if v.causality == "output"]
    derivatives = [unknown(v) for v in described if v.derivative_of]
    return dict(xml_variables=xml_variables, outputs_xml=outputs, derivatives_xml=derivatives,
                initial_unknowns_xml=sorted(outputs + derivatives, key=lambda u: u["index"]),
                units=sorted({v.unit for v in described if v.unit}))


def _experiment_xml(exp: Mapping[str, float]) -> dict:
    return {k: xml_number(float(exp[k])) for k in ("start", "stop", "step")}


def header_lines(what: str, model_source: str | None, extra: Sequence[str] = (), *,
                 module: str) -> list[str]:
    """The header comment of a generated file: the generator's version and the module that
    wrote the context (`module`: the caller's __name__), the model file by its name only (no
    folder of the build machine: the same file anywhere gives the same FMU)."""
    lines = [f"Generated by lpvfmu {__version__} ({module}) -- do not edit.",
             f"{what}",
             f"Model file: {source_name(model_source)}"]
    return lines + list(extra)


def experiment_of(plant: Plant) -> dict:
    """The FMU's default experiment: the model's [experiment] horizon and step, else the defaults."""
    exp = plant.experiment
    return {"start": 0.0, "stop": exp.stop_time if exp else DEFAULT_STOP_TIME,
            "step": exp.step_size if exp else DEFAULT_STEP_SIZE}
