"""The controller FMU's sources (dK(rho) or its primal form K, exact ZOH kernel) and the trivial
gain FMU of the benchmarks, as template contexts.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

from .. import __version__
from ..designs import class_of
from ..errors import BuildError
from ..model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME
from ..model.names import controller_state_start_name, reference_input_name
from ..model.plant import ActuatorLimits, Plant
from ..synthesis.antiwindup import integrator_directions
from ..synthesis.realization import RealizedController
from .codegen import (
    DEFAULT_FMI_VERSION,
    FmuSources,
    VariableTable,
    experiment_of,
    header_lines,
    render_kind,
    template,
)
from .text import (
    c_double,
    c_expression,
    c_local,
    c_matrix,
    c_string,
    model_identifier,
    reject_clashes,
    symbol_names,
)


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


def unsaturated_output_name(control_input: str) -> str:
    """The controller FMU's output of a limited control input before its limits."""
    return f"{control_input}_unsat"


def controller_generated_names(measured_outputs: Sequence[str], n_states: int,
                               limited_inputs: Sequence[str] = ()) -> dict[str, str]:
    """The controller FMU's variables the generator adds (name -> what it is); no measured
    output, control input or scheduling variable may equal one of them."""
    names = {"time": "independent variable", "rho_clipped": "clipping counter output"}
    names.update({unsaturated_output_name(u): f"unsaturated control input {u}" for u in limited_inputs})
    names.update({reference_input_name(y, len(measured_outputs)): f"reference input for {y}" for y in measured_outputs})
    names.update({controller_state_start_name(i): "initial controller state parameter" for i in range(n_states)})
    return names


def _limit_literal(value: float) -> str:
    return c_double(value) if math.isfinite(value) else ("HUGE_VAL" if value > 0 else "-HUGE_VAL")


def limits_context(controller: RealizedController, limits: Mapping[str, ActuatorLimits] | None) -> dict | None:
    """The actuator limits of the controller's outputs and its integrator directions
    (synthesis/antiwindup.py) as C initializers (None: no limits, and the controller's C is the
    one without them)."""
    output_names = controller.incremental.output_names
    limits = {name: lim for name, lim in (limits or {}).items() if name in output_names}
    if not limits:
        return None
    V, W = integrator_directions(controller)
    none = ActuatorLimits(anti_windup="none")
    per = [limits.get(name, none) for name in output_names]
    laws = [v.law(controller.incremental.design) for v in per]
    law = {"none": "AW_NONE", "clamp": "AW_CLAMP", "back_calculation": "AW_BACK_CALCULATION"}
    return dict(lower=", ".join(_limit_literal(v.min) for v in per),
                upper=", ".join(_limit_literal(v.max) for v in per),
                rate=", ".join(c_double(v.rate_max or 0.0) for v in per),
                law=", ".join(law[v] for v in laws),
                tracking_time=", ".join(c_double(v.tracking_time) for v in per),
                back_calculation="back_calculation" in laws,
                V=c_matrix(V), W=c_matrix(W),
                limited=[name for name in output_names if name in limits])


