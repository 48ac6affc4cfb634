"""lpvfmu: incremental LPV control of nonlinear plants, delivered as FMI co-simulation FMUs.

Pipeline (one module per stage): model -> incremental -> embedding -> genplant -> synthesis
-> realization -> verify -> codegen -> fmu; then cosim, reference, experiment, export.
"""

import os as _os

# every matrix here is tiny: a multi-threaded BLAS only adds overhead (700x under load on 2 cores)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
