"""`--sampled`: synthesis for the loop the FMU runs (issue 17, part 2).

The plant and the weights are continuous, u is held over the communication step h, y is sampled,
the co-simulation master holds w (r, d_in) over the step. Per frozen rho the loop is then exactly
a discrete-time system: `lifting.lift_generalized_plant` gives the lifted generalized plant
(held w and u, z~_n with |z~_n|^2 = int over the step of |z|^2). On it:

1. **Discrete-time LPV output-feedback H-infinity synthesis** on a grid of P, with the bounded-real
   lemma in the linearizing change of variables (Masubuchi, Ohara, Suda 1998; Scherer, Gahinet,
   Chilali 1997), constant X and Y (one Lyapunov matrix for every rho_n sequence: any rate) and
   Chebyshev-polynomial transformed variables A^(rho), B^(rho), C^(rho), D^(rho):

       [ [X I; I Y]      0     [A X + B2 C^,  A + B2 D^ C2;  A^,  Y A + B^ C2]  [B1 + B2 D^ D21; Y B1 + B^ D21] ]
       [   0            g I    [C1 X + D12 C^,  C1 + D12 D^ C2]                  D11 + D12 D^ D21              ]  > 0
       [   *             *     [X I; I Y]                                         0                             ]
       [   *             *      *                                                 g I                           ]

   (the scaled discrete bounded-real lemma [P^-1 0 A B; 0 g I C D; * * P 0; * * 0 g I] > 0 after
   the congruence with diag(Pi, I, Pi, I), Pi = [X I; M' 0]). The lifted plant is not affine in
   rho (e^{A(rho) h}), so the LMIs hold on the grid; the verification checks between grid points.

2. **Reconstruction** with N = I, M' = I - Y X (as lmi.py / realization.py):
   D_k = D^, B_k = B^ - Y B2 D_k, C_k = (C^ - D_k C2 X) (I - Y X)^-1,
   A_k = (A^ - B_k C2 X - Y B2 C^ - Y A X) (I - Y X)^-1, with the lifted A(rho), B2(rho).
   B_k and D_k depend on rho: in discrete time the velocity realization does not need them
   constant (3).

3. **Run-time matrices**: the FMU must not compute a matrix exponential, so A_k, B_k, C_k, D_k(rho)
   are fitted by Chebyshev interpolation over P (tensor product; the degree raised until the
   error on a 4x finer grid is below FIT_RTOL relative, reported). The Chebyshev basis is
   evaluated by its three-term recurrence (better conditioned than monomials at degree 10-20).
   The verification checks the DEPLOYED (fitted) controller.

4. **Realization** (design li2: the velocity form on the difference operator). State
   (v, u_prev, e_prev), e_n = r_n - y_n, rho_n = clip(psi(y_n), P):

       de_n = e_n - e_prev,   du_n = C_k(rho_n) v_n + D_k(rho_n) de_n,   u_n = u_prev + du_n,
       v_n+1 = A_k(rho_n) v_n + B_k(rho_n) de_n,   u_prev <- u_n,   e_prev <- e_n.

   So du = dK_rho(de) holds exactly for any rho_n sequence (the discrete counterpart of
   d/dt K(e) = dK(de/dt)); the sum u = u_prev + du carries integral action. From rest
   (v = 0, u_prev = 0, e_prev = 0) u_0 = D_k e_0. Design l2: dK runs as is,
   x_n+1 = A_k x_n + B_k e_n, u_n = C_k x_n + D_k e_n.

What gamma bounds (guarantee.py, time domain 'sampled-data at h'): for li2 the velocity gain on
the one-step difference, ||z - z(. - h)||_2 <= gamma ||w - w(. - h)||_2 (+ the initial-state
term) for w held over each step -- for the LPV lifted loop with rho_n held over each step. The
nonlinear plant's Jacobian varies within a step and along the pair (an O(h |d rho/dt|) gap not
covered by the LMIs; the campaign measures it).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import time
import warnings
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np
import sympy as sp

from ..designs import Design
from ..errors import InfeasibleError, SynthesisError
from ..lazy import lazy_module
from ..lpv.genplant import GeneralizedPlant
from .guarantee import Guarantee, SampledDataFigure, _seconds, _vector
from .hinf import closed_loop
from .lifting import discrete_hinf_norm, lift_generalized_plant
from .lmi import PILOT_ATTEMPTS, SOLVER_ATTEMPTS
from .options import SynthesisOptions, default_grid_points
from .verify import Check, checks_html, checks_text

#: cvxpy is imported on first use: a module that only reads these types (the controller JSON, a
#: campaign) does not pay for the solver stack
cp = lazy_module("cvxpy")

#: degree (per scheduling axis) of the Chebyshev polynomials of A^, B^, C^, D^ (Duffing at 1 ms:
#: gamma 1.8406 / 1.8300 / 1.8301 / 1.8299 at degree 0 / 1 / 2 / 3; the solve time grows with
#: the number of terms, (degree + 1)^n_rho: coupled Duffing 100 s per solve at degree 2)
VARIABLE_DEGREE = 1
#: the fit of the deployed A_k, B_k, C_k, D_k(rho): relative error bound and the largest degree
FIT_RTOL = 1e-10
FIT_MAX_DEGREE = 40
#: the frozen lifted closed-loop norm of the deployed controller may exceed gamma by this
NORM_RTOL = 1e-3
#: the certificate's inequality may be violated by this much (relative; round-off of the solver)
BRL_RTOL = 1e-7
#: verification grid (per axis)
VERIFY_POINTS = 41
#: LMI strictness, relative to the largest plant entry
STRICTNESS = 1e-9


# ---- Chebyshev polynomials over P -----------------------------------------------------------

def _scaled(rho, lower, upper) -> np.ndarray:
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    width = np.where(upper > lower, upper - lower, 1.0)
    return np.clip(2.0 * (np.asarray(rho, float) - lower) / width - 1.0, -1.0, 1.0)


def chebyshev_values(t: float, degree: int) -> np.ndarray:
    """T_0(t) ... T_degree(t) by the three-term recurrence (as the FMU evaluates them)."""
    out = np.empty(degree + 1)
    out[0] = 1.0
    if degree >= 1:
        out[1] = t
    for k in range(2, degree + 1):
        out[k] = 2.0 * t * out[k - 1] - out[k - 2]
    return out


def multi_indices(n_rho: int, degree: int) -> tuple[tuple[int, ...], ...]:
    """The tensor-product Chebyshev indices (k_1, ..., k_n) with k_i <= degree."""
    return tuple(itertools.product(range(degree + 1), repeat=n_rho)) if n_rho else ((),)


def chebyshev_basis(rho, lower, upper, degree: int) -> np.ndarray:
    """prod_i T_{k_i}(t_i) for every multi-index, t the point rho scaled to [-1, 1]^n."""
    t = _scaled(rho, lower, upper)
    per_axis = [chebyshev_values(ti, degree) for ti in np.atleast_1d(t)]
    return np.array([np.prod([per_axis[i][k] for i, k in enumerate(idx)]) if idx else 1.0
                     for idx in multi_indices(len(per_axis), degree)])


def chebyshev_nodes(lower, upper, count: int) -> np.ndarray:
    """The tensor grid of `count` Chebyshev points of the first kind per axis of P."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    k = np.arange(count)
    t = np.cos((2 * k + 1) * np.pi / (2 * count))[::-1]
    axes = [lo + (hi - lo) * (t + 1) / 2 for lo, hi in zip(lower, upper)]
    return np.array(list(itertools.product(*axes))) if axes else np.zeros((1, 0))


