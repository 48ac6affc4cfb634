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

Numerics: near the optimum the decision variables grow without bound (mainly Y on the weights'
states, which the controller knows exactly, and I - X Y singular for beta = 1), so the optimum is
an infimum and the gamma clarabel returns is where its tolerances stop it: round-off-level
changes of the problem data move it by up to about 0.5 %, a tighter tolerance lowers it (by about
1 % per decade of tolerance).
"""

from __future__ import annotations

import itertools
import time
import warnings
from dataclasses import asdict, dataclass, replace

import cvxpy as cp
import numpy as np
import scipy.linalg
import scipy.sparse

from ..designs import design_of
from ..errors import InfeasibleError, SynthesisError
from ..lpv.affine import Affine
from ..lpv.genplant import GeneralizedPlant
from .realization import Decision, IncrementalController

LYAPUNOV_CHOICES = ("constant", "affine_x", "affine_y")
POINT_CHOICES = ("grid", "vertices")

# one thread: the KKT systems are small, a second thread only adds overhead (on a loaded 2-core
# machine clarabel took 0.65 s instead of 1.2 s for the Duffing, same iterations and result)
CLARABEL_SETTINGS = {"max_threads": 1}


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
        return f"{design_of(design).guarantee} <= gamma {rate}; {where}"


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


def _t(M):
    """Transpose of a matrix, of a stack of matrices (numpy: the last two axes) or of a cvxpy
    expression."""
    return np.swapaxes(M, -1, -2) if isinstance(M, np.ndarray) else M.T


def bounded_real_lmi(P: dict, X, Y, Ah, Bh, Ch, Dh, gamma, dX, dY, bmat=cp.bmat,
                      plant_terms=True):
    """The bounded-real LMI matrix of the module docstring at one (rho, rho_dot); with numpy
    arrays and bmat=np.block it evaluates a solution (verify.py). The decision arguments may also be
    stacks (k, p, q) of numpy matrices: then it returns the stack of the k LMI matrices. With
    plant_terms=False the terms without a decision variable (A', B1', C1, D11) are left out: the
    LMI's linear part, which synthesize() evaluates on stacks of basis matrices."""
    A, B1, B2, C1, C2, D11, D12, D21 = (P[k] for k in ("A", "B1", "B2", "C1", "C2", "D11", "D12",
                                                       "D21"))
    nw, nz = B1.shape[1], C1.shape[0]
    c = 1.0 if plant_terms else 0.0
    M11 = A @ X + X @ A.T + B2 @ Ch + _t(B2 @ Ch) - dX
    M21 = Ah + _t(c * A + B2 @ Dh @ C2)
    M22 = A.T @ Y + Y @ A + Bh @ C2 + _t(Bh @ C2) + dY
    M31 = _t(c * B1 + B2 @ Dh @ D21)
    M32 = _t(Y @ B1 + Bh @ D21)
    M41 = C1 @ X + D12 @ Ch
    M42 = c * C1 + D12 @ Dh @ C2
    M43 = c * D11 + D12 @ Dh @ D21
    Iw, Iz = np.eye(nw), np.eye(nz)
    M = bmat([[M11, _t(M21), _t(M31), _t(M41)],
              [M21, M22, _t(M32), _t(M42)],
              [M31, M32, -gamma * Iw, _t(M43)],
              [M41, M42, M43, -gamma * Iz]])
    return 0.5 * (M + _t(M))


def lmi_points(gp: GeneralizedPlant, options: SynthesisOptions) -> np.ndarray:
    sched = gp.lpv.scheduling
    if options.points == "vertices":
        return sched.vertices()
    return sched.grid(options.grid_points or default_grid_points(sched.n_rho))


def default_grid_points(n_rho: int) -> int:
    return {1: 11, 2: 5}.get(n_rho, 3)