def controller_math_context(controller: RealizedController,
                            limits: Mapping[str, ActuatorLimits] | None = None) -> dict:
    """What the controller's arithmetic (cores/controller_math.c.j2) needs, for the FMU and the C
    export alike: sizes, the affine matrices as C literals, P and the scheduling map as C, and
    the actuator limits of its outputs (by control input name) if there are any."""
    inc = controller.incremental
    where = f"controller {inc.design.name}"
    n_k, n_e, n_u, n_rho = inc.order, len(inc.input_names), len(inc.output_names), inc.n_rho
    if inc.Bk.shape != (n_k, n_e) or inc.Dk.shape != (n_u, n_e):
        raise BuildError(f"{where}: Bk {inc.Bk.shape} / Dk {inc.Dk.shape} do not match the order {n_k}, "
                         f"{n_e} measured outputs and {n_u} control inputs")
    map_symbols = set().union(*(symbol_names(e) for e in inc.scheduling_maps)) if inc.scheduling_maps else set()
    measured = [dict(name=name, c_local=c_local(name, where), used=name in map_symbols)
                for name in inc.input_names]
    names = {m["name"]: m["c_local"] for m in measured}
    # a map of the controller's own control inputs: li2 forms u = x^_k + D_k e (no rho in it)
    # and then rho; any other realization would close an algebraic loop
    controls = [dict(name=name, c_local=c_local(name, where), index=i)
                for i, name in enumerate(inc.output_names) if name in map_symbols]
    if controls and not controller.primal_form:
        raise BuildError(f"{where}: its scheduling map uses the control input "
                         f"'{controls[0]['name']}', but its output depends on rho (an algebraic "
                         f"loop): only the li2 realization (u = x^_k + D_k e) computes it")
    names.update({c["name"]: c["c_local"] for c in controls})
    rho = [dict(name=name, expression=c_expression(expr, names, f"{where}: scheduling map of {name}"))
           for name, expr in zip(inc.scheduling_names, inc.scheduling_maps)]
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
    return dict(limits=limits_context(controller, limits), n_k=n_k, n_e=n_e, n_u=n_u, n_rho=n_rho,
                n_x=controller.n_states,
                primal_form=controller.primal_form, measured=measured,
                measured_used=any(m["used"] for m in measured), rho=rho, matrices=matrices,
                scheduled_controls=controls,
                rho_lower=", ".join(lower), rho_upper=", ".join(upper),
                rho_names=", ".join(c_string(name) for name in inc.scheduling_names) or '""',
                u_offset=", ".join(c_double(v) for v in inc.u_offset) if inc.u_offset else None)


def _reference_variable(table: VariableTable, plant: Plant, name: str, n_e: int, units) -> dict:
    """The reference input of measured output `name` (its template entries r_name, r_c_name,
    r_start); a measured-only output (`tracked = false`) has none: its r stays 0, so the
    controller reads e = -y for it, the measurement of the generalized plant."""
    if not next((o.tracked for o in plant.outputs if o.name == name), True):
        return dict(r_name=None, r_c_name=None, r_start="0.0")
    rname = reference_input_name(name, n_e)
    vr_r = table.add(rname, causality="input", variability="continuous", start=0.0,
                     unit=units.get(name, ""), description=f"reference for {name}")
    return dict(r_name=rname, r_c_name=vr_r.c_name, r_start="0.0")


def controller_context(controller: RealizedController, plant: Plant,
                       model_source: str | None = None) -> tuple[dict, VariableTable]:
    """Template context and variables of the controller FMU."""
    inc = controller.incremental
    where = f"controller {inc.design.name}"
    limits = plant.input_limits
    reject_clashes(where, [*inc.input_names, *inc.output_names, *inc.scheduling_names],
                    controller_generated_names(inc.input_names, controller.n_states,
                                               [u for u in inc.output_names if u in limits]))
    arith = controller_math_context(controller, limits)
    n_e, n_x = arith["n_e"], arith["n_x"]
    units, starts = _units_and_starts(plant)
    table = VariableTable()
    measured = [dict(entry) for entry in arith["measured"]]
    for entry in measured:
        entry.update(_reference_variable(table, plant, entry["name"], n_e, units))
    input_names, controls = _measured_and_control_variables(table, measured, inc.output_names, units,
                                                            starts, "C x + D (r - y)")
    unsat = []
    for i, name in enumerate(inc.output_names):
        if arith["limits"] and name in arith["limits"]["limited"]:
            lim = limits[name]
            v = table.add(unsaturated_output_name(name), causality="output", variability="continuous",
                          initial="calculated", unit=units.get(name, ""), dependencies=tuple(input_names),
                          description=f"control input {name} before the actuator limits [{lim.min:g}, "
                                      f"{lim.max:g}] ({name} is this value saturated)")
            unsat.append(dict(name=v.name, c_name=v.c_name, index=i))
    state_labels = ([f"x~_k[{i + 1}]" for i in range(inc.order)] + [f"x^_k[{i + 1}]" for i in range(arith["n_u"])]
                    if controller.primal_form else [f"x_k[{i + 1}]" for i in range(n_x)])
    outputs, xk_start = _scheduling_and_state_variables(table, inc, measured, state_labels, clipped=True)
    rho = [dict(entry, c_name=out["c_name"]) for entry, out in zip(arith["rho"], outputs)]

    form = "primal form K of the incremental controller (Li2)" if controller.primal_form \
        else "LPV controller dK (L2)"
    description = (f"{plant.name} {inc.design.name} controller, preset {inc.preset}, gamma = {inc.gamma:.6g}; "
                   f"guarantee: {inc.guarantee.text()}")
    component = dict(
        arith,
        title=f"{plant.name} {inc.design.name} controller",
        model_identifier=model_identifier(f"{plant.name}_{inc.design.name}_controller"),
        header_lines=controller_header_lines(controller, f"Component: {form} for the plant '{plant.name}'",
                                             model_source or plant.source),
        description=description, experiment=experiment_of(plant),
        identity={"model": plant.name, "modelSha256": plant.sha256,
                  "design": str(getattr(inc.design, "name", inc.design)), "controllerSha256": inc.sha256},
        measured=measured, controls=controls, unsat=unsat, rho=rho, xk_start=xk_start,
    )
    return component, table


