"""lpvfmu: incremental LPV control of nonlinear plants, delivered as FMI co-simulation FMUs.

Pipeline (one module per stage): model -> incremental -> embedding -> genplant -> synthesis
-> realization -> verify -> codegen -> fmu; then cosim, reference, experiment, export.
"""

__version__ = "0.1.0"
