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
    instead of dK itself; guarantee: what an L2 gain gamma of the LPV closed loop means for the
    nonlinear closed loop; incremental: whether that guarantee is incremental (it then also
    holds around any reachable operating point, e.g. under a constant input disturbance).
    """

    name: str
    label: str
    embedding: str
    primal_realization: bool
    guarantee: str
    incremental: bool
    color: str
    #: the controller class: 'lpv' (A_k(rho), ..., the change of variables of lmi.py) or
    #: 'injection' (A_k, C_k constant, rho only in the gains on y: synthesis/injection.py)
    structure: str = "lpv"


DESIGNS: dict[str, Design] = {d.name: d for d in (
    Design("l2", r"$\mathcal{L}_2$ controller", embedding="primal", primal_realization=False,
           guarantee="L2 gain of the LPV closed loop (primal embedding)", incremental=False,
           color="#0072BD"),
    Design("li2", r"$\mathcal{L}_{i2}$ controller", embedding="incremental", primal_realization=True,
           guarantee="L2 gain of the incremental LPV closed loop, hence (paper Thm 1) incremental L2 "
                     "gain of the nonlinear closed loop while rho stays in P",
           incremental=True, color="#D95319"),
    # scheduled output injection (synthesis/injection.py): A_k, C_k constant, rho only in the
    # gains on y, so the controller that runs has exactly dK as its Gateaux derivative
    Design("li2x", r"$\mathcal{L}_{i2}$ controller, exact realization", embedding="incremental",
           primal_realization=False,
           guarantee="L2 gain of the incremental LPV closed loop with a controller whose Gateaux "
                     "derivative is exactly dK (scheduled output injection), hence (paper Thm 1) "
                     "incremental L2 gain of the nonlinear closed loop while rho stays in P",
           incremental=True, color="#77AC30", structure="injection"),
)}

DESIGN_NAMES: tuple[str, ...] = tuple(DESIGNS)


def design_of(name: str) -> Design:
    """The registered design called `name` (LpvFmuError naming the known ones otherwise)."""
    try:
        return DESIGNS[name]
    except KeyError:
        raise LpvFmuError(f"unknown design '{name}' (designs are {', '.join(DESIGN_NAMES)})") from None
