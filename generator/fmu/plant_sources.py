"""The plant FMU's sources: its variables, equations and symbolic Jacobian as a template context
(co-simulation with an embedded error-controlled solver, and Model Exchange).
"""

from __future__ import annotations

import math

import sympy as sp

from ..errors import BuildError
from ..model.names import state_start_name
from ..model.plant import Plant
from .codegen import DEFAULT_FMI_VERSION, FmuSources, VariableTable, experiment_of, header_lines, render_kind
from .text import c_double, c_expression, c_local, model_identifier, reject_clashes, symbol_names

DEFAULT_PLANT_RTOL = 1e-12


DEFAULT_PLANT_ATOL = 1e-14

#: the range of solver_rtol and solver_atol: positive (from the smallest normal double, FMI's min
#: is inclusive) and at most 0.1 -- a tolerance of 1 or more lets the error control accept any
#: step (solver_rtol = 1 gave y = 0.10 where the solution is -0.29, status OK). The
#: modelDescription's min/max and the C's check are these two numbers.
SOLVER_TOL_MAX = 0.1
SOLVER_TOL_MIN = 2.2250738585072014e-308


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
    reject_clashes(where, [*plant.parameters, *(v.name for v in plant.states + plant.inputs + plant.disturbances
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
                  min=SOLVER_TOL_MIN, max=SOLVER_TOL_MAX,
                  description=f"{text} tolerance of the internal Dormand-Prince 5(4) solver (co-simulation), "
                              f"positive and at most {SOLVER_TOL_MAX:g}")
    inputs = []
    for i, u in enumerate(plant.inputs):
        v = table.add(u.name, causality="input", variability="continuous", start=float(u.start), unit=u.unit,
                      description=u.description or f"control input {u.name}")
        inputs.append(dict(name=u.name, c_name=v.c_name, c_local=c_local(u.name, where), index=i,
                           start=c_double(u.start), in_f=u.name in f_symbols, in_jacobian=u.name in jac_symbols,
                           disturbances=[], value=_saturated_input(i, plant.input_limits.get(u.name))))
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
        header_lines=header_lines(f"Component: the nonlinear plant '{plant.name}' ({plant.description})".rstrip(),
                                   model_source or plant.source, module=__name__),
        description=f"{plant.name} plant: {plant.description}".strip().rstrip(":"),
        experiment=experiment_of(plant), model_exchange=True,
        identity={"model": plant.name, "modelSha256": plant.sha256},
        parameters=parameters, states=states, inputs=inputs, disturbances=disturbances, measured_outputs=outputs,
        jacobian=jacobian_context,
        rtol=c_double(DEFAULT_PLANT_RTOL), atol=c_double(DEFAULT_PLANT_ATOL),
        tol_min=c_double(SOLVER_TOL_MIN), tol_max=c_double(SOLVER_TOL_MAX),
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


def generate_plant_sources(plant: Plant, fmi_version: int = DEFAULT_FMI_VERSION, model_source: str | None = None) -> FmuSources:
    component, table = plant_context(plant, model_source)
    return render_kind("plant", component, table, fmi_version)


def _saturated_input(index: int, limits) -> str:
    """The C value of control input `index` as the plant's equations see it: saturated to the
    actuator limits [min, max] if the model gives any (the disturbance adds after the actuator)."""
    value = f"model_->u[{index}]"
    if limits is None:
        return value
    if math.isfinite(limits.max):
        value = f"fmin({value}, {c_double(limits.max)})"
    if math.isfinite(limits.min):
        value = f"fmax({value}, {c_double(limits.min)})"
    return value
