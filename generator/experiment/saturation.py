"""Actuator limits in an experiment: the steady state each case asks of the actuators, and the
warning (before the run) when it lies beyond a limit: the loop cannot settle there.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy  # scipy.optimize: loaded by scipy on first use, not by importing this module
import sympy as sp

from ..model.plant import Plant
from .cases import ExperimentPlan

#: |residual| below which a steady state is taken as found
STEADY_STATE_TOL = 1e-9


def steady_state_input(plant: Plant, r: Sequence[float], d: Sequence[float]) -> np.ndarray | None:
    """u_ss with f(x_ss, u_ss + d) = 0 and h2(x_ss) = r (disturbances added to their inputs),
    by least squares from the states' start values and u = 0; None if no steady state is found."""
    x, u = plant.x, plant.u
    shift = {sym: sym + sum(sp.Float(dv) for dist, dv in zip(plant.disturbances, d) if dist.adds_to == sym.name)
             for sym in u}
    equations = list(plant.f.subs(shift, simultaneous=True)) + [h - ri for h, ri in zip(plant.h2, r)]
    residual = sp.lambdify([*x, *u], equations, modules="numpy")
    start = np.array([s.start for s in plant.states] + [0.0] * len(u), dtype=float)
    try:
        sol = scipy.optimize.least_squares(lambda z: np.asarray(residual(*z), dtype=float).ravel(), start,
                                           xtol=1e-14, ftol=1e-14, gtol=1e-14)
    except (ValueError, FloatingPointError, OverflowError, ZeroDivisionError):
        return None
    if not sol.success or not np.all(np.isfinite(sol.x)) or np.max(np.abs(sol.fun)) > STEADY_STATE_TOL:
        return None
    return sol.x[len(x):]


def saturation_warnings(plant: Plant, plan: ExperimentPlan) -> list[str]:
    """One line per case whose final reference and disturbance need a control input beyond its
    actuator limit (|u_ss| > max or < min)."""
    limits = plant.input_limits
    if not limits:
        return []
    messages = []
    for case in plan.cases:
        r = [float(s(plan.stop_time)) for s in case.reference]
        d = [float(s(plan.stop_time)) for s in case.disturbance]
        u_ss = steady_state_input(plant, r, d)
        if u_ss is None:
            continue
        for v, value in zip(plant.inputs, u_ss):
            lim = limits.get(v.name)
            if lim is None or lim.min <= value <= lim.max:
                continue
            side, bound = ("max", lim.max) if value > lim.max else ("min", lim.min)
            unit = f" {v.unit}" if v.unit else ""
            messages.append(f"{plant.source}: field 'inputs.{v.name}.{side}': experiment case {case.name}: "
                            f"the steady state at r = {', '.join(f'{x:g}' for x in r)}, d = "
                            f"{', '.join(f'{x:g}' for x in d) or '-'} needs {v.name} = {value:.4g}{unit}, "
                            f"beyond {side} = {bound:g}{unit}: the loop cannot settle there")
    return messages
