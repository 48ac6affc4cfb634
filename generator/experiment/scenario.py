"""The paper's experiment and the thresholds of every run: defined here once.

Paper, section "Simulation Results": reference step 0 -> 0.3 at t = 5 s over a 20 s horizon,
communication step 1 ms, a physical input disturbance d_in of 0 and of a constant 6 N. Those
numbers are written once, in the `[experiment]` table of the built-in Duffing
(generator/model/duffing.toml); `PAPER` reads them from there.
"""

from __future__ import annotations

import importlib.resources
import tomllib
from dataclasses import dataclass


@dataclass(frozen=True)
class Scenario:
    """Reference signal, disturbance cases, horizon and communication step of an experiment."""

    reference: str
    cases: tuple[str, ...]
    disturbances: tuple[float, ...]     # the constant disturbance of each case, in N
    stop_time: float
    step_size: float


def _paper_scenario() -> Scenario:
    """The built-in Duffing's [experiment], read with tomllib alone (the CLI's defaults need
    it and `lpvfmu --help` should not load a model); tests/test_experiment.py checks that it
    agrees with the table the model loader validates."""
    text = importlib.resources.files("generator").joinpath("model", "duffing.toml").read_text()
    table = tomllib.loads(text)["experiment"]
    cases = table["cases"]
    return Scenario(reference=table["reference"], cases=tuple(cases),
                    disturbances=tuple(float(c["disturbance"].removeprefix("constant:"))
                                       for c in cases.values()),
                    stop_time=float(table["stop_time"]), step_size=float(table["step_size"]))


PAPER = _paper_scenario()

SAMPLED_DATA_TOL = 1e-7          # m, acceptance (paper's experiment): co-simulation vs reference (b)
CONTINUOUS_TOL_AT_1E4 = 1e-3     # m, acceptance (paper's experiment): vs reference (a) at h = 1e-4
SETTLING_BAND = 0.02             # 2 % of the step height
WINDOW = 5.0                     # s, the last seconds for max |e| and peak-to-peak e
TRACK_TOL = 0.02                 # "tracks": max |e| over the window <= 2 % of the step height
#: "tracks" also needs the peak |e| after the reference changes <= this times the step (the
#: reference's span): right after a step |e| is one step; a loop that swings the wrong way by
#: more than one more step (or overshoots by more than 100 %) has not tracked, even if it
#: settles in the end. A model's `[experiment] max_excursion` replaces the bound.
MAX_EXCURSION_FACTOR = 2.0
#: "large oscillations": peak-to-peak e after the step >= 3 step heights (a well-damped step
#: response swings e by about one step height)
OSCILLATION_P2P = 3.0

#: a controller "wound up": some control input's unsaturated value |u_unsat| beyond this times
#: its actuator limit's size. From there on u's sign is decided by the rounding of a huge state
#: (the disk's clamp run reached 1e95 V with u at +-10 V), so no two correct implementations
#: agree: the comparisons are checked, at today's tolerances, on the samples before it only
WOUND_UP_FACTOR = 1e12

# Any other model's experiment: the same checks, relative to the size of its reference.
#: the window of max |e| is the last quarter of the run (the paper's 5 s of 20 s)
WINDOW_FRACTION = 0.25
#: co-simulation vs reference (b): max |dy| <= this times the output's scale (max |r|, |y|)
SAMPLED_DATA_RTOL = 1e-6
#: co-simulation vs reference (a) at h <= 1e-4: max |dy| <= this times the output's scale
CONTINUOUS_RTOL_AT_1E4 = 1e-2
#: the largest step at which a run is checked against the continuous reference (a), both
#: experiments: at larger h the sampled-data loop differs from it by O(h), reported only
CONTINUOUS_CHECK_MAX_STEP = 1e-4


def continuous_check_applies(step_size: float) -> bool:
    """Whether a run at `step_size` is checked against the continuous reference."""
    return step_size <= CONTINUOUS_CHECK_MAX_STEP * (1 + 1e-9)

# The experiment of a model file without [experiment]:
DEFAULT_STEP_FRACTION = 0.1      # a step of 10 % of the output's range that keeps rho in P
DEFAULT_STEP_AT = 0.25           # the step at a quarter of the horizon
