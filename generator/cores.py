"""How many worker processes a stage may start: the cores this process may use, and of them the
ones the machine leaves idle.

On a machine shared with other sessions, Linux gives each session one share of the cores
whatever its number of processes (the scheduler's autogroups): workers then only add their own
cost (the fork, pickling, each process' warm-up; +1.2 s of CPU for `lpvfmu generate`, measured)
and the stage is faster in one process. On idle cores they divide the wall time.
"""

from __future__ import annotations

import math
import os


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def idle_cores() -> int:
    """The available cores less those busy with other work (the 1-minute load average, less
    this process): at least 1."""
    cores = available_cores()
    try:
        busy = max(0.0, os.getloadavg()[0] - 1.0)
    except (AttributeError, OSError):
        return cores
    return max(1, min(cores, cores - math.floor(busy + 0.5)))
