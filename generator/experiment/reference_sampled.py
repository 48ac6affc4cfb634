"""The sampled-data reference of a loop with a `--sampled` controller (synthesis/sampled.py):
the plant between samples with u held (the reference kernel's Gragg-Bulirsch-Stoer integrator,
or scipy's DOP853 without a compiler: reference_injection._Plant) and the controller's
difference equation run by the Python controller object (`RealizedSampled.step`), which shares
no code with the FMU's C. Such a controller exists only at its step h: it has no
continuous-time counterpart, so there is no continuous reference.
"""

from __future__ import annotations

import time as _time

import numpy as np

from ..errors import SimulationError
from ..model.plant import Plant
from ..sim.plan import DEFAULT_MODE, EXCHANGE_MODES
from . import reference as ref
from .reference_injection import _Plant, _result

#: why a sampled design has no continuous reference (the run's report says so)
NO_CONTINUOUS = ("no continuous reference: the controller was synthesized for the sampled-data "
                 "loop and exists only at its step h")


def sampled_data_reference(plant: Plant, controller, *, reference, disturbance=0.0,
                           stop_time: float, step_size: float, start_time: float = 0.0, x0=None,
                           timing: str = DEFAULT_MODE, rtol: float = ref.PLANT_RTOL,
                           atol: float = ref.PLANT_ATOL, engine: str = "auto"):
    """Reference (b) of reference.py for a sampled controller. Gauss-Seidel: u_k from e_k and
    rho_k = clip(psi(y_k)); Jacobi: the output read at t_k reflects the inputs of t_k-1
    (e_-1 = 0, rho_-1 = clip(psi(0)): the FMU's zero start values)."""
    if timing not in EXCHANGE_MODES:
        raise SimulationError(f"unknown timing '{timing}'")
    inc = controller.incremental
    if abs(step_size - inc.step_size) > 1e-9 * inc.step_size:
        raise SimulationError(f"the controller was synthesized for h = {inc.step_size:g} s; the "
                              f"run's step is {step_size:g} s")
    pl = _Plant(plant, controller, engine)
    Bd = pl.fn.Bd
    grid, r_all, d_all, x = ref._sampled_inputs(plant, reference, disturbance, pl.ny, pl.fn.nd,
                                                start_time, stop_time, step_size, x0)
    n = len(grid)
    xc = np.zeros(controller.n_states)
    states = np.zeros((n, pl.nx + len(xc)))
    y_rec, u_rec = np.zeros((n, pl.ny)), np.zeros((n, pl.nu))
    e_last, rho_last = np.zeros(pl.ny), pl.fn.psi(np.zeros(pl.ny))
    wall0 = _time.perf_counter()
    nfev = 0
    for k in range(n):
        y = pl.output(x)
        e, rho = r_all[k] - y, pl.fn.psi(y)
        if timing == "gauss-seidel":
            u, xc_next = controller.step(xc, e, rho)
        else:
            u = controller.output(xc, e_last, rho_last)
            _, xc_next = controller.step(xc, e, rho)
        states[k, :pl.nx], states[k, pl.nx:] = x, xc
        y_rec[k], u_rec[k] = y, u
        if k == n - 1:
            break
        x, fe = pl.advance(x, u + Bd @ d_all[k], grid[k], grid[k + 1], rtol, atol)
        nfev += fe
        xc, e_last, rho_last = xc_next, e, rho
    stats = {"timing": timing, "step_size": step_size, "engine": pl.engine,
             "plant_method": "Gragg-Bulirsch-Stoer" if pl.lib is not None else "DOP853",
             "controller": "the difference equation (synthesis/sampled.py RealizedSampled.step)",
             "rtol": rtol, "atol": atol, "nfev": int(nfev), "wall_time": _time.perf_counter() - wall0}
    return _result("sampled-data", pl, grid, states, r_all, d_all, y_rec, u_rec, stats,
                   ref._names(plant, controller))