def uniform_grid(lower, upper, count: int) -> np.ndarray:
    axes = [np.linspace(lo, hi, count) for lo, hi in zip(lower, upper)]
    return np.array(list(itertools.product(*axes))) if axes else np.zeros((1, 0))


@dataclass(frozen=True, eq=False)
class ChebyshevFit:
    """Matrices M(rho) = sum_j b_j(rho) M_j, b_j the tensor Chebyshev basis on P."""

    lower: np.ndarray
    upper: np.ndarray
    degree: int
    coefficients: dict            # name -> (K, rows, cols)

    def __call__(self, rho) -> dict[str, np.ndarray]:
        b = chebyshev_basis(rho, self.lower, self.upper, self.degree)
        return {name: np.tensordot(b, C, axes=1) for name, C in self.coefficients.items()}


def fit_chebyshev(function, lower, upper, degree: int) -> ChebyshevFit:
    """Interpolate the matrices `function(rho)` (dict name -> matrix) at the (degree + 1)^n
    Chebyshev nodes of P (least squares on the square tensor system: interpolation)."""
    nodes = chebyshev_nodes(lower, upper, degree + 1)
    values = [function(rho) for rho in nodes]
    V = np.array([chebyshev_basis(rho, lower, upper, degree) for rho in nodes])
    coefficients = {}
    for name in values[0]:
        stack = np.array([v[name] for v in values])          # (nodes, rows, cols)
        flat = stack.reshape(len(nodes), -1)
        sol = np.linalg.lstsq(V, flat, rcond=None)[0]
        coefficients[name] = sol.reshape((V.shape[1],) + stack.shape[1:])
    return ChebyshevFit(np.asarray(lower, float), np.asarray(upper, float), degree, coefficients)


