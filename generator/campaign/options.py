"""Defaults of the campaign's options (one place; light to import for the CLI's parser).

The horizon and step of a run default to the default experiment's (`model/experiment.py`)."""

from ..model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME

DEFAULT_PAIRS = 100
DEFAULT_SEARCH_BUDGET = 300      # evaluations of the worst-case search
MIN_SEARCH_BUDGET = 10
DEFAULT_SAMPLES = 50             # Monte Carlo samples

__all__ = ["DEFAULT_PAIRS", "DEFAULT_SAMPLES", "DEFAULT_SEARCH_BUDGET", "DEFAULT_STEP_SIZE",
           "DEFAULT_STOP_TIME", "MIN_SEARCH_BUDGET"]
