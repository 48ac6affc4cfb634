"""Stage 3: LPV embeddings of the plant, affine in the scheduling variables rho = psi(y).

* incremental (design 'li2'): the Jacobians Abar, Bbar2, Cbar2 of the incremental form written as
  affine functions of rho (paper eq. delta P_LPV);
* primal (design 'l2'): the factorization f(x, u) - f(0, 0) = A(x, u) x + B(x, u) u with
  A = int_0^1 df/dx(l x, l u) dl, B = int_0^1 df/du(l x, l u) dl (and likewise h2), which gives the
  paper's k2 x1^2 term for the Duffing, written as affine functions of rho.

Each entry is either given by the user (an expression of rho in the model file) or found
automatically: the entry, a function of (x, u), is fitted by least squares to c0 + sum c_i psi_i
on random samples, and accepted only if the fit is exact to round-off. Every embedding is then
checked on a fresh, denser sample set against the plant itself (primal) or its Jacobians
(incremental); a mismatch raises EmbeddingError naming the entry.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, replace

import numpy as np
import sympy as sp

from ..designs import Design, design_of, input_scheduling_refusal
from ..errors import EmbeddingError, ModelError, see_docs
from ..model.expressions import expression_to_text as text
from ..model.loader import field_error
from ..model.plant import DesignSpec, Plant
from .affine import Affine
from .autoschedule import AutoScheduling, check_on_region, choose_scheduling, too_many_variables
from .incremental import incremental_form

#: box of the random samples of every state and input (the identities hold everywhere;
#: the box only has to exercise them)
SAMPLE_HALF_WIDTH = 2.0
FIT_SAMPLES = 400
CHECK_SAMPLES = 4000
REL_TOL = 1e-8
#: |f(x*, u*)| up to which a declared operating point is an equilibrium (a point printed with 10
#: significant digits by `lpvfmu check` is one)
EQUILIBRIUM_TOL = 1e-9
_GAUSS_NODES = 24       # Gauss-Legendre nodes of the factorization integral (exact to degree 47)


@dataclass(frozen=True, eq=False)
class Scheduling:
    """rho = psi(y) on the box [lower, upper]."""

    names: tuple[str, ...]
    maps: tuple[sp.Expr, ...]          # expressions of the measured outputs (numeric parameters)
    lower: np.ndarray
    upper: np.ndarray

    @property
    def n_rho(self) -> int:
        return len(self.names)

    def vertices(self) -> np.ndarray:
        corners = np.array(np.meshgrid(*zip(self.lower, self.upper), indexing="ij"))
        return corners.reshape(self.n_rho, -1).T

    def grid(self, points_per_axis: int) -> np.ndarray:
        axes = [np.linspace(lo, hi, points_per_axis) for lo, hi in zip(self.lower, self.upper)]
        mesh = np.array(np.meshgrid(*axes, indexing="ij"))
        return mesh.reshape(self.n_rho, -1).T


@dataclass(frozen=True, eq=False)
class LPVModel:
    """The embedded plant x' = A(rho) x + B2(rho) u, y = C2(rho) x (primal or incremental)."""

    design: Design
    declaration: DesignSpec            # the model's [designs.<name>] table
    form: str                          # 'primal' or 'incremental'
    scheduling: Scheduling
    A: Affine
    B2: Affine
    C2: Affine
    check: dict                        # what was checked and the largest deviation
    auto: AutoScheduling | None = None  # the automatic scheduling and its check on the region


def _lambdify(plant: Plant, expr):
    return sp.lambdify(plant.x + plant.u, expr, modules="numpy")


def _samples(plant: Plant, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-SAMPLE_HALF_WIDTH, SAMPLE_HALF_WIDTH, size=(n, len(plant.x) + len(plant.u)))


