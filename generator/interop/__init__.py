"""Other tool chains: controller JSON and .mat, signal-source FMU, SSP, container FMU, libcosim.

The names below are imported on first use (the CLI's parser reads `exports.EXPORT_KINDS`
without loading the exports)."""

#: public name -> submodule that defines it
_NAMES = {
    "ExportError": "..errors",
    "build_container_fmu": "container",
    "EXPORT_KINDS": "exports", "export_loop": "exports", "export_mat": "exports",
    "simulate_libcosim": "libcosim", "simulate_libcosim_ssp": "libcosim",
    "LoopFmus": "loop", "find_loop_fmus": "loop",
    "Experiment": "signal_source", "SignalChannel": "signal_source",
    "build_signal_source_fmu": "signal_source", "signal_channels": "signal_source",
    "read_ssp_default_experiment": "ssp", "write_ssp": "ssp",
    "loop_connections": "wiring",
}

__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name in _NAMES:
        import importlib
        module = _NAMES[name]
        target = "generator.errors" if module == "..errors" else f"{__name__}.{module}"
        value = getattr(importlib.import_module(target), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
