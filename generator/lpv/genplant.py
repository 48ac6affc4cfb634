"""Stage 4: the generalized plant, affine in rho: M(rho) = M0 + sum_i rho_i M_i.

The paper's tracking wiring (its figure of the generalized plant):
    w = [r; d_i],  z = [W1 e; W2 u],  controller input e = r - y,  plant input u + W3 d_i.
States are [x_plant; x_W1; x_W2; x_W3]; first-order weights are realized with b = c = sqrt|residue|
(balanced, and the coordinates of the reference prototype).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..designs import Design
from ..errors import ModelError
from ..model.plant import DesignSpec, Plant, TransferFunction
from ..model.weights import crossover_frequency
from .affine import Affine
from .embedding import LPVModel, embed

MATRIX_NAMES = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22")


@dataclass(frozen=True, eq=False)
class GeneralizedPlant:
    """x' = A x + B1 w + B2 u,  z = C1 x + D11 w + D12 u,  e = C2 x + D21 w + D22 u."""

    design: Design
    lpv: LPVModel
    A: Affine
    B1: Affine
    B2: Affine
    C1: Affine
    C2: Affine
    D11: Affine
    D12: Affine
    D21: Affine
    D22: Affine
    state_names: tuple[str, ...]
    w_names: tuple[str, ...]
    z_names: tuple[str, ...]
    #: the highest frequency (rad/s) where a tracking weight W1 crosses 1: the closed-loop
    #: bandwidth the weights ask for (None when no W1 crosses 1)
    bandwidth: float | None = None

    @property
    def order(self) -> int:
        return self.A.shape[0]

    @property
    def n_rho(self) -> int:
        return self.A.n_rho

    def at(self, rho) -> dict[str, np.ndarray]:
        """The frozen LTI generalized plant at rho."""
        return {n: getattr(self, n)(rho) for n in MATRIX_NAMES}


def controllable_form(num, den) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The controllable canonical realization of num(s)/den(s) (proper, den of degree n >= 1):
    with den monic, a's first row -den[1:] over a shifted identity, b = e_1,
    c = num[1:] - d den[1:], d = num[0] (num padded to n + 1 coefficients). Written here
    rather than taken from scipy.signal.tf2ss (the same matrices): importing scipy.signal
    took 0.7-2 s of every `generate` and `report`."""
    den = np.trim_zeros(np.asarray(den, float), "f")
    num = np.asarray(num, float)
    num, den = num / den[0], den / den[0]
    n = len(den) - 1
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    a = np.vstack([-den[1:][None, :], np.eye(n - 1, n)])
    b = np.eye(n, 1)
    c = (num[1:] - num[0] * den[1:])[None, :]
    return a, b, c, np.array([[num[0]]])


def realize_weight(tf: TransferFunction) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A minimal state-space realization (a, b, c, d) of a proper SISO filter."""
    num, den = np.array(tf.num, float), np.array(tf.den, float)
    if len(num) > len(den):
        raise ModelError(f"improper weight {tf.num}/{tf.den}")
    if len(den) == 1:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[-1] / den[0]]])
    a, b, c, d = controllable_form(num, den)
    if a.shape[0] == 1:
        # b = c = sqrt|residue| (sign on c): well scaled and the prototype's coordinates
        res = (b @ c).item()
        s = np.sqrt(abs(res))
        return a, np.array([[s]]), np.array([[np.sign(res) * s if res else 0.0]]), d
    # diagonal scaling that equalizes |b_i| and |c_i| where both are nonzero
    t = np.ones(a.shape[0])
    for i in range(a.shape[0]):
        if abs(b[i, 0]) > 0 and abs(c[0, i]) > 0:
            t[i] = np.sqrt(abs(b[i, 0]) / abs(c[0, i]))
    T, Ti = np.diag(t), np.diag(1 / t)
    return Ti @ a @ T, Ti @ b, c @ T, d


def _blockdiag(parts):
    a = scipy.linalg.block_diag(*[p[0] for p in parts]) if parts else np.zeros((0, 0))
    b = scipy.linalg.block_diag(*[p[1] for p in parts])
    c = scipy.linalg.block_diag(*[p[2] for p in parts])
    d = scipy.linalg.block_diag(*[p[3] for p in parts])
    # block_diag drops empty dimensions' bookkeeping: rebuild shapes explicitly
    nstates = sum(p[0].shape[0] for p in parts)
    a = a.reshape(nstates, nstates)
    b = b.reshape(nstates, len(parts))
    c = c.reshape(len(parts), nstates)
    d = d.reshape(len(parts), len(parts))
    return a, b, c, d