def fit_error(fit: ChebyshevFit, function, points) -> float:
    """max over points and matrices of |fit - exact| / max |exact| (per matrix over the points)."""
    exact = [function(rho) for rho in points]
    fitted = [fit(rho) for rho in points]
    worst = 0.0
    for name in exact[0]:
        scale = max(max(np.abs(e[name]).max(initial=0.0) for e in exact), 1e-300)
        err = max(np.abs(f[name] - e[name]).max(initial=0.0) for f, e in zip(fitted, exact))
        worst = max(worst, err / scale)
    return float(worst)


# ---- the lifted plants and the LMIs ------------------------------------------------------------

def lifted_plant_at(gp: GeneralizedPlant, rho, h: float) -> dict[str, np.ndarray]:
    """The lifted generalized plant at frozen rho (lifting.py) with [C1 D11 D12] padded to the
    full row count n + nw + nu, so that every grid point has the same z~ (zero rows change no
    norm)."""
    lp = lift_generalized_plant(gp.at(rho), h).as_dict()
    n, nw, nu = lp["A"].shape[0], lp["B1"].shape[1], lp["B2"].shape[1]
    rows = n + nw + nu
    for name, cols in (("C1", n), ("D11", nw), ("D12", nu)):
        M = lp[name]
        lp[name] = np.vstack([M, np.zeros((rows - M.shape[0], cols))])
    return lp


def delta_plant(lifted: dict, h: float) -> dict[str, np.ndarray]:
    """The lifted plant in delta-operator form (Middleton, Goodwin 1986): x_n+1 = x_n + h (Ad x_n
    + B1d w^_n + B2d u_n), z~_n / sqrt(h) = C1d x_n + D11d w^_n + D12d u_n, e_n = C2 x_n + D21 w^_n
    with w^ = w~ / sqrt(h) the held w itself. As h -> 0 it tends to the continuous plant; the
    shift-form LMIs at h = 1 ms have poles at 1 - 2.5e-7 and entries of 1e-35 to 30 and clarabel
    fails on them, the delta form has the conditioning of the continuous problem."""
    s = math.sqrt(h)
    n = lifted["A"].shape[0]
    return {"A": (lifted["A"] - np.eye(n)) / h, "B1": lifted["B1"] / s, "B2": lifted["B2"] / h,
            "C1": lifted["C1"] / s, "C2": lifted["C2"], "D11": lifted["D11"],
            "D12": lifted["D12"] / s, "D21": lifted["D21"] * s}


def delta_brl(P, X, Y, Ah, Bh, Ch, Dh, gamma, h: float, bmat=None):
    """The LMI matrix (< 0) of the discrete bounded-real lemma in delta form, after the
    congruence diag(Pi, I, I, Pi) (module docstring): with the closed loop x+ = x + h (Acl x +
    Bcl w^), z~ = sqrt(h) (Ccl x + Dcl w^) and P~ > 0,

        [ Acl' P + P Acl   P Bcl    Ccl'   sqrt(h) Acl' P ]
        [ *                -g I     Dcl'   sqrt(h) Bcl' P ]
        [ *                *        -g I   0              ]   < 0
        [ *                *        *      -P             ]

    which is the scaled discrete BRL [Acl_d Bcl_d]' P [..] + [C D]'[C D]/g - diag(P, g I) < 0
    divided by h (exact), its last block the Schur complement of h G' P G."""
    bmat = cp.bmat if bmat is None else bmat
    A, B1, B2, C1, C2, D11, D12, D21 = (P[k] for k in ("A", "B1", "B2", "C1", "C2", "D11", "D12",
                                                       "D21"))
    n, nw, nz = A.shape[0], B1.shape[1], C1.shape[0]
    In, Iw, Iz = np.eye(n), np.eye(nw), np.eye(nz)
    XY = bmat([[X, In], [In, Y]])
    AA = bmat([[A @ X + B2 @ Ch, A + B2 @ Dh @ C2], [Ah, Y @ A + Bh @ C2]])
    BB = bmat([[B1 + B2 @ Dh @ D21], [Y @ B1 + Bh @ D21]])
    CC = bmat([[C1 @ X + D12 @ Ch, C1 + D12 @ Dh @ C2]])
    DD = D11 + D12 @ Dh @ D21
    Z = np.zeros
    r = math.sqrt(h)
    M = bmat([[AA + AA.T, BB, CC.T, r * AA.T],
              [BB.T, -gamma * Iw, DD.T, r * BB.T],
              [CC, DD, -gamma * Iz, Z((nz, 2 * n))],
              [r * AA, r * BB, Z((2 * n, nz)), -XY]])
    return 0.5 * (M + M.T)


