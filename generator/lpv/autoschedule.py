"""Automatic scheduling: the scheduling variables of a design chosen from its embedding.

A design that says `scheduling = "auto"` (or gives no scheduling) gets its variables here. The
entries of the embedding (the Jacobians for the incremental form, the exact factorization for
the primal one) that are not constant are written in what the controller can compute (measured
outputs, its own control inputs) and reduced to a basis: an entry becomes a scheduling variable
only if no affine combination of the ones chosen before reproduces it on the operating region,
simplest entries first, each stripped of its additive constant and numeric factor. So the
embedding is affine in few variables, and each variable is one entry (up to scale) where it can.

P is the box of the variables' values on dense samples of the operating region (a grid of every
axis, which holds every corner, plus random points), widened by `RANGE_MARGIN` of its width on each side:
a certificate by sampling, not interval arithmetic; the controller clips rho to P, so a value
beyond P is a stated, counted event of the run, never a silent one. The embedding check
evaluates the embedding at psi of `CHECK_SAMPLES` fresh samples of the region and compares it
with the Jacobians (or the plant) entry by entry, relative to the entry's largest magnitude;
`CHECK_TOL` is the bound.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import sympy as sp

from ..designs import Design
from ..errors import EmbeddingError, ModelError
from ..model.expressions import expression_to_text
from ..model.plant import DesignSpec, Plant, SchedulingVariable
from .incremental import incremental_form

#: grid points per sampled axis (capped so the grid has at most GRID_MAX points)
GRID_PER_AXIS = 9
GRID_MAX = 20000
RANDOM_SAMPLES = 4000
CHECK_SAMPLES = 4000
#: P is widened by this fraction of its sampled width on each side (the sampling's margin)
RANGE_MARGIN = 0.05
#: the embedding check's bound on the relative deviation of every entry
CHECK_TOL = 1e-9
#: the most variables a chosen scheduling may have for a synthesis: the LMIs are imposed on
#: at least 2^n points of P and the verification evaluates 11^n (4: 14641 points, minutes; 5:
#: 161051, hours); more is refused before any synthesis, with the count and why it is minimal
MAX_AUTO_VARIABLES = 4
#: an entry is in the span of the chosen ones when its least-squares residual is below this
#: fraction of its own size on the samples
SPAN_TOL = 1e-9


@dataclass(frozen=True)
class AutoScheduling:
    """The scheduling chosen for one design: the variables (maps and P), where P came from, the
    entries each variable stands for and the embedding check on the region."""

    design: str
    variables: tuple[SchedulingVariable, ...]
    region: tuple[tuple[str, float, float, str], ...]   # (name, lo, hi, the field it came from)
    sampled_lower: tuple[float, ...]                     # before the margin
    sampled_upper: tuple[float, ...]
    entries: tuple[tuple[str, str], ...]                 # (entry key, the expression it is)
    samples: int                                         # region samples behind P
    check_samples: int
    max_relative_deviation: float

    def to_dict(self) -> dict:
        """The JSON record (the controller JSON's `auto_scheduling`)."""
        return {
            "variables": [{"name": v.name, "map": expression_to_text(v.map),
                           "range": [v.lower, v.upper]} for v in self.variables],
            "region": [{"name": n, "range": [lo, hi], "from": src} for n, lo, hi, src in self.region],
            "range_method": (f"dense sampling ({self.samples} points: a grid with the corners, random) "
                             f"widened by {RANGE_MARGIN:g} of the width on each side"),
            "sampled_lower": list(self.sampled_lower), "sampled_upper": list(self.sampled_upper),
            "entries": [{"entry": k, "expression": e} for k, e in self.entries],
            "embedding_check": {"samples": self.check_samples,
                                "max_relative_deviation": self.max_relative_deviation,
                                "tolerance": CHECK_TOL, "passed": self.max_relative_deviation <= CHECK_TOL},
        }

    def summary(self) -> str:
        """One line per variable, for the CLI."""
        lines = [f"design {self.design}: scheduling chosen automatically ({len(self.variables)} "
                 f"variable{'s' if len(self.variables) != 1 else ''}, embedding reproduced to "
                 f"{self.max_relative_deviation:.1e} relative on {self.check_samples} samples "
                 f"of the region)"]
        for v in self.variables:
            lines.append(f"  {v.name} = {expression_to_text(v.map)}  in [{v.lower:.6g}, {v.upper:.6g}]")
        return "\n".join(lines)


def too_many_variables(plant: Plant, choice: AutoScheduling) -> str | None:
    """Why `choice` cannot be synthesized (None: it can): more than MAX_AUTO_VARIABLES."""
    n = len(choice.variables)
    if n <= MAX_AUTO_VARIABLES:
        return None
    return (f"{plant.source}: design '{choice.design}': automatic scheduling needs {n} scheduling "
            f"variables ({', '.join(v.name for v in choice.variables)}): the non-constant entries "
            f"of the embedding span {n} functions on the region besides the constant, so no exact "
            f"affine embedding has fewer; the LMI and verification grids grow as 2^{n} and 11^{n} "
            f"points, beyond the {MAX_AUTO_VARIABLES} variables synthesized here: make fewer terms "
            f"of the equations depend on the states and inputs")


def _measured_substitution(plant: Plant) -> dict:
    """state symbol -> output symbol for each output that measures a state directly (y = x_i)."""
    out = {}
    for o, h in zip(plant.outputs, plant.h2):
        if isinstance(h, sp.Symbol) and h in plant.x and h not in out:
            out[h] = plant.symbol(o.name)
    return out


def _region(plant: Plant, used: set) -> list[tuple[sp.Symbol, float, float, str]]:
    """The box of the operating region over the states and inputs in `used`, each with the
    field its range comes from; ModelError naming every missing range at once."""
    by_state = {}
    for o, h in zip(plant.outputs, plant.h2):
        if isinstance(h, sp.Symbol) and o.range is not None:
            by_state.setdefault(h, (o.range, f"outputs.{o.name}.range"))
    box, missing = [], []
    for v, sym in zip(plant.states, plant.x):
        if sym not in used:
            continue
        if v.range is not None:
            box.append((sym, *v.range, f"states.{v.name}.range"))
        elif sym in by_state:
            (lo, hi), src = by_state[sym]
            box.append((sym, lo, hi, src))
        else:
            missing.append(f"states.{v.name}.range")
    for v, sym in zip(plant.inputs, plant.u):
        if sym not in used:
            continue
        limits = getattr(v, "limits", None)
        if v.range is not None:
            box.append((sym, *v.range, f"inputs.{v.name}.range"))
        elif limits is not None and np.isfinite(limits.min) and np.isfinite(limits.max):
            box.append((sym, limits.min, limits.max, f"inputs.{v.name}.min/max"))
        else:
            missing.append(f"inputs.{v.name}.range")
    if missing:
        raise ModelError(f"automatic scheduling needs the operating region of every variable the "
                         f"embedding depends on: give range = [lo, hi] in {', '.join(missing)}",
                         source=plant.source, field=missing[0])
    return box


def _region_samples(box, n_random: int, seed: int, grid: bool) -> np.ndarray:
    lo = np.array([b[1] for b in box])
    hi = np.array([b[2] for b in box])
    rng = np.random.default_rng(seed)
    parts = [rng.uniform(lo, hi, size=(n_random, len(box)))]
    if grid and 2 ** len(box) <= GRID_MAX:
        # the grid's axes include their ends, so the grid holds every corner of the box
        per_axis = max(2, min(GRID_PER_AXIS, int(GRID_MAX ** (1.0 / len(box)))))
        axes = [np.linspace(a, b, per_axis) for a, b in zip(lo, hi)]
        parts.append(np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(box), -1).T)
    return np.vstack(parts)