def controller_header_lines(controller: RealizedController, what: str, model_source: str | None, *,
                            module: str = __name__) -> list[str]:
    """The generated C's header comment: what it is, from which model, design, gamma, guarantee
    (`module`: the module that writes the file, default this one)."""
    inc = controller.incremental
    return header_lines(
        what, model_source,
        [f"Design: {inc.design.name}, preset: {inc.preset}, gamma = {c_double(inc.gamma)}",
         f"Guarantee: {inc.guarantee.text()}",
         "Scheduling: " + ", ".join(f"{n} = {e} in [{lo:g}, {hi:g}]" for n, e, lo, hi in
                                    zip(inc.scheduling_names, inc.scheduling_maps, inc.lower, inc.upper))],
        module=module)


def injection_context(controller, plant: Plant, model_source: str | None = None) -> tuple[dict, VariableTable]:
    """Template context and variables of the li2x controller FMU (synthesis/injection.py,
    cores/controller_injection.c.j2): the variables of controller_context (r, y, u, rho,
    rho_clipped, the initial states), constant matrices and the channels' antiderivatives."""
    inc = controller.incremental
    where = f"controller {inc.design.name}"
    if plant.input_limits:
        raise BuildError(f"{plant.source}: field 'inputs.{next(iter(plant.input_limits))}': actuator "
                         f"limits are implemented for the l2 and li2 controllers, not yet for {inc.design.name}")
    n_k, n_e, n_u, n_rho = inc.order, len(inc.input_names), len(inc.output_names), inc.n_rho
    reject_clashes(where, [*inc.input_names, *inc.output_names, *inc.scheduling_names],
                    controller_generated_names(inc.input_names, n_k))
    Ak, Bv, Ck, Dv = controller.gains()
    units, starts = _units_and_starts(plant)
    map_symbols = set().union(*(symbol_names(e) for e in inc.scheduling_maps)) if inc.scheduling_maps else set()
    g_symbols = set().union(*(symbol_names(c.antiderivative) for c in inc.channels)) if inc.channels else set()
    table = VariableTable()
    measured = []
    for name in inc.input_names:
        ref = _reference_variable(table, plant, name, n_e, units)
        measured.append(dict(name=name, c_local=c_local(name, where), used=name in map_symbols,
                             used_g=name in g_symbols, **ref))
    _, controls = _measured_and_control_variables(table, measured, inc.output_names, units, starts,
                                                  "Ck x + Dv [r; y; G(y)]")
    names = {m["name"]: m["c_local"] for m in measured}
    outputs, xk_start = _scheduling_and_state_variables(
        table, inc, measured, [f"x_k[{i + 1}]" for i in range(n_k)], clipped=False)
    rho = [dict(name=out["name"], c_name=out["c_name"],
                expression=c_expression(out["map"], names, f"{where}: scheduling map of {out['name']}"))
           for out in outputs]
    channels = [dict(expression=c_expression(ch.antiderivative, names, f"{where}: antiderivative of {ch.name}"),
                     comment=f"G = int_0 {ch.name} d(c'y), c = {ch.direction.tolist()}")
                for ch in inc.channels]
    lower = [c_double(v) for v in np.atleast_1d(inc.lower)] or ["0.0"]
    upper = [c_double(v) for v in np.atleast_1d(inc.upper)] or ["0.0"]
    component = dict(
        title=f"{plant.name} {inc.design.name} controller",
        model_identifier=model_identifier(f"{plant.name}_{inc.design.name}_controller"),
        header_lines=controller_header_lines(
            controller, f"Component: scheduled output injection controller (li2x) for the plant "
                        f"'{plant.name}'", model_source or plant.source),
        description=(f"{plant.name} {inc.design.name} controller, preset {inc.preset}, gamma = "
                     f"{inc.gamma:.6g}; guarantee: {inc.guarantee.text()}"),
        experiment=experiment_of(plant),
        n_k=n_k, n_e=n_e, n_u=n_u, n_rho=n_rho, n_v=Bv.shape[1],
        measured=measured, measured_used=any(m["used"] for m in measured), controls=controls,
        rho=rho, channels=channels, xk_start=xk_start,
        Ak=c_matrix(Ak), Bv=c_matrix(Bv), Ck=c_matrix(Ck), Dv=c_matrix(Dv),
        rho_lower=", ".join(lower), rho_upper=", ".join(upper),
        rho_names=", ".join(c_string(name) for name in inc.scheduling_names) or '""')
    return component, table


