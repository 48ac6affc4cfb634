"""The closed-loop experiment a model file declares (`[experiment]`): horizon, step and cases.

The signals stay the text the user wrote (the syntax of `lpvfmu simulate`, see
`generator.sim.signals.parse_signal`); the experiment stage parses them, and a text that does
not parse is reported with the field and line kept here. Reference: docs/model_reference.md.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

#: communication step and horizon when `[experiment]` gives none (the paper's 1 ms and 20 s);
#: also the default experiment of the FMUs of such a model
DEFAULT_STEP_SIZE = 1e-3
DEFAULT_STOP_TIME = 20.0

#: the case of an experiment that declares no `[experiment.cases]`
NOMINAL_CASE = "nominal"

#: a case name becomes part of a folder name (`<design>_<case>`): letters, digits, '_' and '-'
CASE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*\Z")
MAX_CASE_NAME_LENGTH = 40

#: the most cases an [experiment] may declare: every case runs for every design (a co-simulation
#: and two reference simulations each), so this is already hours of work
MAX_EXPERIMENT_CASES = 256


@dataclass(frozen=True)
class SignalSpec:
    """One signal as written in the model file, and where (for error messages)."""

    text: str
    field: str = dataclasses.field(default="", compare=False)
    line: int | None = dataclasses.field(default=None, compare=False)


@dataclass(frozen=True)
class ExperimentCase:
    """One run of the experiment: a reference per measured output, a disturbance per
    disturbance input (in the order the model declares them)."""

    name: str
    reference: tuple[SignalSpec, ...]
    disturbance: tuple[SignalSpec, ...]


@dataclass(frozen=True)
class Experiment:
    """The `[experiment]` table: every case runs for every design over `stop_time` seconds
    with communication step `step_size`."""

    stop_time: float
    step_size: float
    cases: tuple[ExperimentCase, ...]
    #: the largest peak |e| after a reference change of a run that "tracks", in the outputs'
    #: units (None: twice the step, experiment/scenario.py MAX_EXCURSION_FACTOR)
    max_excursion: float | None = None

    def to_dict(self) -> dict:
        """The table in the layout of the model file (each case with both of its signal lists)."""
        return {"stop_time": self.stop_time, "step_size": self.step_size,
                "reference": [s.text for s in self.cases[0].reference],
                "cases": {c.name: {"reference": [s.text for s in c.reference],
                                   "disturbance": [s.text for s in c.disturbance]}
                          for c in self.cases},
                **({"max_excursion": self.max_excursion} if self.max_excursion is not None else {})}


def case_name_problem(name: object) -> str | None:
    """Why `name` cannot name a case (None if it can)."""
    if not isinstance(name, str) or not CASE_NAME.match(name):
        return (f"case name {name!r} is not a safe file name (letters, digits, '_' and '-', "
                f"starting with a letter or digit)")
    if len(name) > MAX_CASE_NAME_LENGTH:
        return f"case name '{name}' is longer than {MAX_CASE_NAME_LENGTH} characters"
    return None