@dataclass(frozen=True, eq=False)
class SampledDecision:
    """X, Y (constant) and the Chebyshev coefficients of A^, B^, C^, D^ (K, rows, cols)."""

    X: np.ndarray
    Y: np.ndarray
    variables: ChebyshevFit

    def at(self, rho) -> tuple[np.ndarray, ...]:
        v = self.variables(rho)
        return v["Ahat"], v["Bhat"], v["Chat"], v["Dhat"]

    def closed_loop_lyapunov(self) -> np.ndarray:
        """P~ of the closed loop [x; x_k] with P~ [X I; M' 0] = [I Y; 0 N'] (N = I, M' = I - Y X)."""
        X, Y = self.X, self.Y
        n = X.shape[0]
        Pi1 = np.block([[X, np.eye(n)], [np.eye(n) - Y @ X, np.zeros((n, n))]])
        Pi2 = np.block([[np.eye(n), Y], [np.zeros((n, n)), np.eye(n)]])
        P = np.linalg.solve(Pi1.T, Pi2.T).T
        return 0.5 * (P + P.T)


def reconstruct(decision: SampledDecision, delta: dict, rho) -> dict[str, np.ndarray]:
    """The delta-form (A_k, B_k, C_k, D_k) at rho (v+ = v + h (A_k v + B_k e), u = C_k v + D_k e)
    from the decision data and the delta-form lifted plant at rho (N = I, M' = I - Y X)."""
    X, Y = decision.X, decision.Y
    Ah, Bh, Ch, Dh = decision.at(rho)
    A, B2, C2 = delta["A"], delta["B2"], delta["C2"]
    n = X.shape[0]
    S = (np.eye(n) - Y @ X).T
    Dk = Dh
    Bk = Bh - Y @ B2 @ Dk
    C2X = C2 @ X
    num = np.vstack([Ah - Bk @ C2X - Y @ (B2 @ Ch + A @ X), Ch - Dk @ C2X])
    sol = np.linalg.solve(S, num.T).T
    return {"Ak": sol[:n], "Bk": Bk, "Ck": sol[n:], "Dk": Dk}


@dataclass(frozen=True)
class SampledSynthesis:
    gamma: float
    status: str
    iterations: int
    solve_time: float
    setup_time: float
    grid: int                     # LMI points
    variable_degree: int
    fit_degree: int
    fit_error: float              # relative, on the check grid
    fit_points: int               # points of the check grid


