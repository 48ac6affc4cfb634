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
    "analyze_plant": "generator.synthesis.applicability",
    "DESIGNS": "generator.designs",
    "design_controller": "generator.synthesis.design",
    "design_controllers": "generator.synthesis.design",
    "SAMPLED_DESIGNS": "generator.synthesis.design",
    "build_fmus": "generator.workflow",
    "simulate_closed_loop": "generator.sim.closed_loop",
    "cosimulate": "generator.sim.master",
    "parse_signal": "generator.sim.signals",
    "simulate": "generator.experiment.runs",
    "simulate_experiment": "generator.experiment.runs",
    "experiment_plan": "generator.experiment.cases",
    "run_paper_experiment": "generator.experiment.paper",
    "export_loop": "generator.interop.exports",
    "write_ssp": "generator.interop.ssp",
    "build_container_fmu": "generator.interop.container",
    "load_controller_json": "generator.interop.controller_json",
    "LpvFmuError": "generator.errors",
    # what the CLI needs beyond the steps above: the run's options, the choices and defaults
    # of every option (read from their owners, never copied), the checks made before any work
    "RunOptions": "generator.sim.options",
    "ENGINES": "generator.interop.engine_c",
    "write_report": "generator.report",
    "EXCHANGE_MODES": "generator.sim.plan",
    "DEFAULT_MODE": "generator.sim.plan",
    "DEFAULT_STEP_SIZE": "generator.model.experiment",
    "DEFAULT_STOP_TIME": "generator.model.experiment",
    "DESIGN_NAMES": "generator.designs",
    "DEFAULT_DESIGN": "generator.designs",
    "FMI_VERSIONS": "generator.fmu.versions",
    "DEFAULT_FMI_VERSION": "generator.fmu.versions",
    "PRESETS": "generator.synthesis.options",
    "DEFAULT_PRESET": "generator.synthesis.options",
    "LYAPUNOV_CHOICES": "generator.synthesis.options",
    "POINT_CHOICES": "generator.synthesis.options",
    "EXPORT_KINDS": "generator.interop.exports",
    "default_target": "generator.interop.exports",
    "check_target": "generator.interop.loop",
    "check_output_folder": "generator.files",
    "check_platforms": "generator.fmu.platforms",
    "write_controller_json": "generator.interop.controller_json",
    "run_model_experiment": "generator.experiment.job",
    "PAPER": "generator.experiment.scenario",
    "WINDOW": "generator.experiment.scenario",
    "TRACK_TOL": "generator.experiment.scenario",
    "checks_state": "generator.experiment.runner",
    "deviations": "generator.experiment.runner",
    "run_campaign": "generator.campaign.run",
    "DEFAULT_PAIRS": "generator.campaign.options",
    "DEFAULT_SEARCH_BUDGET": "generator.campaign.options",
    "DEFAULT_SAMPLES": "generator.campaign.options",
    "UsageError": "generator.errors",
    "OptionError": "generator.errors",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib
        # not cached here: the defining module stays the one source (a test that patches
        # generator.synthesis.design.design_controller patches what the CLI calls)
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'generator' has no attribute '{name}'")
