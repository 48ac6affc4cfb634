"""The paper's experiment and the acceptance thresholds of every run: defined here once.

Paper, section "Simulation Results": reference step 0 -> 0.3 at t = 5 s over a 20 s horizon,
communication step 1 ms, a physical input disturbance d_in of 0 and of a constant 6 N.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Scenario:
    """Reference signal, disturbance cases, horizon and communication step of an experiment."""

    reference: str
    disturbances: tuple[float, ...]
    stop_time: float
    step_size: float


PAPER = Scenario(reference="step:0:0.3:5", disturbances=(0.0, 6.0), stop_time=20.0, step_size=1e-3)

SAMPLED_DATA_TOL = 1e-7          # m, acceptance: co-simulation vs reference (b)
CONTINUOUS_TOL_AT_1E4 = 1e-3     # m, acceptance: co-simulation vs reference (a) at h = 1e-4
SETTLING_BAND = 0.02             # 2 % of the step height
WINDOW = 5.0                     # s, the last seconds for max |e| and peak-to-peak e
TRACK_TOL = 0.02                 # "tracks": max |e| over the window <= 2 % of the step height
#: "large oscillations": peak-to-peak e after the step >= 3 step heights (a well-damped step
#: response swings e by about one step height)
OSCILLATION_P2P = 3.0
