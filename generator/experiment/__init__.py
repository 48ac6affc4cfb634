"""Experiments on the generated FMUs: runs, reference simulations, metrics, figures, the paper's claim."""
