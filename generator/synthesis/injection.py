"""Design 'li2x': an incremental controller whose primal form has exactly dK as its Gateaux
derivative (scheduled output injection).

Class (issue 17, option (a)). A_k and C_k are constant; rho enters only the gains on the
measured outputs, and the reference channel is constant, so the controller reads r and y:

    dK:  dx_k' = A_k dx_k + B_r dr + B_y(rho) dy,    du = C_k dx_k + D_r dr + D_y(rho) dy
    K:   x_k'  = A_k x_k  + B_r r  + Phi_B(y),       u  = C_k x_k  + D_r r  + Phi_D(y)

with Phi(y) = int_0^y B_y(psi(s)) ds. Then dK is the Gateaux derivative of K for every
trajectory, whatever rho(t) does: the map y -> Phi(y) is static and its derivative is B_y(psi(y)).
This closes the gap of the paper's realization (A_k(rho), C_k(rho) give the "hidden coupling"
[dA_k/drho drho] v), so the paper's Thm 1 applies as stated: with a constant Lyapunov matrix
the LMIs give an incremental L2 gain <= gamma of the nonlinear closed loop for any rate of rho,
while rho stays in P.

Integrability. For several outputs Phi exists only if each row of B_y(psi(y)) dy is exact. With
B_y(rho) = B_y0 + sum_l rho_l B_l this holds when every psi_l is a function of one linear
combination of the outputs, psi_l(y) = g_l(c_l' y), and B_l = b_l c_l' (rank one along c_l):
then rho_l B_l dy = b_l g_l(c_l' y) d(c_l' y) and Phi_l(y) = b_l G_l(c_l' y), G_l = int_0 g_l.
`integrable_channels` finds c_l and G_l symbolically (sympy) and refuses a map whose gradient
direction varies (its gain would have a curl) with an error naming the map. (A sum of such terms
whose curls cancel is integrable too; it is not searched for.)

Synthesis. The measurement is m = [r; y] = [0; -C2] x + [D21; 0] w (tracking wiring: e = r - y,
so y = -C2 x). In the change of variables of Gahinet-Apkarian / Scherer (lmi.py) with X, Y
constant and N = I, M' = I - Y X,

    B^(rho) = B_k(rho) + Y B2 D_k(rho),   C^(rho) = C_k M' + D_k(rho) Cm X,
    A^(rho) = A_k M' + B_k(rho) Cm X + Y B2 C_k M' + Y (A(rho) + B2 D_k(rho) Cm) X,

constant A_k and C_k mean C^_l = d^_l c_l' Cy X and A^_l = b^_l c_l' Cy X + Y A_l X (Cy = -C2, the
y rows of Cm): bilinear in (X, Y) and the gains. Two convex steps, each feasible at the previous
solution (so gamma never increases), alternate from the X of the LPV design with a constant
Lyapunov matrix (the any-rate Li2 LMIs):

    step Y: X fixed;            variables Y, A^_0, B^, C^_0, D^, gamma   (A^_l, C^_l linear)
    step X: Y, b_l, d_l fixed;  variables X, A^_0, B^_0, C^_0, D^_0, gamma  (b^_l = b_l + Y B2 d_l)

until gamma decreases by less than ALT_RTOL (relative). B2, C2 (and so every term but A) are
constant for this class (checked); the LMIs are then affine in rho and imposed on the vertices
of P, which covers all of P.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from ..errors import SynthesisError
from ..lazy import lazy_module
from ..lpv.affine import Affine
from ..lpv.genplant import GeneralizedPlant
from ..model.plant import Plant

# the integrability of the scheduled gains lives in channels.py (the plant analysis runs it
# without the LMI stack); re-exported here, where the class uses it
from .channels import CURL_TOL, Channel, integrable_channels  # noqa: F401
from .guarantee import guarantee_of
from .lmi import CLARABEL_SETTINGS, bounded_real_lmi, synthesize
from .options import SynthesisOptions

#: cvxpy is imported on first use: a module that only reads these types (the controller JSON, a
#: campaign) does not pay for the solver stack
cp = lazy_module("cvxpy")

#: stop the alternation when gamma decreases by less than this (relative), or after ALT_MAX_ITER
ALT_RTOL = 2e-3
ALT_MAX_ITER = 30
@dataclass(frozen=True, eq=False)
class InjectionSynthesis:
    """The result of the alternating LMIs."""

    gamma: float
    gamma_lpv: float               # the start: the LPV design with constant Lyapunov matrix
    history: tuple[float, ...]     # gamma after each convex step
    iterations: int                # convex steps
    solve_time: float
    X: np.ndarray
    Y: np.ndarray
    status: str


@dataclass(frozen=True, eq=False)
class InjectionController:
    """dK of li2x: A_k, C_k constant; B_k(rho) = [B_r, B_y(rho)], D_k(rho) = [D_r, D_y(rho)],
    B_y(rho) = B_y0 + sum_l rho_l b_l c_l', D_y likewise (module docstring)."""

    design: str
    preset: str
    gamma: float
    guarantee: str
    options: dict
    scheduling_names: tuple[str, ...]
    scheduling_maps: tuple[sp.Expr, ...]
    lower: np.ndarray
    upper: np.ndarray
    input_names: tuple[str, ...]      # measured outputs y (the controller reads r and y)
    output_names: tuple[str, ...]     # control inputs u
    Ak: np.ndarray
    Ck: np.ndarray
    Br: np.ndarray
    Dr: np.ndarray
    By: Affine                        # n_k x n_y, affine in rho
    Dy: Affine                        # n_u x n_y
    channels: tuple[Channel, ...]
    synthesis: InjectionSynthesis
    solver: dict = field(default_factory=dict)

    @property
    def kind(self) -> str:
        """Its controller class (designs.CONTROLLER_CLASSES): its design's ('injection' for
        li2x; the LTI baseline runs in the same form)."""
        return self.design.structure

    @property
    def n_rho(self) -> int:
        return len(self.scheduling_names)

    @property
    def order(self) -> int:
        return self.Ak.shape[0]

    def matrices(self, rho):
        """(A_k, [B_r, B_y(rho)], C_k, [D_r, D_y(rho)]): dK at rho, inputs [dr; dy]."""
        return (self.Ak.copy(), np.hstack([self.Br, self.By(rho)]), self.Ck.copy(),
                np.hstack([self.Dr, self.Dy(rho)]))

    def injection_gains(self):
        """(Bv, Dv): K is x' = A_k x + Bv v, u = C_k x + Dv v with v = [r; y; G_1; ...; G_L]
        (G_l = G_l(c_l' y), the channels' antiderivatives)."""
        b = [self.By.terms[1 + l] @ np.linalg.pinv(ch.direction[None, :]) for l, ch in enumerate(self.channels)]
        d = [self.Dy.terms[1 + l] @ np.linalg.pinv(ch.direction[None, :]) for l, ch in enumerate(self.channels)]
        Bv = np.hstack([self.Br, self.By.terms[0]] + b)
        Dv = np.hstack([self.Dr, self.Dy.terms[0]] + d)
        return Bv, Dv