def _evaluate(fun, pts: np.ndarray) -> np.ndarray:
    # sqrt or log of a negative sample, 1/0, overflow: NaN/inf here, reported by _require_finite
    with np.errstate(all="ignore"):
        val = np.asarray(fun(*pts.T), dtype=float)
    return np.broadcast_to(val, (pts.shape[0],)).copy()


def _equation_field(plant: Plant, matrix: str, row: int) -> str:
    """The model-file field an entry of the incremental form (or the embedding) comes from."""
    if matrix in ("Abar", "Bbar2", "A", "B2"):
        return f"states.{plant.states[row].name}.derivative"
    return f"outputs.{plant.outputs[row].name}.expression"


def _require_finite(plant: Plant, values: np.ndarray, pts: np.ndarray, field: str, what: str) -> None:
    """ModelError naming `field` if `values` (of `what` on the samples `pts`) is not finite."""
    bad = ~np.isfinite(values)
    if not bad.any():
        return
    k = int(np.argmax(bad))
    names = [v.name for v in plant.states] + [v.name for v in plant.inputs]
    at = ", ".join(f"{n} = {v:.3g}" for n, v in zip(names, pts[k]))
    raise field_error(plant, field, f"{what} is {values[k]} at {at} (the embedding samples "
                      f"every state and input on [-{SAMPLE_HALF_WIDTH:g}, {SAMPLE_HALF_WIDTH:g}] "
                      f"and needs finite, real values there: a root or log of a negative "
                      f"number, a division by zero, an overflow?)")


def _gauss_legendre_factor(plant: Plant, expr: sp.Expr):
    """Numeric function (x, u) -> int_0^1 expr(l x, l u) dl by Gauss-Legendre quadrature."""
    fun = _lambdify(plant, expr)
    nodes, weights = np.polynomial.legendre.leggauss(_GAUSS_NODES)
    lam, wts = 0.5 * (nodes + 1.0), 0.5 * weights

    def factor(pts: np.ndarray) -> np.ndarray:
        return sum(w * _evaluate(fun, l * pts) for l, w in zip(lam, wts))
    return factor


def _factor_text(expr: sp.Expr) -> str:
    """A primal factorization entry as the messages write it (the model file's syntax for the
    integrand; l the integration variable)."""
    return f"int_0^1 ({text(expr)})(l x, l u) dl"


def operating_shift(plant: Plant) -> dict:
    """x -> x + x*, u -> u + u* for the model's [model] operating_point (empty without one): the
    primal (L2) embedding works in x - x*, u - u*, where the operating point is the origin."""
    return {plant.symbol(n): plant.symbol(n) + v for n, v in plant.operating_point.items()
            if v != 0.0}


def control_offset(plant: Plant, design: Design) -> np.ndarray:
    """u*: what the controller of `design` adds to its output, so that the FMUs keep physical
    units (the primal embedding's coordinates are u - u*; zero for the incremental designs,
    which need no operating point)."""
    point = plant.operating_point if design.embedding == "primal" else {}
    return np.array([float(point.get(v.name, 0.0)) for v in plant.inputs])


def _shifted(plant: Plant, shift: dict) -> Plant:
    """The plant in the coordinates x - x*, u - u*: f(x + x*, u + u*), h2(x + x*) - h2(x*)."""
    at = {s: e - s for s, e in shift.items()}
    outputs = tuple(dataclasses.replace(o, expression=o.expression.subs(shift, simultaneous=True)
                                        - plant.numeric(o.expression).subs(at))
                    for o in plant.outputs)
    return dataclasses.replace(
        plant, derivatives=tuple(e.subs(shift, simultaneous=True) for e in plant.derivatives),
        outputs=outputs)