def _solve_lmis(plants, points, lower, upper, degree, options: SynthesisOptions, h: float,
                where: str):
    """Minimize gamma over the discrete LMIs at every point; (decision, gamma, prob)."""
    P0 = plants[0]
    n = P0["A"].shape[0]
    nu, ny = P0["B2"].shape[1], P0["C2"].shape[0]
    K = len(multi_indices(len(lower), degree))
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((n, n), symmetric=True)
    gamma = cp.Variable()
    Ahs = [cp.Variable((n, n)) for _ in range(K)]
    Bhs = [cp.Variable((n, ny)) for _ in range(K)]
    Chs = [cp.Variable((nu, n)) for _ in range(K)]
    Dhs = [cp.Variable((nu, ny)) for _ in range(K)]
    scale = max(1.0, max(np.abs(P["A"]).max() for P in plants))
    eps = STRICTNESS * scale
    cones = []                        # each >= 0
    for P, rho in zip(plants, points):
        b = chebyshev_basis(rho, lower, upper, degree)
        Ah = sum(float(bj) * V for bj, V in zip(b, Ahs))
        Bh = sum(float(bj) * V for bj, V in zip(b, Bhs))
        Ch = sum(float(bj) * V for bj, V in zip(b, Chs))
        Dh = sum(float(bj) * V for bj, V in zip(b, Dhs))
        M = delta_brl(P, X, Y, Ah, Bh, Ch, Dh, gamma, h)
        cones.append(-M - eps * np.eye(M.shape[0]))
    beta = options.coupling
    cones.append(cp.bmat([[X, beta * np.eye(n)], [beta * np.eye(n), Y]]))

    def solve(scalings, settings):
        """The cvxpy problem solved with `settings`, or None when clarabel fails."""
        constraints = [(F if d is None else cp.multiply(np.outer(d, d), F)) >> 0
                       for F, d in zip(cones, scalings)]
        prob = cp.Problem(cp.Minimize(gamma), constraints)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                prob.solve(solver=cp.CLARABEL, **settings)
            except cp.error.SolverError:
                return None
        return prob

    # a pilot solve (loose tolerance) measures the scale of every LMI's rows; the final solve
    # sees each LMI congruence-scaled to a unit diagonal near the optimum (as lmi.py does:
    # without it gamma came out 3.6x too high at h = 30 us, where the weight pole of 8e4 rad/s
    # reappears in the delta form)
    scalings = [None] * len(cones)
    for settings in PILOT_ATTEMPTS:
        pilot = solve(scalings, settings)
        if pilot is not None:
            break
    if pilot is not None and pilot.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE, cp.USER_LIMIT) \
            and X.value is not None:
        scalings = []
        for F in cones:
            diag = np.abs(np.diagonal(F.value))
            top = diag.max()
            scalings.append(None if not top > 0 else 1.0 / np.sqrt(np.maximum(diag, 1e-10 * top)))
    # the final solve: lmi.py's attempts in order (clarabel's KKT factorization needs a raised
    # static regularization for some well-posed problems) until one reaches a solution
    prob = None
    for settings in SOLVER_ATTEMPTS:
        prob = solve(scalings, settings)
        if prob is not None and prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE, cp.INFEASIBLE):
            break
    if prob is None:
        raise SynthesisError(f"{where}: the LMI solver (clarabel) stopped with a numerical error "
                             f"in every attempt")
    if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(f"{where}: the sampled-data LMI problem is infeasible (solver "
                              f"status '{prob.status}'): no controller at this step size achieves "
                              f"the LMIs with a constant Lyapunov matrix")
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or X.value is None:
        raise SynthesisError(f"{where}: the sampled-data LMI solver ended with status "
                             f"'{prob.status}'")
    coeffs = {"Ahat": np.array([V.value for V in Ahs]), "Bhat": np.array([V.value for V in Bhs]),
              "Chat": np.array([V.value for V in Chs]), "Dhat": np.array([V.value for V in Dhs])}
    Xv, Yv = 0.5 * (X.value + X.value.T), 0.5 * (Y.value + Y.value.T)
    decision = SampledDecision(Xv, Yv, ChebyshevFit(np.asarray(lower, float),
                                                    np.asarray(upper, float), degree, coeffs))
    return decision, float(gamma.value), prob


def synthesize_sampled(gp: GeneralizedPlant, options: SynthesisOptions, h: float, *,
                       degree: int = VARIABLE_DEGREE):
    """(SampledDecision, ChebyshevFit of A_k, B_k, C_k, D_k, SampledSynthesis) at step h."""
    where = f"design '{gp.design.name}' --sampled"
    if not (isinstance(h, (int, float)) and not isinstance(h, bool) and math.isfinite(h) and h > 0):
        raise SynthesisError(f"{where}: the step size h must be positive and finite, got {h!r}")
    t0 = time.perf_counter()
    sched = gp.lpv.scheduling
    lower, upper = np.asarray(sched.lower, float), np.asarray(sched.upper, float)
    per_axis = options.grid_points or default_grid_points(gp.n_rho)
    points = uniform_grid(lower, upper, per_axis)
    plants = [delta_plant(lifted_plant_at(gp, rho, h), h) for rho in points]
    t1 = time.perf_counter()
    decision, gamma, prob = _solve_lmis(plants, points, lower, upper, degree, options, h, where)
    t2 = time.perf_counter()

    def exact(rho):
        return reconstruct(decision, delta_plant(lifted_plant_at(gp, rho, h), h), rho)

    check = uniform_grid(lower, upper, 4 * max(per_axis, 11) + 1)
    fit, err, deg = None, math.inf, 4
    while deg <= FIT_MAX_DEGREE:
        fit = fit_chebyshev(exact, lower, upper, deg)
        err = fit_error(fit, exact, check)
        if err <= FIT_RTOL or gp.n_rho == 0:
            break
        deg += 2
    if err > FIT_RTOL:
        warnings.warn(f"{where}: the Chebyshev fit of the controller matrices reaches "
                      f"{err:.2g} relative at degree {fit.degree} (target {FIT_RTOL:g}); the "
                      f"verification checks the fitted controller", stacklevel=2)
    stats = prob.solver_stats
    info = SampledSynthesis(gamma=gamma, status=str(prob.status),
                            iterations=int(getattr(stats, "num_iters", 0) or 0),
                            solve_time=t2 - t1, setup_time=t1 - t0, grid=len(points),
                            variable_degree=degree, fit_degree=fit.degree, fit_error=err,
                            fit_points=len(check))
    return decision, fit, info


