"""Stage 8: C source and model descriptions of the FMUs, rendered from jinja2 templates.

The templates (`templates/`) receive a small context computed here: names, value references,
C literals (shortest round-trip reprs, so every double is exact) and C expressions printed by
sympy's C99 printer. The FMI logic is one plain-C file shared by both FMI versions
(common/fmi_common.c) behind thin FMI 2 and FMI 3 adapters; each kind of component (LPV
controller, nonlinear plant, the trivial gain used by the benchmark, the signal source) has
one model core in cores/ whose source is the same for both FMI versions.

Text from a model file enters the output through one rule per language, applied where it
enters: `c_comment` (C comments), `c_string` (C string literals), `xml_text` (every
interpolation into an XML template, applied by the template environment), `xml_comment`.
Model names become C identifiers only with a prefix (`vr_<name>` for value references,
`v_<name>` for the locals of the equations), so they cannot collide with C keywords, macros
of the C library or the generated code's own names.

    >>> sources = generate_plant_sources(plant, fmi_version=2)      # doctest: +SKIP
    >>> sorted(sources.files)                                       # doctest: +SKIP
    ['modelDescription.xml', 'sources/fmi2Functions.c', 'sources/fmi_common.c',
     'sources/fmi_common.h', 'sources/model.c', 'sources/model.h', 'sources/model_interface.h']
"""

from __future__ import annotations

import functools
import hashlib
import math
import re
import unicodedata
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import jinja2
import numpy as np
import sympy as sp
from sympy.printing.c import C99CodePrinter
from sympy.printing.precedence import PRECEDENCE

from .. import __version__
from ..errors import BuildError
from ..model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME
from ..model.names import controller_state_start_name, reference_input_name, state_start_name
from ..model.plant import Plant
from ..synthesis.realization import RealizedController

DEFAULT_PLANT_RTOL = 1e-12
DEFAULT_PLANT_ATOL = 1e-14

# ---- C literals and expressions ------------------------------------------------------------

def c_double(value) -> str:
    """An exact C double literal (Python's shortest round-trip repr, always with . or e)."""
    x = float(value)
    if not math.isfinite(x):
        raise BuildError(f"cannot generate C for the non-finite number {x!r}")
    text = repr(x)
    return text if any(ch in text for ch in ".e") else text + ".0"


def c_string(text: str) -> str:
    """A C string literal for `text`: its UTF-8 bytes, with quotes, backslashes, '?' (trigraphs),
    a '/' next to a '*' (comment delimiters) and every byte outside printable ASCII escaped."""
    data = str(text).encode("utf-8")
    out = []
    for i, byte in enumerate(data):
        ch = chr(byte)
        slash_at_star = ch == "/" and (data[i - 1:i] == b"*" or data[i + 1:i + 2] == b"*")
        if ch in '"\\?':
            out.append("\\" + ch)
        elif 32 <= byte < 127 and not slash_at_star:
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


_UNPRINTABLE = frozenset(("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"))


def c_comment(text: str) -> str:
    """`text` made inert inside a C block comment, on one line: control and format characters
    (newlines, bidirectional overrides, ...) become '?', other spaces ' ', backslashes '/'
    (no line splice), and comment delimiters and trigraphs are split by a space
    ('*/' -> '* /', '/*' -> '/ *', '??' -> '? ?')."""
    out = []
    for ch in str(text):
        category = unicodedata.category(ch)
        out.append("/" if ch == "\\" else "?" if category in _UNPRINTABLE else " " if category == "Zs" else ch)
    line = re.sub(r"\*(?=/)|/(?=\*)", lambda m: m.group() + " ", "".join(out))
    return re.sub(r"\?(?=\?)", "? ", line)


# XML 1.0 cannot hold C0 controls other than tab, LF, CR, nor lone surrogates or U+FFFE/U+FFFF;
# C1 controls and DEL are legal but never wanted in a modelDescription
_XML_REJECTED = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff\ufffe\uffff]")
_XML_ESCAPES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&apos;",
                "\t": "&#9;", "\n": "&#10;", "\r": "&#13;"}


def xml_text(value) -> str:
    """`value` as XML attribute or element text: & < > " ' escaped; tab, line feed and carriage
    return as character references (attribute normalization would turn them into spaces); any
    other control character is a BuildError (XML cannot hold it). Every interpolation into an
    XML template goes through this function (the environment's finalize)."""
    text = str(value)
    bad = _XML_REJECTED.search(text)
    if bad:
        raise BuildError(f"text for the modelDescription.xml contains the control character "
                         f"U+{ord(bad.group()):04X}, which XML cannot hold: {text[:80]!r}")
    return "".join(_XML_ESCAPES.get(ch, ch) for ch in text)