def resolve_design(plant: Plant, design: str | Design) -> tuple[Design, DesignSpec]:
    """The registered design and the model's declaration of it: the one place a design name
    becomes the pair every stage takes (LpvFmuError for an unknown design, ModelError when the
    model does not declare it)."""
    resolved = design if isinstance(design, Design) else design_of(design)
    try:
        spec = plant.designs[resolved.name]
    except KeyError:
        raise ModelError(f"the model has no design '{resolved.name}' (has: {', '.join(plant.designs)})",
                         source=plant.source, field="designs") from None
    if spec.auto and spec.chosen is None:
        # `scheduling = "auto"`: chosen once per model and design, then passed on in the spec
        choice = automatic_scheduling(plant, resolved)
        problem = too_many_variables(plant, choice)
        on_inputs = sorted({s.name for v in choice.variables for s in v.map.free_symbols
                            if s in plant.u})
        refusal = input_scheduling_refusal(resolved)
        if on_inputs and refusal and not problem:
            # the same rule as for a declared map (designs.input_scheduling_refusal)
            problem = (f"{plant.source}: design '{resolved.name}': its embedding depends on the "
                       f"control input {on_inputs[0]}, so automatic scheduling would schedule on "
                       f"it: {refusal}")
        if problem:
            raise EmbeddingError(problem)
        spec = replace(spec, scheduling=choice.variables, chosen=choice)
    return resolved, spec


_AUTO_CACHE: dict[tuple[str, str], AutoScheduling] = {}


def automatic_scheduling(plant: Plant, design: str | Design) -> AutoScheduling:
    """The scheduling `scheduling = "auto"` gives `design` on `plant` (lpv/autoschedule.py), with
    its embedding check on the operating region; what `lpvfmu check` shows before synthesis."""
    resolved = design if isinstance(design, Design) else design_of(design)
    key = (plant.sha256, resolved.name)
    if key not in _AUTO_CACHE:
        choice = choose_scheduling(plant, resolved)
        spec = replace(plant.designs.get(resolved.name, DesignSpec(resolved.name, ())),
                       scheduling=choice.variables, chosen=None, auto=False)
        lpv = embed(plant, resolved, spec)
        _AUTO_CACHE[key] = check_on_region(plant, choice, lpv)
    return _AUTO_CACHE[key]


def _scheduling(plant: Plant, spec: DesignSpec) -> Scheduling:
    return Scheduling(tuple(s.name for s in spec.scheduling),
                      tuple(plant.numeric(s.map) for s in spec.scheduling),
                      np.array([s.lower for s in spec.scheduling], dtype=float),
                      np.array([s.upper for s in spec.scheduling], dtype=float))


def _user_entry(plant: Plant, design: Design, key: str, expr: sp.Expr, rho: tuple) -> np.ndarray:
    """Coefficients [c0, c1, ...] of a user entry written as an affine expression of rho."""
    e = sp.expand(plant.numeric(expr))
    coeffs = [float(e.subs({r: 0 for r in rho}))]
    for r in rho:
        c = sp.diff(e, r)
        if c.free_symbols:
            raise ModelError(f"embedding entry is not affine in the scheduling variables: {text(expr)}",
                             source=plant.source, field=f"designs.{design.name}.embedding.{key}")
        coeffs.append(float(c))
    return np.array(coeffs)


_PAPER_NAMES = {"Abar": "A", "Bbar2": "B2", "Cbar2": "C2"}


