"""The controller FMU's sources (dK(rho) or its primal form K, exact ZOH kernel) and the trivial
gain FMU of the benchmarks, as template contexts.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .. import __version__
from ..errors import BuildError
from ..model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME
from ..model.names import controller_state_start_name, reference_input_name
from ..model.plant import Plant
from ..synthesis.realization import RealizedController
from .codegen import (
    FmuSources,
    VariableTable,
    experiment_of,
    header_lines,
    render_component,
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


def controller_generated_names(measured_outputs: Sequence[str], n_states: int) -> dict[str, str]:
    """The controller FMU's variables the generator adds (name -> what it is); no measured
    output, control input or scheduling variable may equal one of them."""
    names = {"time": "independent variable", "rho_clipped": "clipping counter output"}
    names.update({reference_input_name(y, len(measured_outputs)): f"reference input for {y}" for y in measured_outputs})
    names.update({controller_state_start_name(i): "initial controller state parameter" for i in range(n_states)})
    return names


def _controller_variables(inc, plant: Plant, n_x: int, where: str, *, control_text: str,
                          rho_text: str, state_labels):
    """The controller FMU's variables (r, y per measured output, u, rho, rho_clipped, the
    initial states), the same for every controller core: (table, measured, controls, rho,
    xk_start) as template context."""
    n_e = len(inc.input_names)
    units = {o.name: o.unit for o in plant.outputs}
    units.update({u.name: u.unit for u in plant.inputs})
    starts = {o.name: o.start for o in plant.outputs}

    reject_clashes(where, [*inc.input_names, *inc.output_names, *inc.scheduling_names],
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
                      description=f"control input {name} = {control_text}")
        controls.append(dict(name=name, c_name=v.c_name))
    rho = []
    names = {m["name"]: m["c_local"] for m in measured}
    for i, (name, expr) in enumerate(zip(inc.scheduling_names, inc.scheduling_maps)):
        deps = tuple(m["name"] for m in measured if m["name"] in symbol_names(expr))
        v = table.add(name, causality="output", variability="continuous", initial="calculated",
                      dependencies=deps,
                      description=f"scheduling variable {name} = {expr} "
                                  + rho_text.format(lo=inc.lower[i], hi=inc.upper[i]))
        rho.append(dict(name=name, c_name=v.c_name,
                        expression=c_expression(expr, names, f"{where}: scheduling map of {name}")))
    table.add("rho_clipped", type="int32", causality="output", variability="discrete", initial="calculated",
              description="number of communication steps with a scheduling value outside its range")
    xk_start = []
    for i in range(n_x):
        v = table.add(controller_state_start_name(i), causality="parameter", variability="fixed", initial="exact", start=0.0,
                      description=f"initial controller state {state_labels[i]}")
        xk_start.append(dict(c_name=v.c_name))

    return table, measured, controls, rho, xk_start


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
    table, measured, controls, rho, xk_start = _controller_variables(
        inc, plant, n_x, where, control_text="C x + D (r - y)",
        rho_text="(raw value; the controller uses it clipped to [{lo:g}, {hi:g}])",
        state_labels=([f"x~_k[{i + 1}]" for i in range(inc.order)] + [f"x^_k[{i + 1}]" for i in range(n_u)]
                      if controller.primal_form else [f"x_k[{i + 1}]" for i in range(n_x)]))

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
        header_lines=header_lines(
            f"Component: {form} for the plant '{plant.name}'", model_source or plant.source,
            [f"Design: {inc.design}, preset: {inc.preset}, gamma = {c_double(inc.gamma)}",
             f"Guarantee: {inc.guarantee}",
             "Scheduling: " + ", ".join(f"{n} = {e} in [{lo:g}, {hi:g}]" for n, e, lo, hi in
                                        zip(inc.scheduling_names, inc.scheduling_maps, inc.lower, inc.upper))]),
        description=description, experiment=experiment_of(plant),
        n_k=n_k, n_e=n_e, n_u=n_u, n_rho=n_rho, n_x=n_x, primal_form=controller.primal_form,
        measured=measured, measured_used=any(m["used"] for m in measured), controls=controls, rho=rho,
        xk_start=xk_start, matrices=matrices, rho_lower=", ".join(lower), rho_upper=", ".join(upper),
        rho_names=", ".join(c_string(name) for name in inc.scheduling_names) or '""',
    )
    return component, table


def injection_context(controller, plant: Plant, model_source: str | None = None) -> tuple[dict, VariableTable]:
    """Template context and variables of the li2x controller FMU (synthesis/injection.py)."""
    inc = controller.incremental
    where = f"controller {inc.design}"
    n_k, n_e, n_u, n_rho = inc.order, len(inc.input_names), len(inc.output_names), inc.n_rho
    Ak, Bv, Ck, Dv = controller.gains()
    n_v = Bv.shape[1]
    table, measured, controls, rho, xk_start = _controller_variables(
        inc, plant, n_k, where, control_text="Ck x + Dv [r; y; G(y)]",
        rho_text="(raw value; outside [{lo:g}, {hi:g}] the guarantee does not apply)",
        state_labels=[f"x_k[{i + 1}]" for i in range(n_k)])
    names = {m["name"]: m["c_local"] for m in measured}
    channels = []
    used_g = set()
    for ch in inc.channels:
        used_g |= symbol_names(ch.antiderivative)
        channels.append(dict(expression=c_expression(ch.antiderivative, names,
                                                     f"{where}: antiderivative of {ch.name}"),
                             comment=f"G = int_0 {ch.name} d(c'y), c = {ch.direction.tolist()}"))
    for m in measured:
        m["used_g"] = m["name"] in used_g
    lower = [c_double(v) for v in np.atleast_1d(inc.lower)] or ["0.0"]
    upper = [c_double(v) for v in np.atleast_1d(inc.upper)] or ["0.0"]
    description = (f"{plant.name} {inc.design} controller, preset {inc.preset}, gamma = {inc.gamma:.6g}; "
                   f"guarantee: {inc.guarantee}")
    component = dict(
        title=f"{plant.name} {inc.design} controller",
        model_identifier=model_identifier(f"{plant.name}_{inc.design}_controller"),
        header_lines=header_lines(
            f"Component: scheduled output injection controller (li2x) for the plant '{plant.name}'",
            model_source or plant.source,
            [f"Design: {inc.design}, preset: {inc.preset}, gamma = {c_double(inc.gamma)}",
             f"Guarantee: {inc.guarantee}",
             "Scheduling: " + ", ".join(f"{n} = {e} in [{lo:g}, {hi:g}]" for n, e, lo, hi in
                                        zip(inc.scheduling_names, inc.scheduling_maps, inc.lower, inc.upper))]),
        description=description, experiment=experiment_of(plant),
        n_k=n_k, n_e=n_e, n_u=n_u, n_rho=n_rho, n_v=n_v,
        measured=measured, measured_used=any(m["used"] for m in measured), controls=controls, rho=rho,
        channels=channels, xk_start=xk_start,
        Ak=c_matrix(Ak), Bv=c_matrix(Bv), Ck=c_matrix(Ck), Dv=c_matrix(Dv),
        rho_lower=", ".join(lower), rho_upper=", ".join(upper),
        rho_names=", ".join(c_string(name) for name in inc.scheduling_names) or '""',
    )
    return component, table


def generate_controller_sources(controller: RealizedController, plant: Plant, fmi_version: int = 2,
                                model_source: str | None = None) -> FmuSources:
    if getattr(controller, "kind", None) == "injection":
        component, table = injection_context(controller, plant, model_source)
        return render_component("controller_injection.c.j2", component, table, fmi_version,
                                shared_files=zoh_kernel_files(component["n_k"], component["n_v"]))
    component, table = controller_context(controller, plant, model_source)
    return render_component("controller.c.j2", component, table, fmi_version,
                            shared_files=zoh_kernel_files(component["n_x"], component["n_e"]))


def zoh_kernel_files(n_x: int, n_e: int) -> dict[str, str]:
    """zoh.c and zoh.h: the exact zero-order-hold discretization for n_x states and n_e inputs
    (the same for every controller of this size)."""
    context = dict(n_x=int(n_x), n_e=int(n_e), generator_version=__version__)
    return {name: template(f"cores/{name}.j2").render(**context) for name in ("zoh.c", "zoh.h")}


def generate_gain_sources(fmi_version: int = 2, name: str = "gain") -> FmuSources:
    """A trivial FMU y = k u through the same wrapper and build: the doStep-cost baseline."""
    table = VariableTable()
    table.add("k", causality="parameter", variability="tunable", initial="exact", start=1.0, description="gain")
    table.add("u", causality="input", variability="continuous", start=0.0, description="input")
    table.add("y", causality="output", variability="continuous", initial="calculated", dependencies=("u",),
              description="output k u")
    component = dict(title=f"{name} (trivial)", model_identifier=model_identifier(name),
                     header_lines=header_lines("Component: trivial gain y = k u (benchmark baseline)", None),
                     description="trivial gain y = k u, the benchmark's baseline", experiment={"start": 0.0, "stop": DEFAULT_STOP_TIME, "step": DEFAULT_STEP_SIZE})
    return render_kind("gain", component, table, fmi_version)
