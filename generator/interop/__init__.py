"""Other tool chains: controller JSON and .mat, signal-source FMU, SSP, container FMU, libcosim."""

from ..errors import ExportError
from .container import build_container_fmu
from .exports import EXPORT_KINDS, export_loop, export_mat
from .libcosim import simulate_libcosim, simulate_libcosim_ssp
from .loop import LoopFmus, find_loop_fmus
from .signal_source import Experiment, SignalChannel, build_signal_source_fmu, signal_channels
from .ssp import read_ssp_default_experiment, write_ssp
from .wiring import loop_connections

__all__ = ["EXPORT_KINDS", "Experiment", "ExportError", "LoopFmus", "SignalChannel",
           "build_container_fmu", "build_signal_source_fmu", "export_loop", "export_mat",
           "find_loop_fmus", "loop_connections", "read_ssp_default_experiment", "signal_channels",
           "simulate_libcosim", "simulate_libcosim_ssp", "write_ssp"]
