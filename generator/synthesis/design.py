"""One design end to end: plant -> embedding -> generalized plant -> LMIs -> dK(rho) ->
realized controller -> verification."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from ..designs import DEFAULT_DESIGN, DESIGNS, Design
from ..errors import SampledOptionError, SynthesisError, see_docs
from ..lpv.embedding import control_offset, resolve_design
from ..lpv.genplant import GeneralizedPlant, generalized_plant
from ..model.experiment import DEFAULT_STEP_SIZE
from ..model.plant import ANTI_WINDUP_MEANING, Plant
from .injection import RealizedInjection, build_injection_controller, integrable_channels
from .lmi import SynthesisResult, build_controller
from .options import DEFAULT_PRESET, default_grid_points, preset_options
from .realization import IncrementalController, RealizedController, realize
from .remedies import synthesize_with_remedies
from .sampled import build_sampled_controller, verify_sampled, with_sampled_verification
from .verify import Verification, verify


def _design_injection(plant, gp, options, design, preset, check, t0, channels, step_size):
    """li2x: scheduled output injection (injection.py)."""
    try:
        inc, realized = build_injection_controller(plant, gp, options, channels, design=design,
                                                   preset=preset)
    except SynthesisError as exc:
        raise type(exc)(f"{plant.source}: {exc}") from None
    t1 = time.perf_counter()
    ver = verify(gp, realized, step_size) if check else None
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


#: the designs `--sampled` synthesizes (the 'lpv' controller class: lmi.py's change of variables)
SAMPLED_DESIGNS = tuple(name for name, d in DESIGNS.items() if d.structure == "lpv")

#: why li2x has no `--sampled` (docs/li2x.md, "Not done")
LI2X_SAMPLED_REASON = (
    "its exact realization needs the plant's rho-dependence in the column of y alone, and the "
    "lifted plant e^{A(rho) h} spreads it over every column, so the exact cancellation of li2x "
    "breaks (docs/li2x.md); use --design li2 --sampled")


def check_sampled(design: Design, step_size, overrides: dict) -> float:
    """The step h of a `--sampled` synthesis, or SampledOptionError naming the option."""
    if design.structure == "injection":
        raise SampledOptionError("sampled", see_docs(f"design {design.name} cannot be synthesized for "
                                                     f"the sampled-data loop: {LI2X_SAMPLED_REASON}",
                                                     "sampled"))
    if step_size is None:
        raise SampledOptionError("step_size", "--sampled needs the FMU's step size: the model has "
                                 "no [experiment] step_size and none was given")
    if isinstance(step_size, bool) or not isinstance(step_size, (int, float)) or \
            not (math.isfinite(step_size) and step_size > 0):
        raise SampledOptionError("step_size", f"--sampled needs a positive, finite step size, got "
                                 f"{step_size!r}")
    if overrides.get("lyapunov") not in (None, "constant"):
        raise SampledOptionError("lyapunov", f"--sampled uses a constant Lyapunov matrix (any "
                                 f"rate of rho_n); got '{overrides['lyapunov']}'")
    if overrides.get("rate_bound"):
        raise SampledOptionError("rate_bound", "--sampled covers any rate of rho_n (constant "
                                 "Lyapunov matrix): a rate bound does not apply")
    if overrides.get("points") not in (None, "grid"):
        raise SampledOptionError("points", "--sampled imposes the LMIs on a grid of P (the lifted "
                                 "plant is not affine in rho: the vertices do not cover P)")
    return float(step_size)


def unsupported(plant: Plant, design: Design, *, sampled: bool = False) -> list[str]:
    """Every reason the model's features and the options rule out `design`, each naming the
    model file's field and the change that fixes it (empty: supported). Checked before any
    synthesis: a refusal after the LMIs of every design costs the user their time for nothing."""
    reasons = []
    for name, lim in plant.input_limits.items():
        key = "max" if math.isfinite(lim.max) else "min"
        where = f"{plant.source}: field 'inputs.{name}.{key}'"
        if design.structure == "injection":
            reasons.append(f"{where}: actuator limits are implemented for the l2 and li2 controllers, "
                           f"not for {design.name} (its exact realization keeps the plant's "
                           f"nonlinearity in the controller; no anti-windup law keeps that exact "
                           f"while u is held at a limit); fix: --design li2, or remove the limits "
                           f"of [inputs.{name}]")
        elif sampled:
            reasons.append(f"{where}: actuator limits are not implemented for a --sampled "
                           f"controller; fix: leave out --sampled, or remove the limits of "
                           f"[inputs.{name}]")
    return reasons


def check_supported(plant: Plant, designs: Sequence[str | Design], *, sampled: bool = False) -> None:
    """SynthesisError with every reason of `unsupported` for `designs`, before anything runs."""
    reasons = []
    for d in designs:
        design = d if isinstance(d, Design) else resolve_design(plant, d)[0]
        reasons += [r for r in unsupported(plant, design, sampled=sampled) if r not in reasons]
    if reasons:
        raise SynthesisError("; ".join(reasons))


def _design_sampled(plant, design, declaration, preset, overrides, check, t0, h):
    """`--sampled` (sampled.py): the lifted plant's discrete LMIs, the velocity form."""
    gp = generalized_plant(plant, design, declaration)
    options = preset_options(preset, **{**overrides, "lyapunov": "constant", "rate_bound": 0.0,
                                        "points": "grid"})
    options.validate(gp.n_rho)
    guarantee = options.guarantee(design, gp.n_rho).for_sampled(h)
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
    result = SynthesisResult(inc.gamma, options, None, lmi_grid, f"{s.status} after {s.iterations} iterations "
                             f"(discrete-time LMIs on {s.grid} points, delta form, h = {h:g} s; "
                             f"fit degree {s.fit_degree}, {s.fit_error:.2g} rel)",
                             s.solve_time, s.setup_time, iterations=s.iterations,
                             formulation="sampled")
    return inc, realized, DesignReport(design, preset, gp, result, ver, t1 - t0, t2 - t1)


