"""Checks of a generalized plant before its LMIs are solved: each names why no controller (or no
LMI solver) can succeed, instead of letting the solver fail with a generic status.

* every matrix entry finite and of a size double precision can carry through the LMIs;
* stabilizability of (A, B2) and detectability of (A, C2) at every LMI point (PBH test): a mode
  that the control input cannot move, or that the measured error cannot see, and that is not
  stable makes every closed loop unstable -- the H-infinity problem is infeasible;
* tracking with fewer control inputs than measured outputs: the error transfer is I minus a matrix
  of rank <= n_u at every frequency, so any controller has gamma >= sigma_{n_u + 1}(W1(j w)).
"""

from __future__ import annotations

import numpy as np

from ..errors import InfeasibleError, SynthesisError
from ..lpv.genplant import MATRIX_NAMES, GeneralizedPlant

#: largest |entry| of the generalized plant accepted (1/m with m = 1e-300 is 1e300; the LMI
#: solver works in double precision on matrices built from products of these entries)
MAX_ENTRY = 1e10
#: a mode with Re(s) >= -MARGINAL_REL * |A| counts as not stable (round-off of eigenvalues)
MARGINAL_REL = 1e-14
#: [A - s I, B2] (or [A - s I; C2]) with a smallest singular value below RANK_REL * its norm is
#: rank deficient
RANK_REL = 1e-9
#: eigenvalues within EIG_CLUSTER_REL (relative) of a mode form its eigenspace; a mode whose
#: eigenspace C (or B2') maps with a smallest singular value above SEEN_REL * |C| is seen
EIG_CLUSTER_REL = 1e-6
SEEN_REL = 1e-6
#: the tracking bound above which a plant with fewer inputs than outputs is refused
TRACKING_GAMMA_LIMIT = 10.0


def check_generalized_plant(gp: GeneralizedPlant, points: np.ndarray) -> None:
    """Raise SynthesisError (InfeasibleError for a problem without any solution) naming the cause
    when the LMIs of `gp` on `points` cannot be solved; return None otherwise."""
    _check_entries(gp)
    _check_tracking_inputs(gp)
    for rho in points:
        _check_pbh(gp, rho)


def time_scales(gp: GeneralizedPlant, rho) -> tuple[float, float]:
    """(slowest, fastest) |eigenvalue| of A(rho) among the nonzero ones, in rad/s."""
    mags = np.abs(np.linalg.eigvals(gp.A(rho)))
    mags = mags[mags > 0]
    return (float(mags.min()), float(mags.max())) if mags.size else (0.0, 0.0)