# ---- the controller objects ------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SampledController:
    """The discrete dK(rho_n) = (A_k, B_k, C_k, D_k)(rho_n) at step h, deployed as a Chebyshev
    fit over P (`fit`); `velocity`: run in the difference-operator velocity form (li2)."""

    design: Design
    preset: str
    gamma: float
    guarantee: Guarantee
    options: dict
    scheduling_names: tuple[str, ...]
    scheduling_maps: tuple[sp.Expr, ...]
    lower: np.ndarray
    upper: np.ndarray
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    step_size: float
    fit: ChebyshevFit
    decision: SampledDecision
    velocity: bool
    synthesis: SampledSynthesis
    solver: dict = field(default_factory=dict)
    #: its controller class (designs.CONTROLLER_CLASSES)
    kind: ClassVar[str] = "sampled"

    @property
    def n_rho(self) -> int:
        return len(self.scheduling_names)

    @property
    def order(self) -> int:
        return self.fit.coefficients["Ak"].shape[1]

    @property
    def sha256(self) -> str:
        h = hashlib.sha256()
        h.update(json.dumps([self.design.name, repr(float(self.gamma)), repr(float(self.step_size)),
                             list(self.scheduling_names), [str(m) for m in self.scheduling_maps],
                             list(self.input_names), list(self.output_names), self.velocity,
                             self.fit.degree]).encode())
        arrays = [self.fit.coefficients[k] for k in ("Ak", "Bk", "Ck", "Dk")]
        for a in arrays + [self.decision.X, self.decision.Y, self.lower, self.upper]:
            a = np.ascontiguousarray(a, dtype=np.float64)
            h.update(repr(a.shape).encode() + a.tobytes())
        return h.hexdigest()

    def clipped(self, rho) -> np.ndarray:
        return np.clip(np.asarray(rho, float), self.lower, self.upper)

    def matrices(self, rho) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The deployed (fitted) delta-form (A_k, B_k, C_k, D_k) at rho (clipped to P):
        x_k+ = x_k + h (A_k x_k + B_k e), u = C_k x_k + D_k e."""
        m = self.fit(self.clipped(rho))
        return m["Ak"], m["Bk"], m["Ck"], m["Dk"]

    def shift_matrices(self, rho) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The same controller in shift form: (I + h A_k, h B_k, C_k, D_k)."""
        Ak, Bk, Ck, Dk = self.matrices(rho)
        h = self.step_size
        return np.eye(Ak.shape[0]) + h * Ak, h * Bk, Ck, Dk


@dataclass(frozen=True, eq=False)
class RealizedSampled:
    """The controller that runs: the difference equation of the module docstring (4)."""

    incremental: SampledController
    kind: str = "sampled"

    @property
    def design(self) -> Design:
        return self.incremental.design

    @property
    def primal_form(self) -> bool:
        return self.incremental.velocity

    @property
    def n_states(self) -> int:
        k = self.incremental
        return k.order + (len(k.output_names) + len(k.input_names) if k.velocity else 0)

    def state_labels(self) -> list[str]:
        k = self.incremental
        labels = [f"v[{i + 1}]" if k.velocity else f"x_k[{i + 1}]" for i in range(k.order)]
        if k.velocity:
            labels += [f"u_prev[{i + 1}]" for i in range(len(k.output_names))]
            labels += [f"e_prev[{i + 1}]" for i in range(len(k.input_names))]
        return labels

    def output(self, state, e, rho) -> np.ndarray:
        """u_n at the state, e_n and rho_n (clipped to P)."""
        k = self.incremental
        Ak, Bk, Ck, Dk = k.matrices(rho)
        n, nu = k.order, len(k.output_names)
        state, e = np.asarray(state, float), np.asarray(e, float)
        if not k.velocity:
            return Ck @ state[:n] + Dk @ e
        return state[n:n + nu] + (Ck @ state[:n] + Dk @ (e - state[n + nu:]))

    def step(self, state, e, rho) -> tuple[np.ndarray, np.ndarray]:
        """(u_n, next state) of one step at e_n, rho_n."""
        k = self.incremental
        Ak, Bk, Ck, Dk = k.matrices(rho)
        n, nu = k.order, len(k.output_names)
        state, e = np.asarray(state, float), np.asarray(e, float)
        h = k.step_size
        if not k.velocity:
            u = Ck @ state + Dk @ e
            return u, state + h * (Ak @ state + Bk @ e)
        v, u_prev, e_prev = state[:n], state[n:n + nu], state[n + nu:]
        de = e - e_prev
        u = u_prev + (Ck @ v + Dk @ de)
        return u, np.concatenate([v + h * (Ak @ v + Bk @ de), u, e])


