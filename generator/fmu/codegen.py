"""Stage 8: C source and model descriptions of the FMUs, rendered from jinja2 templates.

The templates (`templates/`) receive a small context computed here: names, value references,
C literals (shortest round-trip reprs, so every double is exact) and C expressions printed by
sympy's C99 printer. One FMI 2 and one FMI 3 wrapper serve every component; each kind of
component (LPV controller, nonlinear plant, the trivial gain used by the benchmark) has one
model core whose source is the same for both FMI versions.

    >>> sources = generate_plant_sources(plant, fmi_version=2)      # doctest: +SKIP
    >>> sorted(sources.files)                                       # doctest: +SKIP
    ['modelDescription.xml', 'sources/fmi2Functions.c', 'sources/model.c', 'sources/model.h',
     'sources/model_interface.h']
"""

from __future__ import annotations

import functools
import hashlib
import math
import re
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
from ..model.plant import Plant
from ..synthesis.realization import RealizedController

DEFAULT_EXPERIMENT = {"start": 0.0, "stop": 20.0, "step": 1e-3}
DEFAULT_PLANT_RTOL = 1e-12
DEFAULT_PLANT_ATOL = 1e-14

C_KEYWORDS = frozenset("""
    auto break case char const continue default do double else enum extern float for goto if
    inline int long register restrict return short signed sizeof static struct switch typedef
    union unsigned void volatile while _Bool _Complex _Imaginary NULL
""".split())
# functions and macros the printed expressions or the core may use
C_LIBRARY_NAMES = frozenset("""
    sin cos tan asin acos atan atan2 sinh cosh tanh asinh acosh atanh exp exp2 expm1 log log10
    log2 log1p pow sqrt cbrt fabs fmax fmin floor ceil erf erfc tgamma lgamma hypot fmod
    copysign round trunc isfinite isnan frexp ldexp memcpy memset memcmp snprintf
""".split())
C_CORE_MACROS = frozenset("""
    N_K N_E N_U N_RHO N_X N_AUG N_RHO_DIM PRIMAL_FORM NA NA2 N_STATES N_INPUTS N_DISTURBANCES
    N_PARAMETERS N_DIST_DIM N_PAR_DIM MAX_INTERNAL_STEPS N_VARIABLES MODEL_IDENTIFIER
    MODEL_IDENTIFIER_STRING INSTANTIATION_TOKEN FMI_VERSION fmu_model_identifier
    fmu_instantiation_token fmu_n_variables model_variables
""".split())


# ---- C literals and expressions ------------------------------------------------------------

def c_double(value) -> str:
    """An exact C double literal (Python's shortest round-trip repr, always with . or e)."""
    x = float(value)
    if not math.isfinite(x):
        raise BuildError(f"cannot generate C for the non-finite number {x!r}")
    text = repr(x)
    return text if any(ch in text for ch in ".e") else text + ".0"


def c_string(text: str) -> str:
    """A C string literal for `text` (quotes, backslashes and non-printable bytes escaped)."""
    out = []
    for byte in str(text).encode("utf-8"):
        ch = chr(byte)
        if ch in '"\\?':
            out.append("\\" + ch)
        elif 32 <= byte < 127:
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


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


def c_identifier(name: str, taken: Iterable[str] = ()) -> str:
    """A C identifier for a model name: the name itself when it is one and collides with
    nothing (C keywords, library names, the core's macros; the cores' own locals end in '_'),
    else a variant."""
    ident = name if _IDENT.match(name) else "v_" + re.sub(r"[^A-Za-z0-9_]", "_", name)
    taken = set(taken)
    while (ident in C_KEYWORDS or ident in C_LIBRARY_NAMES or ident in C_CORE_MACROS or ident in taken
           or ident.endswith("_")):
        ident = ident + ("v" if ident.endswith("_") else "_v")
    return ident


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
    c_name: str                  # suffix of vr_<c_name> in C
    vr: int
    type: str                    # 'float64' | 'int32'
    causality: str               # independent | parameter | input | output
    variability: str             # fixed | tunable | discrete | continuous
    initial: str | None = None   # exact | calculated | None (attribute omitted)
    start: float | int | None = None
    description: str = ""
    unit: str = ""
    dependencies: tuple[str, ...] = ()   # outputs: names of the inputs they depend on directly

    @property
    def start_xml(self) -> str:
        return xml_number(self.start)