def _c_stack(stack) -> str:
    """A C initializer for a 3-D array (K, rows, cols)."""
    return "{\n" + ",\n".join(c_matrix(M) for M in np.asarray(stack, float)) + "\n}"


def sampled_context(controller, plant: Plant, model_source: str | None = None) -> tuple[dict, VariableTable]:
    """Template context and variables of a `--sampled` controller FMU (synthesis/sampled.py,
    cores/controller_sampled.c.j2): the variables of controller_context (r, y, u, rho,
    rho_clipped, the initial states), the Chebyshev coefficients of the delta-form matrices."""
    from ..synthesis.sampled import multi_indices
    inc = controller.incremental
    where = f"controller {inc.design.name}"
    if plant.input_limits:
        raise BuildError(f"{plant.source}: field 'inputs.{next(iter(plant.input_limits))}': actuator "
                         f"limits are not implemented for a --sampled controller")
    n_k, n_e, n_u, n_rho = inc.order, len(inc.input_names), len(inc.output_names), inc.n_rho
    n_x = controller.n_states
    reject_clashes(where, [*inc.input_names, *inc.output_names, *inc.scheduling_names],
                    controller_generated_names(inc.input_names, n_x))
    units, starts = _units_and_starts(plant)
    map_symbols = set().union(*(symbol_names(e) for e in inc.scheduling_maps)) if inc.scheduling_maps else set()
    if map_symbols & set(inc.output_names):
        raise BuildError(f"{where}: a --sampled controller schedules on measured outputs only, but "
                         f"its map uses the control input '{sorted(map_symbols & set(inc.output_names))[0]}'")
    table = VariableTable()
    measured = []
    for name in inc.input_names:
        ref = _reference_variable(table, plant, name, n_e, units)
        measured.append(dict(name=name, c_local=c_local(name, where), used=name in map_symbols,
                             **ref))
    law = ("u_prev + Ck(rho) v + Dk(rho) (e - e_prev), e = r - y" if inc.velocity
           else "Ck(rho) x + Dk(rho) (r - y)")
    _, controls = _measured_and_control_variables(table, measured, inc.output_names, units, starts, law)
    names = {m["name"]: m["c_local"] for m in measured}
    outputs, xk_start = _scheduling_and_state_variables(table, inc, measured, controller.state_labels(),
                                                        clipped=True)
    rho = [dict(name=out["name"], c_name=out["c_name"],
                expression=c_expression(out["map"], names, f"{where}: scheduling map of {out['name']}"))
           for out in outputs]
    fit = inc.fit
    index = multi_indices(n_rho, fit.degree)
    lower = [c_double(v) for v in np.atleast_1d(inc.lower)] or ["0.0"]
    upper = [c_double(v) for v in np.atleast_1d(inc.upper)] or ["0.0"]
    experiment = dict(experiment_of(plant), step=inc.step_size)
    form = ("velocity form on the difference operator" if inc.velocity else "discrete-time LPV "
            "controller dK")
    component = dict(
        title=f"{plant.name} {inc.design.name} controller (sampled-data design, h = {inc.step_size:g} s)",
        model_identifier=model_identifier(f"{plant.name}_{inc.design.name}_controller"),
        header_lines=controller_header_lines(
            controller, f"Component: sampled-data controller ({form}) for the plant '{plant.name}'",
            model_source or plant.source),
        description=(f"{plant.name} {inc.design.name} controller, sampled-data design at h = "
                     f"{inc.step_size:g} s (runs at that step only), preset {inc.preset}, gamma = "
                     f"{inc.gamma:.6g}; guarantee: {inc.guarantee.text()}"),
        experiment=experiment,
        identity={"model": plant.name, "modelSha256": plant.sha256,
                  "design": inc.design.name, "controllerSha256": inc.sha256},
        n_k=n_k, n_e=n_e, n_u=n_u, n_rho=n_rho, n_x=n_x, n_basis=len(index), degree=fit.degree,
        velocity=inc.velocity, h=c_double(inc.step_size),
        Ak=_c_stack(fit.coefficients["Ak"]), Bk=_c_stack(fit.coefficients["Bk"]),
        Ck=_c_stack(fit.coefficients["Ck"]), Dk=_c_stack(fit.coefficients["Dk"]),
        index="{" + ", ".join("{" + (", ".join(map(str, k)) if k else "0") + "}" for k in index) + "}",
        measured=measured, measured_used=any(m["used"] for m in measured), controls=controls,
        rho=rho, xk_start=xk_start, rho_lower=", ".join(lower), rho_upper=", ".join(upper),
        rho_names=", ".join(c_string(name) for name in inc.scheduling_names) or '""')
    return component, table


