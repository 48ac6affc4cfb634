"""Stage 5: continuous-time output-feedback L2-gain (H-infinity) LPV synthesis by LMIs.

The LMIs are those of the change of variables of Gahinet & Apkarian / Scherer et al. (also the
basis of Apkarian & Adams 1998, the paper's synthesis), with Lyapunov matrices X(rho) (block of
the state-feedback inequality) and Y(rho) (block of the filter inequality), here for D22 = 0:

  [ A X + X A' + B2 C^ + (*) - dX     *                          *          *   ]
  [ A^ + (A + B2 D^ C2)'              A' Y + Y A + B^ C2 + (*) + dY  *       *   ]   < 0
  [ (B1 + B2 D^ D21)'                 (Y B1 + B^ D21)'           -gamma I    *   ]
  [ C1 X + D12 C^                     C1 + D12 D^ C2             D11 + D12 D^ D21  -gamma I ]

  [ X  beta I ; beta I  Y ] >= 0        (beta = 1: the standard coupling; beta > 1: margin)

dX = sum_i rhodot_i X_i for |rhodot_i| <= nu. B^, D^ are constant and the controller is
reconstructed with N = I, M = I - X Y (realization.py). B_k = B^ - Y(rho) B2 D^ is independent
of rho (paper's footnote) because either Y is constant or Y_i B2 = 0 is imposed. With X affine
and Y, N constant, the term Y dX + N dM' vanishes, so A_k needs no rhodot; with Y affine that term
is dY X, which is why Y affine is offered for nu = 0 (frozen rho) only.
"""

from __future__ import annotations

import itertools
import time
import warnings
from dataclasses import asdict, dataclass, replace

import cvxpy as cp
import numpy as np

from .affine import Affine
from .errors import InfeasibleError, SynthesisError
from .genplant import GeneralizedPlant
from .realization import Decision, IncrementalController

LYAPUNOV_CHOICES = ("constant", "affine_x", "affine_y")
POINT_CHOICES = ("grid", "vertices")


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
        if self.lyapunov not in LYAPUNOV_CHOICES:
            raise SynthesisError(f"unknown lyapunov '{self.lyapunov}' (choose from {LYAPUNOV_CHOICES})")
        if self.points not in POINT_CHOICES:
            raise SynthesisError(f"unknown points '{self.points}' (choose from {POINT_CHOICES})")
        if self.rate_bound < 0:
            raise SynthesisError(f"rate bound nu must be >= 0, got {self.rate_bound}")
        if self.lyapunov == "affine_y" and self.rate_bound > 0:
            raise SynthesisError(
                "lyapunov 'affine_y' supports nu = 0 only (with Y affine the controller would need "
                "rho_dot); use lyapunov 'affine_x' for a rate-bounded design")
        if self.coupling < 1.0:
            raise SynthesisError(f"coupling beta must be >= 1, got {self.coupling}")
        if self.points == "grid" and self.grid_points is not None and self.grid_points < 2:
            raise SynthesisError(f"grid_points must be >= 2, got {self.grid_points}")

    def guarantee(self, design: str, n_rho: int = 1) -> str:
        if self.lyapunov == "constant":
            rate = "for arbitrarily fast variation of rho(t) in P (quadratic stability)"
        elif self.rate_bound > 0:
            rate = f"for rho(t) in P with |d rho_i/dt| <= {self.rate_bound:g}"
        else:
            rate = ("for frozen or slowly varying rho only (nu = 0: the rate term is dropped, no "
                    "guarantee for fast variation of rho)")
        where = (f"LMIs imposed on a {self.grid_points or default_grid_points(n_rho)}-point-per-axis grid of P (between grid points "
                 "see the verification)" if self.points == "grid" else
                 "LMIs imposed on the vertices of P" + (" with multi-convexity"
                                                         if self.lyapunov != "constant" else ""))
        what = ("L2 gain of the LPV closed loop (primal embedding)" if design == "l2" else
                "L2 gain of the incremental LPV closed loop, hence (paper Thm 1) incremental L2 gain "
                "of the nonlinear closed loop while rho stays in P")
        return f"{what} <= gamma {rate}; {where}"


PRESETS = {
    # the paper's numbers (0.91 / 0.98): Y affine, X constant, frozen rho, 11-point grid
    "paper": SynthesisOptions(lyapunov="affine_y", rate_bound=0.0, points="grid", coupling=1.0),
    # for FMU generation: a coupling margin keeps I - X Y away from singular (slower controller poles)
    "default": SynthesisOptions(lyapunov="affine_y", rate_bound=0.0, points="grid", coupling=1.1),
}


