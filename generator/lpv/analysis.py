"""The plant analysis: before any synthesis, what each declared design needs and whether the
model gives it (`lpvfmu check`, and the first step of `synthesize` / `generate`).

For every declared design the entries of its embedding's matrices (the Jacobians for the
incremental designs, the factorization's integrands for the primal one) are functions of the
states and the control inputs. Each variable they depend on is classified:

* measured output: a state read by an output ``y = a*x + b`` (any output, tracked or not), so
  a scheduling map of ``y`` can follow it;
* unmeasured state: a state no output reads; no map of the outputs can follow it;
* control input: the controller's own output; a map of the outputs cannot follow it;
* reference / disturbance: a disturbance that adds to such a control input moves the entry
  too; references never enter the plant's equations (kept for the classification's shape).

A design applies when every entry depends on measured outputs only, the declared scheduling
reproduces every entry (an affine function of rho, fitted as `embedding.embed` fits it), and,
for the primal (L2) embedding, the plant has an equilibrium at the origin of its coordinates
(the origin, or the declared ``[model] operating_point``). Every reason a design does not apply
is collected, each with the change of the model file that removes it.

`dependencies(plant, design)` returns one design's classification alone (what an automatic
choice of the scheduling needs); `analyze_plant(plant)` returns the whole `PlantAnalysis`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..designs import Design, design_of, input_scheduling_refusal
from ..errors import LpvFmuError, ModelError, PlantAnalysisError
from ..model.expressions import expression_to_text as _exact_text
from ..model.plant import DesignSpec, Plant
from .autoschedule import AutoScheduling, too_many_variables
from .embedding import (
    EQUILIBRIUM_TOL,
    FIT_SAMPLES,
    REL_TOL,
    SAMPLE_HALF_WIDTH,
    _equation_field,
    _evaluate,
    _gauss_legendre_factor,
    _lambdify,
    _require_finite,
    _samples,
    automatic_scheduling,
    operating_shift,
)

#: significant digits of the numbers in the expressions the analysis prints (a person reads
#: them; a proposed map pasted back into the model file is as good to these digits)
TEXT_DIGITS = 10


def expression_to_text(expr: sp.Expr) -> str:
    """`expr` in the model file's syntax with numbers to `TEXT_DIGITS` significant digits."""
    return _exact_text(expr, TEXT_DIGITS)


#: the analysis checks each entry's fit on these many fresh samples (fewer than embed's final
#: check: it only has to tell "reproduced" from "not", fast)
ANALYSIS_CHECK_SAMPLES = 600


@dataclass(frozen=True)
class Dependencies:
    """The variables the entries of one design's embedding depend on, by class (names as in
    the model file; `measured` holds the outputs that read the states the entries need)."""

    measured: tuple[str, ...] = ()
    unmeasured: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    references: tuple[str, ...] = ()
    disturbances: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"measured_outputs": list(self.measured), "unmeasured_states": list(self.unmeasured),
                "control_inputs": list(self.inputs), "references": list(self.references),
                "disturbances": list(self.disturbances)}


@dataclass(frozen=True)
class EntryDependency:
    """One non-constant entry of an embedding: its key (``A[1,0]``), its expression in the model
    file's syntax and the states / inputs it depends on."""

    key: str
    expression: str
    variables: tuple[str, ...]


@dataclass(frozen=True)
class Reason:
    """Why a design does not apply, and the change of the model file that makes it apply."""

    problem: str
    fix: str
    field: str

    def text(self) -> str:
        return f"{self.problem}: {self.fix}"


