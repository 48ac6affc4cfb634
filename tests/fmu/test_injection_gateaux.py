"""The li2x controller FMU has exactly dK as its Gateaux derivative; the paper's li2 realization
does not (issue 17).

Three instances of one controller FMU run along a trajectory y(t) that sweeps rho = y^2 over
most of P, fed y and y +- eps dy with a perturbation dy that moves rho. The central difference
of their u is compared with dK's response to dy along rho_k = psi(y_k), computed independently
by the exact zero-order hold of dK (scipy): the FMU holds r and y over a step, so its Gateaux
derivative is the ZOH discretization of dK at the held rho_k.
"""

import numpy as np
import pytest
import scipy.linalg
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from generator.fmu.build import build_controller_fmu

H = 1e-3
STEPS = 3000
EPS = 1e-5


def _zoh(A, B, h):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n], E[:n, n:]


def _signals():
    t = np.arange(STEPS) * H
    onset = np.minimum(t / 0.3, 1.0) ** 2
    y = onset * (0.9 * np.sin(2.1 * t) + 0.3 * np.sin(5.3 * t))   # rho = y^2 up to ~1.4
    r = 0.3 * onset * np.sin(1.1 * t)
    dy = onset * (np.cos(3.7 * t) + 0.4)                          # moves rho: drho = 2 y dy
    return t, r, y, dy


def _run(path, r, y):
    md = read_model_description(str(path))
    unzip = extract(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    u = np.zeros(len(r))
    for k in range(len(r)):
        fmu.setReal([vr["r"], vr["y"]], [float(r[k]), float(y[k])])
        u[k] = fmu.getReal([vr["u"]])[0]
        fmu.doStep(k * H, H)
    fmu.terminate()
    fmu.freeInstance()
    return u


def _dk_response(inc, r_dr, y, dy, two_inputs):
    """dK's response along rho_k = psi(y_k) (clipped to P as the li2 FMU does), by exact ZOH."""
    n = inc.order
    dx = np.zeros(n)
    du = np.zeros(len(y))
    for k in range(len(y)):
        rho = np.clip(np.array([y[k] ** 2]), inc.lower, inc.upper)
        Ak, Bk, Ck, Dk = inc.matrices(rho)
        de = np.array([0.0, dy[k]]) if two_inputs else np.array([-dy[k]])
        du[k] = (Ck @ dx + Dk @ de)[0]
        Phi, Gam = _zoh(Ak, Bk, H)
        dx = Phi @ dx + Gam @ de
    return du


@pytest.mark.slow
@pytest.mark.parametrize("design", ["li2x", "li2"])
def test_fmu_gateaux_derivative_is_dk(design, designs, duffing, tmp_path):
    inc, realized, _ = designs.get(design, check=False)
    path = build_controller_fmu(realized, duffing, tmp_path / f"{design}.fmu")
    t, r, y, dy = _signals()
    up = _run(path, r, y + EPS * dy)
    um = _run(path, r, y - EPS * dy)
    fd = (up - um) / (2 * EPS)
    dk = _dk_response(inc, r, y, dy, two_inputs=design == "li2x")
    rel = np.max(np.abs(fd - dk)) / np.max(np.abs(dk))
    print(f"{design}: max |FD - dK| / max |dK| = {rel:.3g}")
    if design == "li2x":
        assert rel <= 1e-6, rel
    else:
        # the paper's realization: A_k(rho), C_k(rho) add [dA_k/drho drho] v (issue 16)
        assert rel >= 1e-2, rel
