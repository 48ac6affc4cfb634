"""Every error class: the user-facing ones (LpvFmuError, caught once in the CLI and printed as one
line, exit code 2) and the one internal control-flow signal of the co-simulation master."""

from __future__ import annotations

#: the docs page that explains each rule a user can break; a message about that rule ends with it
DOC_PAGES = {
    "plant classes": "docs/model_reference.md",
    "weights": "docs/weights.md",
    "actuator limits": "docs/actuator_limits.md",
    "limits": "docs/limits.md",
    "li2x": "docs/li2x.md",
    "sampled": "docs/sampled.md",
    "campaign": "docs/campaign.md",
}


def see_docs(message: str, topic: str) -> str:
    """`message` ending with the page that explains its rule: '... (see docs/limits.md)'.

    The one place that words the pointer, so every message that has a page reads alike;
    `topic` is a key of DOC_PAGES (a KeyError for an unknown topic is a bug, not user input).
    """
    return f"{message} (see {DOC_PAGES[topic]})"


def _rebuilt(cls, args, state):
    """An error as pickled by LpvFmuError.__reduce__, without calling its __init__."""
    error = cls.__new__(cls, *args)
    error.args = args
    error.__dict__.update(state)
    return error


class LpvFmuError(Exception):
    """Base class of every error caused by the user's input or environment (not a bug)."""

    exit_code = 2

    def __reduce__(self):
        # picklable whatever the subclass' __init__ takes (an error raised in a worker process
        # of generate or of the experiment comes back as it was raised)
        return _rebuilt, (type(self), self.args, dict(self.__dict__))


class ModelError(LpvFmuError):
    """A model file (or dict) that is malformed; names the file, the field and what is wrong."""

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None,
                 line: int | None = None):
        self.source, self.field, self.line, self.detail = source, field, line, message
        where = source or "<model>"
        if line is not None:
            where += f":{line}"
        if field:
            where += f": field '{field}'"
        super().__init__(f"{where}: {message}")


class EmbeddingError(LpvFmuError):
    """An LPV embedding that does not reproduce the plant (names the matrix entry)."""


class PlantAnalysisError(LpvFmuError):
    """Declared designs that do not apply to the model (lpv/analysis.py): every reason of every
    such design in one line, each with the change of the model file that removes it."""

    def __init__(self, source: str, failing):
        self.source, self.failing = source, tuple(failing)
        parts = []
        for d in self.failing:
            reasons = "; ".join(f"({k}) field '{r.field}': {r.text()}"
                                for k, r in enumerate(d.reasons, 1))
            parts.append(f"design '{d.design.name}' does not apply: {reasons}")
        super().__init__(f"{source}: " + " | ".join(parts) + " (lpvfmu check shows the analysis)")


class SynthesisError(LpvFmuError):
    """LMI synthesis failed (infeasible, solver failure, unsupported option)."""


class InfeasibleError(SynthesisError):
    """The LMI problem is infeasible."""


class LmiInfeasibleError(InfeasibleError):
    """The solver's certificate that the LMIs have no solution for the options used (not a
    property of the plant alone: another option may remove it, synthesis/remedies.py)."""


class SolverTroubleError(SynthesisError):
    """The LMI solver reached no solution (numerical trouble, iteration limit): the problem's
    conditioning, not a proof of infeasibility. `diagnosis` is the message without its remedies,
    `outcome` a few words of what the solver did (synthesis/remedies.py composes both)."""

    def __init__(self, message: str, diagnosis: str = "", outcome: str = ""):
        super().__init__(message)
        self.diagnosis = diagnosis or message
        self.outcome = outcome or message


class BuildError(LpvFmuError):
    """C compilation or FMU packaging failed."""


class SimulationError(LpvFmuError):
    """Co-simulation failed (bad FMU, bad connection, FMU error mid-run)."""


