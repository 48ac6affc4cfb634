"""The LPV change-of-variables class (designs l2 and li2): dK(rho) = (A_k(rho), B_k, C_k(rho),
D_k) from the LMIs of synthesis/lmi.py, run as dK itself (l2) or as the paper's primal
realization K (li2: synthesis/realization.py). Its FMU core is `cores/controller.c.j2`, its
references experiment/reference.py (+ the compiled kernel of reference_kernel.py)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..errors import SynthesisError
from .base import ControllerClass

# The stage modules a method needs are imported in it: asking the registry for a class (a plant
# check, a JSON reader) loads neither the LMI stack nor code generation nor the references.


class LpvClass(ControllerClass):
    """l2 and li2 (module docstring)."""

    name = "lpv"
    sampled_class = "sampled"

    def design(self, plant, design, declaration, preset, overrides, *, checked, check, step_size,
               advice_steps, t0):
        from ..lpv.embedding import control_offset
        from ..lpv.genplant import generalized_plant
        from ..model.experiment import DEFAULT_STEP_SIZE
        from ..synthesis.design import DesignReport, limits_text, with_verification
        from ..synthesis.lmi import build_controller
        from ..synthesis.options import preset_options
        from ..synthesis.remedies import synthesize_with_remedies
        options = preset_options(preset, **overrides)
        gp = generalized_plant(plant, design, declaration)
        h = DEFAULT_STEP_SIZE if step_size is None else step_size
        timing = {}

        def finish(result):
            """The realized and (check=True) verified controller of a synthesis result; a
            remedy's result is refused when its verification fails."""
            inc = build_controller(gp, result, preset=preset,
                                   input_names=[o.name for o in plant.outputs],
                                   output_names=[v.name for v in plant.inputs])
            offset = control_offset(plant, design)          # u* of an operating point (l2)
            if np.any(offset):
                inc = replace(inc, u_offset=tuple(float(v) for v in offset))
            guarantee = self.guarantee(design, result.options, gp.n_rho)
            if plant.input_limits:
                guarantee = guarantee.with_saturation(limits_text(plant, design))
            inc = replace(inc, guarantee=guarantee)
            realized = self.realize(inc)
            timing["t1"] = time.perf_counter()
            ver = self.verify(gp, realized, h, advice_steps=advice_steps) if check else None
            if ver is not None:
                inc, realized = with_verification(inc, ver)
            failed = [] if ver is None else [c.name for c in ver.checks() if c.state == "fail"]
            return (inc, realized, ver), (f"its verification failed ({'; '.join(failed)})"
                                          if failed else None)

        try:
            # remedies run only after a failure: a synthesis that succeeds is the one asked for
            result, (inc, realized, ver), _ = synthesize_with_remedies(
                gp, options, fixed=frozenset(k for k, v in overrides.items() if v is not None),
                accept=finish)
        except SynthesisError as exc:
            raise type(exc)(f"{plant.source}: {exc}") from None
        t1 = timing["t1"]
        t2 = time.perf_counter()
        return inc, realized, DesignReport(design, preset, gp, result, ver, t1 - t0, t2 - t1)

    def guarantee(self, design, options, n_rho, checked=None):
        return options.guarantee(design, n_rho)

    def input_scheduling_refusal(self, design):
        if design.primal_realization:
            # li2: u = x^_k + D_k e with D_k constant; rho enters A_k, C_k only, so the FMU forms
            # u first and then rho(y, u) for the state's step
            return None
        return (f"design '{design.name}' outputs u = C_k(rho) x_k + D_k e, so a map of u would "
                f"make u depend on itself through rho (an algebraic loop): schedule on outputs "
                f"only, or use design 'li2'")

    def realize(self, incremental):
        from ..synthesis.realization import realize
        return realize(incremental)

    def verify(self, gp, realized, step_size, advice_steps=None):
        from ..synthesis.verify import verify_lpv
        return verify_lpv(gp, realized, step_size, advice_steps)

    def checks(self, ver):
        from ..synthesis.verify import lpv_checks
        return lpv_checks(ver)

    def frozen(self, controller, rho):
        return getattr(controller, "incremental", controller).matrices(rho)

    def fmu_sources(self, controller, plant, fmi_version, model_source):
        from ..fmu.codegen import render_component
        from ..fmu.controller_sources import controller_context, zoh_kernel_files
        component, table = controller_context(controller, plant, model_source)
        return render_component("controller.c.j2", component, table, fmi_version,
                                shared_files=zoh_kernel_files(component["n_x"], component["n_e"]))

    def c_library(self, realized, **options):
        # the FMU's arithmetic as a standalone C library (templates/export/)
        from ..interop import c_export
        return c_export.c_library_files(realized, **options)

    def references(self, controller):
        from ..experiment import reference as ref
        return ref.sampled_data_reference, ref.continuous_reference

    def to_json(self, incremental, plant, gp, ver):
        from ..interop import controller_json
        return controller_json.lpv_to_json(incremental, plant, gp, ver)

    def from_json(self, data, source):
        from ..interop import controller_json
        return controller_json.lpv_from_json(data, source)


CLASS = LpvClass()
