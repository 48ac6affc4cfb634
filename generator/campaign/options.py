"""Defaults of the campaign's options (one place; light to import for the CLI's parser).

The horizon and step of a run default to the default experiment's (`model/experiment.py`)."""

from ..model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME

DEFAULT_PAIRS = 100
#: evaluations of the worst-case search: 300 on the fmpy master before the compiled engine;
#: a search evaluation (a pair task) runs 4.5x faster with --engine c on 2 workers
#: (bench/bench_campaign.py, workers), so 4 x 300 fits in the old search's wall time
DEFAULT_SEARCH_BUDGET = 1200
MIN_SEARCH_BUDGET = 10
DEFAULT_SAMPLES = 50             # Monte Carlo samples

#: the largest campaign accepted, checked before any work (each pair is two runs, each sample and
#: each search evaluation one or more): beyond these a campaign runs for days or its task list
#: alone fills the memory (--pairs 1000000000 hung building the list)
MAX_PAIRS = 100_000
MAX_SAMPLES = 10_000
MAX_SEARCH_BUDGET = 100_000
MAX_WORKERS = 1024
MAX_SEED = 2**63 - 1
#: communication steps of one run (its trajectory is kept in a worker's memory: --stop-time 1e9
#: asked for 7.3 TiB); 2e6 steps is 2000 s at 1 ms, a hundred times the paper's run
MAX_RUN_STEPS = 2_000_000

__all__ = ["DEFAULT_PAIRS", "DEFAULT_SAMPLES", "DEFAULT_SEARCH_BUDGET", "DEFAULT_STEP_SIZE",
           "DEFAULT_STOP_TIME", "MIN_SEARCH_BUDGET"]
