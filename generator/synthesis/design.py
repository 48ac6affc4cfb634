"""One design end to end: plant -> embedding -> generalized plant -> LMIs -> dK(rho) ->
realized controller -> verification."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Sequence

from ..designs import DEFAULT_DESIGN, DESIGNS, Design, class_for, class_of
from ..errors import SampledOptionError, SynthesisError
from ..lpv.embedding import resolve_design
from ..lpv.genplant import GeneralizedPlant
from ..model.plant import ANTI_WINDUP_MEANING, Plant
from .lmi import SynthesisResult
from .options import DEFAULT_PRESET
from .realization import IncrementalController, RealizedController
from .verify import Verification


def sampled_designs() -> tuple[str, ...]:
    """The designs `--sampled` synthesizes: those whose class has a sampled variant."""
    return tuple(name for name, d in DESIGNS.items() if class_for(d).sampled_class is not None)


def __getattr__(name: str):
    # SAMPLED_DESIGNS asks the classes, which import this module: computed on first use
    if name == "SAMPLED_DESIGNS":
        return sampled_designs()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def check_sampled(design: Design, step_size, overrides: dict) -> float:
    """The step h of a `--sampled` synthesis, or SampledOptionError naming the option: the
    design's class must have a sampled variant (else its reason), the step must be given."""
    refuse_sampled(design)
    return class_for(design, sampled=True).check_design(None, design, None, step_size, overrides)


def unsupported(plant: Plant, design: Design, *, sampled: bool = False) -> list[str]:
    """Every reason the model's features and the options rule out `design` with its class
    (sampled=True: the `--sampled` class), each naming the model file's field and the change
    that fixes it (empty: supported). Checked before any synthesis: a refusal after the LMIs of
    every design costs the user their time for nothing."""
    cls = class_for(design, sampled)
    reasons = []
    for name, lim in plant.input_limits.items():
        if cls.limits_refusal:
            key = "max" if math.isfinite(lim.max) else "min"
            reasons.append(f"{plant.source}: field 'inputs.{name}.{key}': "
                           + cls.limits_refusal.format(design=design.name, input=name))
    return reasons


def check_supported(plant: Plant, designs: Sequence[str | Design], *, sampled: bool = False) -> None:
    """SynthesisError with every reason of `unsupported` for `designs`, before anything runs."""
    reasons = []
    for d in designs:
        design = d if isinstance(d, Design) else resolve_design(plant, d)[0]
        reasons += [r for r in unsupported(plant, design, sampled=sampled) if r not in reasons]
    if reasons:
        raise SynthesisError("; ".join(reasons))


def refuse_sampled(design: Design) -> None:
    """SampledOptionError with the class's reason when `design` has no `--sampled` variant."""
    cls = class_for(design)
    if cls.sampled_class is None:
        raise SampledOptionError("sampled", f"design {design.name} cannot be synthesized for the "
                                 f"sampled-data loop: {cls.sampled_refusal}")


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

    def __repr__(self) -> str:
        verdict = "not verified" if self.verification is None else (
            "verification passed" if self.verification.passed else "verification FAILED")
        lines = [f"DesignReport of {self.design} (preset {self.preset}): gamma = "
                 f"{self.synthesis.gamma:.6g}, {verdict}",
                 f"  synthesis       {self.synthesis.status}",
                 f"  time            synthesis {self.synthesis_time:.2f} s, verification "
                 f"{self.verification_time:.2f} s",
                 "  fields          generalized_plant, synthesis, verification"]
        return "\n".join(line if len(line) <= 100 else line[:97] + "..." for line in lines)


def with_verification(inc: IncrementalController, verification: Verification
                      ) -> tuple[IncrementalController, RealizedController]:
    """The controller whose guarantee record carries the verification's sampled-data figure."""
    run = class_of(inc).realize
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
    # every refusal of the class (an unsupported option, a model it cannot take) before any work
    if sampled:
        refuse_sampled(design)
    cls = class_for(design, sampled)
    check_supported(plant, [design], sampled=sampled)
    checked = cls.check_design(plant, design, declaration, step_size, overrides)
    return cls.design(plant, design, declaration, preset, overrides, checked=checked, check=check,
                      step_size=step_size, advice_steps=advice_steps, t0=t0)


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
    costly = sorted(designs, key=lambda d: -class_for(d).synthesis_cost if d in DESIGNS else -1)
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
