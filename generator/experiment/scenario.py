"""The paper's experiment and the acceptance thresholds of every run: defined here once.
"""

from __future__ import annotations

PAPER_REFERENCE = "step:0:0.3:5"


PAPER_DISTURBANCES = (0.0, 6.0)


SAMPLED_DATA_TOL = 1e-7          # m, acceptance: co-simulation vs reference (b)


CONTINUOUS_TOL_AT_1E4 = 1e-3     # m, acceptance: co-simulation vs reference (a) at h = 1e-4


SETTLING_BAND = 0.02             # 2 % of the step height


WINDOW = 5.0                     # s, the last seconds for max |e| and peak-to-peak e


TRACK_TOL = 0.02                 # "tracks": max |e| over the window <= 2 % of the step height


OSCILLATION_P2P = 3.0            # "large oscillations": peak-to-peak e after the step >= 3 step heights
