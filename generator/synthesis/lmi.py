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

Formulation (issue 10): A^ appears only in the (2,1) block, with identity coefficient, so by the
projection lemma the LMI holds for some A^ at rho if and only if its two principal sub-matrices
without that block hold,

  L_X = rows/columns (1, 3, 4) < 0   (X, C^, D^)      L_Y = rows/columns (2, 3, 4) < 0   (Y, B^, D^),

and one A^ that works is explicit: with Psi the LMI at A^ = 0 and the blocks 1, 2, 3 = (1), (2),
(3, 4), the choice A^ = Psi23 Psi33^-1 Psi31 - Psi21 makes the Schur complement of the -gamma
blocks block-diagonal, [S11 0; 0 S22] < 0, which is L_X < 0 and L_Y < 0 again. That A^ is affine
in rho when one of Psi23 (Y, B1, C1, C2 terms) and Psi31 (X, C^, B1, B2 D^ terms) is constant:
with Y affine this needs C^ constant (measured: gamma changes by < 0.5 % on the Duffing), with X
affine it holds as is. Other cases (rho-dependent B1, C1, D11, D12, D21) keep the full LMI. The
eliminated problem has no A^ variables (2 n^2 of ~3 n^2 for n = 18) and LMIs of size n + nw + nz
instead of 2 n + nw + nz; a sub-LMI that is affine in rho (L_X with X and C^ constant, L_Y with Y
constant) is imposed on the vertices of P, which covers all of P.