# ---- verification ----------------------------------------------------------------------------

@dataclass(frozen=True)
class SampledVerification:
    """The deployed (fitted) controller checked on a fine grid of P at frozen rho, the constant
    Lyapunov certificate at every point, the fit and the velocity identity of the realization."""

    gamma: float
    step_size: float
    points: int
    max_norm: float               # max over the grid of the lifted closed-loop norm (fitted K)
    worst_rho: tuple[float, ...]
    stable: bool
    slowest_pole: float           # largest |eigenvalue| of the lifted closed loop over the grid
    max_brl: float                # the BRL of the fitted loop with the constant P~ (delta form):
                                  # its largest eigenvalue relative to its largest |eigenvalue|
    fit_degree: int
    fit_error: float
    fit_points: int
    velocity_identity: float | None   # li2: |du - dK_rho(de)| / |du| along a moving rho_n
    sampled: SampledDataFigure | None = None
    structure: str = "sampled"

    def checks(self) -> list[Check]:
        h = _seconds(self.step_size)
        rows = [
            Check.of("lifted closed loop stable (frozen rho)", f"{self.points} points, largest "
                     f"|pole| {self.slowest_pole:.9f}", self.stable),
            Check.of(f"lifted norm at h = {h} <= gamma (1 + {NORM_RTOL:g})",
                     f"max {self.max_norm:.6f} at rho={_vector(self.worst_rho)} (gamma "
                     f"{self.gamma:.6f}; the fitted controller)",
                     self.max_norm <= self.gamma * (1 + NORM_RTOL)),
            Check.of(f"constant-P~ certificate on the fine grid <= {BRL_RTOL:g}",
                     f"largest eigenvalue {self.max_brl:+.3g} relative (any rho_n sequence among "
                     f"the {self.points} points)", self.max_brl <= BRL_RTOL),
            Check.of(f"Chebyshev fit of A_k..D_k(rho) <= {FIT_RTOL:g}",
                     f"{self.fit_error:.2g} rel at degree {self.fit_degree} ({self.fit_points} "
                     f"check points)", self.fit_error <= FIT_RTOL),
        ]
        if self.velocity_identity is not None:
            rows.append(Check.of("du = dK_rho(de) along a moving rho_n (1e-12)",
                                 f"{self.velocity_identity:.2g} rel",
                                 self.velocity_identity <= 1e-12))
        return rows

    @property
    def passed(self) -> bool:
        return all(c.state != "fail" for c in self.checks())

    def __repr__(self) -> str:
        return checks_text(f"Sampled-data verification on {self.points} points", self.checks(),
                           self.passed)

    def _repr_html_(self) -> str:
        return checks_html(f"Sampled-data verification on {self.points} points", self.checks(),
                           self.passed)

    def to_json(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "sampled"}
        d["worst_rho"] = list(self.worst_rho)
        d["sampled"] = None if self.sampled is None else self.sampled.to_json()
        d["passed"] = self.passed
        d["checks"] = [{"check": c.name, "measured": c.measured, "state": c.state}
                       for c in self.checks()]
        return d


def velocity_identity_error(realized: RealizedSampled, steps: int = 400, seed: int = 0) -> float:
    """Run the realization on e_n with rho_n sweeping P and compare du_n = u_n - u_n-1 with dK_rho
    (the shift-form LPV system at the same rho_n) driven by de_n: relative max error."""
    k = realized.incremental
    rng = np.random.default_rng(seed)
    ne = len(k.input_names)
    n = k.order
    e = np.cumsum(rng.standard_normal((steps, ne)), axis=0) * 1e-2
    t = np.linspace(0.0, 1.0, steps)
    rho = k.lower + (k.upper - k.lower) * (0.5 - 0.5 * np.cos(6 * np.pi * t))[:, None]
    state = np.zeros(realized.n_states)
    xk = np.zeros(n)
    u_prev, e_prev = np.zeros(len(k.output_names)), np.zeros(ne)
    worst, scale = 0.0, 0.0
    for i in range(steps):
        u, state = realized.step(state, e[i], rho[i])
        Ak, Bk, Ck, Dk = k.matrices(rho[i])
        de = e[i] - e_prev
        du_ref = Ck @ xk + Dk @ de
        xk = xk + k.step_size * (Ak @ xk + Bk @ de)
        worst = max(worst, float(np.abs((u - u_prev) - du_ref).max()))
        scale = max(scale, float(np.abs(du_ref).max()))
        u_prev, e_prev = u, e[i]
    return worst / max(scale, 1e-300)


