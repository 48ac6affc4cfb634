"""Stage 6: the incremental controller dK(rho) reconstructed from the LMI decision data, and its
primal realization K (paper, eq. for K with the states x~_k, x^_k).

Reconstruction (change of variables of Gahinet-Apkarian / Scherer with N = I, M = I - X Y):

    Dk = D^                                   (constant)
    Bk = B^ - Y(rho) B2 Dk                    (constant: the synthesis enforces it)
    Ck(rho) = (C^(rho) - Dk C2(rho) X(rho)) (I - Y(rho) X(rho))^-1
    Ak(rho) = (A^(rho) - Bk C2(rho) X(rho) - Y(rho) B2 C^(rho) - Y(rho) A(rho) X(rho))
              (I - Y(rho) X(rho))^-1

where X, Y, A^, C^ are affine in rho and A, B2, C2 are the generalized plant's matrices (affine
in rho). No lookup table: any rho gives the exact controller. The same formula is rendered in C.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from ..designs import Design
from ..lpv.affine import Affine
from .guarantee import Guarantee


@dataclass(frozen=True, eq=False)
class Decision:
    """The decision data from which dK(rho) is exact (see the module docstring)."""

    X: Affine
    Y: Affine
    Ahat: Affine
    Bhat: np.ndarray
    Chat: Affine
    Dhat: np.ndarray


@dataclass(frozen=True, eq=False)
class IncrementalController:
    """dK(rho) = (Ak(rho), Bk, Ck(rho), Dk) of a design; for L2 this is the controller itself.

    Inputs: e = r - y (one per measured output); outputs: u (one per control input).
    """

    design: Design                    # the registered design (its name goes into files)
    preset: str
    gamma: float
    guarantee: Guarantee              # what gamma bounds (guarantee.py): every text comes from it
    options: dict
    scheduling_names: tuple[str, ...]
    scheduling_maps: tuple[sp.Expr, ...]   # in the measured outputs' symbols
    lower: np.ndarray
    upper: np.ndarray
    input_names: tuple[str, ...]      # measured outputs y (controller input is e = r - y)
    output_names: tuple[str, ...]     # control inputs u
    decision: Decision
    A: Affine                         # generalized plant matrices used by the reconstruction
    B2: Affine
    C2: Affine
    Bk: np.ndarray
    Dk: np.ndarray
    solver: dict = field(default_factory=dict)
    #: u* of the model's operating point (l2 about it): the controller outputs u* + dK's output,
    #: so that the FMUs keep physical units (empty: no offset)
    u_offset: tuple[float, ...] = ()

    @property
    def kind(self) -> str:
        """Its controller class (designs.CONTROLLER_CLASSES): its design's."""
        return self.design.structure

    @property
    def n_rho(self) -> int:
        return len(self.scheduling_names)

    @property
    def order(self) -> int:
        return self.decision.X.shape[0]

    @property
    def sha256(self) -> str:
        """The controller's identity: SHA-256 of what defines dK(rho) -- design, gamma, the
        scheduling, the signal names and every matrix of the decision data and the plant's
        A, B2, C2 (bytes of float64). The controller JSON and the controller FMU record it;
        a JSON is taken beside an FMU only when they agree."""
        h = hashlib.sha256()
        d = self.decision
        h.update(json.dumps([str(getattr(self.design, "name", self.design)), repr(float(self.gamma)),
                             list(self.scheduling_names), [str(m) for m in self.scheduling_maps],
                             list(self.input_names), list(self.output_names)]).encode())
        arrays = [T for M in (d.X, d.Y, d.Ahat, d.Chat, self.A, self.B2, self.C2) for T in M.terms]
        for a in arrays + [d.Bhat, d.Dhat, self.Bk, self.Dk, self.lower, self.upper]:
            a = np.ascontiguousarray(a, dtype=np.float64)
            h.update(repr(a.shape).encode() + a.tobytes())
        if self.u_offset:       # only then: a controller without one keeps its identity
            h.update(repr(tuple(float(v) for v in self.u_offset)).encode())
        return h.hexdigest()

    def matrices(self, rho) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Ak, Bk, Ck, Dk) at rho, exactly from the decision data."""
        d = self.decision
        X, Y = d.X(rho), d.Y(rho)
        A, B2, C2 = self.A(rho), self.B2(rho), self.C2(rho)
        Ahat, Chat = d.Ahat(rho), d.Chat(rho)
        n = X.shape[0]
        C2X = C2 @ X
        # right division of [Ak; Ck] numerators by (I - Y X): one solve with (I - Y X)^T
        S = (np.eye(n) - Y @ X).T
        num = np.vstack([Ahat - self.Bk @ C2X - Y @ (B2 @ Chat + A @ X), Chat - self.Dk @ C2X])
        sol = np.linalg.solve(S, num.T).T
        Ak, Ck = sol[:n], sol[n:]
        return Ak, self.Bk.copy(), Ck, self.Dk.copy()


@dataclass(frozen=True, eq=False)
class RealizedController:
    """The controller that runs: for 'li2' the primal form K of dK, for 'l2' dK itself.

    State space at frozen rho: x' = A x + B e, u = C x + D e, with e = r - y.
    For 'li2' the state is [x~_k; x^_k] (paper's eq. for K), which carries integral action.
    """

    incremental: IncrementalController
    primal_form: bool                 # True for li2

    @property
    def design(self) -> Design:
        return self.incremental.design

    @property
    def kind(self) -> str:
        """Its controller class (designs.CONTROLLER_CLASSES)."""
        return self.incremental.kind

    @property
    def n_states(self) -> int:
        k = self.incremental
        return k.order + (k.Dk.shape[0] if self.primal_form else 0)

    def state_space(self, rho) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        Ak, Bk, Ck, Dk = self.incremental.matrices(rho)
        if not self.primal_form:
            return Ak, Bk, Ck, Dk
        return primal_state_space(Ak, Bk, Ck, Dk)


def primal_state_space(Ak, Bk, Ck, Dk):
    """Paper's eq. for K: [x~'; x^'] = [Ak 0; Ck 0][x~; x^] + [Ak Bk; Ck Bk] u_k, y_k = x^ + Dk u_k."""
    nk, nu = Ak.shape[0], Ck.shape[0]
    A = np.block([[Ak, np.zeros((nk, nu))], [Ck, np.zeros((nu, nu))]])
    B = np.vstack([Ak @ Bk, Ck @ Bk])
    C = np.hstack([np.zeros((nu, nk)), np.eye(nu)])
    return A, B, C, Dk.copy()


def realize(controller: IncrementalController) -> RealizedController:
    """The controller to run: the primal form K for 'li2', dK itself for 'l2'."""
    return RealizedController(controller, primal_form=controller.design.primal_realization)