Numerics (measured, bench/bench_synthesis.py): the LMI entries span many decades inside one
matrix -- the weights' poles (2.5e-4 and 8e4 rad/s) multiply X and Y, whose entries range from
~1 to ~1e4 at the optimum -- and clarabel equilibrates a PSD cone with one scale only, so its
stopping tests, relative to the largest entries, were met far from the optimum: gamma 2.5-4.5 %
high on the Duffing, 80-200 iterations, NumericalError at the first iteration for chains of 4 to
7 masses. Each LMI is therefore solved as the congruent D L D < 0 (the same condition: nothing
to undo in the controller) with D = diag(L_ii)^-1/2 of a cheap pilot solution (LMIs on the
vertices only, tolerance 1e-2): the final solve sees matrices with a unit diagonal near its
optimum. With that, every chain of 1 to 8 masses is solved in 25-35 iterations (every controller
verified) and the Duffing's gamma is the lower, accurate one. Near the optimum I - X Y is close
to singular for beta = 1 (an infimum), which is why the default preset keeps beta = 1.1. The
cost of an iteration is that of clarabel's KKT factorization, ~(LMI rows) x (variables the LMI
touches)^2: the affine Lyapunov block is therefore parametrized by its values at the vertices of
a simplex of P (_Layout), so that an LMI at a vertex touches one of them only (-7 % per
iteration at 16 plant states).
"""

from __future__ import annotations

import itertools
import math
import time
import warnings
from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg
import scipy.sparse

from ..errors import LmiInfeasibleError, SolverTroubleError, SynthesisError
from ..lazy import lazy_module
from ..lpv.affine import Affine
from ..lpv.genplant import GeneralizedPlant
from .options import MAX_LMI_BYTES, SynthesisOptions, default_grid_points
from .realization import Decision, IncrementalController
from .solvability import check_generalized_plant, time_scales

#: cvxpy is imported on first use: a module that only reads these types (the controller JSON, a
#: campaign) does not pay for the solver stack
cp = lazy_module("cvxpy")

# one thread: the KKT systems are small, a second thread only adds overhead (on a loaded 2-core
# machine clarabel took 0.65 s instead of 1.2 s for the Duffing, same iterations and result).
# Tolerances 1e-6 (gap) and 1e-7 (feasibility) instead of clarabel's 1e-8 save ~25 % of the
# iterations at 16 plant states and move gamma by < 0.05 % (bench: chains of 1, 5 and 8 masses).
CLARABEL_SETTINGS = {"max_threads": 1, "tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-7}


#: the pilot solve that measures the scale of each LMI's rows (module docstring, Numerics)
PILOT_SETTINGS = {**CLARABEL_SETTINGS, "tol_gap_abs": 1e-2, "tol_gap_rel": 1e-2, "tol_feas": 1e-2,
                  "max_iter": 60}


PILOT_ATTEMPTS = (PILOT_SETTINGS, {**PILOT_SETTINGS, "static_regularization_constant": 1e-7},
                  {**PILOT_SETTINGS, "static_regularization_constant": 1e-6})


#: the final solve, in order until one ends with a solution that satisfies its LMIs: first
#: without iterative refinement (a quarter of clarabel's time at 16 plant states, gamma within
#: 0.15 %), then clarabel's defaults, then a raised static regularization -- clarabel's KKT
#: factorization fails at the first iteration for some well-posed problems (chains of 3 and 4
#: masses) unless it is raised (measured: gamma within 0.05 %)
SOLVER_ATTEMPTS = ({**CLARABEL_SETTINGS, "iterative_refinement_enable": False}, CLARABEL_SETTINGS,
                   {**CLARABEL_SETTINGS, "static_regularization_constant": 1e-7},
                   {**CLARABEL_SETTINGS, "static_regularization_constant": 1e-6})


#: a solution whose scaled LMIs have an eigenvalue below -LMI_VIOLATION x their largest one
#: makes the next attempt run (after the last one: a warning, the verification decides)
LMI_VIOLATION = 1e-6


@dataclass(frozen=True, eq=False)
class SynthesisResult:
    gamma: float
    options: SynthesisOptions
    decision: Decision
    points: np.ndarray          # the scheduling points the LMIs were imposed on
    status: str
    solve_time: float
    setup_time: float
    iterations: int = 0         # of the final solve (the pilot's are not counted)
    formulation: str = "full"   # 'eliminated' (A^ by the projection lemma) or 'full'
    remedies: tuple[str, ...] = ()   # after a failed synthesis: what each tried remedy gave


def _t(M):
    """Transpose of a matrix, of a stack of matrices (numpy: the last two axes) or of a cvxpy
    expression."""
    return np.swapaxes(M, -1, -2) if isinstance(M, np.ndarray) else M.T


def bounded_real_lmi(P: dict, X, Y, Ah, Bh, Ch, Dh, gamma, dX, dY, bmat=None,
                      plant_terms=True):
    """The bounded-real LMI matrix of the module docstring at one (rho, rho_dot); with numpy
    arrays and bmat=np.block it evaluates a solution (verify.py). The decision arguments may also be
    stacks (k, p, q) of numpy matrices: then it returns the stack of the k LMI matrices. With
    plant_terms=False the terms without a decision variable (A', B1', C1, D11) are left out: the
    LMI's linear part, which synthesize() evaluates on stacks of basis matrices."""
    bmat = cp.bmat if bmat is None else bmat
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


