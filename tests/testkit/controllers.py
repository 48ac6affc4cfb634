"""Hand-made incremental controllers with a known dK(rho) (for the C printing, the FMU
behaviour and the stiff case)."""

from __future__ import annotations

import numpy as np
import sympy as sp

from generator.designs import DESIGNS
from generator.lpv.affine import Affine
from generator.synthesis.guarantee import guarantee_of
from generator.synthesis.realization import Decision, IncrementalController, realize


def hand_controller(design: str, Ak0, Ak1, Bk, Ck0, Ck1, Dk, *, seed: int | None = 0,
                    lower=0.0, upper=2.0, preset="hand-made"):
    """An IncrementalController with dK(rho) = (Ak0 + rho Ak1, Bk, Ck0 + rho Ck1, Dk), rho = y**2.

    With a seed, X, Y, A, B2, C2 are random (well conditioned I - Y X) and A^, C^ are solved
    for so that the reconstruction formula returns exactly this dK: the C code then has to
    get the whole formula right, not just read off A^."""
    Ak0, Ak1, Ck0, Ck1 = (np.atleast_2d(np.asarray(M, float)) for M in (Ak0, Ak1, Ck0, Ck1))
    Bk, Dk = np.atleast_2d(np.asarray(Bk, float)), np.atleast_2d(np.asarray(Dk, float))
    n, nu, ne = Ak0.shape[0], Ck0.shape[0], Bk.shape[1]
    if seed is None:
        X, Y = np.eye(n), np.zeros((n, n))
        A0 = A1 = np.zeros((n, n))
        B2, C2 = np.zeros((n, nu)), np.zeros((ne, n))
    else:
        rng = np.random.default_rng(seed)
        Q = rng.normal(size=(n, n))
        X = np.eye(n) + 0.2 * (Q + Q.T)
        Q = rng.normal(size=(n, n))
        Y = 0.1 * (Q + Q.T)
        A0, A1 = rng.normal(size=(n, n)), 0.3 * rng.normal(size=(n, n))
        B2, C2 = rng.normal(size=(n, nu)), rng.normal(size=(ne, n))
    S = np.eye(n) - Y @ X
    Chat = [Ck0 @ S + Dk @ C2 @ X, Ck1 @ S]
    Ahat = [Ak0 @ S + Bk @ C2 @ X + Y @ B2 @ Chat[0] + Y @ A0 @ X,
            Ak1 @ S + Y @ B2 @ Chat[1] + Y @ A1 @ X]
    y = sp.Symbol("y", real=True)
    decision = Decision(X=Affine.constant(X, 1), Y=Affine.constant(Y, 1), Ahat=Affine(tuple(Ahat)),
                        Bhat=Bk + Y @ B2 @ Dk, Chat=Affine(tuple(Chat)), Dhat=Dk)
    inc = IncrementalController(
        design=DESIGNS[design], preset=preset, gamma=1.5, guarantee=guarantee_of(DESIGNS[design], {}),
        options={}, scheduling_names=("rho",), scheduling_maps=(y ** 2,), lower=np.array([lower]),
        upper=np.array([upper]), input_names=("y",), output_names=("u",), decision=decision,
        A=Affine((A0, A1)), B2=Affine.constant(B2, 1), C2=Affine.constant(C2, 1), Bk=Bk, Dk=Dk)
    return inc, realize(inc)


def stiff_controller(design: str):
    """A controller with a frozen pole at -1e7 rad/s next to slow ones. (Bk is moderate: a
    large Bk makes the primal state x~ = O(Bk e) cancel down to u = O(1), which no
    realization-independent tolerance survives.)"""
    Ak0 = np.array([[-1e7, 0.0, 0.0], [3e3, -2e3, 1.0], [0.0, 5.0, -1.0]])
    Ak1 = np.array([[-1e6, 0.0, 0.0], [0.0, -100.0, 0.0], [0.0, 0.0, -0.5]])
    return hand_controller(design, Ak0, Ak1, [[1e3], [0.0], [1.0]], [[1e-3, 0.5, 2.0]], [[0.0, 0.1, 0.0]],
                           [[0.25]], seed=3)