def measurement(gp: GeneralizedPlant):
    """(Cm, D21m): m = [r; y] = [0; -C2] x + [D21; 0] w (tracking wiring, D22 = 0)."""
    C2, D21 = gp.C2.terms[0], gp.D21.terms[0]
    ny = C2.shape[0]
    Cm = np.vstack([np.zeros_like(C2), -C2])
    D21m = np.vstack([D21, np.zeros((ny, D21.shape[1]))])
    return Cm, D21m


def _check_class(gp: GeneralizedPlant) -> None:
    for name in ("B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22"):
        if not getattr(gp, name).is_constant:
            raise SynthesisError(
                f"design '{gp.design}': li2x (scheduled output injection) needs a generalized plant "
                f"whose {name} does not depend on rho (only A may: input matrix and outputs of the "
                f"incremental form constant); use li2 for this model")
    if np.any(gp.D22.terms[0]):
        raise SynthesisError(f"design '{gp.design}': li2x needs D22 = 0")


class _Step:
    """The two convex steps of the alternation (module docstring), each built once as a cvxpy
    problem with the fixed matrices as parameters (DPP: later solves skip the compilation)."""

    def __init__(self, gp: GeneralizedPlant, channels, coupling: float, eps: float):
        self.gp, self.channels = gp, channels
        self.coupling, self.eps = coupling, eps
        self.Cm, self.D21m = measurement(gp)
        self.n = n = gp.order
        self.nu = nu = gp.B2.shape[1]
        self.ny = ny = gp.C2.shape[0]
        self.Cy = self.Cm[ny:]
        self.vertices = gp.lpv.scheduling.vertices()
        self.B2 = gp.B2.terms[0]
        L = len(channels)
        # step Y: X fixed
        self.pX = cp.Parameter((n, n), symmetric=True)
        self.vY = cp.Variable((n, n), symmetric=True)
        ya = self._constant_parts()
        self.y_bh = [cp.Variable((n, 1)) for _ in range(L)]
        self.y_dh = [cp.Variable((nu, 1)) for _ in range(L)]
        self.y_vars = ya
        self.prob_y = self._problem(self.pX, self.vY, ya, self.y_bh, self.y_dh)
        # step X: Y, b^_l = b_l + Y B2 d_l and d_l fixed
        self.pY = cp.Parameter((n, n), symmetric=True)
        self.vX = cp.Variable((n, n), symmetric=True)
        xa = self._constant_parts()
        self.x_bh = [cp.Parameter((n, 1)) for _ in range(L)]
        self.x_dh = [cp.Parameter((nu, 1)) for _ in range(L)]
        self.x_vars = xa
        self.prob_x = self._problem(self.vX, self.pY, xa, self.x_bh, self.x_dh)

    def _constant_parts(self) -> dict:
        n, nu, ny = self.n, self.nu, self.ny
        return dict(Ah0=cp.Variable((n, n)), Ch0=cp.Variable((nu, n)), Bh0=cp.Variable((n, 2 * ny)),
                    Dh0=cp.Variable((nu, 2 * ny)), gamma=cp.Variable())

    def _problem(self, X, Y, v, bh, dh) -> cp.Problem:
        """min gamma s.t. the bounded-real LMI (lmi.py) with the measurement [r; y] at every
        vertex of P and the coupling [X beta I; beta I Y] >= 0."""
        n, nu, ny = self.n, self.nu, self.ny
        Z, Zu = np.zeros((n, ny)), np.zeros((nu, ny))
        A = self.gp.A
        cyx = [ch.direction[None, :] @ self.Cy @ X for ch in self.channels]      # c_l' Cy X
        Bterms = [cp.hstack([Z, b @ ch.direction[None, :]]) for b, ch in zip(bh, self.channels)]
        Dterms = [cp.hstack([Zu, d @ ch.direction[None, :]]) for d, ch in zip(dh, self.channels)]
        Aterms = [b @ c + Y @ A.terms[1 + l] @ X for l, (b, c) in enumerate(zip(bh, cyx))]
        Cterms = [d @ c for d, c in zip(dh, cyx)]
        zero = np.zeros((n, n))
        cons = []
        for rho in self.vertices:
            P = dict(self.gp.at(rho))
            P["C2"], P["D21"] = self.Cm, self.D21m

            def at(const, terms, rho=rho):
                out = const
                for r, T in zip(rho, terms):
                    if r:
                        out = out + float(r) * T
                return out
            M = bounded_real_lmi(P, X, Y, at(v["Ah0"], Aterms), at(v["Bh0"], Bterms),
                                 at(v["Ch0"], Cterms), at(v["Dh0"], Dterms), v["gamma"], zero, zero)
            cons.append(M << -self.eps * np.eye(M.shape[0]))
        I = np.eye(n)
        cons.append(cp.bmat([[X, self.coupling * I], [self.coupling * I, Y]]) >> 0)
        return cp.Problem(cp.Minimize(v["gamma"]), cons)

    @staticmethod
    def _solve(prob: cp.Problem) -> bool:
        for settings in (CLARABEL_SETTINGS, {**CLARABEL_SETTINGS, "static_regularization_constant": 1e-7}):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    prob.solve(solver=cp.CLARABEL, **settings)
            except cp.error.SolverError:
                continue
            if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                return True
        return False

    def step_y(self, X):
        """X fixed: Y, A^_0, B^ (constant r columns, scheduled y columns b^_l c_l'), C^_0, D^;
        the point (Y, b_l, d_l, constant parts) or None."""
        self.pX.value = 0.5 * (X + X.T)
        if not self._solve(self.prob_y):
            return None
        Y = self.vY.value
        d = [dh.value for dh in self.y_dh]
        b = [bh.value - Y @ self.B2 @ dl for bh, dl in zip(self.y_bh, d)]
        return dict(X=X, Y=Y, b=b, d=d, **{k: v.value for k, v in self.y_vars.items()})

    def step_x(self, Y, b, d):
        """Y and the controller's scheduled gains b_l, d_l fixed: X, A^_0, B^_0, C^_0, D^_0."""
        self.pY.value = 0.5 * (Y + Y.T)
        for p, bl, dl in zip(self.x_bh, b, d):
            p.value = bl + Y @ self.B2 @ dl
        for p, dl in zip(self.x_dh, d):
            p.value = dl
        if not self._solve(self.prob_x):
            return None
        return dict(X=self.vX.value, Y=Y, b=b, d=d, **{k: v.value for k, v in self.x_vars.items()})


