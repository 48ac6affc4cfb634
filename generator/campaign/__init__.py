"""Verification campaigns: the paper's guarantee measured through the generated FMUs.

Many co-simulations of the plant and controller FMUs (on Dask: a LocalCluster or an existing
cluster) for signals of a documented class and pairs of them; the L2 gain ratio
||z|| / ||w|| of every run and the incremental ratio ||z_a - z_b|| / ||w_a - w_b|| of every pair,
with z = [W1 e; W2 u] from the trajectories and w = [r; d_i]; a worst-case search and a
parameter Monte Carlo. See docs/campaign.md.

Modules: signals (the signal class), norms (exact weighted L2 norms), inputs (model/FMU checks),
tasks (what runs on a worker), engine (Dask, cache, progress), search (differential evolution),
montecarlo (parameter ranges, verdicts), report (CSV, JSON, figures), run (`run_campaign`),
cli (`lpvfmu campaign`).
"""

from ..errors import CampaignError

__all__ = ["CampaignError", "CampaignResult", "run_campaign"]


def __getattr__(name):
    # lazy: `lpvfmu --help` builds the campaign's parser without importing dask
    if name in ("CampaignResult", "run_campaign"):
        from . import run
        return getattr(run, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
