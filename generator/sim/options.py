"""The options of one co-simulation run, validated once where they enter (`RunOptions`).

One rule for every run (`generate`'s experiment, `simulate`, `export`, every run of a
`campaign`): a finite start time, a positive step h, a horizon that is a whole number of steps
(at least `MIN_STEPS`, at most `MAX_STEPS`) and, when given, a record interval that is a whole
number of steps. Why a whole number of steps: the campaign's norms and the FMUs' default
experiment assume a uniform grid, and a horizon that is not a multiple of h is, in practice, a
typo (a last, shorter step is not what a fixed-step master is asked for). Why at least 10: the
metrics (settling, last-window error) and the norms need a trajectory, not a point.

The object is built once at the API edge (the CLI, `experiment_plan`, `simulate`,
`run_campaign`) and passed down; nothing below re-checks it. An error names the field
(`step_size: ...`); only the CLI maps fields to its flags (`--step-size`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import RunOptionError
from .plan import DEFAULT_MODE, EXCHANGE_MODES

#: the most communication steps of one run: the master records into memory (a 20 s run at 1 ms
#: is 2e4 steps; 5e7 steps of ten recorded values are 4 GB)
MAX_STEPS = 50_000_000
#: the fewest communication steps of one run
MIN_STEPS = 10
#: how far stop_time / step_size may be from a whole number (relative) and still be one
_WHOLE_RTOL = 1e-9


@dataclass(frozen=True)
class RunOptions:
    """Horizon, step and exchange mode of one run (s; `record_interval`: record every so many
    seconds, a multiple of the step, default every step)."""

    stop_time: float
    step_size: float
    mode: str = DEFAULT_MODE
    start_time: float = 0.0
    record_interval: float | None = None

    def __post_init__(self):
        if self.mode not in EXCHANGE_MODES:
            raise RunOptionError("mode", f"unknown exchange mode '{self.mode}' "
                                         f"(use {' or '.join(EXCHANGE_MODES)})")
        for name, label in (("step_size", "step size"), ("stop_time", "stop time"),
                            ("start_time", "start time")):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise RunOptionError(name, f"{label} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.step_size <= 0:
            raise RunOptionError("step_size", f"step size must be positive, got {self.step_size:g}")
        if self.stop_time <= self.start_time:
            raise RunOptionError("stop_time", f"stop time {self.stop_time:g} must be after start "
                                              f"time {self.start_time:g}")
        span = (self.stop_time - self.start_time) / self.step_size
        if span > MAX_STEPS:
            raise RunOptionError(
                "stop_time", f"stop time {self.stop_time:g} s at step size {self.step_size:g} s "
                             f"is {span:.3g} communication steps, more than the limit "
                             f"{MAX_STEPS:.0e}: shorten the run or enlarge the step")
        if abs(span - round(span)) > _WHOLE_RTOL * max(1.0, span) or round(span) < MIN_STEPS:
            raise RunOptionError(
                "stop_time", f"stop time {self.stop_time:g} s must be a multiple (>= {MIN_STEPS}) "
                             f"of the step size {self.step_size:g} s")
        if self.record_interval is not None:
            ratio = self.record_interval / self.step_size
            if not (math.isfinite(ratio) and round(ratio) >= 1
                    and abs(ratio - round(ratio)) <= 1e-6 * ratio):
                raise RunOptionError("record_interval",
                                     f"record interval {self.record_interval:g} must be a "
                                     f"positive multiple of the step size {self.step_size:g}")

    @property
    def n_steps(self) -> int:
        return int(round((self.stop_time - self.start_time) / self.step_size))

    @property
    def record_every(self) -> int:
        """Steps between two records."""
        if self.record_interval is None:
            return 1
        return int(round(self.record_interval / self.step_size))