class VariableTable:
    def __init__(self):
        self.variables: list[FmuVariable] = []
        self._c_names: set[str] = set()
        self.add("time", causality="independent", variability="continuous", unit="s",
                 description="simulation time")

    def add(self, name: str, **kw) -> FmuVariable:
        if any(v.name == name for v in self.variables):
            raise BuildError(f"two FMU variables would be named '{name}'; rename one in the model")
        c_name = c_identifier(name, self._c_names)
        self._c_names.add(c_name)
        kw.setdefault("type", "float64")
        v = FmuVariable(name=name, c_name=c_name, vr=len(self.variables), **kw)
        self.variables.append(v)
        return v

    def by_name(self, name: str) -> FmuVariable:
        return next(v for v in self.variables if v.name == name)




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
        if (path / "core").is_dir():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parents[2] / "templates"


@functools.lru_cache(maxsize=None)
def _environment() -> jinja2.Environment:
    # one environment per process: jinja2 then compiles each template once
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(_templates_dir())),
                              undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                              trim_blocks=False, lstrip_blocks=False, autoescape=False)


def _render(kind: str, component: dict, table: VariableTable, fmi_version: int) -> FmuSources:
    return render_component(f"core/{kind}.c.j2", component, table, fmi_version)


def render_component(core_template: str, component: dict, table: "VariableTable",
                     fmi_version: int, *, shared_files: Mapping[str, str] | None = None) -> FmuSources:
    """Render one FMU's files: the model core `core_template` (a template honouring the contract
    of core/model_interface.h.j2 and core/model.h.j2) with the shared FMI 2 or FMI 3 wrapper.

    The wrapper and model_interface.h are the same for every component; the component's
    identity (model identifier, instantiation token, number of variables) is appended to the
    core's model.c. `shared_files` (name under sources/ -> text) are further files the core
    uses that do not depend on the component itself; their .c files are compiled with it.
    FMI 2's modelDescription omits the independent variable `time` (value reference 0)."""
    kind = core_template
    if fmi_version not in (2, 3):
        raise BuildError(f"FMI version must be 2 or 3, not {fmi_version!r}")
    env = _environment()
    wrapper = f"fmi{fmi_version}Functions.c"
    shared_files = dict(shared_files or {})
    kernels = tuple(name for name in shared_files if name.endswith(".c"))
    source_files = (wrapper, "model.c") + kernels
    variables = tuple(table.variables)
    described = variables if fmi_version == 3 else tuple(v for v in variables if v.causality != "independent")
    index = {v.name: i + 1 for i, v in enumerate(described)}
    by_name = {v.name: v for v in variables}
    outputs = [dict(index=index[v.name], vr=v.vr,
                    dependencies_index=[index[d] for d in v.dependencies],
                    dependencies_vr=[by_name[d].vr for d in v.dependencies])
               for v in described if v.causality == "output"]
    component = dict(component, variables=variables, described_variables=described, output_structure=outputs,
                     source_files=source_files, generator_version=__version__,
                     experiment=_experiment_xml(component["experiment"]),
                     units=sorted({v.unit for v in described if v.unit}), instantiation_token="")
    core = env.get_template(core_template).render(component=component)
    digest = hashlib.sha256("\0".join([kind, component["model_identifier"], core,
                                       repr([(v.name, v.vr, v.type, v.causality, v.variability)
                                             for v in variables])]).encode()).hexdigest()
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "lpvfmu:" + digest)) + "}"
    component["instantiation_token"] = token
    core += env.get_template("core/identity.c.j2").render(component=component)
    shared = dict(generator_version=__version__)
    files = {
        "modelDescription.xml": env.get_template(f"fmi{fmi_version}/modelDescription.xml.j2").render(component=component),
        f"sources/{wrapper}": env.get_template(f"fmi{fmi_version}/{wrapper}.j2").render(**shared),
        "sources/model_interface.h": env.get_template("core/model_interface.h.j2").render(**shared),
        "sources/model.h": env.get_template("core/model.h.j2").render(component=component),
        "sources/model.c": core,
    }
    files.update({f"sources/{name}": text for name, text in shared_files.items()})
    if fmi_version == 3:
        files["sources/buildDescription.xml"] = env.get_template("fmi3/buildDescription.xml.j2").render(component=component)
    return FmuSources(component["model_identifier"], fmi_version, token, files, source_files, variables,
                      shared_sources=(wrapper,) + kernels)


