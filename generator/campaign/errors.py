"""The campaign's user errors (one line, exit code 2, like every LpvFmuError)."""

from __future__ import annotations

from ..errors import LpvFmuError


class CampaignError(LpvFmuError):
    """Bad campaign input: options, a model/FMU mismatch, an unreachable scheduler."""