def alternate(gp: GeneralizedPlant, options: SynthesisOptions, make_step, first_failure: str):
    """The alternation of the module docstring, shared by every class that runs it (li2x, lti):
    from X of the preset's LPV design at the centre of P, Y-steps and X-steps until gamma stops
    falling by ALT_RTOL over a round (at most ALT_MAX_ITER rounds). `make_step(eps)` builds the
    class's two convex problems (step_y, step_x, prob_y, prob_x); `first_failure` words the
    error when the very first step fails ('{status}': its solver status).

    Returns (the LPV start, the best point, the gamma history, the status)."""
    start = synthesize(gp, options)
    sched = gp.lpv.scheduling
    X = start.decision.X(0.5 * (sched.lower + sched.upper))
    scale = max(1.0, max(np.abs(T).max() for T in gp.A.terms))
    step = make_step(max(options.strictness * scale, 1e-9))
    history, best, status = [], None, "optimal"
    for it in range(ALT_MAX_ITER):
        point = step.step_y(X)
        if point is None:
            if best is None:
                raise SynthesisError(f"design '{gp.design}': "
                                     + first_failure.format(status=step.prob_y.status))
            status = f"stopped at step {2 * it + 1}: {step.prob_y.status}"
            break
        if best is None or point["gamma"] < best["gamma"]:
            best = point
        history.append(float(point["gamma"]))
        point = step.step_x(point["Y"], point["b"], point["d"])
        if point is None:
            status = f"stopped at step {2 * it + 2}: {step.prob_x.status}"
            break
        X = point["X"]
        if point["gamma"] < best["gamma"]:       # (a step may end a little above: round-off)
            best = point
        history.append(float(point["gamma"]))
        if len(history) >= 3 and history[-3] - history[-1] <= ALT_RTOL * history[-1]:
            break
    return start, best, history, status


