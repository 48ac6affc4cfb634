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
import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import CampaignOptionError
from ..experiment.metrics import closed_loop_metrics, step_of
from ..experiment.runner import rho_inside, settles, tracks
from ..experiment.scenario import PAPER, SETTLING_BAND, TRACK_TOL, WINDOW
from ..model.plant import ParameterBounds
from ..sim.signals import parse_signal
from .engine import Engine, Task, task_key
from .tasks import RunConfig, simulate, worker_name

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
                           option: str = "parameters", *,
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
            raise CampaignOptionError(option, f"'{item}' is not NAME=RANGE ({SYNTAX})")
        if name not in nominal:
            raise CampaignOptionError(option, f"unknown parameter '{name}' (the plant's parameters: "
                                f"{', '.join(nominal) or 'none'})")
        if any(r.name == name for r in out):
            raise CampaignOptionError(option, f"parameter '{name}' given twice")
        low, high = _range(value, float(nominal[name]), item, option)
        declared = (bounds or {}).get(name)
        for end in (low, high):
            problem = declared.problem(end) if declared is not None else None
            if problem:
                raise CampaignOptionError(option, f"'{item}' reaches {name} = {end:g}, but {name} "
                                                  f"{problem} (parameters.{name} of the model file)")
        out.append(ParameterRange(name, low, high, item))
    return tuple(out)


def _range(value: str, nominal: float, item: str, option: str) -> tuple[float, float]:
    not_a_range = CampaignOptionError(option, f"'{item}' is not a range ({SYNTAX})")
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


#: the metrics of a scenario run kept in montecarlo.csv (`experiment.metrics`, the experiment's)
SCENARIO_METRICS = ("overshoot_percent", "settling_time", "max_abs_e_last", "peak_to_peak_e_last",
                    "reference_span", "max_rho", "min_rho", "time_rho_outside", "u_min", "u_max")
#: what the verdicts mean, from the thresholds they use
VERDICTS_TEXT = (f"tracks without disturbance (max |e| over the last {WINDOW:g} s <= {TRACK_TOL:.0%} "
                 f"of the step), settles with the disturbance (inside {SETTLING_BAND:.0%} of the "
                 f"step after the step and tracks), rho inside P")
#: the cases of the paper's experiment without and with the input disturbance
UNDISTURBED = tuple(n for n, d in DISTURBANCES.items() if d == 0)
DISTURBED = tuple(n for n, d in DISTURBANCES.items() if d != 0)


def scenario_metrics(cfg, t: np.ndarray, run, step) -> dict:
    """The experiment's metrics (`experiment.metrics.closed_loop_metrics`) of one scenario run
    (worst over channels)."""
    if not run.complete:
        return {"complete": False, "error": run.error}
    n = len(run.y)
    m = closed_loop_metrics(t[:n], run.r[:n], run.y, run.u, run.rho, lower=cfg.rho_lower,
                            upper=cfg.rho_upper, step=step, window=WINDOW)
    saturated = getattr(run, "saturated_time", None)
    return {"complete": True, **{k: m.get(k) for k in SCENARIO_METRICS},
            **({"time_saturated": saturated} if saturated is not None else {})}


def verdicts(result: Mapping) -> dict[str, bool]:
    """The experiment's verdicts (`experiment.runner.tracks`, `settles`) for one sample: every
    undisturbed case tracks, every disturbed one settles, rho stays in P in all; False where a
    run is incomplete."""
    s = result["scenarios"]
    runs = [s.get(name, {}) for name in UNDISTURBED + DISTURBED]
    done = lambda names: all(s.get(n, {}).get("complete") for n in names)   # noqa: E731
    tracks_ = done(UNDISTURBED) and all(tracks(s[n]) for n in UNDISTURBED)
    settles_ = done(DISTURBED) and all(settles(s[n]) for n in DISTURBED)
    inside = all(r.get("complete") and rho_inside(r) for r in runs)
    return {"tracks_without_disturbance": bool(tracks_), "settles_with_disturbance": bool(settles_),
            "rho_inside_P": bool(inside), "meets_all": bool(tracks_ and settles_ and inside)}


# ------------------------------------------------------------------------------------------
# the samples on the engine, montecarlo.csv
# ------------------------------------------------------------------------------------------

def run_montecarlo(engine: Engine, inputs, fingerprint: str, ranges, *,
                   samples: int, seed: int, cache, progress: bool) -> tuple[list[dict], dict]:
    cfg = inputs.config
    scen = scenarios()
    draws = [sample_parameters(ranges, seed, i) for i in range(samples)]
    tasks = [Task(task_key("montecarlo", fingerprint, scen, p), evaluate_sample, (cfg, scen, p))
             for p in draws]
    results = engine.run(tasks, cache, progress=progress, label="monte carlo")
    rows = []
    for i, (p, t) in enumerate(zip(draws, tasks)):
        res = results[t.key]
        row = {"sample": i, **p}
        for name, m in res["scenarios"].items():
            row.update({f"{name}_{k}": v for k, v in m.items()})
        row.update(verdicts(res))
        row["key"] = t.key
        rows.append(row)
    names = ("tracks_without_disturbance", "settles_with_disturbance", "rho_inside_P", "meets_all")
    fractions = {k: sum(r[k] for r in rows) / len(rows) for k in names}
    return rows, {"ranges": [r.to_json() for r in ranges], "samples": samples,
                  "scenarios": {k: {"reference_step": v[0], "disturbance": v[1], "stop_time": v[2]}
                                for k, v in scen.items()},
                  "fractions": fractions, "fraction_meets_verdicts": fractions["meets_all"],
                  "verdicts": VERDICTS_TEXT}


def montecarlo_columns(rows: list[dict]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def evaluate_sample(cfg: RunConfig, scenarios, parameters: Mapping[str, float]) -> dict:
    """A Monte Carlo sample: the scenarios (name -> (reference step (v0, v1, t), disturbance
    level, stop time)) with the plant parameters `parameters`; tracking metrics per scenario."""
    t0 = time.perf_counter()
    out = {}
    for name, (step, dist, stop) in scenarios.items():
        h = cfg.signals.step_size
        t = h * np.arange(int(round(stop / h)) + 1)
        r = np.where(t >= step[2] - 1e-9 * h, step[1], step[0])[:, None] * \
            np.ones((1, len(cfg.reference_inputs)))
        d = np.full((len(t), len(cfg.disturbance_inputs)), float(dist))
        run = simulate(cfg, r, d, parameters=parameters, stop_time=float(t[-1]))
        out[name] = scenario_metrics(cfg, t, run, step)
    return {"scenarios": out, "task_time": time.perf_counter() - t0, "worker": worker_name()}