def embed(plant: Plant, design: Design, declaration: DesignSpec) -> LPVModel:
    """The LPV embedding of `design` (its `embedding` form: 'primal' for l2, 'incremental' for
    li2) as the model declares it (`resolve_design`), checked against the plant."""
    form = design.embedding
    sched = _scheduling(plant, declaration)
    rho_syms = tuple(plant.symbol(n) for n in sched.names)
    # the primal embedding about the declared operating point: the plant in x - x*, u - u*;
    # the scheduling maps stay those of the physical outputs (the controller computes them)
    shift = operating_shift(plant) if form == "primal" else {}
    physical, plant = plant, (_shifted(plant, shift) if shift else plant)
    inc = incremental_form(plant)
    nx, nu = len(plant.x), len(plant.u)

    # psi(h2(x)) as numeric functions of the samples
    psi_x = physical.scheduling_in_states(declaration).subs(shift, simultaneous=True)
    psi_funs = [_lambdify(plant, p) for p in psi_x]

    if form == "primal":
        zero = {s: 0 for s in plant.x + plant.u}
        origin = ("x - x* = 0, u - u* = 0 (the operating point)" if shift
                  else "x = 0, u = 0")
        for i, fi in enumerate(list(plant.f) + list(plant.h2)):
            what = f"der({plant.states[i].name})" if i < nx else f"output {plant.outputs[i - nx].name}"
            at_zero = sp.sympify(fi).subs(zero)
            if not (at_zero.is_number and at_zero.is_finite and at_zero.is_real):
                raise field_error(plant, _equation_field(plant, "Abar" if i < nx else "Cbar2",
                                                         i if i < nx else i - nx),
                                  f"{what} is {at_zero} at {origin} (the L2 design needs "
                                  f"an equilibrium at the origin)")
            if abs(float(at_zero)) > (EQUILIBRIUM_TOL if shift else 1e-12):
                raise EmbeddingError(see_docs(
                    f"{plant.source}: the L2 design needs an equilibrium at the origin, but {what} is "
                    f"{float(at_zero):.6g} at {origin}", "plant classes"))
        def entry_function(expr):
            return _gauss_legendre_factor(plant, expr)
    else:
        def entry_function(expr):
            fun = _lambdify(plant, expr)
            return lambda pts: _evaluate(fun, pts)

    user = declaration.embedding
    fit_pts = _samples(plant, FIT_SAMPLES, seed=1)
    check_pts = _samples(plant, CHECK_SAMPLES, seed=2)
    basis_fit = np.column_stack([np.ones(FIT_SAMPLES)] + [_evaluate(f, fit_pts) for f in psi_funs])
    basis_check = np.column_stack([np.ones(CHECK_SAMPLES)] + [_evaluate(f, check_pts) for f in psi_funs])
    for k, s in enumerate(declaration.scheduling):
        field = f"designs.{design.name}.scheduling.{s.name}.map"
        for basis, pts in ((basis_fit, fit_pts), (basis_check, check_pts)):
            _require_finite(plant, basis[:, 1 + k], pts, field,
                            f"scheduling variable {s.name} = {text(psi_x[k])}")

    matrices: dict[str, list[np.ndarray]] = {}
    check_entries = {}
    worst = 0.0
    for name, i, j, expr in inc.entries():
        paper = _PAPER_NAMES[name]
        key = f"{paper}[{i},{j}]"
        fun = entry_function(expr)
        field = _equation_field(plant, name, i)
        label = (f"the Jacobian entry {key} = {text(expr)}" if form == "incremental"
                 else f"the factorization entry {key} = {_factor_text(expr)}")
        target_check = fun(check_pts)
        _require_finite(plant, target_check, check_pts, field, label)
        if key in user:
            coeffs = _user_entry(plant, design, key, user[key], rho_syms)
        elif not sp.sympify(expr).free_symbols:
            coeffs = np.zeros(1 + sched.n_rho)
            coeffs[0] = float(expr)
        else:
            target_fit = fun(fit_pts)
            _require_finite(plant, target_fit, fit_pts, field, label)
            with np.errstate(all="ignore"):
                coeffs, *_ = np.linalg.lstsq(basis_fit, target_fit, rcond=None)
        if not np.all(np.isfinite(coeffs)):
            raise field_error(plant, f"designs.{design.name}.embedding.{key}" if key in user else field,
                              f"the embedding of {label} has non-finite coefficients "
                              f"({', '.join(f'{c:.3g}' for c in coeffs)}): values too large?")
        with np.errstate(all="ignore"):
            dev = np.max(np.abs(basis_check @ coeffs - target_check))
        if not np.isfinite(dev):
            raise field_error(plant, field, f"the embedding of {label} overflows on the "
                                            f"samples (values too large?)")
        scale_ = 1.0 + np.max(np.abs(target_check))
        # a primal factorization is not unique: a user entry is checked with the whole plant
        # (_check_primal), not against the integral factorization's entry
        entry_checked = not (key in user and form == "primal")
        if entry_checked:
            worst = max(worst, dev / scale_)
        if entry_checked and dev > REL_TOL * scale_:
            what = "the entry given in the model" if key in user else "no affine function of " + \
                ", ".join(sched.names) + " reproduces it"
            raise EmbeddingError(see_docs(
                f"{plant.source}: design '{design.name}' ({form} embedding): entry {key} = "
                f"{text(expr) if form == 'incremental' else _factor_text(expr)}"
                f" is not reproduced: {what} (max deviation {dev:.3g} on {CHECK_SAMPLES} samples)",
                "plant classes"))
        shape = {"Abar": (nx, nx), "Bbar2": (nx, nu), "Cbar2": (len(plant.y), nx)}[name]
        mats = matrices.setdefault(paper, [np.zeros(shape) for _ in range(1 + sched.n_rho)])
        for k, c in enumerate(coeffs):
            mats[k][i, j] = 0.0 if abs(c) < 1e-13 * scale_ else c
        check_entries[key] = float(dev)

    lpv = LPVModel(design, declaration, form, sched, Affine(tuple(matrices["A"])),
                   Affine(tuple(matrices["B2"])),
                   Affine(tuple(matrices["C2"])),
                   {"samples": CHECK_SAMPLES, "max_relative_deviation": float(worst)})
    if form == "primal":
        _check_primal(plant, lpv, check_pts, basis_check)
    if declaration.chosen is not None:
        lpv = replace(lpv, auto=declaration.chosen)
    return lpv


