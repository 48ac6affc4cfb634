"""The design registry: every controller design the tool synthesizes, in one table.

A design fixes which LPV embedding the synthesis uses, how the synthesized dK(rho) is turned
into the controller that runs, and what the result guarantees. Adding a design is adding one
`Design` to `DESIGNS` (and its embedding form, if new, in `lpv/embedding.py`).

The second table, `CONTROLLER_CLASSES`, maps a controller class (`Design.structure`, a
controller object's `kind`) to the module of `generator/controllers/` that implements
`controllers.base.ControllerClass` for it. The stages below that package hold a class through
`class_for`, `class_of` and `class_of_json` alone: the module is imported by name on first use
(a plug-in table, as the public API's names are), so the dependency runs from the class down to
the stages and no stage imports a class.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from .controllers.base import ControllerClass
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
    #: the controller class (a key of CONTROLLER_CLASSES): 'lpv' (A_k(rho), ..., the change of
    #: variables of lmi.py), 'injection' (A_k, C_k constant, rho only in the gains on y:
    #: synthesis/injection.py) or 'lti' (one LTI controller for all of P)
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
    # one LTI H-infinity controller for all of P (controllers/lti.py): synthesized at a frozen
    # rho, its closed loop analysed over P with one Lyapunov matrix; the LPV designs' baseline.
    # An LTI controller is its own Gateaux derivative: gamma bounds the incremental L2 gain
    Design("lti", "LTI controller (baseline)", embedding="incremental", primal_realization=False,
           guarantee_kind="incremental_gain", incremental=True, color="#7E2F8E", structure="lti"),
)}

DESIGN_NAMES: tuple[str, ...] = tuple(DESIGNS)

#: controller class -> the module of generator/controllers/ whose CLASS implements it
CONTROLLER_CLASSES: dict[str, str] = {
    "lpv": "generator.controllers.lpv",
    "injection": "generator.controllers.injection",
    "sampled": "generator.controllers.sampled",
    "lti": "generator.controllers.lti",
}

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


def controller_class(name: str) -> ControllerClass:
    """The registered controller class called `name` (CONTROLLER_CLASSES)."""
    try:
        module = CONTROLLER_CLASSES[name]
    except (KeyError, TypeError):
        raise LpvFmuError(f"unknown controller class {name!r} (classes are "
                          f"{', '.join(CONTROLLER_CLASSES)})") from None
    return importlib.import_module(module).CLASS


def class_for(design: Design | str, sampled: bool = False) -> ControllerClass:
    """The class a synthesis of `design` yields (with sampled=True: the `--sampled` one).
    A class that has no `--sampled` variant is returned as is: its `sampled_class` is None and
    `sampled_refusal` says why (synthesis/design.py refuses before any work)."""
    design = design if isinstance(design, Design) else design_of(design)
    cls = controller_class(design.structure)
    if sampled and cls.sampled_class is not None:
        return controller_class(cls.sampled_class)
    return cls


def class_of(controller) -> ControllerClass:
    """The class of a synthesized or realized controller object (its `kind`)."""
    return controller_class(controller.kind)


def class_of_json(data: dict) -> ControllerClass:
    """The class of a controller JSON: `--sampled`'s flag, else the class of its design."""
    if data.get("sampled"):
        return controller_class("sampled")
    return controller_class(getattr(DESIGNS.get(str(data.get("design"))), "structure", "lpv"))


def input_scheduling_refusal(design: Design) -> str | None:
    """Why the controller of `design` cannot compute a scheduling map of its own control inputs
    u without an algebraic loop (None: it can): its class's rule
    (ControllerClass.input_scheduling_refusal). The loader applies it to every declared map
    before any synthesis (docs/guarantees.md)."""
    return class_for(design).input_scheduling_refusal(design)
