"""Co-simulation of FMUs through fmpy: signals, the exchange plan, the master, results.

This layer knows FMUs and signals only, not plants or controllers."""