def _values(expr: sp.Expr, syms: list, pts: np.ndarray) -> np.ndarray:
    fun = sp.lambdify(syms, expr, modules="numpy")
    with np.errstate(all="ignore"):
        val = np.asarray(fun(*pts.T), dtype=float)
    return np.broadcast_to(val, (pts.shape[0],)).copy()


def _normalized(expr: sp.Expr) -> sp.Expr:
    """`expr` without its additive constant and its numeric factor: the variable it stands for."""
    e = sp.expand(expr) if expr.is_polynomial() else expr
    _, rest = e.as_coeff_Add()
    coeff, rest = rest.as_coeff_Mul()
    return rest if coeff != 0 else expr


_PAPER_NAMES = {"Abar": "A", "Bbar2": "B2", "Cbar2": "C2"}


def _entries(plant: Plant, design: Design) -> list[tuple[str, sp.Expr]]:
    """(key 'A[i,j]', expression) of every entry of the design's embedding: the Jacobians
    (incremental) or the exact factorization (primal)."""
    inc = incremental_form(plant)
    if design.embedding == "primal":
        return _primal_entries(plant, inc)
    return [(f"{_PAPER_NAMES[n]}[{i},{j}]", sp.sympify(e)) for n, i, j, e in inc.entries()]


def _primal_entries(plant: Plant, inc) -> list[tuple[str, sp.Expr]]:
    """The exact factorization's entries int_0^1 J(l x, l u) dl in closed form: only where the
    integrand is a polynomial in l (sympy integrates it exactly); EmbeddingError otherwise."""
    lam = sp.Dummy("l")
    scale = {s: lam * s for s in plant.x + plant.u}
    out = []
    for name, i, j, expr in inc.entries():
        key = f"{_PAPER_NAMES[name]}[{i},{j}]"
        integrand = sp.expand(sp.sympify(expr).subs(scale))
        if not integrand.is_polynomial(lam):
            raise EmbeddingError(
                f"{plant.source}: automatic scheduling of the primal (l2) embedding needs "
                f"polynomial equations; entry {key} (row of {_row_label(plant, name, i)}) is "
                f"not: declare [designs.l2.scheduling] and its embedding entries, or drop l2")
        out.append((key, sp.simplify(sp.integrate(integrand, (lam, 0, 1)))))
    return out