def _experiment_xml(exp: Mapping[str, float]) -> dict:
    return {k: xml_number(float(exp[k])) for k in ("start", "stop", "step")}


def _header_lines(what: str, model_source: str | None, extra: Sequence[str] = ()) -> list[str]:
    lines = [f"Generated by lpvfmu {__version__} (generator.codegen) -- do not edit.",
             f"{what}",
             f"Model file: {model_source or '(built-in / Python API)'}"]
    return lines + list(extra)


def _experiment_of(plant: Plant) -> dict:
    exp = getattr(plant, "experiment", None)
    if isinstance(exp, Mapping):
        return {k: float(exp.get(k, DEFAULT_EXPERIMENT[k])) for k in DEFAULT_EXPERIMENT}
    return dict(DEFAULT_EXPERIMENT)


# ---- plant ---------------------------------------------------------------------------------

def plant_context(plant: Plant, model_source: str | None = None) -> tuple[dict, VariableTable]:
    """Template context and variables of the plant FMU."""
    where = model_source or plant.source or plant.name
    table = VariableTable()
    reserved = {"time", "solver_rtol", "solver_atol"}
    locals_: dict[str, str] = {}
    taken_locals: set[str] = set()

    def local(name: str) -> str:
        if name not in locals_:
            locals_[name] = c_identifier(name, taken_locals)
            taken_locals.add(locals_[name])
        return locals_[name]

    f_symbols = set().union(*(symbol_names(e) for e in plant.derivatives)) if plant.derivatives else set()
    h_symbols = set().union(*(symbol_names(o.expression) for o in plant.outputs)) if plant.outputs else set()

    parameters = []
    for i, (name, value) in enumerate(plant.parameters.items()):
        if name in reserved:
            raise BuildError(f"{where}: parameter name '{name}' is reserved by the plant FMU")
        v = table.add(name, causality="parameter", variability="tunable", initial="exact", start=float(value),
                      description=f"model parameter {name}")
        parameters.append(dict(name=name, c_name=v.c_name, c_local=local(name), index=i, start=c_double(value),
                               in_f=name in f_symbols, in_h=name in h_symbols))
    states = []
    for i, s in enumerate(plant.states):
        v0 = table.add(f"{s.name}_start", causality="parameter", variability="fixed", initial="exact",
                       start=float(s.start), unit=s.unit, description=f"initial value of state {s.name}")
        states.append(dict(name=s.name, c_local=local(s.name), index=i, start=c_double(s.start),
                           start_c_name=v0.c_name, in_f=s.name in f_symbols, in_h=s.name in h_symbols))
    for name, default, text in (("solver_rtol", DEFAULT_PLANT_RTOL, "relative"),
                                ("solver_atol", DEFAULT_PLANT_ATOL, "absolute")):
        table.add(name, causality="parameter", variability="fixed", initial="exact", start=default,
                  description=f"{text} tolerance of the internal Dormand-Prince 5(4) solver")
    inputs = []
    for i, u in enumerate(plant.inputs):
        v = table.add(u.name, causality="input", variability="continuous", start=float(u.start), unit=u.unit,
                      description=u.description or f"control input {u.name}")
        inputs.append(dict(name=u.name, c_name=v.c_name, c_local=local(u.name), index=i, start=c_double(u.start),
                           in_f=u.name in f_symbols, disturbances=[]))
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
    outputs = []
    for i, o in enumerate(plant.outputs):
        v = table.add(o.name, causality="output", variability="continuous", initial="calculated", unit=o.unit,
                      description=o.description or f"measured output {o.name}")
        outputs.append(dict(name=o.name, c_name=v.c_name, index=i))
    for s, entry in zip(plant.states, states):
        v = table.add(s.name, causality="output", variability="continuous", initial="calculated", unit=s.unit,
                      description=s.description or f"state {s.name}")
        entry["c_name"] = v.c_name

    names = {p["name"]: p["c_local"] for p in parameters}
    names.update({s["name"]: s["c_local"] for s in states})
    f_names = dict(names, **{u["name"]: u["c_local"] for u in inputs})
    for entry, expr in zip(states, plant.derivatives):
        entry["derivative"] = c_expression(expr, f_names, f"{where}: der({entry['name']})")
    for entry, o in zip(outputs, plant.outputs):
        entry["expression"] = c_expression(o.expression, names, f"{where}: output {o.name}")

    title = f"{plant.name} plant"
    component = dict(
        title=title, model_identifier=model_identifier(f"{plant.name}_plant"),
        header_lines=_header_lines(f"Component: the nonlinear plant '{plant.name}' ({plant.description})".rstrip(),
                                   model_source or plant.source),
        description=f"{plant.name} plant: {plant.description}".strip().rstrip(":"),
        experiment=_experiment_of(plant),
        parameters=parameters, states=states, inputs=inputs, disturbances=disturbances, measured_outputs=outputs,
        rtol=c_double(DEFAULT_PLANT_RTOL), atol=c_double(DEFAULT_PLANT_ATOL),
        f_uses_x=any(s["in_f"] for s in states),
        f_uses_m=any(p["in_f"] for p in parameters) or any(u["in_f"] for u in inputs),
        h_uses_x=any(s["in_h"] for s in states),
        h_uses_m=any(p["in_h"] for p in parameters),
    )
    return component, table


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

    table = VariableTable()
    measured = []
    map_symbols = set().union(*(symbol_names(e) for e in inc.scheduling_maps)) if inc.scheduling_maps else set()
    taken_locals: set[str] = set()
    for name in inc.input_names:
        rname = "r" if n_e == 1 else f"r_{name}"
        vr_r = table.add(rname, causality="input", variability="continuous", start=0.0, unit=units.get(name, ""),
                         description=f"reference for {name}")
        measured.append(dict(name=name, r_name=rname, r_c_name=vr_r.c_name, r_start="0.0"))
    for entry in measured:
        name = entry["name"]
        vy = table.add(name, causality="input", variability="continuous", start=float(starts.get(name, 0.0)),
                       unit=units.get(name, ""), description=f"measured output {name} of the plant")
        c_local = c_identifier(name, taken_locals)
        taken_locals.add(c_local)
        entry.update(y_c_name=vy.c_name, y_start=c_double(starts.get(name, 0.0)), c_local=c_local,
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
        v = table.add(f"xk0_{i + 1}", causality="parameter", variability="fixed", initial="exact", start=0.0,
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
    return render_component("core/controller.c.j2", component, table, fmi_version,
                            shared_files=zoh_kernel_files(component["n_x"], component["n_e"]))


def zoh_kernel_files(n_x: int, n_e: int) -> dict[str, str]:
    """zoh.c and zoh.h: the exact zero-order-hold discretization for n_x states and n_e inputs
    (the same for every controller of this size)."""
    env = _environment()
    context = dict(n_x=int(n_x), n_e=int(n_e), generator_version=__version__)
    return {name: env.get_template(f"core/{name}.j2").render(**context) for name in ("zoh.c", "zoh.h")}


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
                     description="trivial gain y = k u, the benchmark's baseline", experiment=dict(DEFAULT_EXPERIMENT))
    return _render("gain", component, table, fmi_version)