def _check_primal(plant: Plant, lpv: LPVModel, pts: np.ndarray, basis: np.ndarray) -> None:
    """f(x, u) - f(0, 0) = A(rho) x + B2(rho) u and h2(x) = C2(rho) x on the samples."""
    nx = len(plant.x)
    x, u = pts[:, :nx], pts[:, nx:]
    # A(rho) x + B2(rho) u and C2(rho) x at every sample at once: basis = [1, rho] weighs the
    # affine terms, (samples x rows) = sum_j basis_j (T_j x)
    def at_samples(M, v):
        return np.einsum("sj,jrc,sc->sr", basis, np.asarray(M.terms, dtype=float), v)

    f_rows = at_samples(lpv.A, x) + at_samples(lpv.B2, u)
    h_rows = at_samples(lpv.C2, x)
    for k, (fi, label) in enumerate(zip(list(plant.f) + list(plant.h2),
                                        [f"der({s.name})" for s in plant.states]
                                        + [o.name for o in plant.outputs])):
        target = _evaluate(_lambdify(plant, fi), pts)
        _require_finite(plant, target, pts, _equation_field(plant, "Abar" if k < nx else "Cbar2",
                                                            k if k < nx else k - nx), label)
        row = f_rows[:, k] if k < nx else h_rows[:, k - nx]
        dev = np.max(np.abs(row - target))
        if dev > REL_TOL * (1.0 + np.max(np.abs(target))):
            mats = ("A", "B2") if k < nx else ("C2",)
            row_k = k if k < nx else k - nx
            given = [key for key in lpv.declaration.embedding
                     if key.startswith(mats) and key.split("[")[1].split(",")[0] == str(row_k)]
            what = (f"the entries given in the model ({', '.join(sorted(given))})" if given
                    else "the factorization")
            raise EmbeddingError(see_docs(
                f"{plant.source}: design '{lpv.design.name}' (primal embedding): row of {label} is not "
                f"reproduced by {what}: A(rho) x + B2(rho) u differs from the plant by up to {dev:.3g} "
                f"on {len(pts)} samples", "plant classes"))