def _row_label(plant: Plant, matrix: str, row: int) -> str:
    return (f"der({plant.states[row].name})" if matrix in ("Abar", "Bbar2")
            else f"output {plant.outputs[row].name}")


def _names(plant: Plant, n: int) -> list[str]:
    taken = {v.name for v in (*plant.states, *plant.inputs, *plant.outputs, *plant.disturbances)}
    taken |= set(plant.parameters)
    prefix = "rho"
    while any(f"{prefix}{k}" in taken for k in range(1, n + 1)):
        prefix += "_"
    return [f"{prefix}{k}" for k in range(1, n + 1)]


def choose_scheduling(plant: Plant, design: Design) -> AutoScheduling:
    """The scheduling variables of `design` on the model's operating region (module docstring).

    Raises ModelError when a range of the region is missing, EmbeddingError when an entry
    depends on a state no output measures (or, for the primal embedding, is not polynomial)."""
    entries = _entries(plant, design)
    nonconst = [(k, e) for k, e in entries if e.free_symbols]
    measured = _measured_substitution(plant)
    unmeasured = sorted({s.name for _, e in nonconst for s in e.free_symbols
                         if s in plant.x and s not in measured})
    if unmeasured:
        first = next(k for k, e in nonconst if any(s.name in unmeasured for s in e.free_symbols))
        raise EmbeddingError(
            f"{plant.source}: design '{design.name}': automatic scheduling needs every state the "
            f"embedding depends on measured, but {', '.join(unmeasured)} "
            f"{'is' if len(unmeasured) == 1 else 'are'} not (entry {first}): declare an output "
            f"with expression = \"<state>\" for each, or declare the scheduling")
    used = set().union(*(e.free_symbols for _, e in nonconst)) if nonconst else set()
    box = _region(plant, used)
    syms = [b[0] for b in box]
    pts = _region_samples(box, RANDOM_SAMPLES, seed=3, grid=True)

    # greedy basis: simplest candidates first, kept only when not in the span of [1, chosen]
    candidates = sorted({_normalized(e) for _, e in nonconst}, key=lambda e: (sp.count_ops(e), sp.sstr(e)))
    basis = [np.ones(len(pts))]
    chosen: list[sp.Expr] = []
    for cand in candidates:
        v = _values(cand, syms, pts)
        if not np.all(np.isfinite(v)):
            raise EmbeddingError(f"{plant.source}: design '{design.name}': the embedding entry "
                                 f"{sp.sstr(cand)} is not finite on the operating region")
        B = np.column_stack(basis)
        coef, *_ = np.linalg.lstsq(B, v, rcond=None)
        if np.max(np.abs(B @ coef - v)) > SPAN_TOL * (1.0 + np.max(np.abs(v))):
            basis.append(v)
            chosen.append(cand)
    names = _names(plant, len(chosen))
    lows, highs, variables = [], [], []
    for name, expr, vals in zip(names, chosen, basis[1:]):
        lo, hi = float(vals.min()), float(vals.max())
        pad = RANGE_MARGIN * max(hi - lo, 1e-12 * (1.0 + abs(hi)))
        lows.append(lo)
        highs.append(hi)
        variables.append(SchedulingVariable(name, expr.subs(measured), lo - pad, hi + pad))
    if not variables:
        raise EmbeddingError(f"{plant.source}: design '{design.name}': the embedding is constant "
                             f"(a linear plant): no scheduling variable to choose")
    return AutoScheduling(design.name, tuple(variables),
                          tuple((s.name, float(lo), float(hi), src) for s, lo, hi, src in box),
                          tuple(lows), tuple(highs),
                          tuple((k, sp.sstr(e)) for k, e in nonconst), len(pts), CHECK_SAMPLES, 0.0)