@dataclass(frozen=True)
class OperatingPoint:
    """x*, u* with f(x*, u*) = 0 (by name), whether the model declares it, and the outputs y*."""

    states: tuple[tuple[str, float], ...]
    inputs: tuple[tuple[str, float], ...]
    outputs: tuple[tuple[str, float], ...]
    declared: bool
    chosen: str = ""      # a computed point: which equilibrium it is and why

    def to_dict(self) -> dict:
        return {"states": dict(self.states), "inputs": dict(self.inputs),
                "outputs": dict(self.outputs), "declared": self.declared,
                **({"chosen": self.chosen} if self.chosen else {})}

    def toml(self) -> str:
        """The point as the model file declares it."""
        return "{ " + ", ".join(f"{n} = {v:.10g}" for n, v in self.states + self.inputs) + " }"


@dataclass(frozen=True)
class DesignAnalysis:
    """One declared design: the classification of its embedding's dependencies, its entries,
    and every reason it does not apply (empty: it applies)."""

    design: Design
    form: str
    dependencies: Dependencies
    entries: tuple[EntryDependency, ...]
    reasons: tuple[Reason, ...]
    operating_point: OperatingPoint | None = None     # primal form only
    auto: AutoScheduling | None = None                # `scheduling = "auto"`: the tool's choice

    @property
    def applies(self) -> bool:
        return not self.reasons

    def to_dict(self) -> dict:
        return {"design": self.design.name, "embedding": self.form, "applies": self.applies,
                "dependencies": self.dependencies.to_dict(),
                "entries": [{"entry": e.key, "expression": e.expression,
                             "depends_on": list(e.variables)} for e in self.entries],
                "reasons": [{"problem": r.problem, "fix": r.fix, "field": r.field}
                            for r in self.reasons],
                **({"operating_point": self.operating_point.to_dict()}
                   if self.operating_point is not None else {}),
                **({"auto_scheduling": self.auto.to_dict()} if self.auto is not None else {})}


@dataclass(frozen=True)
class PlantAnalysis:
    """The analysis of every declared design of a model."""

    model: str
    source: str
    designs: tuple[DesignAnalysis, ...]

    @property
    def applies(self) -> bool:
        return all(d.applies for d in self.designs)

    def of(self, design: str) -> DesignAnalysis:
        return next(d for d in self.designs if d.design.name == design)

    def to_dict(self) -> dict:
        return {"model": self.model, "source": self.source, "applies": self.applies,
                "designs": [d.to_dict() for d in self.designs]}

    def __repr__(self) -> str:
        # one screen: a line per design, then its reasons (the full text: `lpvfmu check`)
        lines = [f"PlantAnalysis of {self.model!r}: "
                 + ("every design applies" if self.applies else "not every design applies")]
        for d in self.designs:
            lines.append(f"  {d.design.name} ({d.form} embedding): "
                         + ("applies" if d.applies else f"does not apply ({len(d.reasons)})"))
            lines += [f"    - {r.problem}" for r in d.reasons[:3]]
        return "\n".join(line if len(line) <= 100 else line[:97] + "..." for line in lines[:15])

    def require(self, designs=None) -> None:
        """PlantAnalysisError listing every reason of every design in `designs` (all declared
        ones by default) that does not apply."""
        chosen = [d for d in self.designs if designs is None or d.design.name in designs]
        failing = [d for d in chosen if not d.applies]
        if failing:
            raise PlantAnalysisError(self.source, failing)


def _number(value: float) -> str:
    return f"{value:.6g}"


def _measuring_outputs(plant: Plant) -> dict[str, list[str]]:
    """state name -> the outputs that read it as y = a*x + b (a != 0, a and b constants)."""
    out: dict[str, list[str]] = {}
    for o in plant.outputs:
        e = sp.expand(plant.numeric(o.expression))
        states = [s for s in plant.x if s in e.free_symbols]
        if len(states) != 1 or e.free_symbols - {states[0]}:
            continue
        if sp.diff(e, states[0], 2) == 0 and sp.diff(e, states[0]) != 0:
            out.setdefault(states[0].name, []).append(o.name)
    return out