def synthesize_injection(gp: GeneralizedPlant, channels, options: SynthesisOptions) -> tuple:
    """Alternating LMIs (module docstring): (InjectionSynthesis, controller matrices dict)."""
    _check_class(gp)
    t0 = time.perf_counter()
    # the start: X of the preset's LPV design (constant unless lyapunov is 'affine_x'; then its
    # value at the centre of P). Measured on the Duffing: from the default preset's X the first
    # step reaches that design's gamma (0.973) and the alternation 0.836 in 10 steps; from the
    # any-rate design's X (lyapunov 'constant', gamma 1.43) it starts at 3.4 and needs 34 steps.
    start, best, history, status = alternate(
        gp, options, lambda eps: _Step(gp, channels, options.coupling, eps),
        "li2x: the first convex step (X of the LPV design fixed) failed with solver status "
        "'{status}': constant A_k, C_k with output-scheduled gains cannot satisfy the LMIs from "
        "this start")
    B2 = gp.B2.terms[0]
    X, Y, b, d = best["X"], best["Y"], best["b"], best["d"]
    Bh0, Dh0, Ah0, Ch0 = (best[k] for k in ("Bh0", "Dh0", "Ah0", "Ch0"))
    gamma = float(best["gamma"])
    n, ny = gp.order, gp.C2.shape[0]
    S = np.eye(n) - Y @ X                                     # M' = I - Y X
    Dk0 = Dh0
    Bk0 = Bh0 - Y @ B2 @ Dk0
    Cm = measurement(gp)[0]
    Ck = np.linalg.solve(S.T, (Ch0 - Dk0 @ Cm @ X).T).T
    Ak = np.linalg.solve(S.T, (Ah0 - Bk0 @ Cm @ X - Y @ B2 @ Ch0 - Y @ gp.A.terms[0] @ X).T).T
    By = Affine((Bk0[:, ny:],) + tuple(bl @ ch.direction[None, :] for bl, ch in zip(b, channels)))
    Dy = Affine((Dk0[:, ny:],) + tuple(dl @ ch.direction[None, :] for dl, ch in zip(d, channels)))
    result = InjectionSynthesis(gamma=gamma, gamma_lpv=float(start.gamma), history=tuple(history),
                                iterations=len(history), solve_time=time.perf_counter() - t0,
                                X=X, Y=Y, status=status)
    mats = dict(Ak=Ak, Ck=Ck, Br=Bk0[:, :ny], Dr=Dk0[:, :ny], By=By, Dy=Dy)
    if not all(np.all(np.isfinite(M)) for M in (Ak, Ck, Bk0, Dk0)) or not math.isfinite(gamma):
        raise SynthesisError(f"design '{gp.design}': li2x: the controller is not finite (I - Y X "
                             f"singular?)")
    return result, mats


