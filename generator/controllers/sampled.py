"""The lifted discrete-time class (`--sampled`, designs l2 and li2): discrete-time LMIs on the
plant lifted at the FMU's step h, the controller a Chebyshev-fitted difference equation
(synthesis/sampled.py). Its FMU core is `cores/controller_sampled.c.j2`, its reference
experiment/reference_sampled.py; it exists at its step h only (no continuous counterpart)."""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import CampaignError, SampledOptionError, SynthesisError, see_docs
from ..lpv.embedding import control_offset
from ..lpv.genplant import generalized_plant
from ..synthesis.design import DesignReport, limits_text
from ..synthesis.lmi import SynthesisResult
from ..synthesis.options import default_grid_points, preset_options
from ..synthesis.sampled import (
    RealizedSampled,
    build_sampled_controller,
    lifted_plant_at,
    verify_sampled,
    with_sampled_verification,
)
from .base import ControllerClass

#: why an export refuses a difference equation at its step h
_NOT_EXPORTED = ("a --sampled controller (a difference equation at its step h) is not exported "
                 "to {what} yet; its FMU and JSON carry it")


class SampledClass(ControllerClass):
    """`--sampled` (module docstring)."""

    name = "sampled"
    continuous = False
    limits_refusal = ("actuator limits are not implemented for a --sampled controller; fix: leave "
                      "out --sampled, or remove the limits of [inputs.{input}]")

    def export_refusal(self, kind):
        what = {"c": "C", "mat": ".mat"}.get(kind)
        return see_docs(_NOT_EXPORTED.format(what=what), "sampled") if what else None

    def check_design(self, plant, design, declaration, step_size, overrides):
        """The step h of a `--sampled` synthesis, or SampledOptionError naming the option."""
        if plant is not None and np.any(control_offset(plant, design)):
            raise SampledOptionError("sampled", f"{plant.source}: field 'model.operating_point': "
                                     f"the sampled-data controller has no output offset u* yet: "
                                     f"synthesize '{design.name}' about the operating point "
                                     f"without --sampled")
        if step_size is None:
            raise SampledOptionError("step_size", "--sampled needs the FMU's step size: the model "
                                     "has no [experiment] step_size and none was given")
        if isinstance(step_size, bool) or not isinstance(step_size, (int, float)) or \
                not (math.isfinite(step_size) and step_size > 0):
            raise SampledOptionError("step_size", f"--sampled needs a positive, finite step size, "
                                     f"got {step_size!r}")
        if overrides.get("lyapunov") not in (None, "constant"):
            raise SampledOptionError("lyapunov", f"--sampled uses a constant Lyapunov matrix (any "
                                     f"rate of rho_n); got '{overrides['lyapunov']}'")
        if overrides.get("rate_bound"):
            raise SampledOptionError("rate_bound", "--sampled covers any rate of rho_n (constant "
                                     "Lyapunov matrix): a rate bound does not apply")
        if overrides.get("points") not in (None, "grid"):
            raise SampledOptionError("points", "--sampled imposes the LMIs on a grid of P (the "
                                     "lifted plant is not affine in rho: the vertices do not "
                                     "cover P)")
        on_inputs = [] if declaration is None else sorted(
            {s.name for v in declaration.scheduling for s in v.map.free_symbols if s in plant.u})
        if on_inputs:
            # its difference-equation core schedules on y only; refused before the synthesis
            raise SampledOptionError("sampled", f"{plant.source}: design {design.name}'s scheduling "
                                     f"uses the control input {on_inputs[0]}: a --sampled "
                                     f"controller schedules on measured outputs only")
        return float(step_size)

    def design(self, plant, design, declaration, preset, overrides, *, checked, check, step_size,
               advice_steps, t0):
        h = checked
        gp = generalized_plant(plant, design, declaration)
        options = preset_options(preset, **{**overrides, "lyapunov": "constant", "rate_bound": 0.0,
                                            "points": "grid"})
        options.validate(gp.n_rho)
        guarantee = self.guarantee(design, options, gp.n_rho, h)
        if plant.input_limits:
            guarantee = guarantee.with_saturation(limits_text(plant, design))
        try:
            inc, realized = build_sampled_controller(
                gp, options, h, preset=preset, input_names=[o.name for o in plant.outputs],
                output_names=[v.name for v in plant.inputs], guarantee=guarantee)
        except SynthesisError as exc:
            raise type(exc)(f"{plant.source}: {exc}") from None
        t1 = time.perf_counter()
        ver = None
        if check:
            ver = verify_sampled(gp, realized)
            inc, realized, ver = with_sampled_verification(inc, ver)
        t2 = time.perf_counter()
        s = inc.synthesis
        lmi_grid = gp.lpv.scheduling.grid(options.grid_points or default_grid_points(gp.n_rho))
        result = SynthesisResult(inc.gamma, options, None, lmi_grid,
                                 f"{s.status} after {s.iterations} iterations "
                                 f"(discrete-time LMIs on {s.grid} points, delta form, h = {h:g} s; "
                                 f"fit degree {s.fit_degree}, {s.fit_error:.2g} rel)",
                                 s.solve_time, s.setup_time, iterations=s.iterations,
                                 formulation="sampled")
        return inc, realized, DesignReport(design, preset, gp, result, ver, t1 - t0, t2 - t1)

    def guarantee(self, design, options, n_rho, checked=None):
        # the LPV record of the same options, for the sampled-data loop at the step h (checked)
        return options.guarantee(design, n_rho).for_sampled(checked)

    def realize(self, incremental):
        return RealizedSampled(incremental)

    def verify(self, gp, realized, step_size, advice_steps=None):
        # the lifted LMIs at the design's own step: there is no other step to measure at
        return verify_sampled(gp, realized)

    def frozen(self, controller, rho):
        # the shift form x_k+ = A x_k + B e, u = C x_k + D e at rho (a discrete-time system)
        return getattr(controller, "incremental", controller).shift_matrices(rho)

    def frozen_plant(self, gp, controller, rho):
        # the lifted plant at the controller's step h (discrete time, with frozen)
        return lifted_plant_at(gp, rho, self.step_size(controller))

    def step_size(self, controller):
        return float(getattr(controller, "incremental", controller).step_size)

    # code generation, JSON and reference modules where they are used (lpv.py says why)
    def fmu_sources(self, controller, plant, fmi_version, model_source):
        from ..fmu.codegen import render_component
        from ..fmu.controller_sources import sampled_context
        component, table = sampled_context(controller, plant, model_source)
        return render_component("controller_sampled.c.j2", component, table, fmi_version)

    def references(self, controller):
        from ..experiment import reference_sampled
        return reference_sampled.sampled_data_reference, None

    def to_json(self, incremental, plant, gp, ver):
        from ..interop import controller_json
        return controller_json.sampled_to_json(incremental, plant, gp, ver)

    def from_json(self, data, source):
        from ..interop import controller_json
        return controller_json.sampled_from_json(data, source)

    def json_conditioning(self, data):
        # constant X, Y (synthesis/sampled.py)
        d = data.get("decision")
        X, Y = (np.array(d[k], dtype=float) for k in ("X", "Y"))
        return {name: {"cond": float(np.linalg.cond(M)), "rho": None}
                for name, M in (("I - YX", np.eye(len(X)) - Y @ X), ("X", X), ("Y", Y))}

    def check_json_plant(self, gp, data, path, plant):
        # the JSON stores the lifted plants (sampled.py)
        for sample in data.get("samples") or []:
            mine = lifted_plant_at(gp, np.asarray(sample["rho"], float), float(data["step_size"]))
            for k, v in sample["lifted_plant"].items():
                theirs = np.asarray(v, float).reshape(mine[k].shape)
                if not np.allclose(theirs, mine[k], rtol=1e-9, atol=1e-12):
                    raise CampaignError(f"{path}: its lifted plant '{k}' at rho = {sample['rho']} "
                                        f"differs from {plant.source}'s: regenerate the FMUs")
        return True

    def campaign_bounds(self, incremental, data):
        return sampled_design_peaks(incremental), sampled_design_bound(incremental)


def sampled_design_bound(inc) -> dict:
    """A `--sampled` design (synthesis/sampled.py): gamma itself bounds the held ratios at the
    design's step (any rate of rho_n); its verification's lifted norm at frozen rho beside it."""
    fig = inc.guarantee.sampled
    return {"h": float(inc.step_size), "max": float(inc.gamma), "sampled_design": True,
            "at_rho": list(fig.rho) if fig else None,
            "frozen_lifted_norm": float(fig.norm) if fig else None, "points": []}


def sampled_design_peaks(inc) -> dict:
    """The frozen-rho figure of a `--sampled` design: its lifted closed-loop norm (there is no
    continuous-time loop to take a frequency response of)."""
    fig = inc.guarantee.sampled
    return {"points": [], "max_peak": float(fig.norm) if fig else None,
            "max_peak_rho": list(fig.rho) if fig else None, "max_peak_rad_s": None}


CLASS = SampledClass()
