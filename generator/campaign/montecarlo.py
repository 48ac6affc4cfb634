"""Parameter Monte Carlo: plant FMU parameters sampled in given ranges, the paper's experiment
run per sample, its tracking metrics and verdicts.

Ranges (`--parameters`): comma-separated `NAME=±P%` (relative to the model's value; `+-` or
`+/-` work too), `NAME=±V` (absolute half-width) or `NAME=LOW:HIGH`; every sample draws each
parameter uniformly in its range. The controller is the nominal one (not re-synthesized): the
samples measure the robustness of the deployed FMUs.

Scenarios (the experiment of generator/experiment.py): reference step 0 -> 0.3 at t = 5 s,
20 s, d_in = 0 and d_in = 6. Verdicts per sample, with the experiment's criteria: tracks without
disturbance (max |e| over the last 5 s <= 2 % of the step), settles with the disturbance
(inside the 2 % band until the end and max |e| over the last 5 s <= 2 %), rho inside P with the
disturbance; a sample meets the verdicts when all three hold.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import CampaignError
from ..experiment.metrics import step_of
from ..experiment.scenario import PAPER, SETTLING_BAND, TRACK_TOL, WINDOW
from ..model.plant import ParameterBounds
from ..sim.signals import parse_signal

# the scenario and criteria of the paper's experiment, from their one definition
STEP = step_of(parse_signal(PAPER.reference, name="reference"))
DISTURBANCES = dict(zip(PAPER.cases, PAPER.disturbances))
STOP_TIME = PAPER.stop_time

SYNTAX = "NAME=±P% (relative), NAME=±V (absolute half-width) or NAME=LOW:HIGH with LOW < HIGH"
_PLUS_MINUS = re.compile(r"^(?:±|\+-|\+/-)\s*(.+?)\s*(%?)$")


@dataclass(frozen=True)
class ParameterRange:
    name: str
    low: float
    high: float
    text: str

    def to_json(self) -> dict:
        return {"name": self.name, "low": self.low, "high": self.high, "given": self.text}


def parse_parameter_ranges(text: str | None, nominal: Mapping[str, float],
                           option: str = "--parameters", *,
                           bounds: Mapping[str, ParameterBounds] | None = None
                           ) -> tuple[ParameterRange, ...]:
    """The ranges of `text` (None or empty: no Monte Carlo); `nominal`: the plant's parameters;
    `bounds`: their declared physical ranges (Plant.parameter_bounds), which every range must
    stay inside (m = 0 or m < 0 would fail inside the Monte Carlo, after the work started)."""
    if text is None or not str(text).strip():
        return ()
    out: list[ParameterRange] = []
    for item in str(text).split(","):
        item = item.strip()
        name, eq, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not name:
            raise CampaignError(f"{option}: '{item}' is not NAME=RANGE ({SYNTAX})")
        if name not in nominal:
            raise CampaignError(f"{option}: unknown parameter '{name}' (the plant's parameters: "
                                f"{', '.join(nominal) or 'none'})")
        if any(r.name == name for r in out):
            raise CampaignError(f"{option}: parameter '{name}' given twice")
        low, high = _range(value, float(nominal[name]), item, option)
        declared = (bounds or {}).get(name)
        for end in (low, high):
            problem = declared.problem(end) if declared is not None else None
            if problem:
                raise CampaignError(f"{option}: '{item}' reaches {name} = {end:g}, but {name} "
                                    f"{problem} (parameters.{name} of the model file)")
        out.append(ParameterRange(name, low, high, item))
    return tuple(out)


def _range(value: str, nominal: float, item: str, option: str) -> tuple[float, float]:
    not_a_range = CampaignError(f"{option}: '{item}' is not a range ({SYNTAX})")
    m = _PLUS_MINUS.match(value)
    try:
        if m:
            width = float(m.group(1))
            if m.group(2):
                width = abs(nominal) * width / 100.0
            low, high = nominal - width, nominal + width
        else:
            lo, colon, hi = value.partition(":")
            if not colon:
                raise ValueError
            low, high = float(lo), float(hi)
    except ValueError:
        raise not_a_range from None
    if not (math.isfinite(low) and math.isfinite(high)) or not low < high:
        raise not_a_range
    return low, high


def sample_parameters(ranges, seed: int, index: int) -> dict[str, float]:
    """Sample `index`: uniform in every range, independent of how many samples are drawn."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1_000_003, int(index)]))
    return {r.name: float(r.low + (r.high - r.low) * rng.random()) for r in ranges}


def scenarios() -> dict:
    """name -> (reference step (v0, v1, t), disturbance level, stop time)."""
    return {name: (STEP, d, STOP_TIME) for name, d in DISTURBANCES.items()}


def scenario_metrics(cfg, t: np.ndarray, run, step) -> dict:
    """Tracking metrics of one scenario run (worst over channels)."""
    if not run.complete:
        return {"complete": False, "error": run.error}
    v0, v1, ts = step
    n = len(run.y)
    t, r = t[:n], run.r[:n]
    e = r - run.y
    height = v1 - v0
    after = t >= ts - 1e-9
    yy = run.y[after]
    out_band = np.any(np.abs(yy - v1) > SETTLING_BAND * abs(height), axis=1)
    if out_band[-1]:
        settling = None
    else:
        idx = np.nonzero(out_band)[0]
        settling = float((t[after][idx[-1] + 1] if len(idx) else t[after][0]) - ts)
    last = t >= t[-1] - WINDOW - 1e-12
    lo, hi = np.asarray(cfg.rho_lower), np.asarray(cfg.rho_upper)
    outside = np.any((run.rho < lo) | (run.rho > hi), axis=1)
    return {"complete": True,
            "overshoot_percent": float(max(0.0, np.max((yy - v1) / height) * 100.0)),
            "settling_time": settling,
            "max_abs_e_last": float(np.max(np.abs(e[last]))),
            "peak_to_peak_e_last": float(np.max(np.ptp(e[last], axis=0))),
            "max_rho": float(np.max(run.rho)), "min_rho": float(np.min(run.rho)),
            "time_rho_outside": float(np.sum(np.diff(t)[outside[:-1]])),
            "u_min": float(np.min(run.u)), "u_max": float(np.max(run.u)),
            **({"time_saturated": run.saturated_time} if getattr(run, "saturated_time", None) is not None
               else {})}


def verdicts(result: Mapping) -> dict[str, bool]:
    """The experiment's verdicts for one sample (False where a run is incomplete)."""
    s = result["scenarios"]
    tol = TRACK_TOL * abs(STEP[1] - STEP[0])
    d0, d6 = s.get("d0", {}), s.get("d6", {})
    tracks = bool(d0.get("complete") and d0["max_abs_e_last"] <= tol)
    settles = bool(d6.get("complete") and d6["settling_time"] is not None
                   and d6["max_abs_e_last"] <= tol)
    inside = bool(d6.get("complete") and d6["time_rho_outside"] == 0.0
                  and d0.get("complete") and d0["time_rho_outside"] == 0.0)
    return {"tracks_without_disturbance": tracks, "settles_with_disturbance": settles,
            "rho_inside_P": inside, "meets_all": tracks and settles and inside}
