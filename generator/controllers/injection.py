"""The scheduled output-injection class (design li2x): A_k, C_k constant, rho only in the gains
on y, so the controller that runs has dK as its Gateaux derivative (synthesis/injection.py: the
alternating LMIs and the controller objects). Its FMU core is `cores/controller_injection.c.j2`,
its references experiment/reference_injection.py (+ its part of the compiled kernel)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..errors import SynthesisError
from ..synthesis.channels import integrable_channels
from .base import ControllerClass

# stage modules imported in the methods that need them (lpv.py says why)


class InjectionClass(ControllerClass):
    """li2x (module docstring)."""

    name = "injection"
    #: why li2x has no `--sampled` (docs/li2x.md, "Not done")
    sampled_refusal = (
        "its exact realization needs the plant's rho-dependence in the column of y alone, and the "
        "lifted plant e^{A(rho) h} spreads it over every column, so the exact cancellation of li2x "
        "breaks (docs/li2x.md); use --design li2 --sampled")
    # the alternating LMIs take several LPV solves: started first when designs run in parallel
    synthesis_cost = 2
    limits_refusal = ("actuator limits are implemented for the l2 and li2 controllers, not for "
                      "{design} (its exact realization keeps the plant's nonlinearity in the "
                      "controller; no anti-windup law keeps that exact while u is held at a "
                      "limit); fix: --design li2, or remove the limits of [inputs.{input}]")
    # A_k, C_k come from the alternating LMIs' own variables, no change of variables
    divides_by_i_minus_yx = False

    def export_refusal(self, kind):
        if kind in ("c", "mat"):
            return ("scheduled output injection (docs/li2x.md) is not supported by this export "
                    "yet; its FMU, the 'ssp' and 'container' exports and its controller JSON "
                    "carry it")
        return None

    def check_design(self, plant, design, declaration, step_size, overrides):
        # the integrability of the scheduled gains first: it is a property of the model file
        return integrable_channels(plant, design, declaration)

    def input_scheduling_refusal(self, design):
        # li2x: u = C_k x + D_r r + Phi_D(y), Phi_D the antiderivative of the scheduled gain on
        # c'y; a gain scheduled on u has no such antiderivative (docs/li2x.md)
        return (f"design '{design.name}' schedules only its gains on y and integrates them "
                f"(u = C_k x + D_r r + Phi_D(y)); a map of u has no antiderivative in y, so "
                f"its controller would not be the exact realization: schedule on outputs only")

    def design_fix(self, design):
        return (f"schedule each variable of design '{design.name}' on one output or one "
                f"combination c'y of the outputs (a map such as \"cos(y)\"), or use li2 "
                f"(the same embedding, any map; docs/li2x.md)")

    def design(self, plant, design, declaration, preset, overrides, *, checked, check, step_size,
               advice_steps, t0):
        from ..lpv.genplant import generalized_plant
        from ..model.experiment import DEFAULT_STEP_SIZE
        from ..synthesis.design import DesignReport, with_verification
        from ..synthesis.injection import build_injection_controller
        from ..synthesis.lmi import SynthesisResult
        from ..synthesis.options import preset_options
        options = preset_options(preset, **overrides)
        gp = generalized_plant(plant, design, declaration)
        try:
            inc, realized = build_injection_controller(plant, gp, options, checked, design=design,
                                                       preset=preset)
        except SynthesisError as exc:
            raise type(exc)(f"{plant.source}: {exc}") from None
        inc = replace(inc, guarantee=self.guarantee(design, options, gp.n_rho))
        realized = self.realize(inc)
        t1 = time.perf_counter()
        ver = self.verify(gp, realized, DEFAULT_STEP_SIZE if step_size is None else step_size) \
            if check else None
        if ver is not None:
            inc, realized = with_verification(inc, ver)
        t2 = time.perf_counter()
        s = inc.synthesis
        result = SynthesisResult(inc.gamma, options, None, gp.lpv.scheduling.vertices(),
                                 f"optimal after {s.iterations} alternating LMI steps (gamma "
                                 f"{s.gamma_lpv:.4g} -> {s.gamma:.4g})" if s.status == "optimal"
                                 else s.status, s.solve_time, 0.0, iterations=s.iterations,
                                 formulation="alternating")
        return inc, realized, DesignReport(design, preset, gp, result, ver, t1 - t0, t2 - t1)

    def guarantee(self, design, options, n_rho, checked=None):
        from ..synthesis.injection import injection_guarantee
        return injection_guarantee(design)

    def realize(self, incremental):
        from ..synthesis.injection import RealizedInjection
        return RealizedInjection(incremental)

    def verify(self, gp, realized, step_size, advice_steps=None):
        from ..synthesis.verify import verify_injection
        return verify_injection(gp, realized, step_size, advice_steps)

    def checks(self, ver):
        from ..synthesis.verify import injection_checks
        return injection_checks(ver)

    def frozen(self, controller, rho):
        # dK(rho) on [dr; dy] (K itself is LTI from v = [r; y; G(y)]: RealizedInjection.gains)
        return getattr(controller, "incremental", controller).matrices(rho)

    # code generation, JSON and reference modules where they are used (lpv.py says why)
    def frozen_inputs(self, controller):
        ys = tuple(getattr(controller, "incremental", controller).input_names)
        return tuple(f"r_{y}" if len(ys) > 1 else "r" for y in ys) + ys

    def frozen_plant(self, gp, controller, rho):
        # li2x reads [r; y]: the measurement of injection.measurement, D22 = 0
        from ..synthesis.injection import measurement
        P = dict(gp.at(rho))
        P["C2"], P["D21"] = measurement(gp)
        P["D22"] = np.zeros((P["C2"].shape[0], P["B2"].shape[1]))
        return P

    def fmu_sources(self, controller, plant, fmi_version, model_source):
        from ..fmu.codegen import render_component
        from ..fmu.controller_sources import injection_context, zoh_kernel_files
        component, table = injection_context(controller, plant, model_source)
        return render_component("controller_injection.c.j2", component, table, fmi_version,
                                shared_files=zoh_kernel_files(component["n_k"], component["n_v"]))

    def kernel_context(self, plant, controller):
        from ..experiment.reference_kernel import injection_context as kernel_injection_context
        return kernel_injection_context(plant, controller)

    def references(self, controller):
        from ..experiment import reference_injection
        return (reference_injection.sampled_data_reference,
                reference_injection.continuous_reference)

    def to_json(self, incremental, plant, gp, ver):
        from ..interop import controller_json
        return controller_json.injection_to_json(incremental, plant, gp, ver)

    def from_json(self, data, source):
        from ..interop import controller_json
        return controller_json.injection_from_json(data, source)

    def json_conditioning(self, data):
        if data.get("decision") is not None:     # the LPV start's decision data: the common rule
            return None
        # constant X, Y; its realization divides by nothing
        j = data.get("injection") or {}
        return {name: {"cond": float(np.linalg.cond(np.array(j[name], dtype=float))), "rho": None}
                for name in ("X", "Y") if name in j}

    def json_measurement(self, gp):
        # li2x reads [r; y]: its JSON stores the plant with that measurement
        from ..synthesis.injection import measurement
        return measurement(gp)

    def verdict_by_kind(self):
        return True


CLASS = InjectionClass()
