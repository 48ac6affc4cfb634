"""H-infinity norm of an LTI system by the Hamiltonian method (Boyd-Balakrishnan / Bruinsma-Steinbuch).

gamma is a singular value of G(jw) = C (jw I - A)^-1 B + D for some real w if and only if the
Hamiltonian H(gamma) has an eigenvalue jw; the iteration raises a lower bound from the midpoints
of the imaginary-axis crossings until H has none, which converges quadratically.

Kept rather than python-control's `norm(sys, 'inf')` (bench/bench_hinf.py, the 82 frozen Duffing
closed loops of order 8): without slycot, control's scipy fallback under-estimated these norms by
up to 3.7 % (a check that passes on an under-estimate is no check); with slycot (SLICOT AB13DD) it
agrees with this module to 1e-7 and is faster (0.5 ms against 2.3 ms a norm), but that is ~0.15 s
of a verification and would add a compiled dependency.
"""

from __future__ import annotations

import numpy as np


def sigma_max(A, B, C, D, w: float) -> float:
    n = A.shape[0]
    G = C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D
    return float(np.linalg.svd(G, compute_uv=False)[0])


def _sigma_max_at(A, B, C, D, ws) -> list[float]:
    """sigma_max at every frequency of ws, as sigma_max one by one (the same LAPACK calls per
    frequency, batched: a tenth of the Python overhead)."""
    ws = np.asarray(ws, dtype=float)
    if ws.size == 0:
        return []
    n = A.shape[0]
    G = C @ np.linalg.solve(1j * ws[:, None, None] * np.eye(n) - A, B) + D
    return np.linalg.svd(G, compute_uv=False)[:, 0].tolist()


def _hamiltonian(A, B, C, D, gamma):
    R = D.T @ D - gamma ** 2 * np.eye(D.shape[1])
    S = D @ D.T - gamma ** 2 * np.eye(D.shape[0])
    Ri = np.linalg.inv(R)
    top = np.hstack([A - B @ Ri @ D.T @ C, -gamma * B @ Ri @ B.T])
    bot = np.hstack([gamma * C.T @ np.linalg.solve(S, C), -A.T + C.T @ D @ Ri @ B.T])
    return np.vstack([top, bot])


def hinf_norm(A, B, C, D, rtol: float = 1e-6, max_iter: int = 60) -> tuple[float, float]:
    """(norm, peak frequency) of a stable system; inf if A is not Hurwitz."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    eigs = np.linalg.eigvals(A)
    if np.any(eigs.real >= 0):
        return float("inf"), float("nan")
    # initial lower bound: D, DC gain, and the frequencies of the poles
    cands = [0.0] + [abs(p) for p in eigs if abs(p) > 0]
    lb, w_peak = float(np.linalg.svd(D, compute_uv=False)[0]) if D.size else 0.0, float("inf")
    for w, s in zip(cands, _sigma_max_at(A, B, C, D, cands)):
        if s > lb:
            lb, w_peak = s, w
    if lb == 0.0:
        return 0.0, 0.0
    for _ in range(max_iter):
        gamma = (1.0 + 2.0 * rtol) * lb
        H = _hamiltonian(A, B, C, D, gamma)
        ev = np.linalg.eigvals(H)
        # round-off in the eigenvalues scales with |H|; crossings have |Re| at that level
        on_axis = np.abs(ev.real) < 1e-6 * np.abs(ev) + 1e3 * np.finfo(float).eps * np.abs(H).max()
        ws = np.sort(np.abs(ev[on_axis].imag))
        ws = np.unique(np.round(ws, 12))
        if ws.size == 0:
            return float(lb), float(w_peak)
        mids = 0.5 * (ws[:-1] + ws[1:]) if ws.size > 1 else ws
        improved = False
        trial = np.concatenate([mids, ws])
        for w, s in zip(trial, _sigma_max_at(A, B, C, D, trial)):
            if s > lb * (1 + rtol):
                lb, w_peak, improved = s, w, True
        if not improved:
            return float(lb), float(w_peak)
    return float(lb), float(w_peak)


def closed_loop(P: dict, Ak, Bk, Ck, Dk):
    """Lower LFT of the generalized plant P (D22 = 0) with the controller (Ak, Bk, Ck, Dk)."""
    A, B1, B2, C1, C2, D11, D12, D21 = (P[k] for k in ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21"))
    Acl = np.block([[A + B2 @ Dk @ C2, B2 @ Ck], [Bk @ C2, Ak]])
    Bcl = np.vstack([B1 + B2 @ Dk @ D21, Bk @ D21])
    Ccl = np.hstack([C1 + D12 @ Dk @ C2, D12 @ Ck])
    Dcl = D11 + D12 @ Dk @ D21
    return Acl, Bcl, Ccl, Dcl
