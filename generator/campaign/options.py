"""Defaults of the campaign's options (one place; light to import for the CLI's parser)."""

from ..experiment.scenario import PAPER

DEFAULT_PAIRS = 100
DEFAULT_SEARCH_BUDGET = 300      # evaluations of the worst-case search
MIN_SEARCH_BUDGET = 10
DEFAULT_SAMPLES = 50             # Monte Carlo samples

DEFAULT_STOP_TIME = PAPER.stop_time     # s, the horizon of every run (the paper's experiment)
DEFAULT_STEP_SIZE = PAPER.step_size     # s, the communication step