def check_on_region(plant: Plant, choice: AutoScheduling, lpv) -> AutoScheduling:
    """`choice` with its embedding check: the LPV model `lpv` at psi of fresh samples of the
    region against the embedding's entries there, relative to each entry's largest magnitude;
    EmbeddingError naming the entry beyond CHECK_TOL."""
    design = lpv.design
    entries = _entries(plant, design)
    by_name = {s.name: s for s in plant.x + plant.u}
    box = [(by_name[n], lo, hi) for n, lo, hi, _ in choice.region]
    syms = [b[0] for b in box]
    pts = _region_samples(box, CHECK_SAMPLES, seed=4, grid=False) if box else np.zeros((1, 0))
    maps_x = plant.scheduling_in_states(DesignSpec(design.name, choice.variables))
    rho = np.column_stack([_values(m, syms, pts) for m in maps_x])
    mats = {"A": lpv.A, "B2": lpv.B2, "C2": lpv.C2}
    worst = 0.0
    for key, expr in entries:
        m, idx = key.split("[")
        i, j = (int(t) for t in idx.rstrip("]").split(","))
        terms = np.asarray(mats[m].terms, dtype=float)[:, i, j]
        model = terms[0] + rho @ terms[1:]
        target = _values(expr, syms, pts)
        size = np.max(np.abs(target))
        if size == 0.0:
            dev = float(np.max(np.abs(model)))
        else:
            dev = float(np.max(np.abs(model - target)) / size)
        if not dev <= CHECK_TOL:
            raise EmbeddingError(f"{plant.source}: design '{design.name}': the automatic "
                                 f"scheduling does not reproduce entry {key} on the region "
                                 f"(relative deviation {dev:.3g} > {CHECK_TOL:g})")
        worst = max(worst, dev)
    return replace(choice, max_relative_deviation=worst)
