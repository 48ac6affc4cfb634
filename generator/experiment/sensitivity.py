"""Process sensitivity at frozen rho (the paper's figure of d_i -> z1).
"""

from __future__ import annotations

import numpy as np

from ..errors import SimulationError
from ..model.plant import Plant
from ..synthesis.realization import RealizedController


def _tf_at(tf, s: np.ndarray) -> np.ndarray:
    return np.polyval(tf.num, s) / np.polyval(tf.den, s)


def process_sensitivity(plant: Plant, controller: RealizedController, rho_values, omega) -> dict:
    """|physical input disturbance d_in -> tracking error e| of the frozen-rho closed loop of
    the generalized plant's LPV model with the controller, and the inverse weights
    W1^-1 W3^-1 (the L2 bound divided by gamma). The generalized plant's disturbance d_i enters
    as W3 d_i, so d_in -> e = (d_i -> e) / W3. Output 0 / input 0 (SISO plots)."""
    from ..lpv.embedding import resolve_design
    from ..lpv.genplant import generalized_plant
    from ..synthesis.hinf import closed_loop

    if controller.primal_form:
        raise SimulationError("process sensitivity: frozen-rho analysis of the l2 controller "
                              "(dK itself) only")
    gp = generalized_plant(plant, *resolve_design(plant, controller.design))
    ny = len(plant.outputs)
    s = 1j * np.asarray(omega, float)
    w3 = _tf_at(plant.wiring.W3[0], s)
    w1 = _tf_at(plant.wiring.W1[0], s)
    mags, stable, dc = [], [], []
    for rho in rho_values:
        P = gp.at(np.atleast_1d(rho))
        # the measured error e = C2 x + D21 w as the only output of the closed loop
        Pe = dict(P, C1=P["C2"], D11=P["D21"], D12=P["D22"])
        A, B, C, D = closed_loop(Pe, *controller.state_space(np.atleast_1d(rho)))
        b, d = B[:, ny], D[0, ny]
        n = A.shape[0]
        # every frequency in one batched solve
        T = (np.linalg.solve(s[:, None, None] * np.eye(n) - A, np.broadcast_to(
            b[:, None], (len(s), n, 1)))[:, :, 0] @ C[0]) + d
        stable.append(bool(np.all(np.linalg.eigvals(A).real < 0)))
        T0 = C[0] @ np.linalg.solve(-A, b) + d
        dc.append(float(abs(T0 / _tf_at(plant.wiring.W3[0], np.array([0.0]))[0])))
        mags.append(np.abs(T / w3))
    bound = 1.0 / np.abs(w1 * w3)
    return {"omega": np.asarray(omega, float), "rho": [float(r) for r in rho_values],
            "magnitude": np.array(mags), "bound": bound, "stable": stable,
            "dc_gain": dc, "gamma": float(controller.incremental.gamma)}