@dataclass(frozen=True, eq=False)
class RealizedInjection:
    """The controller that runs for li2x: the primal K of the module docstring,

        x_k' = A_k x_k + Bv v,   u = C_k x_k + Dv v,   v = [r; y; G_1(c_1' y); ...; G_L(c_L' y)],

    linear time-invariant in (x_k, v): the nonlinearity is the static map y -> v."""

    incremental: InjectionController
    primal_form: bool = False

    @property
    def kind(self) -> str:
        """Its controller class (designs.CONTROLLER_CLASSES)."""
        return self.incremental.kind

    @property
    def design(self) -> str:
        return self.incremental.design

    @property
    def n_states(self) -> int:
        return self.incremental.order

    @property
    def n_inputs(self) -> int:
        """len(v)."""
        inc = self.incremental
        return 2 * len(inc.input_names) + len(inc.channels)

    def gains(self):
        """(A_k, Bv, C_k, Dv)."""
        Bv, Dv = self.incremental.injection_gains()
        return self.incremental.Ak, Bv, self.incremental.Ck, Dv

    @property
    def _g(self):
        ys = [sp.Symbol(n, real=True) for n in self.incremental.input_names]
        exprs = [ch.antiderivative.subs({s: y for s in ch.antiderivative.free_symbols
                                         for y in ys if s.name == y.name})
                 for ch in self.incremental.channels]
        grads = [[sp.diff(e, y) for y in ys] for e in exprs]
        return (_lambdify(ys, exprs), _lambdify(ys, grads))

    def input_map(self, r, y) -> np.ndarray:
        """v(r, y)."""
        r, y = np.asarray(r, float).reshape(-1), np.asarray(y, float).reshape(-1)
        if not self.incremental.channels:
            return np.concatenate([r, y])
        return np.concatenate([r, y, np.asarray(self._lambdas[0](*y.tolist()), float).reshape(-1)])

    def input_map_rows(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        """v(r, y) for every row of r and y (N x n_y each): N x len(v), vectorized."""
        r, y = np.atleast_2d(np.asarray(r, float)), np.atleast_2d(np.asarray(y, float))
        if not self.incremental.channels:
            return np.hstack([r, y])
        if not hasattr(self, "_rows"):
            ys = [sp.Symbol(n, real=True) for n in self.incremental.input_names]
            exprs = [ch.antiderivative.subs({s: q for s in ch.antiderivative.free_symbols
                                             for q in ys if s.name == q.name})
                     for ch in self.incremental.channels]
            object.__setattr__(self, "_rows", sp.lambdify(ys, exprs, modules="numpy"))
        G = [np.broadcast_to(np.asarray(g, float), (len(y),)) for g in self._rows(*y.T)]
        return np.hstack([r, y, np.column_stack(G)])

    def input_jacobian(self, y) -> np.ndarray:
        """dv/dy (len(v) x n_y)."""
        y = np.asarray(y, float).reshape(-1)
        ny = len(y)
        top = np.vstack([np.zeros((ny, ny)), np.eye(ny)])
        if not self.incremental.channels:
            return top
        G = np.asarray(self._lambdas[1](*y.tolist()), float).reshape(len(self.incremental.channels), ny)
        return np.vstack([top, G])

    def __post_init__(self):
        object.__setattr__(self, "_lambdas", self._g)

    # picklable (generate synthesizes and runs the designs in worker processes): the lambdified
    # functions are left out and made again from the channels
    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("_lambdas", "_rows")}

    def __setstate__(self, state):
        self.__dict__.update(state)
        object.__setattr__(self, "_lambdas", self._g)


