"""Metrics of a closed-loop run: overshoot, settling, tracking error, rho inside P, range of u.
"""

from __future__ import annotations

import numpy as np

from ..sim.signals import Signal
from .scenario import SETTLING_BAND, WINDOW


def step_of(signal: Signal) -> tuple[float, float, float] | None:
    """(before, after, time) of a step signal, else None."""
    if signal.kind == "step":
        v0, v1, t = signal.params
        return float(v0), float(v1), float(t)
    return None


def closed_loop_metrics(time: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray,
                        rho: np.ndarray, *, lower, upper, step: tuple[float, float, float] | None,
                        window: float = WINDOW) -> dict:
    """The experiment's metrics; r, y: (N, ny), u: (N, nu), rho: (N, n_rho) raw values.
    With several outputs/inputs every number is the worst over them."""
    time = np.asarray(time, float)
    r, y, u, rho = (np.atleast_2d(np.asarray(a, float).T).T for a in (r, y, u, rho))
    e = r - y
    out: dict = {}
    if step is not None and len(time):
        v0, v1, ts = step
        height = v1 - v0
        after = time >= ts - 1e-12 * max(1.0, abs(ts))
        if height != 0 and np.any(after):
            yy = y[after]
            over = np.max((yy - v1) / height) * 100.0
            out["overshoot_percent"] = float(max(0.0, over))
            out["peak_to_peak_e_after_step"] = float(np.max(np.ptp(e[after], axis=0)))
            outside_band = np.any(np.abs(yy - v1) > SETTLING_BAND * abs(height), axis=1)
            if outside_band[-1]:
                out["settling_time"] = None          # not settled by the end of the run
            else:
                idx = np.nonzero(outside_band)[0]
                t_after = time[after]
                out["settling_time"] = float((t_after[idx[-1] + 1] if len(idx) else t_after[0]) - ts)
        else:
            out["overshoot_percent"] = out["settling_time"] = None
        out["step_height"] = float(height)
    else:
        out["overshoot_percent"] = out["settling_time"] = out["step_height"] = None
    if len(time):
        last = time >= time[-1] - window - 1e-12
        ew = e[last]
        out["window"] = [float(time[last][0]), float(time[-1])]
        out["max_abs_e_last"] = float(np.max(np.abs(ew)))
        out["peak_to_peak_e_last"] = float(np.max(np.ptp(ew, axis=0)))
        out["max_rho"] = float(np.max(rho)) if rho.size else None
        out["min_rho"] = float(np.min(rho)) if rho.size else None
        outside = np.any((rho < np.asarray(lower)) | (rho > np.asarray(upper)), axis=1)
        dt = np.diff(time)
        out["time_rho_outside"] = float(np.sum(dt[outside[:-1]])) if len(dt) else 0.0
        out["u_min"], out["u_max"] = float(np.min(u)), float(np.max(u))
        out["final_y"] = [float(v) for v in y[-1]]
    return out
