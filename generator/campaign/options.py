"""Defaults of the campaign's options (one place; light to import for the CLI's parser)."""

DEFAULT_PAIRS = 100
DEFAULT_SEARCH_BUDGET = 300      # evaluations of the worst-case search
MIN_SEARCH_BUDGET = 10
DEFAULT_SAMPLES = 50             # Monte Carlo samples
DEFAULT_STOP_TIME = 20.0         # s, the horizon of every run (the experiment's)
DEFAULT_STEP_SIZE = 1e-3         # s, the communication step (the experiment's)