def generate_controller_sources(controller: RealizedController, plant: Plant, fmi_version: int = DEFAULT_FMI_VERSION,
                                model_source: str | None = None) -> FmuSources:
    """The controller FMU's sources, as its class renders them (controllers/)."""
    return class_of(controller).fmu_sources(controller, plant, fmi_version, model_source)


def zoh_kernel_files(n_x: int, n_e: int, *, prefix: str = "", real: str = "double",
                     real_header: str = "") -> dict[str, str]:
    """zoh.c and zoh.h: the exact zero-order-hold discretization for n_x states and n_e inputs
    (the same for every controller of this size). The C export renames them `<prefix>zoh.c/.h`,
    prefixes their functions and computes in its own type `real` (declared in `real_header`)."""
    header = f"{prefix}zoh.h"
    context = dict(n_x=int(n_x), n_e=int(n_e), generator_version=__version__, zoh_prefix=prefix,
                   zoh_header=header, real=real, zoh_real_header=real_header)
    return {f"{prefix}{name}": template(f"cores/{name}.j2").render(**context) for name in ("zoh.c", "zoh.h")}


def generate_gain_sources(fmi_version: int = DEFAULT_FMI_VERSION, name: str = "gain") -> FmuSources:
    """A trivial FMU y = k u through the same wrapper and build: the doStep-cost baseline."""
    table = VariableTable()
    table.add("k", causality="parameter", variability="tunable", initial="exact", start=1.0, description="gain")
    table.add("u", causality="input", variability="continuous", start=0.0, description="input")
    table.add("y", causality="output", variability="continuous", initial="calculated", dependencies=("u",),
              description="output k u")
    component = dict(title=f"{name} (trivial)", model_identifier=model_identifier(name),
                     header_lines=header_lines("Component: trivial gain y = k u (benchmark baseline)", None,
                                              module=__name__),
                     description="trivial gain y = k u, the benchmark's baseline", experiment={"start": 0.0, "stop": DEFAULT_STOP_TIME, "step": DEFAULT_STEP_SIZE})
    return render_kind("gain", component, table, fmi_version)


