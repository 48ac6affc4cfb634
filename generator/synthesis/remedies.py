"""Remedies of a failed LMI synthesis: tried by the tool, in a bounded, stated order, before it
gives up (docs/weights.md, "When the synthesis fails").

A synthesis that succeeds runs exactly once, as before: remedies only run after a failure. Each
remedy changes one option of the failed synthesis (never one the user set: that choice stands)
and is tried alone, from the user's options, in this order, until one gives a controller that
passes its verification (design.py; a result whose verification fails counts as a failure):

numerical trouble of the solver (`SolverTroubleError`, the problem's conditioning):
    1. a coupling margin beta = 1.5 (keeps I - X Y away from singular);
    2. half the grid points per axis (fewer LMI blocks);
    3. a constant Lyapunov matrix (fewer decision variables; covers any rate of rho);
    4. the grid's corners only, 2 points per axis (most of P is then left to the verification).
an infeasible problem (`LmiInfeasibleError`, a certificate for those options):
    1. no coupling margin, beta = 1 (the margin tightens the LMIs);
    2. Y affine in rho, frozen rho (the least conservative Lyapunov choice), where a constant one
       was used with no rate bound.

At most MAX_REMEDIES syntheses follow the failed one. When one succeeds its options are the
result's (the guarantee text and the controller JSON say them) and a warning lists what each
tried remedy gave. When none does, the error says the first failure, what each remedy gave and
only the remedies not tried (an option the user set, a change of the model): never one that was
tried, so two messages cannot send the user from one to the other.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

from ..errors import LmiInfeasibleError, SolverTroubleError, SynthesisError
from ..lpv.genplant import GeneralizedPlant
from .lmi import SynthesisResult, synthesize
from .options import SynthesisOptions, default_grid_points
from .solvability import time_scales

#: the most syntheses tried after a failed one (each costs one synthesis' time)
MAX_REMEDIES = 4


#: the coupling margin of the first remedy for numerical trouble
REMEDY_COUPLING = 1.5


@dataclass(frozen=True)
class Remedy:
    """One change of the synthesis options: `field` = `value`, with why it may help."""

    field: str
    value: object
    why: str

    @property
    def setting(self) -> str:
        value = f"'{self.value}'" if isinstance(self.value, str) else f"{self.value:g}"
        return f"{self.field} = {value}"


@dataclass(frozen=True)
class Attempt:
    """A tried remedy and what it gave: a gamma, or the failure in a few words."""

    remedy: Remedy
    outcome: str
    succeeded: bool


def _outcome(exc: SynthesisError) -> str:
    if isinstance(exc, LmiInfeasibleError):
        return "infeasible"
    if isinstance(exc, SolverTroubleError):
        return exc.outcome
    return str(exc).split(": ", 1)[-1]


def _grid(options: SynthesisOptions, n_rho: int) -> int:
    return options.grid_points or default_grid_points(n_rho)


def candidate_remedies(error: SynthesisError, gp: GeneralizedPlant,
                       options: SynthesisOptions) -> list[Remedy]:
    """The remedies of the module docstring for this failure, in order, that change something
    (whether the user set the option is decided by the caller)."""
    out = []
    if isinstance(error, SolverTroubleError):
        if options.coupling < REMEDY_COUPLING:
            out.append(Remedy("coupling", REMEDY_COUPLING, "a coupling margin"))
        if options.points == "grid":
            per_axis = _grid(options, gp.n_rho)
            half = max(2, per_axis // 2)
            if half < per_axis:
                out.append(Remedy("grid_points", half, "half the grid points"))
        if options.lyapunov != "constant":
            out.append(Remedy("lyapunov", "constant", "a constant Lyapunov matrix"))
        if options.points == "grid" and 2 < max(2, _grid(options, gp.n_rho) // 2):
            out.append(Remedy("grid_points", 2, "the grid's corners only"))
    elif isinstance(error, LmiInfeasibleError):
        if options.coupling > 1.0:
            out.append(Remedy("coupling", 1.0, "no coupling margin"))
        if options.lyapunov == "constant" and options.rate_bound == 0.0:
            out.append(Remedy("lyapunov", "affine_y", "Y affine in rho, frozen rho"))
    return out


def model_remedies(error: SynthesisError, gp: GeneralizedPlant) -> list[str]:
    """What only a change of the model file can try (never tried by the tool)."""
    if isinstance(error, LmiInfeasibleError):
        return ["weights that ask for less (a lower bandwidth, or W1's dc_gain; docs/weights.md)",
                "a smaller scheduling range"]
    sched = gp.lpv.scheduling
    slow, fast = time_scales(gp, 0.5 * (sched.lower + sched.upper))
    return [f"weights whose poles span fewer decades (the generalized plant's time scales span "
            f"{slow:.2g} to {fast:.2g} rad/s; docs/weights.md)", "a smaller scheduling range"]


def _accept_any(result: SynthesisResult):
    return result, None


def synthesize_with_remedies(gp: GeneralizedPlant, options: SynthesisOptions,
                             fixed: frozenset[str] = frozenset(), accept=_accept_any
                             ) -> tuple[SynthesisResult, object, tuple[Attempt, ...]]:
    """`lmi.synthesize`, and after a failure the remedies of the module docstring.

    Parameters
    ----------
    gp : GeneralizedPlant
    options : SynthesisOptions
        The options asked for (a preset with the user's overrides).
    fixed : frozenset of str
        The options the user set: no remedy changes them.
    accept : callable
        accept(result) -> (value, problem): what a result becomes (design.py: the realized,
        verified controller) and why it is refused (None: accepted). A remedy's result counts
        only when accepted: a remedy "works" when its controller passes its verification. The
        first synthesis' result is taken as it is, as without remedies.

    Returns
    -------
    (SynthesisResult, value, tuple of Attempt)
        The result (with the options that gave it), what `accept` made of it, and the remedies
        tried (empty when the first synthesis succeeded). A remedy that works is also reported
        by a RuntimeWarning.

    Raises
    ------
    SynthesisError
        The first failure's type, when no remedy gives a controller: its diagnosis, each tried
        remedy with its outcome, and the remedies not tried.
    """
    try:
        result = synthesize(gp, options)
    except (SolverTroubleError, LmiInfeasibleError) as exc:
        first = exc
    else:
        return result, accept(result)[0], ()
    candidates = candidate_remedies(first, gp, options)
    tried = [r for r in candidates if r.field not in fixed][:MAX_REMEDIES]
    attempts = []
    for remedy in tried:
        try:
            result = synthesize(gp, replace(options, **{remedy.field: remedy.value}))
        except SynthesisError as exc:
            attempts.append(Attempt(remedy, _outcome(exc), False))
            continue
        result = replace(result, remedies=tuple(
            f"{a.remedy.setting} -> {a.outcome}" for a in attempts) + (
            f"{remedy.setting} -> gamma = {result.gamma:.4g} (used)",))
        value, problem = accept(result)
        if problem:
            attempts.append(Attempt(remedy, f"gamma = {result.gamma:.4g}, but {problem}", False))
            continue
        attempts.append(Attempt(remedy, f"gamma = {result.gamma:.4g}", True))
        warnings.warn(
            f"design '{gp.design.name}': the synthesis with {_options_text(options, gp.n_rho)} failed "
            f"({_outcome(first)}); tried {_attempts_text(attempts)}: the controller uses "
            f"{remedy.setting}", RuntimeWarning, stacklevel=2)
        return result, value, tuple(attempts)
    untried = [f"{r.setting} ({r.why}; not tried: "
               f"{'you set ' + r.field if r.field in fixed else 'beyond the remedies bound'})"
               for r in candidates if r not in tried]
    untried += model_remedies(first, gp)
    diagnosis = first.diagnosis if isinstance(first, SolverTroubleError) else (
        f"design '{gp.design.name}': the LMI problem is infeasible with {_options_text(options, gp.n_rho)}")
    done = (f"; tried {_attempts_text(attempts)}, none gave a controller" if attempts
            else "; no remedy left for the tool to try")
    raise type(first)(f"{diagnosis}{done}; still to try: " + "; ".join(untried))


def _options_text(options: SynthesisOptions, n_rho: int) -> str:
    grid = f"grid_points {_grid(options, n_rho)}" if options.points == "grid" else \
        "points 'vertices'"
    return f"coupling {options.coupling:g}, {grid}, lyapunov '{options.lyapunov}'"


def _attempts_text(attempts) -> str:
    return ", ".join(f"{a.remedy.setting} -> {a.outcome}" for a in attempts)
