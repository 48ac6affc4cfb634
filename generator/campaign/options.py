"""Defaults of the campaign's options (one place; light to import for the CLI's parser)."""

from ..experiment.scenario import PAPER

DEFAULT_PAIRS = 100
#: evaluations of the worst-case search: 300 on the fmpy master before the compiled engine;
#: a search evaluation (a pair task) runs 4.5x faster with --engine c on 2 workers
#: (bench/bench_campaign.py, workers), so 4 x 300 fits in the old search's wall time
DEFAULT_SEARCH_BUDGET = 1200
MIN_SEARCH_BUDGET = 10
DEFAULT_SAMPLES = 50             # Monte Carlo samples

DEFAULT_STOP_TIME = PAPER.stop_time     # s, the horizon of every run (the paper's experiment)
DEFAULT_STEP_SIZE = PAPER.step_size     # s, the communication step