def _sym_basis(n: int) -> np.ndarray:
    """E_ii and E_ij + E_ji (i < j): a basis of the symmetric n x n matrices, (n(n+1)/2, n, n)."""
    out = np.zeros((n * (n + 1) // 2, n, n))
    for k, (i, j) in enumerate((a, b) for a in range(n) for b in range(a, n)):
        out[k, i, j] = out[k, j, i] = 1.0
    return out


@dataclass(frozen=True, eq=False)
class _Block:
    name: str            # decision matrix: gamma, X, Y, Ahat, Bhat, Chat, Dhat
    term: int            # 0: its constant term; i >= 1: its coefficient of rho_i; -1: a vertex block
    basis: np.ndarray    # (k, p, q): the term is sum_j z[offset + j] basis[j]
    offset: int
    vertex: int = -1     # >= 0: the matrix's value at vertex `vertex` of the simplex of P, weighted


class _Layout:
    """The decision variables as one vector z: each term of each decision matrix is a linear
    combination of basis matrices with coefficients taken from z.

    An affine matrix M(rho) may be given by its terms (M0, M_i) or by its values M_v at the 1 +
    n_rho vertices v_0 = lower, v_i = lower + (upper_i - lower_i) e_i of a simplex of P:
    M(rho) = sum_v lambda_v(rho) M_v. The second form makes an LMI at a vertex of P depend on one
    M_v only, which keeps the solver's Schur complement of that LMI small (issue 10)."""

    def __init__(self, shapes: dict, lower, upper):
        self.shapes = shapes
        self.blocks: list[_Block] = []
        self.size = 0
        self.lower = np.asarray(lower, dtype=float)
        self.width = np.asarray(upper, dtype=float) - self.lower

    def add(self, name: str, term: int, basis: np.ndarray, vertex: int = -1) -> None:
        self.blocks.append(_Block(name, term, basis, self.size, vertex))
        self.size += len(basis)

    def _lambdas(self, rho) -> np.ndarray:
        t = (np.asarray(rho, dtype=float) - self.lower) / self.width
        return np.concatenate([[1.0 - t.sum()], t])

    def _weight(self, b: _Block, rho, rate) -> tuple[float, float]:
        """(multiplier of the block's matrix at rho, multiplier in d/dt at rho_dot)."""
        if b.vertex >= 0:
            dt = np.asarray(rate, dtype=float) / self.width
            return self._lambdas(rho)[b.vertex], (np.concatenate([[-dt.sum()], dt])[b.vertex])
        if b.term == 0:
            return 1.0, 0.0
        return rho[b.term - 1], rate[b.term - 1]

    def stacks(self, rho, rate) -> dict:
        """Every decision matrix (and dX, dY) at (rho, rho_dot) for z = e_0 ... e_{size-1}: one
        stack (size, p, q) per matrix, so that one batched evaluation of an expression linear in
        them gives all its coefficients of z."""
        out = {name: np.zeros((self.size,) + shape) for name, shape in self.shapes.items()}
        out["dX"], out["dY"] = np.zeros_like(out["X"]), np.zeros_like(out["Y"])
        for b in self.blocks:
            rows = slice(b.offset, b.offset + len(b.basis))
            weight, rate_weight = self._weight(b, rho, rate)
            if weight:
                out[b.name][rows] += weight * b.basis
            if rate_weight and b.name in ("X", "Y"):
                out["d" + b.name][rows] += rate_weight * b.basis
        return out

    def values(self, z: np.ndarray, n_rho: int) -> dict:
        """name -> [term 0, ..., term n_rho] of the decision matrices at the solution z."""
        out = {name: [np.zeros(shape) for _ in range(1 + n_rho)]
               for name, shape in self.shapes.items()}
        for b in self.blocks:
            M = np.tensordot(z[b.offset:b.offset + len(b.basis)], b.basis, axes=1)
            if b.vertex < 0:
                out[b.name][b.term] = out[b.name][b.term] + M
                continue
            # lambda_v(rho) = c0 + sum_i c_i rho_i
            c = np.zeros(1 + n_rho)
            if b.vertex == 0:
                c[0] = 1.0 + np.sum(self.lower / self.width)
                c[1:] = -1.0 / self.width
            else:
                i = b.vertex - 1
                c[0] = -self.lower[i] / self.width[i]
                c[b.vertex] = 1.0 / self.width[i]
            for k in range(1 + n_rho):
                out[b.name][k] = out[b.name][k] + c[k] * M
        return out


def synthesize(gp: GeneralizedPlant, options: SynthesisOptions) -> SynthesisResult:
    """Minimize gamma subject to the LMIs; raises InfeasibleError / SynthesisError naming the cause.

    Before solving, the options are validated and the generalized plant checked
    (solvability.py: finite and representable data, stabilizable and detectable at every LMI
    point, enough control inputs for tracking). The LMIs are those of the module docstring, with
    A^ eliminated where that is exact; a pilot solve on the vertices of P scales every LMI by a
    congruence, and the final solve minimizes gamma. Solver statuses other than 'optimal' and
    'optimal_inaccurate' (a warning: the verification decides) raise SynthesisError."""
    t0 = time.perf_counter()
    options.validate(gp.n_rho)
    problem = _LmiProblem(gp, options)
    check_generalized_plant(gp, problem.points)
    problem.check_size()
    cones = problem.cones(problem.points)
    scalings = problem.pilot_scalings(cones)
    t1 = time.perf_counter()
    prob, violated = None, 0.0
    for settings in SOLVER_ATTEMPTS:
        # an outcome that ends the attempts: a solution that satisfies its LMIs, or a certificate;
        # otherwise the last outcome stands (clarabel leaves z at its last solution)
        attempt = problem.solve(cones, scalings, settings)
        if attempt is None:
            continue
        prob, violated = attempt, 0.0
        if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            violated = problem.violation(cones, scalings)
            if violated <= LMI_VIOLATION:
                break
        elif prob.status in (cp.INFEASIBLE, cp.UNBOUNDED):
            break
    t2 = time.perf_counter()
    if prob is None:
        raise problem.numerical_trouble("stopped with a numerical error")
    status = prob.status
    iterations = int(prob.solver_stats.num_iters or 0) if prob.solver_stats else 0
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise LmiInfeasibleError(
            f"design '{gp.design.name}': the LMI problem is infeasible (solver status '{status}'): no "
            f"controller achieves the LMIs with options {asdict(options)} (the generalized plant "
            f"is stabilizable and detectable: the weights ask for more than the plant can do, or "
            f"the LMIs' conditions on P are too strict -- try lyapunov 'affine_y' or a smaller "
            f"scheduling range)")
    if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        raise SynthesisError(f"design '{gp.design.name}': LMI solver status '{status}' (gamma unbounded "
                             f"below): the LMIs are ill-posed for these options")
    if status == cp.USER_LIMIT:
        raise problem.numerical_trouble(
            f"stopped at its iteration limit ({iterations} iterations) before its tolerances were met")
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise problem.numerical_trouble(f"returned status '{status}'")
    z = problem.z.value
    if z is None or not np.all(np.isfinite(z)) or not z[0] > 0:
        raise problem.numerical_trouble(f"returned status '{status}' without a finite solution")
    if status == cp.OPTIMAL_INACCURATE or violated > LMI_VIOLATION:
        # every attempt ended so: keep the last solution, the verification decides
        worse = (f", its solution violates the LMIs by up to {violated:.2g} (relative)"
                 if violated > LMI_VIOLATION else "")
        warnings.warn(f"LMI solver status '{status}'{worse}: the verification decides whether the "
                      "controller is acceptable", RuntimeWarning, stacklevel=2)
    decision = problem.decision(np.asarray(z, dtype=float))
    return SynthesisResult(float(z[0]), options, decision, problem.points, status, t2 - t1, t1 - t0,
                           iterations=iterations,
                           formulation="eliminated" if problem.eliminate else "full")


class _LmiProblem:
    """The LMIs of one synthesis as cones F0 + sum_j z_j F_j >= 0 over the decision vector z."""

    def __init__(self, gp: GeneralizedPlant, options: SynthesisOptions):
        self.gp, self.options = gp, options
        n_rho = gp.n_rho
        self.n = n = gp.order
        nu, ny = gp.B2.shape[1], gp.C2.shape[0]
        self.x_var = x_var = options.lyapunov == "affine_x"
        self.y_var = y_var = options.lyapunov == "affine_y"
        b2_constant = gp.B2.is_constant
        self.eliminate, self.chat_constant = _elimination(gp, options)

        sched = gp.lpv.scheduling
        self.layout = layout = _Layout({"gamma": (1, 1), "X": (n, n), "Y": (n, n), "Ahat": (n, n),
                                        "Bhat": (n, ny), "Chat": (nu, n), "Dhat": (nu, ny)},
                                       sched.lower, sched.upper)
        layout.add("gamma", 0, np.ones((1, 1, 1)))
        sym = _sym_basis(n)
        vertices = range(1 + n_rho)
        # the Lyapunov block that is affine in rho by its values at the simplex's vertices
        if x_var:
            for v in vertices:
                layout.add("X", -1, sym, vertex=v)
        else:
            layout.add("X", 0, sym)
        if y_var:
            # Y_i B2 = 0 (paper's footnote): with the columns of N an orthonormal basis of the null
            # space of B2' and those of R one of its range, Y = [N R] [S Q; Q' T] [N R]' with
            # only S depending on rho (Y_v = N S_v N' + the shared part)
            B2 = gp.B2.terms[0]
            N = scipy.linalg.null_space(B2.T)
            R = scipy.linalg.orth(B2)
            mixed = np.array([np.outer(N[:, i], R[:, j]) + np.outer(R[:, j], N[:, i])
                              for i in range(N.shape[1]) for j in range(R.shape[1])])
            shared = np.concatenate([mixed.reshape(-1, n, n), R @ _sym_basis(R.shape[1]) @ R.T])
            layout.add("Y", 0, shared)
            for v in vertices:
                layout.add("Y", -1, N @ _sym_basis(N.shape[1]) @ N.T, vertex=v)
        else:
            layout.add("Y", 0, sym)
        for term in range(1 + n_rho):
            if not self.eliminate:
                layout.add("Ahat", term, np.eye(n * n).reshape(-1, n, n))
            if term == 0 or not self.chat_constant:
                layout.add("Chat", term, np.eye(nu * n).reshape(-1, nu, n))
        layout.add("Bhat", 0, np.eye(n * ny).reshape(-1, n, ny))
        if b2_constant:                     # else D^ = 0: B_k = B^ - Y B2(rho) D^ constant needs it
            layout.add("Dhat", 0, np.eye(nu * ny).reshape(-1, nu, ny))
        self.z = cp.Variable(layout.size, name="z")

        self.points = lmi_points(gp, options)
        nu_ = options.rate_bound if (x_var or y_var) else 0.0
        self.rate_vertices = (list(itertools.product(*[(-nu_, nu_)] * n_rho)) if nu_ > 0
                              else [(0.0,) * n_rho])
        self.size = 2 * n + gp.B1.shape[1] + gp.C1.shape[0]
        scale = max(1.0, max(np.abs(T).max() for T in gp.A.terms))
        self.eps = options.strictness * scale

    # ------------------------------------------------------------------ the LMIs
    def lmi_at(self, rho, rate):
        """(F0, F): the full LMI matrix at (rho, rho_dot) is F0 + sum_j z_j F[j]."""
        P = self.gp.at(rho)
        zero = {name: np.zeros(shape) for name, shape in self.layout.shapes.items()}
        F0 = bounded_real_lmi(P, zero["X"], zero["Y"], zero["Ahat"], zero["Bhat"], zero["Chat"],
                              zero["Dhat"], 0.0, zero["X"], zero["Y"], bmat=np.block)
        s = self.layout.stacks(rho, rate)
        F = bounded_real_lmi(P, s["X"], s["Y"], s["Ahat"], s["Bhat"], s["Chat"], s["Dhat"],
                             s["gamma"], s["dX"], s["dY"], bmat=np.block, plant_terms=False)
        return F0, F

    def _blocks(self):
        """(rows of the LMI, affine in rho?, depends on rho_dot?) of each LMI imposed: the full
        LMI, or L_X and L_Y (module docstring)."""
        n, size = self.n, self.size
        if not self.eliminate:
            return [(np.arange(size), False, True)]
        lx_affine = not self.x_var and (self.chat_constant or self.gp.B2.is_constant)
        ly_affine = not self.y_var
        return [(np.r_[0:n, 2 * n:size], lx_affine, self.x_var),
                (np.r_[n:size], ly_affine, self.y_var)]

    def cones(self, points) -> list[tuple[np.ndarray, np.ndarray]]:
        """(F0, F) of every cone F0 + sum_j z_j F[j] >= 0: -LMI - eps I on `points` (affine
        sub-LMIs on the vertices of P), the coupling on the vertices, and for points = 'vertices'
        the multi-convexity of every LMI that is not affine in rho."""
        sched = self.gp.lpv.scheduling
        vertices = sched.vertices()
        out = []
        for rows, affine, rate_dependent in self._blocks():
            where = vertices if affine else points
            rates = self.rate_vertices if rate_dependent else self.rate_vertices[:1]
            ix = np.ix_(rows, rows)
            for rho in where:
                for rate in rates:
                    F0, F = self.lmi_at(rho, rate)
                    out.append((-F0[ix] - self.eps * np.eye(len(rows)), -F[:, rows][:, :, rows]))
            if self.options.points == "vertices" and not affine:
                # multi-convexity: the LMI is quadratic in each rho_i; a PSD curvature along every
                # axis makes negativity on the vertices sufficient on all of P
                center = 0.5 * (sched.lower + sched.upper)
                for i in range(self.gp.n_rho):
                    e = np.zeros(self.gp.n_rho)
                    e[i] = 1.0
                    (Fp0, Fp), (Fm0, Fm), (Fc0, Fc) = (self.lmi_at(center + sign * e, rates[0])
                                                       for sign in (1.0, -1.0, 0.0))
                    out.append(((0.5 * (Fp0 + Fm0) - Fc0)[ix],
                                (0.5 * (Fp + Fm) - Fc)[:, rows][:, :, rows]))
        # the coupling condition [X beta I; beta I Y] >= 0 is affine in rho: its vertices cover P
        n = self.n
        coupling0 = np.kron([[0.0, self.options.coupling], [self.options.coupling, 0.0]], np.eye(n))
        for rho in vertices:
            s = self.layout.stacks(rho, self.rate_vertices[0])
            zn = np.zeros((self.layout.size, n, n))
            out.append((coupling0, np.block([[s["X"], zn], [zn, s["Y"]]])))
        return out

    def check_size(self) -> None:
        """Bound the memory of the LMI data before building it."""
        blocks = self._blocks()
        n_vertices = 2 ** self.gp.n_rho
        total = 0.0
        for rows, affine, rate_dependent in blocks:
            count = (n_vertices if affine else len(self.points)) * (
                len(self.rate_vertices) if rate_dependent else 1)
            total += count * len(rows) ** 2
        total += n_vertices * (2 * self.n) ** 2
        nbytes = 8.0 * self.layout.size * total
        if nbytes > MAX_LMI_BYTES:
            raise SynthesisError(
                f"design '{self.gp.design.name}': the LMI problem is too large ({self.layout.size} "
                f"variables, about {nbytes / 1e9:.1f} GB of LMI data, limit "
                f"{MAX_LMI_BYTES / 1e9:g} GB): use fewer grid points or the 'constant' lyapunov")

    # ------------------------------------------------------------------ solving
    def solve(self, cones, scalings, settings):
        """Minimize gamma over the cones (each congruence-scaled by its d: D F D, D = diag(d));
        the cvxpy problem, or None when clarabel fails."""
        z, size = self.z, self.layout.size
        constraints = []
        for k, (F0, F) in enumerate(cones):
            if scalings is not None:
                d = scalings[k]
                F0 = F0 * np.outer(d, d)
                F = F * np.outer(d, d)[None]
            m = F0.shape[0]
            coeffs = scipy.sparse.csr_matrix(F.reshape(size, m * m).T)
            constraints.append(cp.reshape(coeffs @ z, (m, m), order="C") + F0 >> 0)
        prob = cp.Problem(cp.Minimize(z[0]), constraints)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver=cp.CLARABEL, **settings)
        except cp.error.SolverError:
            return None
        return prob

    def violation(self, cones, scalings) -> float:
        """The largest violation of a (scaled) cone at the solution z, relative to the cone's
        largest eigenvalue (0 when z satisfies them all; inf without a finite z)."""
        z = self.z.value
        if z is None or not np.all(np.isfinite(z)):
            return math.inf
        worst = 0.0
        for k, (F0, F) in enumerate(cones):
            M = F0 + np.tensordot(z, F, axes=1)
            if scalings is not None:
                M = M * np.outer(scalings[k], scalings[k])
            ev = np.linalg.eigvalsh(0.5 * (M + M.T))
            worst = max(worst, -ev[0] / max(1.0, abs(ev[-1])))
        return float(worst)

    def pilot_scalings(self, cones):
        """d = diag(M)^-1/2 per cone, M the cone's matrix at a rough solution of the LMIs on the
        vertices of P only; None when that pilot fails (the final solve then runs unscaled)."""
        pilot_cones = self.cones(self.gp.lpv.scheduling.vertices())
        for settings in PILOT_ATTEMPTS:
            prob = self.solve(pilot_cones, None, settings)
            if prob is not None:
                break
        if prob is None or prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE, cp.USER_LIMIT):
            return None
        z = self.z.value
        if z is None or not np.all(np.isfinite(z)):
            return None
        out = []
        for F0, F in cones:
            diag = np.abs(np.diagonal(F0) + np.tensordot(z, np.diagonal(F, axis1=1, axis2=2), axes=1))
            top = diag.max()
            if not top > 0:
                return None
            out.append(1.0 / np.sqrt(np.maximum(diag, 1e-10 * top)))
        return out

    def numerical_trouble(self, what: str) -> SynthesisError:
        """The error for a solver that did not reach a solution, with what to try."""
        gp, options = self.gp, self.options
        center = 0.5 * (gp.lpv.scheduling.lower + gp.lpv.scheduling.upper)
        slow, fast = time_scales(gp, center)
        hints = []
        if options.coupling < 1.5:
            hints.append("a larger coupling margin (--coupling 1.5)")
        if options.points == "grid" and len(self.points) > 2 ** gp.n_rho:
            fewer = max(2, (options.grid_points or default_grid_points(gp.n_rho)) // 2)
            hints.append(f"fewer grid points (--grid-points {fewer})")
        hints.append("weights with poles closer to the plant's time scales")
        diagnosis = (f"design '{gp.design.name}': the LMI solver (clarabel) {what}: the problem "
                     f"is badly conditioned (the generalized plant's time scales span {slow:.2g} "
                     f"to {fast:.2g} rad/s, {self.layout.size} decision variables)")
        return SolverTroubleError(diagnosis + "; try " + ", or ".join(hints), diagnosis=diagnosis,
                                  outcome=f"the solver {what}")

    # ------------------------------------------------------------------ the solution
    def decision(self, z: np.ndarray) -> Decision:
        gp, n = self.gp, self.n
        v = self.layout.values(z, gp.n_rho)
        X = Affine(tuple(0.5 * (T + T.T) for T in v["X"]))
        Y = Affine(tuple(0.5 * (T + T.T) for T in v["Y"]))
        if self.y_var:
            # Y_i B2 = 0 holds to round-off; project it exactly so that B_k is constant to
            # round-off (the verification checks B_k on every grid point)
            B2 = gp.B2.terms[0]
            Pn = np.eye(n) - B2 @ np.linalg.pinv(B2)
            Y = Affine((Y.terms[0],) + tuple(Pn @ T @ Pn for T in Y.terms[1:]))
        Bhat, Chat, Dhat, gamma = v["Bhat"][0], Affine(tuple(v["Chat"])), v["Dhat"][0], z[0]
        Ahat = (_central_ahat(gp, X, Y, Bhat, Chat, Dhat, gamma, self.points) if self.eliminate
                else Affine(tuple(v["Ahat"])))
        return Decision(X=X, Y=Y, Ahat=Ahat, Bhat=Bhat, Chat=Chat, Dhat=Dhat)


def _elimination(gp: GeneralizedPlant, options: SynthesisOptions) -> tuple[bool, bool]:
    """(eliminate A^, C^ constant): A^ = Psi23 Psi33^-1 Psi31 - Psi21 (module docstring) is affine
    in rho when Psi33 is constant and Psi23 or Psi31 is."""
    def constant(*names):
        return all(getattr(gp, name).is_constant for name in names)
    if not constant("B1", "C1", "D11", "D12", "D21"):
        return False, False
    # Psi23 = [Y B1 + B^ D21, (C1 + D12 D^ C2)']: constant with Y constant and D^ C2 constant
    # (D^ = 0 when B2 depends on rho)
    if options.lyapunov != "affine_y" and (constant("C2") or not gp.B2.is_constant):
        return True, False
    # Psi31 = [(B1 + B2 D^ D21)'; C1 X + D12 C^]: constant with X and C^ constant
    if options.lyapunov != "affine_x":
        return True, True
    return False, False


def _central_ahat(gp: GeneralizedPlant, X: Affine, Y: Affine, Bhat, Chat: Affine, Dhat,
                  gamma: float, points) -> Affine:
    """A^(rho) = Psi23 Psi33^-1 Psi31 - Psi21 (module docstring), affine in rho by the choice of
    the formulation: its terms from 1 + n_rho evaluations, checked on every LMI point."""
    n = gp.order
    zero = np.zeros((n, n))

    def at(rho):
        Psi = bounded_real_lmi(gp.at(rho), X(rho), Y(rho), zero, Bhat, Chat(rho), Dhat, gamma,
                               zero, zero, bmat=np.block)
        return (Psi[n:2 * n, 2 * n:] @ np.linalg.solve(Psi[2 * n:, 2 * n:], Psi[2 * n:, :n])
                - Psi[n:2 * n, :n])

    rho0 = np.zeros(gp.n_rho)
    A0 = at(rho0)
    terms = []
    for i in range(gp.n_rho):
        e = np.zeros(gp.n_rho)
        e[i] = 1.0
        terms.append(at(e) - A0)
    Ahat = Affine((A0,) + tuple(terms))
    scale = max(np.abs(A0).max(), max((np.abs(T).max() for T in terms), default=0.0), 1e-300)
    for rho in points:
        if np.abs(Ahat(rho) - at(rho)).max() > 1e-8 * scale * (1 + np.abs(rho).max()):
            raise SynthesisError(f"design '{gp.design.name}': internal error: the eliminated A^ is not "
                                 f"affine in rho at rho = {list(rho)}")
    return Ahat


def build_controller(gp: GeneralizedPlant, result: SynthesisResult, *, preset: str,
                     input_names, output_names) -> IncrementalController:
    """dK(rho) from the decision data (realization.py has the reconstruction formula)."""
    d = result.decision
    Dk = d.Dhat.copy()
    rho0 = gp.lpv.scheduling.lower
    Bk = d.Bhat - d.Y(rho0) @ gp.B2(rho0) @ Dk
    sched = gp.lpv.scheduling
    return IncrementalController(
        design=gp.design, preset=preset, gamma=result.gamma,
        guarantee=result.options.guarantee(gp.design, gp.n_rho), options=asdict(result.options),
        scheduling_names=sched.names, scheduling_maps=sched.maps, lower=sched.lower.copy(),
        upper=sched.upper.copy(), input_names=tuple(input_names), output_names=tuple(output_names),
        decision=d, A=gp.A, B2=gp.B2, C2=gp.C2, Bk=Bk, Dk=Dk,
        solver={"status": result.status, "solve_time": result.solve_time,
                "setup_time": result.setup_time, "lmi_points": result.points.tolist()}
        | ({"remedies": list(result.remedies)} if result.remedies else {}))