def _entries(plant: Plant, shift: dict) -> list[tuple[str, int, str, sp.Expr]]:
    """(key, row, matrix, expression) of every Jacobian entry (of the incremental form; for the
    primal embedding the factorization's integrands), in the coordinates `shift` gives."""
    x, u = sp.Matrix(plant.x), sp.Matrix(plant.u)
    f, h2 = plant.f, plant.h2
    if shift:
        f, h2 = f.subs(shift, simultaneous=True), h2.subs(shift, simultaneous=True)
    out = []
    for paper, M in (("A", f.jacobian(x)), ("B2", f.jacobian(u)), ("C2", h2.jacobian(x))):
        for i in range(M.rows):
            for j in range(M.cols):
                out.append((f"{paper}[{i},{j}]", i, paper, M[i, j]))
    return out


def dependencies(plant: Plant, design: str | Design) -> tuple[Dependencies, tuple[EntryDependency, ...]]:
    """The classification of the variables the embedding of `design` depends on, and its
    non-constant entries (what an automatic scheduling starts from)."""
    resolved = design if isinstance(design, Design) else design_of(design)
    shift = operating_shift(plant) if resolved.embedding == "primal" else {}
    return _classify(plant, _entries(plant, shift))


def _classify(plant: Plant, entries) -> tuple[Dependencies, tuple[EntryDependency, ...]]:
    measuring = _measuring_outputs(plant)
    order = [s.name for s in plant.states] + [v.name for v in plant.inputs]
    used: set[str] = set()
    listed = []
    for key, _, _, expr in entries:
        names = {s.name for s in sp.sympify(expr).free_symbols}
        if not names:
            continue
        variables = tuple(n for n in order if n in names)
        used |= set(variables)
        listed.append(EntryDependency(key, expression_to_text(expr), variables))
    states = [s.name for s in plant.states if s.name in used]
    inputs = tuple(v.name for v in plant.inputs if v.name in used)
    measured = tuple(dict.fromkeys(o for s in states for o in measuring.get(s, [])[:1]))
    return (Dependencies(measured=measured,
                         unmeasured=tuple(s for s in states if s not in measuring),
                         inputs=inputs,
                         disturbances=tuple(d.name for d in plant.disturbances
                                            if d.adds_to in inputs)),
            tuple(listed))


