"""Frozen-rho frequency responses of a design, from its controller JSON alone.

At a grid point rho the JSON holds the frozen generalized plant P(rho) (w = [r; d_i] and u in,
z = [W1 e; W2 u] and the controller's measurement out) and the frozen controller dK(rho) =
(Ak, Bk, Ck, Dk), the LTI system whose H-infinity norm the synthesis bounds by gamma (for li2 the
K that runs has the same frozen transfer function: verify.py checks it). From them:

* the frozen closed loop w -> z (the lower LFT, hinf.closed_loop) and the weights W1(jw) (r -> z1
  of P with u = 0) and W2(jw) (u -> z2): S = W1^-1 (r -> z1), K S = W2^-1 (r -> z2), T = I - S;
  |W1 S| <= gamma and |W2 K S| <= gamma give the curves gamma/|W1| and gamma/|W2|;
* K(jw) per channel (Bode);
* the poles of the loop (P's states that u reaches and y sees, i.e. the plant's, with dK; the
  weights' states are either not reached from u or not seen by the controller: P's sparsity
  decides, exactly) at every grid point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..designs import class_of_json

#: frozen points shown in the frequency plots: this many across P for one scheduling variable,
#: the vertices of P (and its centre) for more
POINTS_ONE_AXIS = 5
MAX_VERTICES = 8
OMEGA_POINTS = 300


@dataclass(frozen=True)
class FrozenPoint:
    """The frequency responses of the loop frozen at one rho (magnitudes absolute, not dB)."""

    rho: tuple[float, ...]
    sv_S: np.ndarray          # (min(ny, ny), n_omega)
    sv_KS: np.ndarray         # (min(nu, ny), n_omega)
    sv_T: np.ndarray
    K_mag: np.ndarray         # (nu, ny, n_omega)
    K_phase_deg: np.ndarray


@dataclass(frozen=True)
class FrozenAnalysis:
    """A design's frozen-rho responses at a few points and its loop poles over P."""

    design: str
    gamma: float
    scheduling_names: tuple[str, ...]
    scheduling_maps: tuple[str, ...]     # rho_i = map(y), as text
    input_names: tuple[str, ...]         # what the controller reads: e_y (or r_y and y)
    output_names: tuple[str, ...]        # controller outputs: the control inputs u
    omega: np.ndarray
    W1_mag: np.ndarray                   # (ny, n_omega)
    W2_mag: np.ndarray                   # (nu, n_omega)
    points: tuple[FrozenPoint, ...]
    pole_rho: np.ndarray                 # (n_samples, n_rho)
    poles: tuple[np.ndarray, ...]        # per sample: the loop's poles


def _mats(sample: dict) -> tuple[dict, tuple]:
    P = {k: np.atleast_2d(np.array(v, dtype=float)) for k, v in sample["plant"].items()}
    c = sample["controller"]
    K = tuple(np.atleast_2d(np.array(c[k], dtype=float)) for k in ("Ak", "Bk", "Ck", "Dk"))
    return P, K


def loop_states(samples) -> np.ndarray:
    """Indices of the generalized plant's states that u reaches and y sees (over every sample's
    sparsity pattern): the plant's, not the weights'."""
    Ps = [_mats(s)[0] for s in samples]
    n = Ps[0]["A"].shape[0]
    A = np.zeros((n, n), bool)
    B2 = np.zeros(n, bool)
    C2 = np.zeros(n, bool)
    for P in Ps:
        A |= P["A"] != 0
        B2 |= np.any(P["B2"] != 0, axis=1)
        C2 |= np.any(P["C2"] != 0, axis=0)

    def closure(start: np.ndarray, step) -> np.ndarray:
        seen = start.copy()
        while True:
            nxt = seen | step(seen)
            if np.array_equal(nxt, seen):
                return seen
            seen = nxt

    reached = closure(B2, lambda s: np.any(A[:, s], axis=1))      # x_i' depends on a reached x_j
    seen = closure(C2, lambda s: np.any(A[s, :], axis=0))         # x_j enters a seen x_i'
    return np.flatnonzero(reached & seen)