def _labels(gp: GeneralizedPlant, name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(row names, column names) of the matrix `name` of the generalized plant."""
    ny = gp.C2.shape[0]
    # r_<y> (tracked) or n_<y> (a measured-only output's noise): the controller's input e_<y>
    e = tuple("e_" + w[2:] for w in gp.w_names[:ny])
    u = tuple(w.removeprefix("d_i_") for w in gp.w_names[ny:])
    rows = {"A": gp.state_names, "B": gp.state_names, "C1": gp.z_names, "D1": gp.z_names}
    cols = {"A": gp.state_names, "C": gp.state_names, "B1": gp.w_names, "D11": gp.w_names,
            "D21": gp.w_names}
    row = rows.get(name, rows.get(name[:1], rows.get(name[:2], e)))
    col = cols.get(name, cols.get(name[:1], u))
    return row, col


def _check_entries(gp: GeneralizedPlant) -> None:
    for name in MATRIX_NAMES:
        M = getattr(gp, name)
        for k, T in enumerate(M.terms):
            bad = ~np.isfinite(T) | (np.abs(np.nan_to_num(T, nan=0.0, posinf=np.inf)) > MAX_ENTRY)
            if not bad.any():
                continue
            i, j = map(int, np.argwhere(bad)[0])
            term = "" if k == 0 else f" (coefficient of {gp.lpv.scheduling.names[k - 1]})"
            rows, cols = _labels(gp, name)
            where = f"{name}[{rows[i]}, {cols[j]}]{term}"
            what = "is not finite" if not np.isfinite(T[i, j]) else \
                f"has magnitude {abs(T[i, j]):.3g} > {MAX_ENTRY:g}"
            raise SynthesisError(
                f"design '{gp.design.name}': entry {where} of the generalized plant {what}: the LMIs "
                f"cannot be solved in double precision (check the parameter values and units)")


def _check_tracking_inputs(gp: GeneralizedPlant) -> None:
    ny, nu = gp.C2.shape[0], gp.B2.shape[1]
    nt = gp.C1.shape[0] - nu            # the tracked outputs: the W1 rows of z
    if nt <= nu:
        return
    idx = [i for i, s in enumerate(gp.state_names) if s.startswith("x_W1_")]
    A, B1, C1, D11 = (getattr(gp, m).terms[0] for m in ("A", "B1", "C1", "D11"))
    Aw, Bw, Cw, Dw = A[np.ix_(idx, idx)], B1[idx, :ny], C1[:nt, idx], D11[:nt, :ny]
    bound = 0.0
    for w in np.concatenate([[0.0], np.logspace(-6, 6, 121)]):
        try:
            W1 = Cw @ np.linalg.solve(1j * w * np.eye(len(idx)) - Aw, Bw) + Dw if idx else Dw
        except np.linalg.LinAlgError:
            continue                  # a pole of W1 on the axis at w: the detectability check says so
        bound = max(bound, float(np.linalg.svd(W1, compute_uv=False)[nu]))
    if bound > TRACKING_GAMMA_LIMIT:
        # feasible, but only with a gamma that makes the design meaningless
        raise SynthesisError(
            f"design '{gp.design.name}': {nt} tracked outputs but only {nu} control input(s): the "
            f"tracking errors of all outputs cannot be made small together, every controller has "
            f"gamma >= {bound:.3g} with these W1 weights; use as many control inputs as measured "
            f"outputs (or lower W1)")


def _weight_hint(state: str) -> str:
    for w in ("W1", "W2", "W3"):
        if state.startswith(f"x_{w}_"):
            return (f" (a state of weight {w}: a weight pole at s = 0 or in the right half-plane "
                    f"must be moved into the left half-plane, e.g. den = [1, 1e-4] for an integrator)")
    return ""


def _check_pbh(gp: GeneralizedPlant, rho) -> None:
    P = gp.at(rho)
    A, B2, C2 = P["A"], P["B2"], P["C2"]
    n = A.shape[0]
    scale = max(1.0, float(np.abs(A).max()))
    at = "" if gp.n_rho == 0 else " at rho = [" + ", ".join(f"{r:.3g}" for r in rho) + "]"
    for s in np.linalg.eigvals(A):
        if s.real < -MARGINAL_REL * scale:
            continue
        shifted = A - s * np.eye(n)
        # stabilizability: a left null vector w of [A - s I, B2]: w' A = s w', w' B2 = 0
        ctrb = np.hstack([shifted, B2])
        U, sv, _ = np.linalg.svd(ctrb)
        if sv[-1] <= RANK_REL * max(1.0, sv[0]) and not _eigenspace_seen(A.T, s, B2.T):
            state = gp.state_names[int(np.argmax(np.abs(U[:, -1])))]
            raise InfeasibleError(
                f"design '{gp.design.name}': the generalized plant is not stabilizable{at}: its mode at "
                f"s = {_fmt(s)} (mostly state '{state}') is not moved by the control input(s), so "
                f"no controller makes the closed loop stable{_weight_hint(state)}")
        # detectability: a right null vector v of [A - s I; C2]: A v = s v, C2 v = 0
        obsv = np.vstack([shifted, C2])
        _, sv, Vh = np.linalg.svd(obsv)
        if sv[-1] <= RANK_REL * max(1.0, sv[0]) and not _eigenspace_seen(A, s, C2):
            state = gp.state_names[int(np.argmax(np.abs(Vh[-1])))]
            raise InfeasibleError(
                f"design '{gp.design.name}': the generalized plant is not detectable{at}: its mode at "
                f"s = {_fmt(s)} (mostly state '{state}') is not seen in the measured error(s), so "
                f"no controller makes the closed loop stable{_weight_hint(state)}")


def _eigenspace_seen(A: np.ndarray, s: complex, C: np.ndarray) -> bool:
    """Whether C sees every direction of A's eigenspace at s (the PBH eigenvector test: no
    eigenvector v with C v = 0), with a margin. It confirms the singular-value test above, whose
    tolerance is relative to |A|: with weights that span many decades (a W2 pole at 1e6 rad/s, a
    W1 pole at 1e-2 rad/s) a plant mode at s = 0 next to W1's unseen pole passes under it while
    C sees that mode plainly."""
    lam, V = np.linalg.eig(A)
    near = np.abs(lam - s) <= EIG_CLUSTER_REL * max(1.0, abs(s))
    if not near.any():
        return False
    Vs = V[:, near] / np.linalg.norm(V[:, near], axis=0)
    seen = np.linalg.svd(C @ Vs, compute_uv=False)
    return bool(seen.size == Vs.shape[1] and seen[-1] > SEEN_REL * max(np.linalg.norm(C, 2), 1e-300))


def _fmt(s: complex) -> str:
    if abs(s.imag) <= 1e-12 * max(1.0, abs(s)):
        return f"{s.real:.3g}"
    return f"{s.real:.3g}{s.imag:+.3g}j"