def _equilibrium(plant: Plant, target: dict[str, float] | None = None
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """An equilibrium f(x*, u*) = 0 near the origin (the smallest |(x, u)| the solver finds
    from the origin), with the outputs named in `target` at their values, or None when none
    is found."""
    from scipy.optimize import minimize

    nx = len(plant.x)
    target = target or {}
    h2 = {o.name: e for o, e in zip(plant.outputs, plant.h2)}
    conditions = sp.Matrix(list(plant.f) + [h2[n] - v for n, v in target.items()])
    fun = sp.lambdify(plant.x + plant.u, list(conditions), modules="numpy")
    jac = sp.lambdify(plant.x + plant.u, conditions.jacobian(plant.x + plant.u),
                      modules="numpy")

    def residual(z):
        return np.asarray(fun(*z), dtype=float).reshape(-1)

    def residual_jac(z):
        return np.asarray(jac(*z), dtype=float).reshape(len(conditions), -1)

    n = nx + len(plant.u)
    # from the origin first; where f's Jacobian is singular there (a magnet's force k u^2: no
    # first-order move of u changes f at u = 0) the solver cannot leave it, so a few fixed
    # starts follow; the first feasible solution wins
    rng = np.random.default_rng(0)
    starts = [np.zeros(n), np.full(n, 0.5), np.full(n, -0.5), *rng.uniform(-1.0, 1.0, (4, n))]

    def solve(z0):
        res = minimize(lambda z: float(z @ z), z0, jac=lambda z: 2 * z, method="SLSQP",
                       constraints=[{"type": "eq", "fun": residual, "jac": residual_jac}],
                       options={"maxiter": 200, "ftol": 1e-14})
        z = res.x
        feasible = np.all(np.isfinite(z)) and np.max(np.abs(residual(z))) < EQUILIBRIUM_TOL
        return z if feasible else None

    with np.errstate(all="ignore"):
        z = next((z for z in map(solve, starts) if z is not None), None)
        if z is None:
            return None
        # of two equally near equilibria (a force k i^2 has one at each sign of i) the one
        # with non-negative values is proposed: a current, a flow, a level usually are
        if np.any(z < -1e-12):
            mirror = solve(np.abs(z))
            if (mirror is not None and np.all(mirror > -1e-12)
                    and mirror @ mirror <= (z @ z) * (1 + 1e-6) + 1e-18):
                z = mirror
    z[np.abs(z) < 1e-12] = 0.0
    return z[:nx], z[nx:]


def _operating_point(plant: Plant, x: np.ndarray, u: np.ndarray, declared: bool) -> OperatingPoint:
    at = dict(zip(plant.x + plant.u, list(x) + list(u)))
    y = [float(sp.sympify(e).subs(at)) for e in plant.h2]
    return OperatingPoint(tuple((s.name, float(v)) for s, v in zip(plant.states, x)),
                          tuple((s.name, float(v)) for s, v in zip(plant.inputs, u)),
                          tuple((o.name, v) for o, v in zip(plant.outputs, y)), declared)


def _primal_reasons(plant: Plant, target: dict[str, float] | None = None
                    ) -> tuple[list[Reason], OperatingPoint | None, bool]:
    """The L2 design's equilibrium: f = 0 at the origin of its coordinates (the declared
    operating point, else x = 0, u = 0). Values that are not finite there are left to the
    embedding, which names the field (the third value is False then). Where neither is one,
    the point proposed is the equilibrium with the tracked outputs at `target` (the
    experiment's final reference values), else the one nearest the origin."""
    point = dict(plant.operating_point)
    at = {s: point.get(s.name, 0.0) for s in plant.x + plant.u}
    where = ", ".join(f"{s} = {_number(v)}" for s, v in at.items()) if point else "x = 0, u = 0"
    bad = []
    for i, fi in enumerate(list(plant.f) + list(plant.h2)):
        value = sp.sympify(fi).subs(at)
        if not (value.is_number and value.is_finite and value.is_real):
            return [], None, False
        if i < len(plant.x) and abs(float(value)) > EQUILIBRIUM_TOL:
            bad.append(f"der({plant.states[i].name}) = {_number(float(value))}")
    if point:
        x = np.array([point.get(s.name, 0.0) for s in plant.states])
        u = np.array([point.get(s.name, 0.0) for s in plant.inputs])
        op = _operating_point(plant, x, u, declared=True)
        if not bad:
            return [], op, True
        return [Reason(f"the declared operating point is not an equilibrium: {', '.join(bad)} "
                       f"at {where}",
                       "correct `[model] operating_point` so that every derivative is 0 there",
                       "model.operating_point")], op, True
    if not bad:
        return [], None, True
    found, chosen = None, ""
    if target:
        found = _equilibrium(plant, target)
        at_target = ", ".join(f"{n} = {_number(v)}" for n, v in target.items())
        chosen = (f"the equilibrium at the experiment's operating point, its final reference "
                  f"{at_target}" if found is not None else
                  f"the equilibrium nearest the origin (none has {at_target}, the "
                  f"experiment's final reference)")
    if found is None:
        found = _equilibrium(plant)
        chosen = chosen or ("the equilibrium nearest the origin (the model declares no "
                            "[experiment] reference to place it at)")
    problem = (f"the L2 design needs an equilibrium at the origin of its coordinates, but "
               f"{', '.join(bad)} at {where}")
    if found is None:
        return [Reason(problem, "no equilibrium f(x*, u*) = 0 was found near the origin: "
                                "rewrite the model in coordinates where one is the origin, "
                                "declare `[model] operating_point = { ... }`, or use the "
                                "incremental designs (li2, li2x), which need none",
                       "model.operating_point")], None, True
    op = dataclasses.replace(_operating_point(plant, *found, declared=False), chosen=chosen)
    point_text = ", ".join(f"{n} = {_number(v)}" for n, v in op.states + op.inputs)
    return [Reason(problem, f"f(x*, u*) = 0 at {point_text} (computed), {chosen}: declare "
                            f"`[model] operating_point = {op.toml()}` (the design then works "
                            f"in x - x*, u - u*; the FMUs keep physical units)",
                   "model.operating_point")], op, True


def _map_hint(plant: Plant, expr: sp.Expr, measuring: dict[str, list[str]]) -> str | None:
    """`expr` (of measured states) written in the outputs that read them, as a map's text."""
    sub = {}
    for s in sp.sympify(expr).free_symbols:
        outs = measuring.get(s.name)
        if not outs:
            return None
        o = next(o for o in plant.outputs if o.name == outs[0])
        e = sp.expand(plant.numeric(o.expression))
        a, b = sp.diff(e, s), e.subs(s, 0)
        sub[s] = (plant.symbol(o.name) - b) / a
    return expression_to_text(sp.sympify(expr).subs(sub, simultaneous=True))


def _polynomial_factor(plant: Plant, expr: sp.Expr) -> sp.Expr | None:
    """int_0^1 expr(l x, l u) dl (the primal factorization's entry) in closed form where the
    integrand is a polynomial in l, else None."""
    lam = sp.Dummy("lam")
    scaled = sp.expand(sp.sympify(expr).subs({s: lam * s for s in plant.x + plant.u},
                                              simultaneous=True))
    if not scaled.is_polynomial(lam):
        return None
    factor = sp.expand(sp.integrate(scaled, (lam, 0, 1)))
    # an affine function of rho covers an offset and a scale: the map needs neither
    varying = factor - factor.as_coeff_Add()[0]
    return varying.as_coeff_Mul()[1] if varying.is_Mul else varying


def _reproduction_reasons(plant: Plant, design: Design, spec: DesignSpec, entries,
                          measuring) -> list[Reason]:
    """Entries of measured variables that no affine function of the declared scheduling
    reproduces (the fit of `embedding.embed`, on fewer samples); user-given entries and
    values that are not finite are left to the embedding."""
    shift = operating_shift(plant) if design.embedding == "primal" else {}
    # the physical maps at x* + (x - x*): the samples are of the shifted coordinates
    psi = plant.scheduling_in_states(spec).subs(shift, simultaneous=True)
    fit_pts = _samples(plant, FIT_SAMPLES, seed=1)
    check_pts = _samples(plant, ANALYSIS_CHECK_SAMPLES, seed=3)
    bases = []
    for pts in (fit_pts, check_pts):
        cols = [np.ones(len(pts))] + [_evaluate(_lambdify(plant, p), pts) for p in psi]
        bases.append(np.column_stack(cols))
    if not all(np.all(np.isfinite(b)) for b in bases):
        return []
    reasons = []
    for key, _, matrix, expr in entries:
        if key in spec.embedding or not sp.sympify(expr).free_symbols:
            continue
        if design.embedding == "primal":
            fun = _gauss_legendre_factor(plant, expr)
        else:
            lam = _lambdify(plant, expr)

            def fun(pts, lam=lam):
                return _evaluate(lam, pts)
        target_fit, target = fun(fit_pts), fun(check_pts)
        if not (np.all(np.isfinite(target_fit)) and np.all(np.isfinite(target))):
            continue
        coeffs, *_ = np.linalg.lstsq(bases[0], target_fit, rcond=None)
        dev = np.max(np.abs(bases[1] @ coeffs - target))
        if dev <= REL_TOL * (1.0 + np.max(np.abs(target))):
            continue
        row = int(key.split("[")[1].split(",")[0])
        text = expression_to_text(expr)
        if shift:
            text = f"{text} (in the coordinates x - x*, u - u*)"
        # a primal entry is the integral of the Jacobian: hinted where it has a closed form
        # (polynomial) and is written in the physical states (no operating point)
        if design.embedding != "primal":
            hint = _map_hint(plant, expr, measuring)
        else:
            factor = None if shift else _polynomial_factor(plant, expr)
            hint = _map_hint(plant, factor, measuring) if factor is not None else None
        names = ", ".join(s.name for s in spec.scheduling)
        new = "rho" if "rho" not in {s.name for s in spec.scheduling} else "rho_new"
        fix = (f"add a scheduling variable, e.g. `[designs.{design.name}.scheduling.{new}] "
               f"map = \"{hint}\"` with `range = [lo, hi]` its values over the operating region"
               if hint else
               f"add a scheduling variable whose map makes {key} affine in the scheduling "
               f"variables, or give the entry as `[designs.{design.name}.embedding] "
               f"\"{key}\" = \"...\"`")
        what = "its factorization entry" if design.embedding == "primal" else "it"
        reasons.append(Reason(f"{key} = {text} (from {_equation_field(plant, matrix, row)}) is not "
                              f"affine in the scheduling variables ({names}): no affine function "
                              f"of them reproduces {what}", fix,
                              f"designs.{design.name}.scheduling"))
    return reasons


def _sample_reasons(plant: Plant, design: Design, spec: DesignSpec, entries) -> list[Reason]:
    """The first scheduling map or entry that is not finite on the embedding's samples (the
    message `embedding.embed` refuses it with): `check` must not say "applies" to a model that
    `generate` then refuses."""
    shift = operating_shift(plant) if design.embedding == "primal" else {}
    psi = plant.scheduling_in_states(spec).subs(shift, simultaneous=True)
    pts = _samples(plant, FIT_SAMPLES, seed=1)
    try:
        for s, p in zip(spec.scheduling, psi):
            _require_finite(plant, _evaluate(_lambdify(plant, p), pts), pts,
                            f"designs.{design.name}.scheduling.{s.name}.map",
                            f"scheduling variable {s.name} = {expression_to_text(p)}")
        for key, _, matrix, expr in entries:
            if key in spec.embedding or not sp.sympify(expr).free_symbols:
                continue
            row = int(key.split("[")[1].split(",")[0])
            if design.embedding == "primal":
                values = _gauss_legendre_factor(plant, expr)(pts)
            else:
                values = _evaluate(_lambdify(plant, expr), pts)
            _require_finite(plant, values, pts, _equation_field(plant, matrix, row),
                            f"the {design.name} embedding's {key} = {expression_to_text(expr)}")
    except ModelError as exc:
        return [Reason(exc.detail, f"the equations and maps must be finite and real for every "
                                   f"state and input in [-{SAMPLE_HALF_WIDTH:g}, "
                                   f"{SAMPLE_HALF_WIDTH:g}]: write the states in coordinates "
                                   f"where they are finite there (a level h > 0 as h = h0 + dh, with "
                                   f"`expression = \"dh + h0\"` for its output)", exc.field)]
    return []


def _dependency_reasons(plant: Plant, design: Design, entries: tuple[EntryDependency, ...],
                        deps: Dependencies, scheduled_inputs: frozenset = frozenset()) -> list[Reason]:
    """The unmeasured states and the control inputs the entries depend on; an input a map of
    the design's scheduling reads (li2: designs.input_scheduling_refusal) is no reason."""
    reasons = []
    for state in deps.unmeasured:
        keys = ", ".join(e.key for e in entries if state in e.variables)
        unit = next(s.unit for s in plant.states if s.name == state)
        unit_line = f", `unit = \"{unit}\"`" if unit else ""
        reasons.append(Reason(
            f"{state} is not measured, but the {design.name} embedding's {keys} depends on it",
            f"declare an output that reads it, e.g. `[outputs.{state}_m]` with `expression = "
            f"\"{state}\"`{unit_line} and `tracked = false` (measured and fed back, not "
            f"tracked), then schedule on it", f"states.{state}"))
    for name in deps.inputs:
        if name in scheduled_inputs:
            continue
        keys = ", ".join(e.key for e in entries if name in e.variables)
        actuator = (f"model the actuator as a state: `[states.{name}] derivative = \"({name}_cmd - "
                    f"{name})/tau\"` with a new `[inputs.{name}_cmd]` and a `tau` parameter, and "
                    f"measure it with `[outputs.{name}_m]`, `expression = \"{name}\"`, "
                    f"`tracked = false`")
        if input_scheduling_refusal(design) is None:
            # li2 computes rho from its own u (docs/guarantees.md, scheduling on control inputs)
            actuator = (f"schedule on it: a map of {name} (the controller computes it from its "
                        f"own output), or `scheduling = \"auto\"` with the operating region's "
                        f"`range` fields; or {actuator}")
        reasons.append(Reason(
            f"control input {name} enters nonlinearly: the {design.name} embedding's {keys} "
            f"depends on it, and a scheduling map of the outputs cannot follow it",
            actuator, f"inputs.{name}"))
    return reasons


def analyze_design(plant: Plant, design: Design, spec: DesignSpec,
                   target: dict[str, float] | None = None) -> DesignAnalysis:
    """The analysis of one declared design (see the module's docstring); `target`: the
    tracked outputs' operating values by name, where the L2 equilibrium proposed is placed."""
    form = design.embedding
    reasons: list[Reason] = []
    op, finite = None, True
    if form == "primal":
        reasons, op, finite = _primal_reasons(plant, target)
    # the entries shown in the model's own coordinates; the fit in those of the embedding
    deps, entries = _classify(plant, _entries(plant, {}))
    raw = _entries(plant, operating_shift(plant) if form == "primal" else {})
    auto = None
    if spec.auto:
        # `scheduling = "auto"`: the tool's choice is the scheduling analysed (or why none is)
        problem = None
        try:
            auto = automatic_scheduling(plant, design)
            problem = too_many_variables(plant, auto)
        except LpvFmuError as exc:
            problem = str(exc)
        if problem:
            return DesignAnalysis(design, form, deps, entries, (Reason(
                problem, "give the fields it names, or declare the design's scheduling",
                f"designs.{design.name}.scheduling"),), op, auto)
        spec = dataclasses.replace(spec, scheduling=auto.variables, chosen=auto)
    scheduled = frozenset(s.name for v in spec.scheduling for s in v.map.free_symbols
                          if s in plant.u) if input_scheduling_refusal(design) is None else frozenset()
    dep_reasons = _dependency_reasons(plant, design, entries, deps, scheduled)
    reasons += dep_reasons
    blocked = set(deps.unmeasured) | (set(deps.inputs) - scheduled)
    measurable = [e for e in raw if not {s.name for s in sp.sympify(e[3]).free_symbols} & blocked]
    if finite:
        samples = _sample_reasons(plant, design, spec, raw)
        reasons += samples or _reproduction_reasons(plant, design, spec, measurable,
                                                    _measuring_outputs(plant))
    return DesignAnalysis(design, form, deps, entries, tuple(reasons), op, auto)


def analyze_plant(plant: Plant, designs=None, target: dict[str, float] | None = None
                  ) -> PlantAnalysis:
    """The analysis of every declared design of `plant` (or of the names in `designs`), in
    the registry's order. `target`: the tracked outputs' values at the experiment's operating
    point (its final reference), where a proposed L2 equilibrium is placed."""
    from ..designs import DESIGN_NAMES

    chosen = [d for d in DESIGN_NAMES if d in plant.designs and (designs is None or d in designs)]
    return PlantAnalysis(plant.name, plant.source or "<model>",
                         tuple(analyze_design(plant, design_of(d), plant.designs[d], target)
                               for d in chosen))
