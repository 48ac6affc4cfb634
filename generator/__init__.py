"""lpvfmu: incremental LPV control of nonlinear plants, delivered as FMI co-simulation FMUs.

The public API is a few objects (docs/api.md)::

    import generator as lpv
    plant = lpv.builtin_model()                  # or lpv.load_model("my_plant.toml")
    controllers = {d: lpv.design_controller(plant, d) for d in plant.designs}
    li2 = controllers["li2"]                     # gamma, guarantee, verification
    A, B, C, D = li2.frozen(0.5)                 # dK at rho = 0.5; li2.to_control(0.5)
    run = li2.simulate("out")                    # plant + controller FMUs, co-simulated
    run.metrics, run.plot()

The package is laid out by pipeline stage (docs/architecture.md): model -> lpv -> synthesis ->
fmu, then sim, interop, experiment; `generator.api` holds the objects above. Everything not
listed in `__all__` is internal (the CLI imports it from the defining modules).
"""

import os as _os

# every matrix here is tiny: a multi-threaded BLAS only adds overhead (700x under load on 2 cores)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"

#: public name -> module that defines it (imported on first use: `lpvfmu --help` stays fast)
_API = {
    # the model
    "Plant": "generator.model.plant",
    "load_model": "generator.model.loader",
    "builtin_model": "generator.model.loader",
    "model_from_dict": "generator.model.loader",
    "analyze_plant": "generator.synthesis.applicability",
    # a design, its result objects and a run
    "design_controller": "generator.api",
    "Controller": "generator.api",
    "GeneralizedPlant": "generator.api",
    "Simulation": "generator.api",
    "simulate": "generator.api",
    # the main job's files and what is made from them
    "build_fmus": "generator.workflow",
    "load_controller_json": "generator.interop.controller_json",
    "run_model_experiment": "generator.experiment.job",
    "export_loop": "generator.interop.exports",
    "run_campaign": "generator.campaign.run",
    "write_report": "generator.report",
    "LpvFmuError": "generator.errors",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib
        # not cached here: the defining module stays the one source (a test that patches it
        # patches what `generator.<name>` gives)
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'generator' has no attribute '{name}'")


def __dir__() -> list[str]:
    # what a notebook's completion offers: the public names (the stage packages stay importable)
    return sorted(__all__)
