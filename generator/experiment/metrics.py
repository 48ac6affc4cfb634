"""Metrics of a closed-loop run: the whole transient (overshoot, undershoot, the peak error
after the reference changes, settling), the tracking error at the end, every scheduling
variable's range and the time outside P, the range of u.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..sim.signals import Signal
from .scenario import MAX_EXCURSION_FACTOR, SETTLING_BAND, TRACK_TOL, WINDOW

Step = tuple[float, float, float]


def step_of(signal: Signal) -> Step | None:
    """(before, after, time) of a step signal, else None."""
    if signal.kind == "step":
        v0, v1, t = signal.params
        return float(v0), float(v1), float(t)
    return None


def _step_metrics(time: np.ndarray, r: np.ndarray, y: np.ndarray, step: Step | None) -> dict:
    """The transient of one output (r, y: (N,)) after its reference changes.

    For a step: the overshoot (past the new value) and the undershoot (the wrong-way
    excursion, below the old value for a step up) in % of the step, the 2 % settling time,
    the peak-to-peak e after the step. For any reference: "peak_abs_e_after_change", max |e|
    from the first sample where r differs from its start value (over the whole run when r
    never changes): the size of the worst excursion, wherever it goes."""
    out: dict = {"overshoot_percent": None, "undershoot_percent": None, "settling_time": None,
                 "step_height": None, "peak_abs_e_after_change": None}
    if not len(time):
        return out
    moved = np.nonzero(r != r[0])[0]
    first = moved[0] if len(moved) else 0
    if step is not None:
        first = min(first, int(np.searchsorted(time, step[2] - 1e-12 * max(1.0, abs(step[2])))))
    out["peak_abs_e_after_change"] = float(np.max(np.abs(r - y)[first:])) if first < len(time) else 0.0
    if step is None:
        return out
    v0, v1, ts = step
    height = v1 - v0
    out["step_height"] = float(height)
    after = time >= ts - 1e-12 * max(1.0, abs(ts))
    if height == 0 or not np.any(after):
        if height != 0:           # a step after the horizon: nothing of it to judge, n/a
            out["peak_to_peak_e_after_step"] = None
            out["step_after_end"] = True
        return out
    yy, e = y[after], (r - y)[after]
    out["overshoot_percent"] = float(max(0.0, np.max((yy - v1) / height) * 100.0))
    out["undershoot_percent"] = float(max(0.0, np.max((v0 - yy) / height) * 100.0))
    out["peak_to_peak_e_after_step"] = float(np.ptp(e))
    outside_band = np.abs(yy - v1) > SETTLING_BAND * abs(height)
    if not outside_band[-1]:                   # else not settled by the end of the run
        idx = np.nonzero(outside_band)[0]
        t_after = time[after]
        out["settling_time"] = float((t_after[idx[-1] + 1] if len(idx) else t_after[0]) - ts)
    return out


def closed_loop_metrics(time: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray,
                        rho: np.ndarray, *, lower, upper,
                        step: Step | Sequence[Step | None] | None,
                        window: float = WINDOW, output_names: Sequence[str] | None = None,
                        rho_names: Sequence[str] | None = None) -> dict:
    """The experiment's metrics; r, y: (N, ny), u: (N, nu), rho: (N, n_rho) raw values.

    `step`: the reference step of every output, or one per output (None: not a step). With
    several outputs every number is the worst over them (the largest overshoot, settling time,
    error; a settling time of None if one output does not settle) and "per_output" holds each
    output's own (keyed by `output_names`). "reference_span": max r - min r over the run, the
    scale of the tracking verdicts (the step height for a step). "rho": the min and max of each
    scheduling variable (keyed by `rho_names`, else its column index)."""
    time = np.asarray(time, float)
    r, y, u, rho = (np.atleast_2d(np.asarray(a, float).T).T for a in (r, y, u, rho))
    ny = y.shape[1]
    steps = list(step) if isinstance(step, (list, tuple)) and (
        not step or not isinstance(step[0], (int, float))) else [step] * ny
    e = r - y
    per = []
    for i in range(ny):
        m = _step_metrics(time, r[:, i], y[:, i], steps[i])
        if len(time):
            last = time >= time[-1] - window - 1e-12
            m["max_abs_e_last"] = float(np.max(np.abs(e[last, i])))
            m["peak_to_peak_e_last"] = float(np.ptp(e[last, i]))
            m["reference_span"] = float(np.ptp(r[:, i]))
            m["final_y"] = float(y[-1, i])
        per.append(m)

    def worst(key):
        vals = [m.get(key) for m in per if key in m]
        return max(vals) if vals and all(v is not None for v in vals) else None

    out: dict = {}
    for key in ("overshoot_percent", "undershoot_percent", "settling_time",
                "peak_to_peak_e_after_step", "peak_abs_e_after_change"):
        if any(key in m for m in per):
            vals = [m.get(key) for m in per if m.get("step_height")]
            out[key] = (None if not vals or any(v is None for v in vals) else max(vals)) \
                if key == "settling_time" else worst(key)
    heights = [m["step_height"] for m in per if m["step_height"] is not None]
    # None when no output follows a step (a constant, ramp, sine or table reference)
    out["step_height"] = max(heights, key=abs) if heights else None
    if len(time):
        last = time >= time[-1] - window - 1e-12
        out["window"] = [float(time[last][0]), float(time[-1])]
        out["max_abs_e_last"] = worst("max_abs_e_last")
        out["peak_to_peak_e_last"] = worst("peak_to_peak_e_last")
        out["reference_span"] = worst("reference_span")
        out["max_rho"] = float(np.max(rho)) if rho.size else None
        out["min_rho"] = float(np.min(rho)) if rho.size else None
        names = list(rho_names) if rho_names is not None else [str(i) for i in range(rho.shape[1])]
        out["rho"] = {n: {"min": float(np.min(rho[:, k])), "max": float(np.max(rho[:, k]))}
                      for k, n in enumerate(names)} if rho.size else {}
        outside = np.any((rho < np.asarray(lower)) | (rho > np.asarray(upper)), axis=1)
        dt = np.diff(time)
        out["time_rho_outside"] = float(np.sum(dt[outside[:-1]])) if len(dt) else 0.0
        out["u_min"], out["u_max"] = float(np.min(u)), float(np.max(u))
        out["final_y"] = [float(v) for v in y[-1]]
    if ny > 1:
        names = list(output_names) if output_names is not None else [str(i) for i in range(ny)]
        out["per_output"] = dict(zip(names, per))
    return out


def transient(m: dict, max_excursion: float | None = None) -> dict:
    """The verdict on the whole transient of a run from its metrics: per output, whether it
    settles (max |e| over the final window <= TRACK_TOL of the reference's span) and whether
    the peak |e| after the reference changes stays within the bound (`max_excursion`, in the
    output's unit, else MAX_EXCURSION_FACTOR times the span); "tracks" is both, for every
    output (None if no reference moves). "text": the verdict in words, with the figures."""
    per = m.get("per_output") or {"": m}

    def span_of(p):     # the reference's span over the run (the step's height if not recorded)
        return p["reference_span"] if "reference_span" in p else abs(p.get("step_height") or 0.0)

    largest = max((span_of(p) for p in per.values()), default=0.0)
    if largest <= 0.0:
        return {"tracks": None, "settles": None, "within_bound": None, "per_output": {},
                "text": "not judged: no reference moves"}
    rows, words = {}, []
    for name, p in per.items():
        span = span_of(p) or largest
        tol = TRACK_TOL * span
        bound = MAX_EXCURSION_FACTOR * span if max_excursion is None else float(max_excursion)
        peak = p.get("peak_abs_e_after_change")
        who = f"{name}: " if name else ""
        if p.get("step_after_end"):
            rows[name] = {"settles": None, "tolerance": tol, "peak_abs_e_after_change": None,
                          "bound": bound, "within_bound": None}
            words.append(f"{who}not judged: its reference steps after the end of the run")
            continue
        row = {"settles": bool(p["max_abs_e_last"] <= tol), "tolerance": tol,
               "peak_abs_e_after_change": peak, "bound": bound,
               "within_bound": peak is None or bool(peak <= bound)}
        rows[name] = row
        if not row["settles"]:
            words.append(f"{who}does not settle: max|e| over the final window "
                         f"{p['max_abs_e_last']:.3g} > {tol:.3g}")
        elif not row["within_bound"]:
            words.append(f"{who}settles after an excursion of {peak:.3g} (peak |e| after the "
                         f"reference change; bound {bound:.3g})")
    judged = [r for r in rows.values() if r["settles"] is not None]
    if not judged:
        return {"tracks": None, "settles": None, "within_bound": None, "per_output": rows,
                "text": "; ".join(words)}
    settled = all(r["settles"] for r in judged)
    within = all(r["within_bound"] for r in judged)
    return {"tracks": settled and within, "settles": settled, "within_bound": within,
            "per_output": rows, "text": "; ".join(words) or "tracks"}