def restricted(P: dict, states: np.ndarray) -> dict:
    """The generalized plant with only the loop's states (the weights' removed)."""
    ix = np.ix_(states, states)
    return dict(P, A=P["A"][ix], B1=P["B1"][states], B2=P["B2"][states], C1=P["C1"][:, states],
                C2=P["C2"][:, states])


def controller_input_names(data: dict, n_inputs: int) -> tuple[str, ...]:
    """What the frozen controller reads: e = r - y (l2, li2) or [r; y] (li2x)."""
    ys = list(data["inputs"])
    if n_inputs == len(ys):
        return tuple(f"e_{y}" for y in ys)
    if n_inputs == 2 * len(ys):
        return tuple([f"r_{y}" for y in ys] + ys)
    return tuple(f"input {j}" for j in range(n_inputs))


def shown_samples(samples, lower, upper) -> list[int]:
    """Indices of the samples plotted: POINTS_ONE_AXIS across P (one variable), else the
    vertices (at most MAX_VERTICES) and the point nearest the centre."""
    rho = np.array([s["rho"] for s in samples], dtype=float)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    span = np.where(hi > lo, hi - lo, 1.0)
    if rho.shape[1] == 1:
        targets = np.linspace(lo, hi, POINTS_ONE_AXIS)
    else:
        corners = np.array(np.meshgrid(*zip(lo, hi))).reshape(len(lo), -1).T[:MAX_VERTICES]
        targets = np.vstack([corners, (lo + hi) / 2])
    picked = []
    for t in targets:
        i = int(np.argmin(np.linalg.norm((rho - t) / span, axis=1)))
        if i not in picked:
            picked.append(i)
    return picked


