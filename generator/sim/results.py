"""What a co-simulation returns: recorded values by "instance.variable", and their CSV.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np


class RecordedValues:
    """`result["instance.variable"]`: a recorded trajectory, with a clear error for a name that
    was not recorded (shared by our results and other importers')."""

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.values[name]
        except KeyError:
            raise KeyError(f"'{name}' was not recorded (recorded: {', '.join(self.values)})") \
                from None


@dataclass(frozen=True, eq=False)
class CoSimResult(RecordedValues):
    """Recorded trajectories ("instance.variable" -> array on `time`).

    Recorded values at t_k are those of the exchange at t_k, i.e. what every FMU's inputs were
    during [t_k, t_k+1]. `complete` is False when the run stopped early (`error` says why).
    """

    time: np.ndarray
    values: Mapping[str, np.ndarray]
    complete: bool
    error: str | None
    mode: str
    step_size: float
    start_time: float
    stop_time: float
    fmi_versions: Mapping[str, str]
    final: Mapping[str, float]           # non-Real outputs read at the end (e.g. counters)
    steps_done: int
    wall_time: float                     # the whole call (unzip, instantiate, run, free)
    loop_time: float                     # the stepping loop only
    log: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    def to_csv(self, path: str | Path, columns: Mapping[str, str] | None = None) -> None:
        """Write time and the `columns` (header -> recorded name; default: all) atomically."""
        columns = dict(columns) if columns is not None else {k: k for k in self.values}
        data = np.column_stack([self.time] + [self[v] for v in columns.values()]) \
            if len(self.time) else np.zeros((0, 1 + len(columns)))
        write_csv(Path(path), ["time", *columns], data)


def write_csv(path: Path, header: Sequence[str], data: np.ndarray) -> None:
    """Write a numeric table with full precision, atomically (temp file + os.replace)."""
    from ..files import atomic_output
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as fh:
        fh.write(",".join(header) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.17g")

