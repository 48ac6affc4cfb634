"""The integrator state of a realized controller, per control input: the direction that the
"clamp" anti-windup stops integrating while that input saturates (docs/model_reference.md).

The controller FMU (templates/cores/controller_math.c.j2), the C export and the reference
simulations (experiment/reference.py) read it from here.
"""

from __future__ import annotations

import numpy as np

from .realization import RealizedController


def integrator_directions(controller: RealizedController) -> tuple[np.ndarray, np.ndarray]:
    """(V, W), each (n_u, n_x): row i of V is the state direction of input i's integrator, row i
    of W the coordinate along it (W_i V_i = 1); the clamp drops dz = W_i (x_k+1 - x_k) from the
    step (x_k+1 -= dz V_i) while it would move u_i further out.

    li2 (the primal form K, state [x~_k; x^_k], u = x^_k + D_k e): V_i = W_i = the unit vector of
    x^_k,i, the velocity form's integrated output: conditional integration of x^_k.
    l2 (dK itself): the integral action is dK's slowest mode (the integrator-like pole of W1,
    e.g. -2.1e-4 rad/s for the Duffing); V_i, W_i are its right and left eigenvectors at the
    centre of P (the n_u slowest real modes, in order, for several inputs)."""
    inc = controller.incremental
    n_u, n_x = len(inc.output_names), controller.n_states
    if controller.primal_form:
        V = np.zeros((n_u, n_x))
        V[:, inc.order:] = np.eye(n_u)
        return V, V.copy()
    centre = 0.5 * (np.asarray(inc.lower, float) + np.asarray(inc.upper, float))
    A = controller.state_space(centre)[0]
    lam, right = np.linalg.eig(A)
    left = np.linalg.inv(right)
    real = [k for k in np.argsort(np.abs(lam)) if abs(lam[k].imag) <= 1e-9 * max(1.0, abs(lam[k]))]
    if len(real) < n_u:
        real = list(np.argsort(np.abs(lam)))
    chosen = real[:n_u]
    V = np.array([right[:, k].real for k in chosen])
    W = np.array([left[k].real for k in chosen])
    scale = np.einsum("ij,ij->i", W, V)
    return V, W / scale[:, None]
