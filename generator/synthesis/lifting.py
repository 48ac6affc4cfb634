"""The loop as the FMUs run it: the sampled-data L2-induced norm at frozen rho, by lifting.

The controller FMU (templates/cores/controller.c.j2) holds rho and e = r - y over a communication
step h and integrates its state exactly by zero-order hold; its output u = C x_k + D e is a
staircase; the co-simulation master holds every exogenous input (r, d_in) over the step too. So,
at frozen rho, on step n (t in [n h, (n + 1) h)):

    plant and weights:  x' = A x + B1 w_n + B2 u_n,      z = C1 x + D11 w_n + D12 u_n
    controller:         e_n = C2 x(n h) + D21 w_n,       u_n = C_K x_k,n + D_K e_n,
                        x_k,n+1 = Phi x_k,n + Gamma e_n  (Phi = e^{A_K h}, Gamma = int_0^h e^{A_K s} ds B_K)

Lifting (Bamieh-Pearson / Chen-Francis, with the input space restricted to the held signals the
master produces): with eta = [x; w_n; u_n] constant inputs, eta' = F eta, and over one step

    x((n + 1) h) = [I 0 0] e^{F h} eta_n,      int_0^h |z|^2 dt = eta_n^T Q eta_n,
    Q = int_0^h e^{F^T t} H^T H e^{F t} dt     (Van Loan's block exponential, 1978)

exactly. Factor Q = L^T L and scale w~_n = sqrt(h) w_n (so ||w~||_l2 = ||w||_L2): the lifted
generalized plant is a finite-dimensional discrete-time system whose l2 gain from w~ to
z~ = L eta is the L2-induced norm of the sampled-data loop from w to z. Its H-infinity norm is
taken through the bilinear (Cayley) map to continuous time, which preserves the norm, with the
Hamiltonian method of hinf.py. `fast_sampling_norm` is the independent check: the energy
integral replaced by N samples per step (h/N), converging to the exact lifted norm as N grows.

API (also for a `--sampled` synthesis on the lifted plant):
  lift_generalized_plant(P, h)          continuous P (dict of hinf/genplant matrices) -> LiftedPlant
  zoh_controller(A, B, C, D, h)         the FMU's exact ZOH update of a controller
  sampled_data_norm(P, controller, h)   the loop's L2-induced norm (held inputs, ZOH controller)
  sampled_data_figure(gp, realized, h)  the maximum over the verification grid -> SampledDataFigure
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import scipy.linalg

from ..errors import SynthesisError
from .guarantee import ADVICE_STEPS, SampledDataFigure
from .hinf import closed_loop, hinf_norm

#: relative tolerance of the lifted norm (the Hamiltonian iteration's)
LIFT_RTOL = 1e-6


@dataclass(frozen=True, eq=False)
class LiftedPlant:
    """The lifted generalized plant at step h, inputs w~ = sqrt(h) w (held) and u (held):

        x_n+1 = A x_n + B1 w~_n + B2 u_n
        z~_n  = C1 x_n + D11 w~_n + D12 u_n      (|z~_n|^2 = int over the step of |z|^2)
        e_n   = C2 x_n + D21 w~_n                (the sample the controller reads; D22 = 0)
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray
    D22: np.ndarray
    h: float

    def as_dict(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22")}


def _step_integrals(F: np.ndarray, HtH: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{F h}, int_0^h e^{F^T t} HtH e^{F t} dt) by Van Loan on a step short enough that
    e^{-F^T tau} does not overflow (a weight pole of 8e4 rad/s times 1 ms is 80), then doubling:
    Q(2 tau) = Q(tau) + e^{F^T tau} Q(tau) e^{F tau}."""
    m = F.shape[0]
    doublings = max(0, int(np.ceil(np.log2(max(1e-300, np.abs(F).sum(0).max() * h) / 0.5))))
    tau = h / 2 ** doublings
    M = np.zeros((2 * m, 2 * m))
    M[:m, :m] = -F.T
    M[:m, m:] = HtH
    M[m:, m:] = F
    E = scipy.linalg.expm(M * tau)
    Phi = E[m:, m:]
    Q = Phi.T @ E[:m, m:]
    for _ in range(doublings):
        Q = Q + Phi.T @ Q @ Phi
        Phi = Phi @ Phi
    return Phi, 0.5 * (Q + Q.T)


def _factor(Q: np.ndarray) -> np.ndarray:
    """L with L^T L = Q (Q symmetric positive semidefinite; round-off negatives dropped)."""
    lam, V = np.linalg.eigh(Q)
    keep = lam > lam.max(initial=0.0) * 1e-14
    return np.sqrt(lam[keep])[:, None] * V[:, keep].T


def _blocks(P: Mapping[str, np.ndarray]):
    A, B1, B2, C1, D11, D12 = (np.atleast_2d(np.asarray(P[k], float))
                               for k in ("A", "B1", "B2", "C1", "D11", "D12"))
    return A, B1, B2, C1, D11, D12


def lift_generalized_plant(P: Mapping[str, np.ndarray], h: float, *,
                           samples: int | None = None) -> LiftedPlant:
    """The exact lifted plant at step h (module docstring); samples=N replaces the energy
    integral by N samples per step at h/N (fast sampling: the convergence check)."""
    if not (np.isfinite(h) and h > 0):
        raise SynthesisError(f"sampled-data step h must be positive and finite, got {h!r}")
    A, B1, B2, C1, D11, D12 = _blocks(P)
    n, nw, nu = A.shape[0], B1.shape[1], B2.shape[1]
    m = n + nw + nu
    F = np.zeros((m, m))
    F[:n, :n], F[:n, n:n + nw], F[:n, n + nw:] = A, B1, B2
    H = np.hstack([C1, D11, D12])
    if samples is None:
        Phi, Q = _step_integrals(F, H.T @ H, h)
    else:
        dt = h / samples
        step = scipy.linalg.expm(F * dt)
        E, Q = np.eye(m), np.zeros((m, m))
        for _ in range(samples):          # left Riemann sum of the energy over the step
            He = H @ E
            Q += dt * He.T @ He
            E = step @ E
        Phi = E
    L = _factor(Q)
    s = np.sqrt(h)
    C2 = np.atleast_2d(np.asarray(P["C2"], float))
    D21 = np.atleast_2d(np.asarray(P["D21"], float))
    return LiftedPlant(A=Phi[:n, :n], B1=Phi[:n, n:n + nw] / s, B2=Phi[:n, n + nw:],
                       C1=L[:, :n], D11=L[:, n:n + nw] / s, D12=L[:, n + nw:],
                       C2=C2, D21=D21 / s, D22=np.zeros((C2.shape[0], nu)), h=float(h))


def zoh_controller(A, B, C, D, h: float):
    """(Phi, Gamma, C, D): the controller FMU's exact zero-order-hold update at step h,
    expm([A h, B h; 0, 0]) as in zoh.c."""
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    n, ne = A.shape[0], B.shape[1]
    M = np.zeros((n + ne, n + ne))
    M[:n, :n], M[:n, n:] = A * h, B * h
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:], np.atleast_2d(np.asarray(C, float)), np.atleast_2d(np.asarray(D, float))


def discrete_hinf_norm(A, B, C, D, rtol: float = LIFT_RTOL) -> float:
    """The l2 gain of x_n+1 = A x + B w, z = C x + D w (inf if not Schur stable), through the
    bilinear map z = (1 + s) / (1 - s), which maps the unit circle onto the imaginary axis."""
    n = A.shape[0]
    if n and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return float("inf")
    if n == 0:
        return float(np.linalg.svd(D, compute_uv=False)[0]) if D.size else 0.0
    Ip = np.eye(n) + A
    Ac = np.linalg.solve(Ip, A - np.eye(n))
    Bc = np.sqrt(2.0) * np.linalg.solve(Ip, B)
    Cc = np.sqrt(2.0) * np.linalg.solve(Ip.T, C.T).T
    Dc = D - C @ np.linalg.solve(Ip, B)
    return hinf_norm(Ac, Bc, Cc, Dc, rtol=rtol)[0]


def lifted_closed_loop(lifted: LiftedPlant, controller) -> tuple[np.ndarray, ...]:
    """The discrete closed loop of the lifted plant with a discrete controller (Phi, Gamma, C, D)."""
    return closed_loop(lifted.as_dict(), *controller)


def sampled_data_norm(P: Mapping[str, np.ndarray], controller, h: float, *,
                      samples: int | None = None) -> float:
    """L2-induced norm w -> z of the loop of the continuous plant P (frozen) with the continuous
    controller (A_K, B_K, C_K, D_K) run by the FMU's ZOH at step h, exogenous inputs held."""
    lifted = lift_generalized_plant(P, h, samples=samples)
    return discrete_hinf_norm(*lifted_closed_loop(lifted, zoh_controller(*controller, h)))


def sampled_data_figure(gp, realized, h: float, *, grid: np.ndarray,
                        advice_steps: Sequence[float] = ADVICE_STEPS,
                        advice_grid: np.ndarray | None = None) -> SampledDataFigure:
    """The maximum over `grid` of the sampled-data norm at step h, and at each advice step
    (over `advice_grid` and the worst point of `grid`; default `grid`) -- the figure the
    verification reports beside gamma."""
    # dK(rho), not the realized K: at frozen rho both have one transfer function (the
    # verification checks K(jw) = dK(jw)) and the held-input map e_n -> u_n of an exact ZOH update
    # depends on the transfer function only; K's extra modes at s = 0 are uncontrollable from e
    # (integral action of the primal form), and e^{0 h} = 1 would read as an unstable lifted loop
    bad = [s for s in (h, *advice_steps) if not (isinstance(s, (int, float)) and np.isfinite(s)
                                                  and s > 0)]
    if bad:
        raise SynthesisError(f"sampled-data step sizes must be positive and finite, got "
                             f"{', '.join(repr(s) for s in bad)}")

    def norm_at(rho, step):
        return sampled_data_norm(gp.at(rho), realized.incremental.matrices(rho), step)

    norms = [norm_at(rho, h) for rho in grid]
    k = int(np.argmax(norms))
    # the advice on `advice_grid` and at the grid's worst point
    advice_grid = grid if advice_grid is None else np.vstack([advice_grid, grid[k:k + 1]])
    advice = tuple((float(s), max(norm_at(rho, s) for rho in advice_grid)) for s in advice_steps)
    return SampledDataFigure(h=float(h), norm=float(norms[k]), rho=tuple(map(float, grid[k])),
                             points=len(grid), advice=advice,
                             gamma=float(realized.incremental.gamma))
