"""lpvfmu: incremental LPV control of nonlinear plants, delivered as FMI co-simulation FMUs.

The public API, one function per step of the main job (the CLI calls exactly these)::

    from generator import (builtin_model, design_controller, build_fmus, run_paper_experiment,
                           simulate, export_loop)
    plant = builtin_model()                                   # or load_model("my_plant.toml")
    designed = {d: design_controller(plant, d) for d in ("l2", "li2")}
    built = build_fmus(plant, designed, "fmus")
    report = simulate(built.plant_fmu, built.controller_fmus["li2"], "run",
                      reference="step:0:0.3:5", disturbance=6.0, stop_time=20.0, step_size=1e-3)

The package is laid out by pipeline stage (docs/architecture.md): model -> lpv -> synthesis ->
fmu, then sim, interop, experiment.
"""

import os as _os

# every matrix here is tiny: a multi-threaded BLAS only adds overhead (700x under load on 2 cores)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"

#: public name -> module that defines it (imported on first use: `lpvfmu --help` stays fast)
_API = {
    "load_model": "generator.model.loader",
    "builtin_model": "generator.model.loader",
    "model_from_dict": "generator.model.loader",
    "Plant": "generator.model.plant",
    "DESIGNS": "generator.designs",
    "design_controller": "generator.synthesis.design",
    "build_fmus": "generator.workflow",
    "simulate_closed_loop": "generator.sim.closed_loop",
    "cosimulate": "generator.sim.master",
    "parse_signal": "generator.sim.signals",
    "simulate": "generator.experiment.runs",
    "experiment_plan": "generator.experiment.cases",
    "run_paper_experiment": "generator.experiment.paper",
    "export_loop": "generator.interop.exports",
    "write_ssp": "generator.interop.ssp",
    "build_container_fmu": "generator.interop.container",
    "load_controller_json": "generator.interop.controller_json",
    "LpvFmuError": "generator.errors",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'generator' has no attribute '{name}'")