@dataclass(frozen=True, eq=False)
class DesignReport:
    """How a design was obtained: its generalized plant, the LMI solution, the verification, timings."""

    design: Design
    preset: str
    generalized_plant: GeneralizedPlant
    synthesis: SynthesisResult
    verification: Verification | None
    synthesis_time: float       # wall time of embedding + generalized plant + LMIs
    verification_time: float


def with_verification(inc: IncrementalController, verification: Verification
                      ) -> tuple[IncrementalController, RealizedController]:
    """The controller whose guarantee record carries the verification's sampled-data figure."""
    run = RealizedInjection if inc.design.structure == "injection" else realize
    if verification.sampled is None:
        return inc, run(inc)
    inc = replace(inc, guarantee=inc.guarantee.with_sampled(verification.sampled))
    return inc, run(inc)


def limits_text(plant: Plant, design: Design) -> str:
    """The model's actuator limits in words, with the law the controller of `design` applies
    and what it does, e.g. 'u <= 8 N, anti-windup back_calculation (the class's default: ...)'."""
    parts = []
    for name, lim in plant.input_limits.items():
        unit = next((f" {v.unit}" for v in plant.inputs if v.name == name and v.unit), "")
        lo, hi = math.isfinite(lim.min), math.isfinite(lim.max)
        bound = (f"{lim.min:g}{unit} <= {name} <= {lim.max:g}{unit}" if lo and hi else
                 f"{name} <= {lim.max:g}{unit}" if hi else f"{name} >= {lim.min:g}{unit}")
        if lim.rate_max:
            bound += f", |d{name}/dt| <= {lim.rate_max:g}"
        law = lim.law(design)
        origin = "" if lim.anti_windup else f"the {design.name} default: "
        tt = f", T_t = {lim.tracking_time:g} s" if law == "back_calculation" else ""
        parts.append(f"{bound}, anti-windup {law} ({origin}{ANTI_WINDUP_MEANING[law]}{tt})")
    return "; ".join(parts)