def xml_comment(text: str) -> str:
    """`text` for an XML comment: no '--' and no trailing '-' (the rest is xml_text's)."""
    line = re.sub(r"-(?=-)", "- ", str(text))
    return line + " " if line.endswith("-") else line


_C_CONTROL = re.compile("[\x00-\x09\x0b-\x1f\x7f]")


def _c_checked(value) -> str:
    """The C templates' finalize: every interpolation is C the generator made (identifiers,
    literals, expressions) or text through c_comment / c_string; anything that could end or
    open a comment, splice a line or hide a character is refused."""
    text = str(value)
    if ("*/" in text or "/*" in text or "??" in text or "\\\n" in text or _C_CONTROL.search(text)
            or any(unicodedata.category(ch) in _UNPRINTABLE for ch in text if ord(ch) > 127)):
        raise BuildError(f"internal error: text reached the C source without its escaping rule: {text[:80]!r}")
    return text


def c_matrix(M) -> str:
    """A C initializer {{...}, ...} for a 2-D array."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    rows = ["{" + ", ".join(c_double(v) for v in row) + "}" for row in M]
    return "{\n    " + ",\n    ".join(rows) + "\n}"


def xml_number(value) -> str:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    return repr(float(value))


class _CPrinter(C99CodePrinter):
    """C99 printer with products for small integer powers and literal constants (no M_PI,
    which strict C99 does not define)."""

    def _print_Pow(self, expr):
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 2 <= int(exp) <= 4:
            b = self.parenthesize(base, PRECEDENCE["Mul"], strict=False)   # symbols bare, sums bracketed
            return "(" + "*".join([b] * int(exp)) + ")"
        return super()._print_Pow(expr)

    def _print_Pi(self, expr):
        return c_double(math.pi)

    def _print_Exp1(self, expr):
        return c_double(math.e)

    # numbers: an integer outside int's range would be a C integer constant of another type
    # (or none at all, >= 2^63): it is printed as the double C would convert it to
    def _print_Integer(self, expr):
        n = int(expr)
        return str(n) if abs(n) < 2 ** 31 else _c_double_of(expr)

    def _print_Rational(self, expr):
        if max(abs(int(expr.p)), int(expr.q)) < 2 ** 53:
            return super()._print_Rational(expr)
        return _c_double_of(expr)

    def _print_Float(self, expr):
        return _c_double_of(expr)

    def _print_NaN(self, expr):
        raise BuildError("cannot generate C for an expression that is not a number (nan)")

    _print_Infinity = _print_NegativeInfinity = _print_ComplexInfinity = _print_NaN


def _c_double_of(number) -> str:
    try:
        value = float(number)
    except OverflowError:
        value = math.inf
    if not math.isfinite(value):
        raise BuildError(f"cannot generate C for the number {str(number)[:40]}: it exceeds the double range")
    return c_double(value)


def c_expression(expr, names: Mapping[str, str], where: str) -> str:
    """`expr` in C, its symbols renamed by `names` (model name -> C local); unknown symbols
    raise BuildError naming `where`."""
    expr = sp.sympify(expr)
    unknown = sorted(s.name for s in expr.free_symbols if s.name not in names)
    if unknown:
        raise BuildError(f"{where}: unknown symbol(s) {', '.join(unknown)} in {expr}")
    expr = expr.subs({s: sp.Symbol(names[s.name], real=True) for s in expr.free_symbols}, simultaneous=True)
    text = _CPrinter().doprint(expr)
    if "\n" in text:
        text = " ".join(line.strip() for line in text.splitlines())
    return text


def symbol_names(expr) -> set[str]:
    return {s.name for s in sp.sympify(expr).free_symbols}


_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def c_value_reference(name: str, vr: int) -> str:
    """The C name of a variable's value reference (an enum constant in model.h): vr_<name> when
    the name is a C identifier, else vrn<vr>_<its letters and digits> ('der(x1)'), never equal
    to a vr_ name. The prefix keeps model names apart from every C keyword and macro."""
    if _IDENT.match(name):
        return "vr_" + name
    return f"vrn{vr}_" + re.sub(r"[^A-Za-z0-9]", "_", name)


def c_local(name: str, where: str) -> str:
    """The C local holding a model variable in the rendered equations: v_<name> (model names are
    C identifiers; no name of the cores' own or of the C library starts with v_)."""
    if not _IDENT.match(name):
        raise BuildError(f"{where}: '{name}' is not a C identifier")
    return "v_" + name


def _reject_clashes(where: str, model_names: Iterable[str], generated: Mapping[str, str]) -> None:
    """A model name equal to the name of a variable the generator adds to the FMU."""
    for name in model_names:
        if name in generated:
            raise BuildError(f"{where}: the model name '{name}' is also the FMU's {generated[name]}; rename it")


def model_identifier(text: str) -> str:
    ident = re.sub(r"[^A-Za-z0-9_]", "_", text)
    if not ident or ident[0].isdigit():
        ident = "m_" + ident
    return ident


# ---- the component's variables -------------------------------------------------------------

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


# ---- rendering -----------------------------------------------------------------------------

def _templates_dir() -> Path:
    try:
        from importlib.resources import files
        path = Path(str(files("generator.templates")))
        if (path / "common").is_dir():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parents[2] / "templates"


@functools.lru_cache(maxsize=None)
def _environments() -> dict[str, jinja2.Environment]:
    """One jinja2 environment per output language (jinja2 then compiles each template once per
    process): C templates check every interpolation (_c_checked), XML templates escape it
    (xml_text)."""
    loader = jinja2.FileSystemLoader(str(_templates_dir()))
    options = dict(loader=loader, undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                   trim_blocks=False, lstrip_blocks=False, autoescape=False)
    c_env = jinja2.Environment(finalize=_c_checked, **options)
    c_env.filters.update(c_comment=c_comment, c_string=c_string)
    xml_env = jinja2.Environment(finalize=xml_text, **options)
    xml_env.filters.update(xml_comment=xml_comment)
    return {"c": c_env, "xml": xml_env}


def template(name: str) -> jinja2.Template:
    return _environments()["xml" if name.endswith(".xml.j2") else "c"].get_template(name)


def _render(kind: str, component: dict, table: VariableTable, fmi_version: int) -> FmuSources:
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
    if fmi_version not in (2, 3):
        raise BuildError(f"FMI version must be 2 or 3, not {fmi_version!r}")
    core_template = _core_template(core_template)
    adapter = f"fmi{fmi_version}Functions.c"
    shared_files = dict(shared_files or {})
    kernels = tuple(name for name in shared_files if name.endswith(".c"))
    source_files = (adapter, "fmi_common.c", "model.c") + kernels
    variables = tuple(table.variables)
    component = dict(component, variables=variables, source_files=source_files, generator_version=__version__,
                     experiment=_experiment_xml(component["experiment"]), instantiation_token="")
    component.setdefault("model_exchange", False)
    component.update(_description_context(variables, fmi_version))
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


def _description_context(variables: Sequence[FmuVariable], fmi_version: int) -> dict:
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


def _header_lines(what: str, model_source: str | None, extra: Sequence[str] = ()) -> list[str]:
    lines = [f"Generated by lpvfmu {__version__} (generator.codegen) -- do not edit.",
             f"{what}",
             f"Model file: {model_source or '(built-in / Python API)'}"]
    return lines + list(extra)


def _experiment_of(plant: Plant) -> dict:
    """The FMU's default experiment: the model's [experiment] horizon and step, else the defaults."""
    exp = plant.experiment
    return {"start": 0.0, "stop": exp.stop_time if exp else DEFAULT_STOP_TIME,
            "step": exp.step_size if exp else DEFAULT_STEP_SIZE}


# ---- plant ---------------------------------------------------------------------------------

#: the nominal value of every state (the model file gives none): FMI's default scale
STATE_NOMINAL = 1.0


def plant_generated_names(plant: Plant) -> dict[str, str]:
    """The plant FMU's variables the generator adds (name -> what it is); no model name may
    equal one of them. der(<state>) is not listed: it is no C identifier, so no model name."""
    names = {"time": "independent variable", "solver_rtol": "solver tolerance parameter",
             "solver_atol": "solver tolerance parameter"}
    names.update({state_start_name(s.name): f"start value parameter of state {s.name}" for s in plant.states})
    return names


def plant_context(plant: Plant, model_source: str | None = None) -> tuple[dict, VariableTable]:
    """Template context and variables of the plant FMU (co-simulation and model exchange)."""
    where = model_source or plant.source or plant.name
    _reject_clashes(where, [*plant.parameters, *(v.name for v in plant.states + plant.inputs + plant.disturbances
                                                 + plant.outputs)], plant_generated_names(plant))
    table = VariableTable()
    f_symbols = set().union(*(symbol_names(e) for e in plant.derivatives)) if plant.derivatives else set()
    h_symbols = set().union(*(symbol_names(o.expression) for o in plant.outputs)) if plant.outputs else set()
    jacobian = _plant_jacobian(plant)
    jac_symbols = set().union(*(symbol_names(e) for _, entries in jacobian for _, e in entries))

    parameters = []
    for i, (name, value) in enumerate(plant.parameters.items()):
        v = table.add(name, causality="parameter", variability="tunable", initial="exact", start=float(value),
                      description=f"model parameter {name}")
        parameters.append(dict(name=name, c_name=v.c_name, c_local=c_local(name, where), index=i, start=c_double(value),
                               in_f=name in f_symbols, in_h=name in h_symbols, in_jacobian=name in jac_symbols))
    states = []
    for i, s in enumerate(plant.states):
        v0 = table.add(state_start_name(s.name), causality="parameter", variability="fixed", initial="exact",
                       start=float(s.start), unit=s.unit, description=f"initial value of state {s.name}")
        states.append(dict(name=s.name, c_local=c_local(s.name, where), index=i, start=c_double(s.start),
                           start_c_name=v0.c_name, in_f=s.name in f_symbols, in_h=s.name in h_symbols,
                           in_jacobian=s.name in jac_symbols, nominal=c_double(STATE_NOMINAL)))
    for name, default, text in (("solver_rtol", DEFAULT_PLANT_RTOL, "relative"),
                                ("solver_atol", DEFAULT_PLANT_ATOL, "absolute")):
        table.add(name, causality="parameter", variability="fixed", initial="exact", start=default,
                  description=f"{text} tolerance of the internal Dormand-Prince 5(4) solver (co-simulation)")
    inputs = []
    for i, u in enumerate(plant.inputs):
        v = table.add(u.name, causality="input", variability="continuous", start=float(u.start), unit=u.unit,
                      description=u.description or f"control input {u.name}")
        inputs.append(dict(name=u.name, c_name=v.c_name, c_local=c_local(u.name, where), index=i,
                           start=c_double(u.start), in_f=u.name in f_symbols, in_jacobian=u.name in jac_symbols,
                           disturbances=[]))
    disturbances = []
    for i, d in enumerate(plant.disturbances):
        target = next((inp for inp in inputs if inp["name"] == d.adds_to), None)
        if target is None:
            raise BuildError(f"{where}: disturbance '{d.name}' adds to '{d.adds_to}', which is not a control input")
        v = table.add(d.name, causality="input", variability="continuous", start=float(d.start), unit=d.unit,
                      description=d.description or f"input disturbance, added to {d.adds_to}")
        entry = dict(name=d.name, c_name=v.c_name, index=i, start=c_double(d.start))
        disturbances.append(entry)
        target["disturbances"].append(entry)
    # knowns of the model structure: a disturbance acts wherever its control input does
    acts_as = {u.name: [u.name] + [d.name for d in plant.disturbances if d.adds_to == u.name] for u in plant.inputs}
    state_names = {s.name for s in plant.states}

    def knowns(symbols: set[str]) -> tuple[str, ...]:
        return tuple([s.name for s in plant.states if s.name in symbols]
                     + [k for u in plant.inputs if u.name in symbols for k in acts_as[u.name]])

    outputs = []
    for i, o in enumerate(plant.outputs):
        v = table.add(o.name, causality="output", variability="continuous", initial="calculated", unit=o.unit,
                      description=o.description or f"measured output {o.name}",
                      dependencies=knowns(symbol_names(o.expression) & state_names))
        outputs.append(dict(name=o.name, c_name=v.c_name, index=i))
    for s, entry in zip(plant.states, states):
        v = table.add(s.name, causality="output", variability="continuous", initial="calculated", unit=s.unit,
                      description=s.description or f"state {s.name}", dependencies=(s.name,), nominal=STATE_NOMINAL)
        entry["c_name"] = v.c_name
    for s, entry, f in zip(plant.states, states, plant.derivatives):
        v = table.add(f"der({s.name})", causality="local", variability="continuous", initial="calculated",
                      description=f"time derivative of state {s.name}",
                      derivative_of=s.name, dependencies=knowns(symbol_names(f)))
        entry["der_c_name"] = v.c_name

    names = {p["name"]: p["c_local"] for p in parameters}
    names.update({s["name"]: s["c_local"] for s in states})
    f_names = dict(names, **{u["name"]: u["c_local"] for u in inputs})
    for entry, expr in zip(states, plant.derivatives):
        entry["derivative"] = c_expression(expr, f_names, f"{where}: der({entry['name']})")
    for entry, o in zip(outputs, plant.outputs):
        entry["expression"] = c_expression(o.expression, names, f"{where}: output {o.name}")
    c_names = {v.name: v.c_name for v in table.variables}
    jacobian_context = [
        dict(name=unknown, c_name=c_names[unknown],
             entries=[dict(knowns=[c_names[k] for k in known], expression=c_expression(expr, f_names, f"{where}: "
                                                                                       f"d {unknown} / d {known[0]}"))
                      for known, expr in entries])
        for unknown, entries in jacobian]

    title = f"{plant.name} plant"
    component = dict(
        title=title, model_identifier=model_identifier(f"{plant.name}_plant"),
        header_lines=_header_lines(f"Component: the nonlinear plant '{plant.name}' ({plant.description})".rstrip(),
                                   model_source or plant.source),
        description=f"{plant.name} plant: {plant.description}".strip().rstrip(":"),
        experiment=_experiment_of(plant), model_exchange=True,
        parameters=parameters, states=states, inputs=inputs, disturbances=disturbances, measured_outputs=outputs,
        jacobian=jacobian_context,
        rtol=c_double(DEFAULT_PLANT_RTOL), atol=c_double(DEFAULT_PLANT_ATOL),
        f_uses_x=any(s["in_f"] for s in states),
        f_uses_m=any(p["in_f"] for p in parameters) or any(u["in_f"] for u in inputs),
        h_uses_x=any(s["in_h"] for s in states),
        h_uses_m=any(p["in_h"] for p in parameters),
        jacobian_uses_m=bool(jac_symbols),
    )
    return component, table


def _plant_jacobian(plant: Plant) -> list[tuple[str, list[tuple[tuple[str, ...], sp.Expr]]]]:
    """The nonzero partial derivatives of the plant's unknowns (der(x_i) = f_i, the measured
    outputs h2_j, the states as outputs) with respect to its knowns (the states; each control
    input together with the disturbances added to it), symbolic in the parameters:
    [(unknown, [((known, ...), derivative), ...]), ...]."""
    x = [(s.name, Plant.symbol(s.name)) for s in plant.states]
    u = [((i.name, *(d.name for d in plant.disturbances if d.adds_to == i.name)), Plant.symbol(i.name))
         for i in plant.inputs]
    unknowns = [(f"der({s.name})", f, x + u) for s, f in zip(plant.states, plant.derivatives)]
    unknowns += [(o.name, o.expression, x) for o in plant.outputs]
    unknowns += [(s.name, Plant.symbol(s.name), x) for s in plant.states]
    jacobian = []
    for name, expr, known in unknowns:
        entries = []
        for k, symbol in known:
            derivative = sp.diff(sp.sympify(expr), symbol)
            if derivative != 0:
                entries.append(((k,) if isinstance(k, str) else k, derivative))
        jacobian.append((name, entries))
    return jacobian


def generate_plant_sources(plant: Plant, fmi_version: int = 2, model_source: str | None = None) -> FmuSources:
    component, table = plant_context(plant, model_source)
    return _render("plant", component, table, fmi_version)


# ---- controller ----------------------------------------------------------------------------

def _affine_terms(name: str, affine, n_rho: int, rows: int, cols: int) -> dict:
    """The nonzero terms of M(rho) = M0 + sum rho_i M_i as C arrays named as in the paper."""
    sep = "_" if name[-1].isdigit() else ""
    terms = []
    for i, T in enumerate(affine.terms):
        T = np.atleast_2d(np.asarray(T, dtype=float)).reshape(rows, cols)
        if i > n_rho:
            raise BuildError(f"controller matrix {name} has more affine terms than scheduling variables")
        if i == 0 or np.any(T):
            terms.append(dict(c_name=f"{name}{sep}{i}", literal=c_matrix(T), rho_index=i - 1))
    return dict(name=name, rows=rows, cols=cols, affine=True, terms=terms)


def controller_generated_names(measured_outputs: Sequence[str], n_states: int) -> dict[str, str]:
    """The controller FMU's variables the generator adds (name -> what it is); no measured
    output, control input or scheduling variable may equal one of them."""
    names = {"time": "independent variable", "rho_clipped": "clipping counter output"}
    names.update({reference_input_name(y, len(measured_outputs)): f"reference input for {y}" for y in measured_outputs})
    names.update({controller_state_start_name(i): "initial controller state parameter" for i in range(n_states)})
    return names


def controller_context(controller: RealizedController, plant: Plant,
                       model_source: str | None = None) -> tuple[dict, VariableTable]:
    """Template context and variables of the controller FMU."""
    inc = controller.incremental
    where = f"controller {inc.design}"
    n_k, n_e, n_u, n_rho = inc.order, len(inc.input_names), len(inc.output_names), inc.n_rho
    n_x = controller.n_states
    if inc.Bk.shape != (n_k, n_e) or inc.Dk.shape != (n_u, n_e):
        raise BuildError(f"{where}: Bk {inc.Bk.shape} / Dk {inc.Dk.shape} do not match the order {n_k}, "
                         f"{n_e} measured outputs and {n_u} control inputs")
    units = {o.name: o.unit for o in plant.outputs}
    units.update({u.name: u.unit for u in plant.inputs})
    starts = {o.name: o.start for o in plant.outputs}

    _reject_clashes(where, [*inc.input_names, *inc.output_names, *inc.scheduling_names],
                    controller_generated_names(inc.input_names, n_x))
    table = VariableTable()
    measured = []
    map_symbols = set().union(*(symbol_names(e) for e in inc.scheduling_maps)) if inc.scheduling_maps else set()
    for name in inc.input_names:
        rname = reference_input_name(name, n_e)
        vr_r = table.add(rname, causality="input", variability="continuous", start=0.0, unit=units.get(name, ""),
                         description=f"reference for {name}")
        measured.append(dict(name=name, r_name=rname, r_c_name=vr_r.c_name, r_start="0.0"))
    for entry in measured:
        name = entry["name"]
        vy = table.add(name, causality="input", variability="continuous", start=float(starts.get(name, 0.0)),
                       unit=units.get(name, ""), description=f"measured output {name} of the plant")
        entry.update(y_c_name=vy.c_name, y_start=c_double(starts.get(name, 0.0)), c_local=c_local(name, where),
                     used=name in map_symbols)
    input_names = [m["r_name"] for m in measured] + [m["name"] for m in measured]
    controls = []
    for name in inc.output_names:
        v = table.add(name, causality="output", variability="continuous", initial="calculated",
                      unit=units.get(name, ""), dependencies=tuple(input_names),
                      description=f"control input {name} = C x + D (r - y)")
        controls.append(dict(name=name, c_name=v.c_name))
    rho = []
    names = {m["name"]: m["c_local"] for m in measured}
    for i, (name, expr) in enumerate(zip(inc.scheduling_names, inc.scheduling_maps)):
        deps = tuple(m["name"] for m in measured if m["name"] in symbol_names(expr))
        v = table.add(name, causality="output", variability="continuous", initial="calculated",
                      dependencies=deps,
                      description=f"scheduling variable {name} = {expr} (raw value; the controller uses it "
                                  f"clipped to [{inc.lower[i]:g}, {inc.upper[i]:g}])")
        rho.append(dict(name=name, c_name=v.c_name,
                        expression=c_expression(expr, names, f"{where}: scheduling map of {name}")))
    table.add("rho_clipped", type="int32", causality="output", variability="discrete", initial="calculated",
              description="number of communication steps with a scheduling value outside its range")
    state_labels = ([f"x~_k[{i + 1}]" for i in range(inc.order)] + [f"x^_k[{i + 1}]" for i in range(n_u)]
                    if controller.primal_form else [f"x_k[{i + 1}]" for i in range(n_x)])
    xk_start = []
    for i in range(n_x):
        v = table.add(controller_state_start_name(i), causality="parameter", variability="fixed", initial="exact", start=0.0,
                      description=f"initial controller state {state_labels[i]}")
        xk_start.append(dict(c_name=v.c_name))

    d = inc.decision
    matrices = [
        _affine_terms("X", d.X, n_rho, n_k, n_k),
        _affine_terms("Y", d.Y, n_rho, n_k, n_k),
        _affine_terms("Ahat", d.Ahat, n_rho, n_k, n_k),
        _affine_terms("Chat", d.Chat, n_rho, n_u, n_k),
        _affine_terms("A", inc.A, n_rho, n_k, n_k),
        _affine_terms("B2", inc.B2, n_rho, n_k, n_u),
        _affine_terms("C2", inc.C2, n_rho, n_e, n_k),
        dict(name="Bk", rows=n_k, cols=n_e, affine=False,
             terms=[dict(c_name="Bk", literal=c_matrix(np.reshape(inc.Bk, (n_k, n_e))), rho_index=-1)]),
        dict(name="Dk", rows=n_u, cols=n_e, affine=False,
             terms=[dict(c_name="Dk", literal=c_matrix(np.reshape(inc.Dk, (n_u, n_e))), rho_index=-1)]),
    ]
    lower = [c_double(v) for v in np.atleast_1d(inc.lower)] or ["0.0"]
    upper = [c_double(v) for v in np.atleast_1d(inc.upper)] or ["0.0"]
    form = "primal form K of the incremental controller (Li2)" if controller.primal_form \
        else "LPV controller dK (L2)"
    description = (f"{plant.name} {inc.design} controller, preset {inc.preset}, gamma = {inc.gamma:.6g}; "
                   f"guarantee: {inc.guarantee}")
    component = dict(
        title=f"{plant.name} {inc.design} controller",
        model_identifier=model_identifier(f"{plant.name}_{inc.design}_controller"),
        header_lines=_header_lines(
            f"Component: {form} for the plant '{plant.name}'", model_source or plant.source,
            [f"Design: {inc.design}, preset: {inc.preset}, gamma = {c_double(inc.gamma)}",
             f"Guarantee: {inc.guarantee}",
             "Scheduling: " + ", ".join(f"{n} = {e} in [{lo:g}, {hi:g}]" for n, e, lo, hi in
                                        zip(inc.scheduling_names, inc.scheduling_maps, inc.lower, inc.upper))]),
        description=description, experiment=_experiment_of(plant),
        n_k=n_k, n_e=n_e, n_u=n_u, n_rho=n_rho, n_x=n_x, primal_form=controller.primal_form,
        measured=measured, measured_used=any(m["used"] for m in measured), controls=controls, rho=rho,
        xk_start=xk_start, matrices=matrices, rho_lower=", ".join(lower), rho_upper=", ".join(upper),
        rho_names=", ".join(c_string(name) for name in inc.scheduling_names) or '""',
    )
    return component, table


def generate_controller_sources(controller: RealizedController, plant: Plant, fmi_version: int = 2,
                                model_source: str | None = None) -> FmuSources:
    component, table = controller_context(controller, plant, model_source)
    return render_component("controller.c.j2", component, table, fmi_version,
                            shared_files=zoh_kernel_files(component["n_x"], component["n_e"]))


def zoh_kernel_files(n_x: int, n_e: int) -> dict[str, str]:
    """zoh.c and zoh.h: the exact zero-order-hold discretization for n_x states and n_e inputs
    (the same for every controller of this size)."""
    context = dict(n_x=int(n_x), n_e=int(n_e), generator_version=__version__)
    return {name: template(f"cores/{name}.j2").render(**context) for name in ("zoh.c", "zoh.h")}


# ---- trivial gain (benchmark baseline) -----------------------------------------------------

def generate_gain_sources(fmi_version: int = 2, name: str = "gain") -> FmuSources:
    """A trivial FMU y = k u through the same wrapper and build: the doStep-cost baseline."""
    table = VariableTable()
    table.add("k", causality="parameter", variability="tunable", initial="exact", start=1.0, description="gain")
    table.add("u", causality="input", variability="continuous", start=0.0, description="input")
    table.add("y", causality="output", variability="continuous", initial="calculated", dependencies=("u",),
              description="output k u")
    component = dict(title=f"{name} (trivial)", model_identifier=model_identifier(name),
                     header_lines=_header_lines("Component: trivial gain y = k u (benchmark baseline)", None),
                     description="trivial gain y = k u, the benchmark's baseline", experiment={"start": 0.0, "stop": DEFAULT_STOP_TIME, "step": DEFAULT_STEP_SIZE})
    return _render("gain", component, table, fmi_version)