def _units_and_starts(plant: Plant) -> tuple[dict, dict]:
    """The unit of every plant input and output, and the start value of every output: h2 at
    the plant's start states, the value the plant FMU gives first (with 0 instead, a map
    like 1/sqrt(y) of a tank's level is not finite before the first input is set)."""
    units = {o.name: o.unit for o in plant.outputs}
    units.update({u.name: u.unit for u in plant.inputs})
    at_start = {x: s.start for x, s in zip(plant.x, plant.states)}
    starts = {}
    for o, h in zip(plant.outputs, plant.h2):
        try:
            value = float(sp.sympify(h).subs(at_start))
        except (TypeError, ValueError):         # not a real number there: keep the default
            value = o.start
        starts[o.name] = value if math.isfinite(value) else o.start
    return units, starts


def _scheduling_and_state_variables(table: VariableTable, inc, measured: list[dict], state_labels,
                                    *, clipped: bool) -> tuple[list[dict], list[dict]]:
    """Every controller FMU's scheduling outputs (raw values, each depending on the measured
    outputs its map reads), the clipping counter and the initial-state parameters, in this order
    (their value references). `clipped`: the controller clips rho to P (li2x does not: outside P
    the guarantee does not apply). Returns ({name, c_name, map} per rho, {c_name} per state)."""
    outputs = []
    for i, (name, expr) in enumerate(zip(inc.scheduling_names, inc.scheduling_maps)):
        deps = tuple(m["name"] for m in measured if m["name"] in symbol_names(expr))
        if set(inc.output_names) & symbol_names(expr):
            # a map of u = x^_k + D_k (r - y) reads every reference and measured input
            deps = tuple(n for m in measured for n in (m.get("r_name"), m["name"]) if n)
        box = f"[{inc.lower[i]:g}, {inc.upper[i]:g}]"
        note = (f"raw value; the controller uses it clipped to {box}" if clipped
                else f"outside {box} the guarantee does not apply")
        v = table.add(name, causality="output", variability="continuous", initial="calculated",
                      dependencies=deps, description=f"scheduling variable {name} = {expr} ({note})")
        outputs.append(dict(name=name, c_name=v.c_name, map=expr))
    table.add("rho_clipped", type="int32", causality="output", variability="discrete", initial="calculated",
              description="number of communication steps with a scheduling value outside its range")
    xk_start = []
    for i, label in enumerate(state_labels):
        v = table.add(controller_state_start_name(i), causality="parameter", variability="fixed",
                      initial="exact", start=0.0, description=f"initial controller state {label}")
        xk_start.append(dict(c_name=v.c_name))
    return outputs, xk_start


def _measured_and_control_variables(table: VariableTable, measured: list[dict], output_names,
                                    units: dict, starts: dict, law: str) -> tuple[tuple, list[dict]]:
    """The controller's measured inputs y (after its references r, already in `measured`) and its
    control outputs, which depend on every r and y; `law` describes u in the description. Returns
    (the names of r and y, the control outputs' template entries)."""
    for entry in measured:
        name = entry["name"]
        vy = table.add(name, causality="input", variability="continuous", start=float(starts.get(name, 0.0)),
                       unit=units.get(name, ""), description=f"measured output {name} of the plant")
        entry.update(y_c_name=vy.c_name, y_start=c_double(starts.get(name, 0.0)))
    input_names = tuple(m["r_name"] for m in measured if m["r_name"]) + tuple(m["name"] for m in measured)
    controls = []
    for name in output_names:
        v = table.add(name, causality="output", variability="continuous", initial="calculated",
                      unit=units.get(name, ""), dependencies=input_names,
                      description=f"control input {name} = {law}")
        controls.append(dict(name=name, c_name=v.c_name))
    return input_names, controls
