"""The design registry: every controller design the tool synthesizes, in one table.

A design fixes which LPV embedding the synthesis uses, how the synthesized dK(rho) is turned
into the controller that runs, and what the result guarantees. Adding a design is adding one
`Design` to `DESIGNS` (and its embedding form, if new, in `lpv/embedding.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import LpvFmuError


@dataclass(frozen=True)
class Design:
    """One controller design of the paper.

    name: the key in model files, file names and the CLI; embedding: 'primal' (the plant
    itself, factorized) or 'incremental' (its Jacobians); primal_realization: the controller that
    runs is the primal form K of dK (paper eq. for K, states x~_k, x^_k, integral action)
    instead of dK itself; guarantee_kind: what an L2 gain gamma of the LPV closed loop means for
    the loop that runs ('l2_gain', 'velocity_gain' or 'incremental_gain'; every guarantee text is
    generated from it by `synthesis/guarantee.py`, never from the design's name); incremental:
    the design works on the incremental form (its controller integrates: constant disturbances
    are rejected -- an experimental property of the realization, not a guarantee).
    """

    name: str
    label: str
    embedding: str
    primal_realization: bool
    guarantee_kind: str
    incremental: bool
    color: str
    #: the controller class: 'lpv' (A_k(rho), ..., the change of variables of lmi.py) or
    #: 'injection' (A_k, C_k constant, rho only in the gains on y: synthesis/injection.py)
    structure: str = "lpv"
    #: the anti-windup law of an actuator limit whose model gives none (model/plant.py
    #: ANTI_WINDUP): the best of examples/anti_windup.py --sweep for this class
    #: (docs/model_reference.md, "Which law")
    default_anti_windup: str = "none"

    def __str__(self) -> str:
        # a design reads as its name wherever it is printed (file names, messages, C comments)
        return self.name

    @property
    def legend(self) -> str:
        """How figures and reports name the design: its name first (what the user types),
        then the registry's label, e.g. 'li2x (Li2 controller, exact realization)'."""
        return f"{self.name} ({self.label})"


DESIGNS: dict[str, Design] = {d.name: d for d in (
    Design("l2", "L2 controller", embedding="primal", primal_realization=False,
           guarantee_kind="l2_gain", incremental=False,
           # the sweep and the examples: the modal clamp settled in all eight cases (the six
           # Duffing ones, where it overshoots more than none, and the disk example's two, where
           # none does not settle with the 0.2 N m disturbance); back-calculation diverged in three
           color="#0072BD", default_anti_windup="clamp"),
    Design("li2", "Li2 controller", embedding="incremental", primal_realization=True,
           # the paper's primal realization K: its Gateaux derivative is not dK, so gamma bounds
           # the velocity gain, not the incremental one (synthesis/guarantee.py)
           guarantee_kind="velocity_gain", incremental=True, color="#D95319",
           # the sweep: overshoots least in 5 of 6 Duffing cases and never spins the disk; clamp
           # holds x^_k through the rise but not the fall it commands after (wrong-way swings)
           default_anti_windup="back_calculation"),
    # scheduled output injection (synthesis/injection.py): A_k, C_k constant, rho only in the
    # gains on y, so the controller that runs has exactly dK as its Gateaux derivative and
    # gamma bounds the incremental L2 gain (paper Thm 1 without the gap of issue 16)
    Design("li2x", "Li2 controller, exact realization", embedding="incremental",
           primal_realization=False, guarantee_kind="incremental_gain", incremental=True,
           color="#77AC30", structure="injection"),
)}

DESIGN_NAMES: tuple[str, ...] = tuple(DESIGNS)

#: the design the CLI and the API build when none is named
DEFAULT_DESIGN = "li2"


def design_of(name: str, where: str | None = None) -> Design:
    """The registered design called `name`: a name is resolved once, where it enters (the API,
    a controller file), and the `Design` is passed on. LpvFmuError naming the known ones
    otherwise, prefixed by `where` (the file and field it was read from)."""
    try:
        return DESIGNS[name]
    except (KeyError, TypeError):
        prefix = f"{where}: " if where else ""
        raise LpvFmuError(f"{prefix}unknown design {name!r} (designs are {', '.join(DESIGN_NAMES)})") from None


def input_scheduling_refusal(design: Design) -> str | None:
    """Why the controller of `design` cannot compute a scheduling map of its own control inputs
    u without an algebraic loop (None: it can). The one place this rule is written; the loader
    applies it to every declared map before any synthesis (docs/guarantees.md)."""
    if design.structure == "injection":
        # li2x: u = C_k x + D_r r + Phi_D(y), Phi_D the antiderivative of the scheduled gain on
        # c'y; a gain scheduled on u has no such antiderivative (docs/li2x.md)
        return (f"design '{design.name}' schedules only its gains on y and integrates them "
                f"(u = C_k x + D_r r + Phi_D(y)); a map of u has no antiderivative in y, so "
                f"its controller would not be the exact realization: schedule on outputs only")
    if design.primal_realization:
        # li2: u = x^_k + D_k e with D_k constant; rho enters A_k, C_k only, so the FMU forms u
        # first and then rho(y, u) for the state's step
        return None
    return (f"design '{design.name}' outputs u = C_k(rho) x_k + D_k e, so a map of u would make "
            f"u depend on itself through rho (an algebraic loop): schedule on outputs only, or "
            f"use design 'li2'")
