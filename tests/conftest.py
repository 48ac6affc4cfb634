"""Shared test setup."""

import os

# every matrix in this project is tiny: a multi-threaded BLAS is only overhead (and 10x slower
# under load on 2 cores); set before numpy is imported
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