def preset_options(preset: str, **overrides) -> SynthesisOptions:
    if preset not in PRESETS:
        raise SynthesisError(f"unknown preset '{preset}' (choose from {', '.join(PRESETS)})")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return replace(PRESETS[preset], **overrides)


@dataclass(frozen=True, eq=False)
class SynthesisResult:
    gamma: float
    options: SynthesisOptions
    decision: Decision
    points: np.ndarray          # the scheduling points the LMIs were imposed on
    status: str
    solve_time: float
    setup_time: float


def _sym(n: int, name: str):
    return cp.Variable((n, n), symmetric=True, name=name)


def _affine_var(shape, n_rho: int, varying: bool, name: str, symmetric: bool = False):
    make = (lambda nm: _sym(shape[0], nm)) if symmetric else (lambda nm: cp.Variable(shape, name=nm))
    terms = [make(f"{name}0")]
    terms += [make(f"{name}{i + 1}") for i in range(n_rho)] if varying else []
    return terms


def _at(terms, rho):
    out = terms[0]
    for r, T in zip(rho, terms[1:]):
        out = out + r * T
    return out


def bounded_real_lmi(P: dict, X, Y, Ah, Bh, Ch, Dh, gamma, dX, dY, bmat=cp.bmat):
    """The bounded-real LMI matrix of the module docstring at one (rho, rho_dot); with numpy
    arrays and bmat=np.block it evaluates a solution (verify.py)."""
    A, B1, B2, C1, C2, D11, D12, D21 = (P[k] for k in ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21"))
    nw, nz = B1.shape[1], C1.shape[0]
    M11 = A @ X + X @ A.T + B2 @ Ch + (B2 @ Ch).T - dX
    M21 = Ah + (A + B2 @ Dh @ C2).T
    M22 = A.T @ Y + Y @ A + Bh @ C2 + (Bh @ C2).T + dY
    M31 = (B1 + B2 @ Dh @ D21).T
    M32 = (Y @ B1 + Bh @ D21).T
    M41 = C1 @ X + D12 @ Ch
    M42 = C1 + D12 @ Dh @ C2
    M43 = D11 + D12 @ Dh @ D21
    Iw, Iz = np.eye(nw), np.eye(nz)
    M = bmat([[M11, M21.T, M31.T, M41.T],
                 [M21, M22, M32.T, M42.T],
                 [M31, M32, -gamma * Iw, M43.T],
                 [M41, M42, M43, -gamma * Iz]])
    return 0.5 * (M + M.T)


def lmi_points(gp: GeneralizedPlant, options: SynthesisOptions) -> np.ndarray:
    sched = gp.lpv.scheduling
    if options.points == "vertices":
        return sched.vertices()
    return sched.grid(options.grid_points or default_grid_points(sched.n_rho))


def default_grid_points(n_rho: int) -> int:
    return {1: 11, 2: 5}.get(n_rho, 3)


def synthesize(gp: GeneralizedPlant, options: SynthesisOptions) -> SynthesisResult:
    """Minimize gamma subject to the LMIs; raises InfeasibleError / SynthesisError."""
    t0 = time.perf_counter()
    n_rho = gp.n_rho
    options.validate(n_rho)
    n = gp.order
    nu, ny = gp.B2.shape[1], gp.C2.shape[0]
    b2_constant = gp.B2.is_constant
    x_var = options.lyapunov == "affine_x"
    y_var = options.lyapunov == "affine_y"

    Xt = _affine_var((n, n), n_rho, x_var, "X", symmetric=True)
    Yt = _affine_var((n, n), n_rho, y_var, "Y", symmetric=True)
    Aht = _affine_var((n, n), n_rho, True, "Ahat")
    Cht = _affine_var((nu, n), n_rho, True, "Chat")
    Bh = cp.Variable((n, ny), name="Bhat")
    Dh = cp.Variable((nu, ny), name="Dhat")
    gamma = cp.Variable(name="gamma")

    cons = []
    if not b2_constant:
        cons.append(Dh == 0)            # B_k = B^ - Y B2(rho) D^ constant needs D^ = 0
    if y_var:
        B2 = gp.B2.terms[0]
        cons += [Yi @ B2 == 0 for Yi in Yt[1:]]    # Y_i B2 = 0: B_k constant (paper's footnote)

    scale = max(1.0, max(np.abs(T).max() for T in gp.A.terms))
    eps = options.strictness * scale
    points = lmi_points(gp, options)
    nu_ = options.rate_bound if (x_var or y_var) else 0.0
    rate_vertices = list(itertools.product(*[(-nu_, nu_)] * n_rho)) if nu_ > 0 else [(0.0,) * n_rho]
    size = 2 * n + gp.B1.shape[1] + gp.C1.shape[0]
    beta = options.coupling

    def lmi_at(rho, rate):
        P = gp.at(rho)
        X, Y = _at(Xt, rho), _at(Yt, rho)
        dX = _at([0 * Xt[0]] + Xt[1:], rate) if x_var else np.zeros((n, n))
        dY = _at([0 * Yt[0]] + Yt[1:], rate) if y_var else np.zeros((n, n))
        return bounded_real_lmi(P, X, Y, _at(Aht, rho), Bh, _at(Cht, rho), Dh, gamma, dX, dY), X, Y

    for rho in points:
        for rate in rate_vertices:
            cons.append(lmi_at(rho, rate)[0] << -eps * np.eye(size))
    # the coupling condition is affine in rho: its vertices cover all of P
    for rho in gp.lpv.scheduling.vertices():
        X, Y = _at(Xt, rho), _at(Yt, rho)
        cons.append(cp.bmat([[X, beta * np.eye(n)], [beta * np.eye(n), Y]]) >> 0)
    if options.points == "vertices" and (x_var or y_var):
        # multi-convexity: the LMI is quadratic in each rho_i; a PSD curvature along every axis
        # makes negativity on the vertices sufficient on all of P
        center = 0.5 * (gp.lpv.scheduling.lower + gp.lpv.scheduling.upper)
        for i in range(n_rho):
            e = np.zeros(n_rho)
            e[i] = 1.0
            Lp, Lm, L0 = (lmi_at(center + s * e, rate_vertices[0])[0] for s in (1.0, -1.0, 0.0))
            cons.append(0.5 * (Lp + Lm) - L0 >> 0)
    prob = cp.Problem(cp.Minimize(gamma), cons)
    t1 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise SynthesisError(f"LMI solver failed: {exc}") from None
    t2 = time.perf_counter()
    status = prob.status
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(f"design '{gp.design}': the LMI problem is infeasible (solver status '{status}'): no "
                              f"controller achieves the LMIs with options {asdict(options)}")
    if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE) or gamma.value is None:
        raise SynthesisError(f"LMI solver returned status '{status}' without a solution")
    if status == cp.OPTIMAL_INACCURATE:
        warnings.warn("LMI solver status 'optimal_inaccurate': the verification decides whether the "
                      "controller is acceptable", RuntimeWarning, stacklevel=2)

    def val(terms, shape):
        vals = [np.array(T.value, dtype=float) for T in terms]
        vals += [np.zeros(shape)] * (1 + n_rho - len(vals))
        return Affine(tuple(vals))

    X, Y = val(Xt, (n, n)), val(Yt, (n, n))
    X = Affine(tuple(0.5 * (T + T.T) for T in X.terms))
    Y = Affine(tuple(0.5 * (T + T.T) for T in Y.terms))
    if y_var:
        # Y_i B2 = 0 holds to solver accuracy; project it exactly so that B_k is constant to
        # round-off (the verification checks B_k on every grid point)
        B2 = gp.B2.terms[0]
        Pn = np.eye(n) - B2 @ np.linalg.pinv(B2)
        Y = Affine((Y.terms[0],) + tuple(Pn @ T @ Pn for T in Y.terms[1:]))
    decision = Decision(X=X, Y=Y, Ahat=val(Aht, (n, n)), Bhat=np.array(Bh.value, float),
                        Chat=val(Cht, (nu, n)), Dhat=np.zeros((nu, ny)) if not b2_constant
                        else np.array(Dh.value, float))
    return SynthesisResult(float(gamma.value), options, decision, points, status, t2 - t1, t1 - t0)


def build_controller(gp: GeneralizedPlant, result: SynthesisResult, *, design: str, preset: str,
                     input_names, output_names) -> IncrementalController:
    """dK(rho) from the decision data (realization.py has the reconstruction formula)."""
    d = result.decision
    Dk = d.Dhat.copy()
    rho0 = gp.lpv.scheduling.lower
    Bk = d.Bhat - d.Y(rho0) @ gp.B2(rho0) @ Dk
    sched = gp.lpv.scheduling
    return IncrementalController(
        design=design, preset=preset, gamma=result.gamma,
        guarantee=result.options.guarantee(design, gp.n_rho), options=asdict(result.options),
        scheduling_names=sched.names, scheduling_maps=sched.maps, lower=sched.lower.copy(),
        upper=sched.upper.copy(), input_names=tuple(input_names), output_names=tuple(output_names),
        decision=d, A=gp.A, B2=gp.B2, C2=gp.C2, Bk=Bk, Dk=Dk,
        solver={"status": result.status, "solve_time": result.solve_time,
                "setup_time": result.setup_time, "lmi_points": result.points.tolist()})