def _lambdify(args, expr):
    """Plain `math` on floats when it can (10x faster than numpy on scalars), numpy otherwise."""
    fun = sp.lambdify(args, expr, modules="math")
    try:
        fun(*([0.1] * len(args)))
        return fun
    except (TypeError, NameError, AttributeError, ValueError):
        return sp.lambdify(args, expr, modules="numpy")


def injection_guarantee(design):
    """The record (guarantee.py): the design's kind (incremental_gain for li2x), any rate of rho
    (constant X and Y), the LMIs on the vertices of P (affine in rho: exact on P)."""
    return guarantee_of(design, {"lyapunov": "constant", "rate_bound": 0.0},
                        "LMIs affine in rho, imposed on the vertices of P (exact on P)")


def build_injection_controller(plant: Plant, gp: GeneralizedPlant, options: SynthesisOptions,
                               channels, *, design: str, preset: str):
    """(InjectionController, RealizedInjection): alternating LMIs, realization."""
    result, m = synthesize_injection(gp, channels, options)
    sched = gp.lpv.scheduling
    inc = InjectionController(
        design=design, preset=preset, gamma=result.gamma,
        guarantee=injection_guarantee(design),
        options={"lyapunov": "constant", "rate_bound": 0.0, "points": "vertices",
                 "coupling": options.coupling, "strictness": options.strictness,
                 "start": "X of the LPV design of the preset"},
        scheduling_names=sched.names, scheduling_maps=sched.maps, lower=sched.lower.copy(),
        upper=sched.upper.copy(), input_names=tuple(o.name for o in plant.outputs),
        output_names=tuple(v.name for v in plant.inputs), channels=channels, synthesis=result,
        solver={"status": result.status, "solve_time": result.solve_time,
                "iterations": result.iterations, "gamma_history": list(result.history),
                "gamma_lpv_start": result.gamma_lpv, "method": "alternating LMIs (X-step, Y-step)"},
        **m)
    return inc, RealizedInjection(inc)


def lmi_decision(gp: GeneralizedPlant, inc: InjectionController, rho):
    """(A^, B^, C^, D^) at rho from the controller and X, Y (N = I, M' = I - Y X)."""
    X, Y = inc.synthesis.X, inc.synthesis.Y
    Cm, _ = measurement(gp)
    B2 = gp.B2.terms[0]
    Ak, Bk, Ck, Dk = inc.matrices(rho)
    Mt = np.eye(len(X)) - Y @ X
    Ah = Ak @ Mt + Bk @ Cm @ X + Y @ B2 @ Ck @ Mt + Y @ (gp.A(rho) + B2 @ Dk @ Cm) @ X
    return Ah, Bk + Y @ B2 @ Dk, Ck @ Mt + Dk @ Cm @ X, Dk