def frequency_grid(samples) -> np.ndarray:
    """1e-1 below the slowest to 1e1 above the fastest pole of the generalized plant and loop."""
    mags = []
    for s in samples[:: max(1, len(samples) // 5)]:
        P, (Ak, *_rest) = _mats(s)
        for M in (P["A"], Ak):
            ev = np.abs(np.linalg.eigvals(M)) if M.size else np.array([])
            mags.extend(ev[ev > 0])
    lo = np.floor(np.log10(min(mags, default=1e-2))) - 1
    hi = np.ceil(np.log10(max(mags, default=1e2))) + 1
    lo, hi = max(lo, -8.0), min(hi, 10.0)
    return np.logspace(lo, hi, OMEGA_POINTS)


def frequency_response(A, B, C, D, omega) -> np.ndarray:
    """G(jw) = C (jw I - A)^-1 B + D at every w, as (n_omega, outputs, inputs): one batched
    solve (numpy's LAPACK) for all frequencies. python-control's frequency_response gives the
    same numbers to the bit on the Duffing's three designs
    (tests/report/test_report_page.py checks the channels against G and K evaluated alone);
    importing it took 1.5-3.5 s of the report's 2 s (matplotlib.pyplot, scipy.stats)."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    if A.size == 0:
        return np.broadcast_to(D.astype(complex), (len(omega),) + D.shape).copy()
    s = 1j * np.asarray(omega, float)[:, None, None]
    return C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D


def _sv(G: np.ndarray) -> np.ndarray:
    """Singular values of a frequency response (n_omega, out, in) -> (min(out, in), n_omega)."""
    return np.linalg.svd(G, compute_uv=False).T


def analyse(data: dict) -> FrozenAnalysis:
    """The frozen-rho responses of the design in controller JSON `data` (already parsed).

    The channels come from the frozen closed loop w -> z = [W1 e; W2 u] (the lower LFT of P and
    dK, as the synthesis and verify.py see it, for any design's controller inputs): S = W1^-1
    (r -> z1), K S = W2^-1 (r -> z2), T = I - S (r -> y); W1, W2 diagonal. For li2x, which
    reads [r; y], these are the channels from r that the synthesis bounds, not the loop
    functions of its feedback part alone; its loop poles are the feedback part's (the r rows of
    its measurement see no state)."""
    from ..synthesis.hinf import closed_loop

    samples = data["samples"]
    ny, nu = len(data["inputs"]), len(data["outputs"])
    # the tracked outputs: a measured-only one (tracked = false) has no W1 row in z and its w
    # channel is a measurement noise, not a reference
    outputs = (data.get("model_definition") or {}).get("outputs") or {}
    tr = [i for i, y in enumerate(data["inputs"]) if (outputs.get(y) or {}).get("tracked", True)]
    nt = len(tr)
    sch = data["scheduling"]
    states = loop_states(samples)
    omega = frequency_grid(samples)
    P0, _ = _mats(samples[0])
    # the weights: W1 = r -> z1 with u = 0; W2 = u -> z2 (no dependence on rho)
    W1r = frequency_response(P0["A"], P0["B1"][:, tr], P0["C1"][:nt], P0["D11"][:nt][:, tr], omega)
    W2r = frequency_response(P0["A"], P0["B2"], P0["C1"][nt:], P0["D12"][nt:], omega)
    W1d = np.array([W1r[:, i, i] for i in range(nt)])        # (nt, n_omega)
    W2d = np.array([W2r[:, i, i] for i in range(nu)])
    points, n_in = [], None
    for i in shown_samples(samples, sch["lower"], sch["upper"]):
        P, K = _mats(samples[i])
        n_in = K[1].shape[1]
        Tzw = frequency_response(*closed_loop(P, *K), omega)
        S = Tzw[:, :nt][:, :, tr] / W1d.T[:, :, None]
        KS = Tzw[:, nt:nt + nu][:, :, tr] / W2d.T[:, :, None]
        T = np.eye(nt) - S
        Kr = np.moveaxis(frequency_response(*K, omega), 0, -1)     # (nu, n_in, n_omega)
        points.append(FrozenPoint(rho=tuple(samples[i]["rho"]), sv_S=_sv(S), sv_KS=_sv(KS),
                                  sv_T=_sv(T), K_mag=np.abs(Kr),
                                  K_phase_deg=np.degrees(np.unwrap(np.angle(Kr), axis=-1))))
    poles = []
    for s in samples:
        P, K = _mats(s)
        poles.append(np.linalg.eigvals(closed_loop(restricted(P, states), *K)[0]))
    return FrozenAnalysis(design=data["design"], gamma=float(data["gamma"]),
                          scheduling_names=tuple(sch["names"]),
                          scheduling_maps=tuple(sch["maps"]),
                          input_names=controller_input_names(data, n_in or ny),
                          output_names=tuple(data["outputs"]), omega=omega, W1_mag=np.abs(W1d),
                          W2_mag=np.abs(W2d), points=tuple(points),
                          pole_rho=np.array([s["rho"] for s in samples], dtype=float),
                          poles=tuple(poles))


def conditioning(data: dict) -> dict:
    """Numerical conditioning of the realization over the JSON's grid: the realization divides
    by I - Y(rho) X(rho) (controller_json.FORMULA), so its condition number bounds how many
    digits Ak and Ck lose; X and Y's condition numbers say how far the Lyapunov matrices are
    from singular."""
    own = class_of_json(data).json_conditioning(data)
    if own is not None:             # a class with constant X, Y (li2x, --sampled)
        return own
    d = data.get("decision")
    n = len(d["X"][0])

    def at(terms, rho):
        M = np.array(terms[0], dtype=float).reshape(n, n)
        for r, T in zip(rho, terms[1:]):
            M = M + r * np.array(T, dtype=float).reshape(n, n)
        return M

    worst = {"I - YX": (0.0, None), "X": (0.0, None), "Y": (0.0, None)}
    for s in data["samples"]:
        X, Y = at(d["X"], s["rho"]), at(d["Y"], s["rho"])
        for name, M in (("I - YX", np.eye(n) - Y @ X), ("X", X), ("Y", Y)):
            c = float(np.linalg.cond(M))
            if c > worst[name][0]:
                worst[name] = (c, s["rho"])
    return {name: {"cond": c, "rho": rho} for name, (c, rho) in worst.items()}
