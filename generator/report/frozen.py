"""Frozen-rho frequency responses of a design, from its controller JSON alone (python-control).

At a grid point rho the JSON holds the frozen generalized plant P(rho) (w = [r; d_i] and u in,
z = [W1 e; W2 u] and e = r - y out) and the frozen controller dK(rho) = (Ak, Bk, Ck, Dk), the
LTI system whose H-infinity norm the synthesis bounds by gamma (for the li2 design the K that
runs has the same frozen transfer function: verify.py checks it). From them:

* the plant G(rho): u -> y, the states of P that u reaches and y sees (the weights' states are
  either not reached from u or not seen at y; the sparsity of P decides which, exactly);
* S = (I + G K)^-1 (r -> e), KS (r -> u), T = G K S (r -> y): their singular values;
* the weights W1(jw) = (r -> z1 of P with u = 0) and W2(jw) = (u -> z2 of P): the channel
  bounds |W1 S| <= gamma and |W2 K S| <= gamma give the curves gamma/|W1| and gamma/|W2|;
* K(jw) per channel (Bode) and the poles of the loop (G with K) at every grid point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    input_names: tuple[str, ...]         # controller inputs: the measured outputs y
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


def plant_at(sample: dict, states: np.ndarray):
    """G(rho): u -> y of the frozen generalized plant (e = r - y, so y = -(C2 x + D22 u))."""
    import control as ct

    P, _ = _mats(sample)
    ix = np.ix_(states, states)
    return ct.ss(P["A"][ix], P["B2"][states], -P["C2"][:, states], -P["D22"])


def controller_at(sample: dict):
    import control as ct

    return ct.ss(*_mats(sample)[1])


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


def _sv(sys, omega) -> np.ndarray:
    import control as ct

    resp = ct.frequency_response(sys, omega, squeeze=False)
    G = np.moveaxis(resp.complex, -1, 0)              # (n_omega, out, in)
    return np.linalg.svd(G, compute_uv=False).T       # (min(out, in), n_omega)


def _feedback_part(sample: dict, ny: int) -> dict:
    """A li2x sample (controller JSON 'injection': the controller reads [r; y]) as the error
    feedback the loop functions need: the plant's e = r - y rows (C2 = -C_y, D21 = the r rows)
    and the controller's y channel with the sign of e (u = ... - B_y(rho) (-y))."""
    P, c = sample["plant"], sample["controller"]
    C2, D21 = np.atleast_2d(np.array(P["C2"], float)), np.atleast_2d(np.array(P["D21"], float))
    Bk, Dk = np.atleast_2d(np.array(c["Bk"], float)), np.atleast_2d(np.array(c["Dk"], float))
    plant = dict(P, C2=(-C2[ny:]).tolist(), D21=D21[:ny].tolist(),
                 D22=np.zeros((ny, np.atleast_2d(np.array(P["B2"], float)).shape[1])).tolist())
    ctrl = dict(c, Bk=(-Bk[:, ny:]).tolist(), Dk=(-Dk[:, ny:]).tolist())
    return dict(sample, plant=plant, controller=ctrl)


def analyse(data: dict) -> FrozenAnalysis:
    """The frozen-rho responses of the design in controller JSON `data` (already parsed)."""
    import control as ct

    samples = data["samples"]
    ny, nu = len(data["inputs"]), len(data["outputs"])
    if (data.get("realization") or {}).get("form") == "injection":
        # li2x is a two-degree-of-freedom controller: the loop functions are its feedback part
        samples = [_feedback_part(s, ny) for s in samples]
    sch = data["scheduling"]
    states = loop_states(samples)
    omega = frequency_grid(samples)
    P0, _ = _mats(samples[0])
    # the weights: W1 = r -> z1 with u = 0; W2 = u -> z2 (no dependence on rho)
    W1 = ct.ss(P0["A"], P0["B1"][:, :ny], P0["C1"][:ny], P0["D11"][:ny, :ny])
    W2 = ct.ss(P0["A"], P0["B2"], P0["C1"][ny:], P0["D12"][ny:])
    W1r = ct.frequency_response(W1, omega, squeeze=False).complex
    W2r = ct.frequency_response(W2, omega, squeeze=False).complex
    W1_mag = np.abs(np.array([W1r[i, i] for i in range(ny)]))
    W2_mag = np.abs(np.array([W2r[i, i] for i in range(nu)]))
    points = []
    for i in shown_samples(samples, sch["lower"], sch["upper"]):
        G, K = plant_at(samples[i], states), controller_at(samples[i])
        # each channel one closed-loop realization (a product K * S in series loses digits
        # where |G K| is large): S = (I + G K)^-1, K S = (I + K G)^-1 K, T = G K (I + G K)^-1
        S = ct.feedback(ct.ss([], [], [], np.eye(ny)), G * K)
        KS, T = ct.feedback(K, G), ct.feedback(G * K, np.eye(ny))
        Kr = ct.frequency_response(K, omega, squeeze=False)
        points.append(FrozenPoint(rho=tuple(samples[i]["rho"]), sv_S=_sv(S, omega),
                                  sv_KS=_sv(KS, omega), sv_T=_sv(T, omega),
                                  K_mag=np.abs(Kr.complex),
                                  K_phase_deg=np.degrees(np.unwrap(np.angle(Kr.complex), axis=-1))))
    poles = []
    for s in samples:
        loop = ct.feedback(plant_at(s, states) * controller_at(s), np.eye(ny))
        poles.append(np.asarray(loop.poles()))
    return FrozenAnalysis(design=data["design"], gamma=float(data["gamma"]),
                          scheduling_names=tuple(sch["names"]),
                          scheduling_maps=tuple(sch["maps"]), input_names=tuple(data["inputs"]),
                          output_names=tuple(data["outputs"]), omega=omega, W1_mag=W1_mag,
                          W2_mag=W2_mag, points=tuple(points),
                          pole_rho=np.array([s["rho"] for s in samples], dtype=float),
                          poles=tuple(poles))


def conditioning(data: dict) -> dict:
    """Numerical conditioning of the realization over the JSON's grid: the realization divides
    by I - Y(rho) X(rho) (controller_json.FORMULA), so its condition number bounds how many
    digits Ak and Ck lose; X and Y's condition numbers say how far the Lyapunov matrices are
    from singular."""
    d = data["decision"]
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