def exact_gateaux_check(realized: RealizedInjection, t_end: float = 3.0, dt: float = 1e-3) -> float:
    """max |FD directional derivative of K - dK's response| / max |dK's response| along a
    trajectory y(t) with a perturbation dy(t) that moves rho = psi(y).

    The directional derivative is the central difference (eps = 1e-4) of K's input map
    v(r, y) = [r; y; G(y)]; K is linear in (x_k, v), so the difference of its responses is its
    response to that difference, computed without cancellation. Both K's and dK's state
    equations x' = A_k x + b(t) are integrated exactly for inputs b(t) linear between the
    samples of a 1 ms grid (the block exponential of [A_k I 0; 0 0 I; 0 0 0]): the same
    discretization for both, so what is compared is dv/dy against B_y(psi(y)), through the
    controller's dynamics."""
    import scipy.linalg
    inc = realized.incremental
    ny = len(inc.input_names)
    Ak, Bv, Ck, Dv = realized.gains()
    n = len(Ak)
    ts = np.arange(0.0, t_end + 0.5 * dt, dt)
    phases = np.arange(ny)[None, :]
    T = ts[:, None]
    y = 0.8 * np.sin(1.3 * T + phases) + 0.3 * np.cos(3.1 * T + 2 * phases)   # sweeps rho
    r = 0.2 * np.sin(0.7 * T + phases)
    dy = np.cos(2.3 * T + phases) + 0.5                                       # moves rho
    dr = 0.4 * np.cos(0.9 * T + phases)
    eps = 1e-4
    ys = [sp.Symbol(name, real=True) for name in inc.input_names]

    def in_outputs(expr):
        return expr.subs({s: q for s in expr.free_symbols for q in ys if s.name == q.name})
    G = sp.lambdify(ys, [in_outputs(c.antiderivative) for c in inc.channels], modules="numpy")
    psi = sp.lambdify(ys, [in_outputs(m) for m in inc.scheduling_maps], modules="numpy")

    def v(rr, yy):
        cols = [rr, yy] + ([np.column_stack([np.broadcast_to(g, (len(ts),)) for g in G(*yy.T)])]
                           if inc.channels else [])
        return np.hstack(cols)
    dv = (v(r + eps * dr, y + eps * dy) - v(r - eps * dr, y - eps * dy)) / (2 * eps)
    rho = np.column_stack([np.broadcast_to(p, (len(ts),)) for p in psi(*y.T)])
    d_in = np.hstack([dr, dy])
    b_fd = dv @ Bv.T
    # B_k(rho), D_k(rho) at every sample at once (affine in rho: the same sums as Affine's)
    def along(M: Affine, fixed: np.ndarray) -> np.ndarray:
        out = np.broadcast_to(M.terms[0], (len(rho),) + M.shape).copy()
        for k, T in enumerate(M.terms[1:]):
            out += rho[:, k, None, None] * T
        return np.concatenate([np.broadcast_to(fixed, (len(rho),) + fixed.shape), out], axis=2)
    Bk, Dk = along(inc.By, inc.Br), along(inc.Dy, inc.Dr)
    b_dk = np.einsum("kij,kj->ki", Bk, d_in)
    M = np.zeros((3 * n, 3 * n))
    M[:n, :n], M[:n, n:2 * n], M[n:2 * n, 2 * n:] = Ak, np.eye(n), np.eye(n)
    E = scipy.linalg.expm(M * dt)
    Phi, F1, F2 = E[:n, :n], E[:n, n:2 * n], E[:n, 2 * n:] / dt
    x_fd, x_dk = np.zeros(n), np.zeros(n)
    worst = scale = 0.0
    for k in range(len(ts)):
        du_fd = Ck @ x_fd + Dv @ dv[k]
        du_dk = Ck @ x_dk + Dk[k] @ d_in[k]
        worst = max(worst, float(np.max(np.abs(du_fd - du_dk))))
        scale = max(scale, float(np.max(np.abs(du_dk))))
        if k + 1 < len(ts):
            x_fd = Phi @ x_fd + F1 @ b_fd[k] + F2 @ (b_fd[k + 1] - b_fd[k])
            x_dk = Phi @ x_dk + F1 @ b_dk[k] + F2 @ (b_dk[k + 1] - b_dk[k])
    return worst / max(scale, 1e-300)


def _psi(inc: InjectionController):
    ys = [sp.Symbol(n, real=True) for n in inc.input_names]
    exprs = [m.subs({s: y for s in m.free_symbols for y in ys if s.name == y.name})
             for m in inc.scheduling_maps]
    return sp.lambdify(ys, exprs, modules="numpy")
