"""The options of the LMI synthesis: which Lyapunov block depends on rho, the rate bound, where the
LMIs are imposed, the coupling margin; their ranges (validated before any LMI work), the presets
and the guarantee record (guarantee.py) each combination gives.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, replace

from ..designs import Design
from ..errors import SynthesisError
from .guarantee import Guarantee, guarantee_of

LYAPUNOV_CHOICES = ("constant", "affine_x", "affine_y")


POINT_CHOICES = ("grid", "vertices")


#: bounds of the work of one synthesis: LMI points (grid points x rate vertices) and the bytes of
#: the LMI coefficient data (about 8 (variables) (LMI size)^2 per LMI)
MAX_LMI_POINTS = 1000


MAX_LMI_BYTES = 2e9


#: ranges of the numeric options (beyond them the problem data are meaningless or unsolvable)
MAX_RATE_BOUND = 1e6


MAX_COUPLING = 100.0


MAX_STRICTNESS = 1e-3


@dataclass(frozen=True)
class SynthesisOptions:
    """Formulation of the LMI problem; `guarantee()` says what the result guarantees."""

    lyapunov: str = "affine_y"   # which Lyapunov block is affine in rho
    rate_bound: float = 0.0      # nu, bound on |rho_dot_i| (used when a block is affine)
    points: str = "grid"         # LMIs on a grid of P, or on its vertices (+ multi-convexity)
    grid_points: int | None = None   # per scheduling axis (grid only); None: 11, 5, 3 for 1, 2, >= 3 axes
    coupling: float = 1.0        # beta in [X beta I; beta I Y] >= 0
    strictness: float = 1e-10    # LMI < -strictness * I (relative to the plant's scale)

    def validate(self, n_rho: int) -> None:
        """Raise SynthesisError for an option of the wrong type, out of range or not finite."""
        if self.lyapunov not in LYAPUNOV_CHOICES:
            raise SynthesisError(f"unknown lyapunov '{self.lyapunov}' (choose from {LYAPUNOV_CHOICES})")
        if self.points not in POINT_CHOICES:
            raise SynthesisError(f"unknown points '{self.points}' (choose from {POINT_CHOICES})")
        _check_real("rate bound nu", self.rate_bound)
        if self.rate_bound < 0:
            raise SynthesisError(f"rate bound nu must be >= 0, got {self.rate_bound}")
        if self.rate_bound > MAX_RATE_BOUND:
            raise SynthesisError(f"rate bound nu must be <= {MAX_RATE_BOUND:g}, got {self.rate_bound:g}")
        if self.lyapunov == "affine_y" and self.rate_bound > 0:
            raise SynthesisError(
                "lyapunov 'affine_y' supports nu = 0 only (with Y affine the controller would need "
                "rho_dot); use lyapunov 'affine_x' for a rate-bounded design")
        _check_real("coupling beta", self.coupling)
        if self.coupling < 1.0:
            raise SynthesisError(f"coupling beta must be >= 1, got {self.coupling}")
        if self.coupling > MAX_COUPLING:
            raise SynthesisError(f"coupling beta must be <= {MAX_COUPLING:g}, got {self.coupling:g}")
        _check_real("strictness", self.strictness)
        if not 0.0 <= self.strictness <= MAX_STRICTNESS:
            raise SynthesisError(f"strictness must be in [0, {MAX_STRICTNESS:g}], got {self.strictness:g}")
        if self.grid_points is not None:
            if isinstance(self.grid_points, bool) or not isinstance(self.grid_points, numbers.Integral):
                raise SynthesisError(f"grid_points must be an integer, got {self.grid_points!r}")
            if self.points == "grid" and self.grid_points < 2:
                raise SynthesisError(f"grid_points must be >= 2, got {self.grid_points}")
        if self.points == "grid":
            per_axis = self.grid_points or default_grid_points(n_rho)
            rates = 2 ** n_rho if self.rate_bound > 0 and self.lyapunov != "constant" else 1
            if per_axis ** n_rho * rates > MAX_LMI_POINTS:
                largest = int(math.floor((MAX_LMI_POINTS / rates) ** (1.0 / max(n_rho, 1)) + 1e-9))
                raise SynthesisError(
                    f"grid_points {per_axis} gives {per_axis}^{n_rho} x {rates} = "
                    f"{per_axis ** n_rho * rates} LMI points, more than the limit of "
                    f"{MAX_LMI_POINTS}: use grid_points <= {largest} for {n_rho} scheduling "
                    f"variable(s)")

    def guarantee(self, design: Design, n_rho: int = 1) -> Guarantee:
        """The record of what `design` synthesized with these options guarantees."""
        if self.points == "grid":
            where = (f"LMIs imposed on a {self.grid_points or default_grid_points(n_rho)}-point-"
                     f"per-axis grid of P (between grid points see the verification)")
        else:
            where = "LMIs imposed on the vertices of P" + (
                " with multi-convexity" if self.lyapunov != "constant" else "")
        return guarantee_of(design, asdict(self), where)


def _check_real(what: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SynthesisError(f"{what} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise SynthesisError(f"{what} must be finite, got {value}")


PRESETS = {
    # the paper's numbers (0.91 / 0.98): Y affine, X constant, frozen rho, 11-point grid
    "paper": SynthesisOptions(lyapunov="affine_y", rate_bound=0.0, points="grid", coupling=1.0),
    # for FMU generation: a coupling margin keeps I - X Y away from singular (slower controller poles)
    "default": SynthesisOptions(lyapunov="affine_y", rate_bound=0.0, points="grid", coupling=1.1),
}


#: the preset of `design_controller` and the CLI when none is named
DEFAULT_PRESET = "default"


def preset_options(preset: str, **overrides) -> SynthesisOptions:
    """The options of `preset` with the fields in `overrides` replaced (None keeps the preset's);
    synthesize() validates the values."""
    if preset not in PRESETS:
        raise SynthesisError(f"unknown preset '{preset}' (choose from {', '.join(PRESETS)})")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    unknown = sorted(set(overrides) - set(asdict(PRESETS[preset])))
    if unknown:
        raise SynthesisError(f"unknown synthesis option(s) {', '.join(unknown)} (choose from "
                             f"{', '.join(asdict(PRESETS[preset]))})")
    return replace(PRESETS[preset], **overrides)


def guarantee_for(design: str, options: dict, n_rho: int) -> Guarantee:
    """The record of a design whose options were stored as a dict (a file written before the
    record existed)."""
    known = {k: v for k, v in options.items() if k in SynthesisOptions.__dataclass_fields__}
    return SynthesisOptions(**known).guarantee(design, n_rho)


def default_grid_points(n_rho: int) -> int:
    return {1: 11, 2: 5}.get(n_rho, 3)