class IncompleteSimulation(SimulationError):
    """The run stopped early (an FMU error mid-run); `partial` holds what was recorded
    (a `generator.sim.results.CoSimResult`); `crash_signal`: the signal number when the FMU
    crashed inside the compiled engine (interop/engine_c.py), else None; `timed_out`: the run
    was stopped by the watchdog (its wall-clock limit)."""

    def __init__(self, message: str, partial, crash_signal: int | None = None,
                 timed_out: bool = False):
        super().__init__(message)
        self.partial = partial
        self.crash_signal = crash_signal
        self.timed_out = timed_out


class UsageError(LpvFmuError):
    """A bad command line: the parser's message or an option that fails its check."""


class ExportError(LpvFmuError):
    """An export that cannot be made from the given FMUs or into the given target."""


class CampaignError(LpvFmuError):
    """Bad campaign input: options, a model/FMU mismatch, an unreachable scheduler."""


class LibraryFormatError(BuildError):
    """The bytes are not a 64-bit little-endian ELF, PE or Mach-O shared library."""


class MissingDependencyError(LpvFmuError):
    """A third-party package the command needs is not installed (an environment problem, so one
    line naming the package and its install command, not a traceback)."""

    #: import name -> what pip installs it as, where they differ
    PIP_NAMES = {"dask": "dask[distributed]", "distributed": "dask[distributed]",
                 "yaml": "PyYAML", "PIL": "pillow"}

    @classmethod
    def of(cls, exc: ModuleNotFoundError) -> MissingDependencyError | None:
        """The error for `exc`, or None where the missing module is one of lpvfmu's own (a
        bug, which keeps its traceback) or has no name."""
        package = (exc.name or "").split(".")[0]
        if not package or package == __name__.split(".")[0]:
            return None
        pip = cls.PIP_NAMES.get(package, package)
        pip = f'"{pip}"' if "[" in pip else pip       # brackets would be a shell's glob
        return cls(f"the Python package '{package}' is not installed (this command needs it): "
                   f"install it with `python -m pip install {pip}` (or all of lpvfmu's "
                   f"dependencies: `python -m pip install -e .` in its source folder)")


class TerminateRequested(Exception):
    """Control flow inside the co-simulation master, never seen by a user: an FMU asked to
    terminate (fmi3 `terminateSimulation`); the master records where and stops the run."""

    def __init__(self, who: str):
        super().__init__(who)
        self.who = who


class OptionError(LpvFmuError):
    """A bad value of a named option of the library (`field`: the keyword or dataclass field,
    e.g. 'step_size'; `value`: the value, when the message shows it); the message starts with
    the field, which the CLI maps to its flag (library code names no flag)."""

    def __init__(self, field: str, detail: str, value: str | None = None):
        self.field, self.detail, self.value = field, detail, value
        super().__init__(f"{self.where(field)}: {detail}")

    def where(self, name: str) -> str:
        """`name` (the field or its flag) with the value, as the message starts."""
        return name if self.value is None else f"{name} {self.value}"


class RunOptionError(OptionError, SimulationError):
    """A bad option of a run (`generator.sim.options.RunOptions`, `simulate`)."""


class CampaignOptionError(OptionError, CampaignError):
    """A bad option of `run_campaign`."""


class ExportOptionError(OptionError, ExportError):
    """A bad option of an export."""


class SampledOptionError(OptionError, SynthesisError):
    """A design or step size that `--sampled` (synthesis/sampled.py) cannot take."""


class ReportError(LpvFmuError):
    """A folder `lpvfmu report` cannot build a page from (nothing of ours in it, a damaged file)."""


class ReportFieldError(ReportError):
    """A field of a file `lpvfmu report` reads fails its schema (report/validate.py): `field`
    (a path like 'samples[3].rho[0]') and `problem`; the file is named where it is caught."""

    def __init__(self, field: str, problem: str):
        super().__init__(f"field '{field}': {problem}")
        self.field, self.problem = field, problem


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread as Ctrl-C is (cores.install_interrupt_handlers): the
    command stops with one line and exit status 143 (128 + SIGTERM)."""

    exit_code = 143