def generalized_plant(plant: Plant, design: Design, declaration: DesignSpec,
                      lpv: LPVModel | None = None) -> GeneralizedPlant:
    """The generalized plant of `design` (as the model declares it, `resolve_design`) with the
    model's weights (tracking wiring)."""
    if plant.wiring.kind != "tracking":
        raise ModelError(f"unsupported wiring '{plant.wiring.kind}'", source=plant.source,
                         field="generalized_plant.wiring")
    lpv = lpv or embed(plant, design, declaration)
    ny, nu, nx = len(plant.outputs), len(plant.inputs), len(plant.states)
    # a measured-only output (tracked = false) is a measurement, not a performance output: no
    # W1 row in z; its channel of w is the measurement's noise n (e = n - y), which keeps D21
    # of full row rank
    tracked = [i for i, o in enumerate(plant.outputs) if o.tracked]
    nt = len(tracked)
    T = np.eye(ny)[tracked]                     # tracked rows of e = r - y
    A1, B1w, C1w, D1w = _blockdiag([realize_weight(t) for t in plant.wiring.W1])
    A2, B2w, C2w, D2w = _blockdiag([realize_weight(t) for t in plant.wiring.W2])
    A3, B3w, C3w, D3w = _blockdiag([realize_weight(t) for t in plant.wiring.W3])
    n1, n2, n3 = A1.shape[0], A2.shape[0], A3.shape[0]
    n = nx + n1 + n2 + n3
    i1, i2, i3 = nx, nx + n1, nx + n1 + n2
    n_rho = lpv.A.n_rho

    def build(k: int) -> dict[str, np.ndarray]:
        """Term k of every matrix (k = 0: constant part, k >= 1: coefficient of rho_k)."""
        Ap, Bp, Cp = lpv.A.terms[k], lpv.B2.terms[k], lpv.C2.terms[k]
        const = 1.0 if k == 0 else 0.0          # the weights do not depend on rho
        A = np.zeros((n, n))
        A[:nx, :nx] = Ap
        A[:nx, i3:] = Bp @ C3w
        A[i1:i2, :nx] = -B1w @ T @ Cp
        A[i1:i2, i1:i2] = const * A1
        A[i2:i3, i2:i3] = const * A2
        A[i3:, i3:] = const * A3
        B1 = np.zeros((n, ny + nu))
        B1[:nx, ny:] = Bp @ D3w
        B1[i1:i2, :ny] = const * B1w @ T
        B1[i3:, ny:] = const * B3w
        B2 = np.zeros((n, nu))
        B2[:nx] = Bp
        B2[i2:i3] = const * B2w
        C1 = np.zeros((nt + nu, n))
        C1[:nt, :nx] = -D1w @ T @ Cp
        C1[:nt, i1:i2] = const * C1w
        C1[nt:, i2:i3] = const * C2w
        D11 = np.zeros((nt + nu, ny + nu))
        D11[:nt, :ny] = const * D1w @ T
        D12 = np.zeros((nt + nu, nu))
        D12[nt:] = const * D2w
        C2 = np.zeros((ny, n))
        C2[:, :nx] = -Cp
        D21 = np.zeros((ny, ny + nu))
        D21[:, :ny] = const * np.eye(ny)
        D22 = np.zeros((ny, nu))
        return dict(A=A, B1=B1, B2=B2, C1=C1, C2=C2, D11=D11, D12=D12, D21=D21, D22=D22)

    terms = [build(k) for k in range(n_rho + 1)]
    mats = {name: Affine(tuple(t[name] for t in terms)) for name in MATRIX_NAMES}
    ynames = [o.name for o in plant.outputs]
    unames = [v.name for v in plant.inputs]
    states = tuple([s.name for s in plant.states] + [f"x_W1_{i}" for i in range(n1)]
                   + [f"x_W2_{i}" for i in range(n2)] + [f"x_W3_{i}" for i in range(n3)])
    w_names = tuple([f"r_{o.name}" if o.tracked else f"n_{o.name}" for o in plant.outputs]
                    + [f"d_i_{u}" for u in unames])
    z_names = tuple([f"W1_e_{ynames[i]}" for i in tracked] + [f"W2_{u}" for u in unames])
    crossings = [w for w in map(crossover_frequency, plant.wiring.W1) if w is not None]
    return GeneralizedPlant(design, lpv, **mats, state_names=states, w_names=w_names, z_names=z_names,
                            bandwidth=max(crossings, default=None))