def design_controller(plant: Plant, design: str | Design = DEFAULT_DESIGN, preset: str = DEFAULT_PRESET, *,
                      check: bool = True, step_size: float | None = None,
                      advice_steps: Sequence[float] | None = None, sampled: bool = False,
                      **overrides) -> tuple[IncrementalController, RealizedController, DesignReport]:
    """Synthesize, realize and (with check=True) verify the controller of `design`.

    Parameters
    ----------
    plant : Plant
        The model (`generator.load_model`).
    design : str or Design
        A registered design (`generator.designs.DESIGNS`, e.g. 'l2' or 'li2') that the model
        declares; resolved here, once, to the `Design` and the model's declaration of it.
    preset : str
        'default' or 'paper' (`generator.synthesis.lmi.PRESETS`).
    check : bool
        Verify the controller on a fine grid (`generator.synthesis.verify.verify`).
    step_size : float
        The FMU's communication step h of the sampled-data figure (default: the model
        experiment's default, 1 ms); the figure joins the guarantee record. With sampled=True
        the step the controller is synthesized for (required: no default).
    advice_steps : sequence of float
        The step sizes of the step-size advice (default `guarantee.ADVICE_STEPS`: 1 ms, 0.3 ms,
        0.1 ms, 30 us); each must be positive.
    sampled : bool
        Synthesize for the sampled-data loop at `step_size` (synthesis/sampled.py: the lifted
        plant, discrete-time LMIs, the velocity form on the difference operator); l2 and li2.
    **overrides
        Fields of the preset's SynthesisOptions to replace (lyapunov, rate_bound, points,
        grid_points, coupling); None leaves a field as the preset has it. After a failed LMI
        solve (designs l2, li2) the remedies of `synthesis.remedies` vary the fields not given
        here, in a stated order, and a remedy counts only when its controller passes the
        verification (with check=False: when its LMIs are solved).

    Returns
    -------
    (IncrementalController, RealizedController, DesignReport)

    Examples
    --------
    >>> from generator import builtin_model, design_controller
    >>> inc, realized, report = design_controller(builtin_model(), "li2")  # doctest: +SKIP
    >>> report.verification.passed  # doctest: +SKIP
    True
    """
    t0 = time.perf_counter()
    design, declaration = resolve_design(plant, design)
    check_supported(plant, [design], sampled=sampled)
    if sampled:
        if np.any(control_offset(plant, design)):
            raise SampledOptionError("sampled", f"{plant.source}: field 'model.operating_point': "
                                     f"the sampled-data controller has no output offset u* yet: "
                                     f"synthesize '{design.name}' about the operating point "
                                     f"without --sampled")
        h = check_sampled(design, step_size, overrides)
        on_inputs = sorted({s.name for v in declaration.scheduling for s in v.map.free_symbols
                            if s in plant.u})
        if on_inputs:
            # its difference-equation core schedules on y only; refused before the synthesis
            raise SampledOptionError("sampled", f"{plant.source}: design {design.name}'s scheduling "
                                     f"uses the control input {on_inputs[0]}: a --sampled controller "
                                     f"schedules on measured outputs only")
        return _design_sampled(plant, design, declaration, preset, overrides, check, t0, h)
    options = preset_options(preset, **overrides)
    if design.structure == "injection":
        # the integrability of the scheduled gains first: it is a property of the model file
        channels = integrable_channels(plant, design, declaration)
        return _design_injection(plant, generalized_plant(plant, design, declaration), options,
                                 design, preset, check, t0, channels,
                                 DEFAULT_STEP_SIZE if step_size is None else step_size)
    gp = generalized_plant(plant, design, declaration)
    h = DEFAULT_STEP_SIZE if step_size is None else step_size
    timing = {}

    def finish(result):
        """The realized and (check=True) verified controller of a synthesis result; a remedy's
        result is refused when its verification fails."""
        inc = build_controller(gp, result, preset=preset,
                               input_names=[o.name for o in plant.outputs],
                               output_names=[v.name for v in plant.inputs])
        offset = control_offset(plant, design)
        if np.any(offset):
            inc = replace(inc, u_offset=tuple(float(v) for v in offset))
        if plant.input_limits:
            inc = replace(inc, guarantee=inc.guarantee.with_saturation(limits_text(plant, design)))
        realized = realize(inc)
        timing["t1"] = time.perf_counter()
        ver = verify(gp, realized, h, advice_steps=advice_steps) if check else None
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


def _design_task(plant: Plant, design: str, preset: str, kwargs: dict):
    """One design in a worker process of `design_controllers` (a module-level function: picklable)."""
    import warnings

    # a warning in the worker would be printed there, out of order: it comes back with the result
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = design_controller(plant, design, preset, **kwargs)
    return result, [(str(w.message), w.category) for w in caught]


def design_controllers(plant: Plant, designs: Sequence[str], preset: str = DEFAULT_PRESET, *,
                       workers: int | None = None, skip_unsupported: bool = False,
                       **kwargs) -> dict:
    """`design_controller` for each of `designs`: {design: (inc, realized, report)} in the order
    given, the same objects and numbers as one call after the other.

    With more than one design and `workers` != 1 (None: one per idle core, cores.idle_cores;
    at most one per design) the designs run in worker processes (forked: the imports are the
    parent's), the costlier
    class first (li2x's alternating LMIs): on the 2-core machine the three designs of the
    built-in Duffing take the time of li2x alone plus a little. A design's error is raised here
    as it was raised in the worker; its warnings are issued here, in the order of the designs.
    A design the model's features rule out (`unsupported`) is refused before any synthesis,
    with every reason; with `skip_unsupported` it is left out instead, with a warning."""
    import warnings

    from ..cores import WorkerPool, idle_cores

    designs = list(designs)
    if skip_unsupported:        # "every design the model declares": those that can run it
        kept = []
        for d in designs:
            reasons = unsupported(plant, resolve_design(plant, d)[0], sampled=bool(kwargs.get("sampled")))
            if reasons:
                warnings.warn(f"design {d} skipped: {'; '.join(reasons)}", stacklevel=2)
            else:
                kept.append(d)
        designs = kept or designs       # none left: refused below, with every reason
    check_supported(plant, designs, sampled=bool(kwargs.get("sampled")))   # every reason, at once
    workers = min(len(designs), idle_cores()) if workers is None else min(workers, len(designs))
    if workers <= 1:
        return {d: design_controller(plant, d, preset, **kwargs) for d in designs}
    costly = sorted(designs, key=lambda d: DESIGNS[d].structure != "injection"
                    if d in DESIGNS else True)
    with WorkerPool(workers) as pool:         # an interrupt kills the workers, never waits
        futures = {d: pool.submit(_design_task, plant, d, preset, kwargs) for d in costly}
        done = {}
        try:
            for d in designs:
                done[d] = futures[d].result()
        except BaseException:
            for f in futures.values():
                f.cancel()
            raise
    out = {}
    for d in designs:
        result, caught = done[d]
        for message, category in caught:
            warnings.warn(message, category, stacklevel=2)
        out[d] = result
    return out
