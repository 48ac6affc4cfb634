"""User-facing errors: caught once in the CLI and printed as one line (exit code 2)."""

from __future__ import annotations


class LpvFmuError(Exception):
    """Base class of every error caused by the user's input or environment (not a bug)."""

    exit_code = 2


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


class SynthesisError(LpvFmuError):
    """LMI synthesis failed (infeasible, solver failure, unsupported option)."""


class InfeasibleError(SynthesisError):
    """The LMI problem is infeasible."""


class BuildError(LpvFmuError):
    """C compilation or FMU packaging failed."""


class SimulationError(LpvFmuError):
    """Co-simulation failed (bad FMU, bad connection, FMU error mid-run)."""


class ReportError(LpvFmuError):
    """A folder `lpvfmu report` cannot build a page from (nothing of ours in it, a damaged file)."""