def _sym_basis(n: int) -> np.ndarray:
    """E_ii and E_ij + E_ji (i < j): a basis of the symmetric n x n matrices, (n(n+1)/2, n, n)."""
    out = np.zeros((n * (n + 1) // 2, n, n))
    for k, (i, j) in enumerate((i, j) for i in range(n) for j in range(i, n)):
        out[k, i, j] = out[k, j, i] = 1.0
    return out


@dataclass(frozen=True, eq=False)
class _Block:
    name: str            # decision matrix: gamma, X, Y, Ahat, Bhat, Chat, Dhat
    term: int            # 0: its constant term; i >= 1: its coefficient of rho_i
    basis: np.ndarray    # (k, p, q): the term is sum_j z[offset + j] basis[j]
    offset: int


class _Layout:
    """The decision variables as one vector z: each term of each decision matrix is a linear
    combination of basis matrices with coefficients taken from z."""

    def __init__(self, shapes: dict):
        self.shapes = shapes
        self.blocks: list[_Block] = []
        self.size = 0

    def add(self, name: str, term: int, basis: np.ndarray) -> None:
        self.blocks.append(_Block(name, term, basis, self.size))
        self.size += len(basis)

    def stacks(self, rho, rate) -> dict:
        """Every decision matrix (and dX, dY) at (rho, rho_dot) for z = e_0 ... e_{size-1}: one
        stack (size, p, q) per matrix, so that one batched evaluation of an expression linear in
        them gives all its coefficients of z."""
        out = {name: np.zeros((self.size,) + shape) for name, shape in self.shapes.items()}
        out["dX"], out["dY"] = np.zeros_like(out["X"]), np.zeros_like(out["Y"])
        for b in self.blocks:
            rows = slice(b.offset, b.offset + len(b.basis))
            out[b.name][rows] += (1.0 if b.term == 0 else rho[b.term - 1]) * b.basis
            if b.term and b.name in ("X", "Y"):
                out["d" + b.name][rows] += rate[b.term - 1] * b.basis
        return out

    def values(self, z: np.ndarray, n_rho: int) -> dict:
        """name -> [term 0, ..., term n_rho] of the decision matrices at the solution z."""
        out = {name: [np.zeros(shape) for _ in range(1 + n_rho)]
               for name, shape in self.shapes.items()}
        for b in self.blocks:
            out[b.name][b.term] = out[b.name][b.term] + np.tensordot(
                z[b.offset:b.offset + len(b.basis)], b.basis, axes=1)
        return out


def synthesize(gp: GeneralizedPlant, options: SynthesisOptions) -> SynthesisResult:
    """Minimize gamma subject to the LMIs; raises InfeasibleError / SynthesisError.

    Every LMI is affine in the decision variables. They are collected in one vector z (gamma, the
    free entries of the terms of X, Y, A^, C^ and of B^, D^), and each LMI is imposed as
    F0 + sum_j z_j F_j with the F_j obtained from bounded_real_lmi itself, evaluated once on stacks
    of basis matrices: cvxpy then compiles one small affine expression per LMI instead of thousands
    of atoms. Y_i B2 = 0 is imposed by the parametrization Y_i = N S_i N' (columns of N: an
    orthonormal basis of the null space of B2'), which gives exactly the symmetric Y_i with
    Y_i B2 = 0."""
    t0 = time.perf_counter()
    n_rho = gp.n_rho
    options.validate(n_rho)
    n = gp.order
    nu, ny = gp.B2.shape[1], gp.C2.shape[0]
    b2_constant = gp.B2.is_constant
    x_var = options.lyapunov == "affine_x"
    y_var = options.lyapunov == "affine_y"

    layout = _Layout({"gamma": (1, 1), "X": (n, n), "Y": (n, n), "Ahat": (n, n), "Bhat": (n, ny),
                      "Chat": (nu, n), "Dhat": (nu, ny)})
    layout.add("gamma", 0, np.ones((1, 1, 1)))
    sym = _sym_basis(n)
    null_b2 = scipy.linalg.null_space(gp.B2.terms[0].T)       # Y_i B2 = 0 (paper's footnote)
    y_term_basis = null_b2 @ _sym_basis(null_b2.shape[1]) @ null_b2.T
    for term in range(1 + n_rho):
        if term == 0 or x_var:
            layout.add("X", term, sym)
        if term == 0 or y_var:
            layout.add("Y", term, sym if term == 0 else y_term_basis)
        layout.add("Ahat", term, np.eye(n * n).reshape(-1, n, n))
        layout.add("Chat", term, np.eye(nu * n).reshape(-1, nu, n))
    layout.add("Bhat", 0, np.eye(n * ny).reshape(-1, n, ny))
    if b2_constant:                     # else D^ = 0: B_k = B^ - Y B2(rho) D^ constant needs it
        layout.add("Dhat", 0, np.eye(nu * ny).reshape(-1, nu, ny))
    z = cp.Variable(layout.size, name="z")

    def psd(F0, F):
        """The constraint F0 + sum_j z_j F[j] >= 0 (F0 and every F[j] symmetric m x m)."""
        m = F0.shape[0]
        coeffs = scipy.sparse.csr_matrix(F.reshape(layout.size, m * m).T)
        return cp.reshape(coeffs @ z, (m, m), order="C") + F0 >> 0

    def lmi_at(rho, rate):
        """(F0, F): the LMI matrix at (rho, rho_dot) is F0 + sum_j z_j F[j]."""
        P = gp.at(rho)
        zero = {name: np.zeros(shape) for name, shape in layout.shapes.items()}
        F0 = bounded_real_lmi(P, zero["X"], zero["Y"], zero["Ahat"], zero["Bhat"], zero["Chat"],
                              zero["Dhat"], 0.0, zero["X"], zero["Y"], bmat=np.block)
        s = layout.stacks(rho, rate)
        F = bounded_real_lmi(P, s["X"], s["Y"], s["Ahat"], s["Bhat"], s["Chat"], s["Dhat"],
                             s["gamma"], s["dX"], s["dY"], bmat=np.block, plant_terms=False)
        return F0, F

    scale = max(1.0, max(np.abs(T).max() for T in gp.A.terms))
    eps = options.strictness * scale
    points = lmi_points(gp, options)
    nu_ = options.rate_bound if (x_var or y_var) else 0.0
    rate_vertices = list(itertools.product(*[(-nu_, nu_)] * n_rho)) if nu_ > 0 else [(0.0,) * n_rho]
    size = 2 * n + gp.B1.shape[1] + gp.C1.shape[0]
    beta = options.coupling

    cons = []
    for rho in points:
        for rate in rate_vertices:
            F0, F = lmi_at(rho, rate)
            cons.append(psd(-F0 - eps * np.eye(size), -F))        # LMI < -eps I
    # the coupling condition [X beta I; beta I Y] >= 0 is affine in rho: its vertices cover all of P
    coupling0 = np.kron([[0.0, beta], [beta, 0.0]], np.eye(n))
    for rho in gp.lpv.scheduling.vertices():
        s = layout.stacks(rho, rate_vertices[0])
        zn = np.zeros((layout.size, n, n))
        cons.append(psd(coupling0, np.block([[s["X"], zn], [zn, s["Y"]]])))
    if options.points == "vertices" and (x_var or y_var):
        # multi-convexity: the LMI is quadratic in each rho_i; a PSD curvature along every axis
        # makes negativity on the vertices sufficient on all of P
        center = 0.5 * (gp.lpv.scheduling.lower + gp.lpv.scheduling.upper)
        for i in range(n_rho):
            e = np.zeros(n_rho)
            e[i] = 1.0
            (Fp0, Fp), (Fm0, Fm), (Fc0, Fc) = (lmi_at(center + sign * e, rate_vertices[0])
                                               for sign in (1.0, -1.0, 0.0))
            cons.append(psd(0.5 * (Fp0 + Fm0) - Fc0, 0.5 * (Fp + Fm) - Fc))
    prob = cp.Problem(cp.Minimize(z[0]), cons)
    t1 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prob.solve(solver=cp.CLARABEL, **CLARABEL_SETTINGS)
    except cp.error.SolverError as exc:
        raise SynthesisError(f"LMI solver failed: {exc}") from None
    t2 = time.perf_counter()
    status = prob.status
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(f"design '{gp.design}': the LMI problem is infeasible (solver status '{status}'): no "
                              f"controller achieves the LMIs with options {asdict(options)}")
    if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE) or z.value is None:
        raise SynthesisError(f"LMI solver returned status '{status}' without a solution")
    if status == cp.OPTIMAL_INACCURATE:
        warnings.warn("LMI solver status 'optimal_inaccurate': the verification decides whether the "
                      "controller is acceptable", RuntimeWarning, stacklevel=2)

    v = layout.values(np.asarray(z.value, dtype=float), n_rho)
    X = Affine(tuple(0.5 * (T + T.T) for T in v["X"]))
    Y = Affine(tuple(0.5 * (T + T.T) for T in v["Y"]))
    if y_var:
        # Y_i B2 = 0 holds to round-off; project it exactly so that B_k is constant to round-off
        # (the verification checks B_k on every grid point)
        B2 = gp.B2.terms[0]
        Pn = np.eye(n) - B2 @ np.linalg.pinv(B2)
        Y = Affine((Y.terms[0],) + tuple(Pn @ T @ Pn for T in Y.terms[1:]))
    decision = Decision(X=X, Y=Y, Ahat=Affine(tuple(v["Ahat"])), Bhat=v["Bhat"][0],
                        Chat=Affine(tuple(v["Chat"])), Dhat=v["Dhat"][0])
    return SynthesisResult(float(z.value[0]), options, decision, points, status, t2 - t1, t1 - t0)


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
