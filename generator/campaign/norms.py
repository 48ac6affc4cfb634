"""The performance output z = [W1 e; W2 u] of a recorded run and exact L2 norms over the horizon.

The co-simulation holds every exchanged value over a communication step (zero-order hold): the
plant sees u_k on [t_k, t_k+1), the controller r_k and y_k. So on step k
    u(t) = u_k                                          (constant)
    e(t) = r_k - y(t) ~ r_k - y_k - (y_k+1 - y_k)(t - t_k)/h   (affine: y interpolated linearly)
and the generalized disturbance w = [r; d_i] (d_i = d_in / W3) is constant. For an LTI weight
x' = a x + b v, z = c x + d v driven by an affine v(t) = v_k + s_k (t - t_k), the state
xi = [x; v; s] obeys xi' = F xi, so both the state at t_k+1 and the integral of z^2 over the step
are exact functions of xi_k (Van Loan's block exponential, 1978):
    expm([[-F^T, H^T H], [0, F]] h) = [[., E12], [0, E22]],  E22 = e^{F h},
    int_0^h z^2 dt = xi_k^T (E22^T E12) xi_k.
Only the linear interpolation of y between samples is an approximation (error O(h^2 y'')),
so a weight with a fast pole (W2 of the paper: pole at -8e4 rad/s, far beyond the 1 ms sampling)
is integrated exactly, spikes included, where a sum over samples would miss them.
Filters start at rest (x(0) = 0), as the generalized plant's weights do in the guarantee.

The held u is what the plant gets, but its steps are not in a continuous-time loop: a high-pass
W2 (the paper's: gain 10 above 8e4 rad/s) turns each step of the staircase into a spike, whose
energy grows with h (for the paper's W2 and the Li2 loop driven by a 1.6 Hz sine: +60 % on
||W2 u||^2 at h = 1 ms, +5 % at h = 0.1 ms). `z_squared(..., u_interpolated=True)` weighs u
interpolated linearly instead: the smooth signal the samples come from.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg


@dataclass(frozen=True, eq=False)
class ExactFilterNorm:
    """int |z|^2 dt of one SISO weight (a, b, c, d) for a piecewise-affine input sampled every h."""

    phi: np.ndarray       # (n, n + 2): x_k+1 = phi @ [x_k; v_k; s_k]
    Q: np.ndarray         # (n + 2, n + 2): int over one step of z^2 = xi_k^T Q xi_k
    order: int
    h: float

    @classmethod
    def of(cls, a, b, c, d, h: float) -> "ExactFilterNorm":
        a, b, c, d = (np.atleast_2d(np.asarray(m, float)) for m in (a, b, c, d))
        n = a.shape[0]
        F = np.zeros((n + 2, n + 2))
        F[:n, :n] = a
        F[:n, n] = b[:, 0]
        F[n, n + 1] = 1.0                       # v' = s, s' = 0
        H = np.zeros((1, n + 2))
        H[0, :n] = c[0]
        H[0, n] = d[0, 0]
        # Van Loan on a step short enough that e^{-F^T tau} does not overflow (W2's pole times
        # h is 80), then doubling: Q(2 tau) = Q(tau) + e^{F^T tau} Q(tau) e^{F tau}
        doublings = max(0, int(np.ceil(np.log2(max(1e-300, np.abs(F).sum(0).max() * h) / 0.5))))
        tau = h / 2 ** doublings
        m = n + 2
        M = np.zeros((2 * m, 2 * m))
        M[:m, :m] = -F.T
        M[:m, m:] = H.T @ H
        M[m:, m:] = F
        E = scipy.linalg.expm(M * tau)
        E22 = E[m:, m:]
        Q = E22.T @ E[:m, m:]
        for _ in range(doublings):
            Q = Q + E22.T @ Q @ E22
            E22 = E22 @ E22
        return cls(phi=E22[:n], Q=0.5 * (Q + Q.T), order=n, h=float(h))

    @cached_property
    def filters(self) -> tuple:
        """Per input g_j of x_k+1 = A x_k + g_k: the transfer functions (num (n, n + 1), den)
        to every state (strictly proper: a delay). Computed where the norms are evaluated (a
        campaign's workers), so that a process that only builds the norms does not import
        scipy.signal (0.5-0.9 s)."""
        import scipy.signal
        n = self.order
        A = self.phi[:, :n]
        return tuple(scipy.signal.ss2tf(A, np.eye(n)[:, j:j + 1], np.eye(n), np.zeros((n, 1)))
                     for j in range(n))

    def squared_norm(self, v: np.ndarray, s: np.ndarray | None = None) -> float:
        """int_0^{N h} z^2 dt for v_k, s_k on the N steps (s = None: v held constant)."""
        v = np.asarray(v, float)
        s = np.zeros_like(v) if s is None else np.asarray(s, float)
        n = self.order
        xi = np.empty((len(v), n + 2))
        xi[:, n], xi[:, n + 1] = v, s
        if n:
            xi[:, :n] = self._states(v, s)
        return float(np.sum((xi @ self.Q) * xi))

    def _states(self, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        """x_k, k = 0..N-1 from x_0 = 0: x_k+1 = A x_k + g_k, as IIR filters (no Python loop)."""
        n = self.order
        import scipy.signal
        g = self.phi[:, n:n + 1] * v + self.phi[:, n + 1:n + 2] * s          # (n, N)
        x = np.zeros((len(v), n))
        for j, (num, den) in enumerate(self.filters):
            for i in range(n):
                x[:, i] += scipy.signal.lfilter(num[i], den, g[j])
        return x


@dataclass(frozen=True, eq=False)
class PerformanceNorms:
    """||z||_2 and ||w||_2 of a closed-loop run on the communication grid (see module docstring).

    W1: one filter per measured output (on e_i = r_i - y_i); W2: one per control input (on u_j);
    d_i = disturbance_map @ d_in (the physical disturbances divided by the static W3).
    """

    W1: tuple[ExactFilterNorm, ...]
    W2: tuple[ExactFilterNorm, ...]
    disturbance_map: np.ndarray       # (n_u, n_d_in)
    h: float
    realizations: tuple = ()          # (W1, W2) as given to `of`

    @classmethod
    def of(cls, W1, W2, disturbance_map, h: float) -> "PerformanceNorms":
        """W1, W2: sequences of (a, b, c, d) realizations (e.g. genplant.realize_weight)."""
        return cls(tuple(ExactFilterNorm.of(*w, h) for w in W1),
                   tuple(ExactFilterNorm.of(*w, h) for w in W2),
                   np.atleast_2d(np.asarray(disturbance_map, float)), float(h),
                   (tuple(W1), tuple(W2)))

    def with_step(self, h: float) -> "PerformanceNorms":
        """The same norms on another sampling step."""
        return PerformanceNorms.of(*self.realizations, self.disturbance_map, h)

    def z_squared(self, r: np.ndarray, y: np.ndarray, u: np.ndarray, *,
                  u_interpolated: bool = False) -> float:
        """||z||^2 over the horizon; r, y, u: (N + 1, channels) samples at t_0..t_N.

        u_interpolated=False: W2 weighs the held u the plant receives (the ZOH staircase, whose
        steps a high-pass W2 amplifies); True: u interpolated linearly between samples, the
        smooth signal a continuous-time controller would produce (the staircase's share of
        ||z|| vanishes as h -> 0)."""
        return self.z_squared_both(r, y, u, held=not u_interpolated,
                                   interpolated=u_interpolated)[0]

    def z_squared_both(self, r: np.ndarray, y: np.ndarray, u: np.ndarray, *, held: bool = True,
                       interpolated: bool = True) -> tuple[float, ...]:
        """(||z||^2 with u held, with u interpolated), as `z_squared` gives each (the same
        bits: the same terms added in the same order), W1's terms computed once."""
        r, y, u = (np.atleast_2d(np.asarray(a, float).T).T for a in (r, y, u))
        terms = []
        for i, w in enumerate(self.W1):
            v = r[:-1, i] - y[:-1, i]
            s = -(y[1:, i] - y[:-1, i]) / self.h
            terms.append(w.squared_norm(v, s))
        out = []
        for smooth in [False] * held + [True] * interpolated:
            total = 0.0
            for t in terms:
                total += t
            for j, w in enumerate(self.W2):
                s = np.diff(u[:, j]) / self.h if smooth else None
                total += w.squared_norm(u[:-1, j], s)
            out.append(total)
        return tuple(out)

    def w_squared(self, r: np.ndarray, d_in: np.ndarray) -> float:
        """||w||^2 = ||[r; d_i]||^2 of the held samples at t_0..t_N-1 (t_N ends the horizon)."""
        r = np.atleast_2d(np.asarray(r, float).T).T
        d_in = np.atleast_2d(np.asarray(d_in, float).T).T
        d_i = d_in[:-1] @ self.disturbance_map.T if d_in.shape[1] else np.zeros((len(r) - 1, 0))
        return float(self.h * (np.sum(r[:-1] ** 2) + np.sum(d_i ** 2)))