def verify_sampled(gp: GeneralizedPlant, realized: RealizedSampled,
                   points_per_axis: int = VERIFY_POINTS) -> SampledVerification:
    """Check the deployed controller on a `points_per_axis` grid of P (between the LMI points)."""
    controller = realized.incremental
    h = controller.step_size
    grid = uniform_grid(controller.lower, controller.upper, points_per_axis)
    Pt = controller.decision.closed_loop_lyapunov()
    g = controller.gamma
    norms, worst_brl, radius = [], -math.inf, 0.0
    for rho in grid:
        lifted = lifted_plant_at(gp, rho, h)
        Acl, Bcl, Ccl, Dcl = closed_loop(lifted, *controller.shift_matrices(rho))
        radius = max(radius, float(np.max(np.abs(np.linalg.eigvals(Acl)))))
        norms.append(discrete_hinf_norm(Acl, Bcl, Ccl, Dcl))
        # the certificate with the constant P~, delta form (delta_brl before the congruence)
        dAcl, dBcl, dCcl, dDcl = closed_loop(delta_plant(lifted, h), *controller.matrices(rho))
        nx, nw = dAcl.shape[0], dBcl.shape[1]
        G, H = np.hstack([dAcl, dBcl]), np.hstack([dCcl, dDcl])
        E = np.hstack([np.eye(nx), np.zeros((nx, nw))])
        L = G.T @ Pt @ E + E.T @ Pt @ G + h * G.T @ Pt @ G + H.T @ H / g
        L[nx:, nx:] -= g * np.eye(nw)
        ev = np.linalg.eigvalsh(0.5 * (L + L.T))
        worst_brl = max(worst_brl, float(ev[-1] / np.abs(ev).max()))
    k = int(np.argmax(norms))
    s = controller.synthesis
    return SampledVerification(
        gamma=g, step_size=h, points=len(grid), max_norm=float(norms[k]),
        worst_rho=tuple(map(float, grid[k])), stable=radius < 1.0, slowest_pole=radius,
        max_brl=worst_brl, fit_degree=s.fit_degree, fit_error=s.fit_error, fit_points=s.fit_points,
        velocity_identity=velocity_identity_error(realized) if controller.velocity else None)


def sampled_figure(verification: SampledVerification, h: float) -> SampledDataFigure:
    """The verification's maximum lifted norm as the record's sampled-data figure (at the
    design's own h; no advice: the controller is designed for this h only)."""
    return SampledDataFigure(h=float(h), norm=verification.max_norm, rho=verification.worst_rho,
                             points=verification.points, advice=(), gamma=verification.gamma)


def build_sampled_controller(gp: GeneralizedPlant, options: SynthesisOptions, h: float, *,
                             preset: str, input_names, output_names, guarantee: Guarantee
                             ) -> tuple[SampledController, RealizedSampled]:
    decision, fit, info = synthesize_sampled(gp, options, h)
    sched = gp.lpv.scheduling
    inc = SampledController(
        design=gp.design, preset=preset, gamma=info.gamma, guarantee=guarantee,
        options={**{k: getattr(options, k) for k in SynthesisOptions.__dataclass_fields__},
                 "sampled": True, "step_size": float(h)},
        scheduling_names=sched.names, scheduling_maps=sched.maps,
        lower=np.asarray(sched.lower, float).copy(), upper=np.asarray(sched.upper, float).copy(),
        input_names=tuple(input_names), output_names=tuple(output_names), step_size=float(h),
        fit=fit, decision=decision, velocity=bool(gp.design.primal_realization), synthesis=info,
        solver={"status": info.status, "solve_time": info.solve_time,
                "setup_time": info.setup_time, "iterations": info.iterations,
                "lmi_points": info.grid, "variable_degree": info.variable_degree,
                "fit_degree": info.fit_degree, "fit_error": info.fit_error,
                "fit_points": info.fit_points})
    return inc, RealizedSampled(inc)


def with_sampled_verification(inc: SampledController, ver: SampledVerification
                              ) -> tuple[SampledController, RealizedSampled, SampledVerification]:
    figure = sampled_figure(ver, inc.step_size)
    inc = replace(inc, guarantee=inc.guarantee.with_sampled(figure))
    return inc, RealizedSampled(inc), replace(ver, sampled=figure)
