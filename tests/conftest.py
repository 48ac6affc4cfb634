"""Shared test setup and the session-wide cache of synthesized controllers.

Each synthesis runs once per test session (Duffing: ~1.5 s; verifying an li2 controller: ~3 s,
most of it the Gateaux check): the tests ask the `designs` fixture for a controller by model,
design, preset and option overrides.
"""

import os

# every matrix in this project is tiny: a multi-threaded BLAS is only overhead (and 10x slower
# under load on 2 cores); set before numpy is imported
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402  (after the BLAS settings)
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
DATA = Path(__file__).resolve().parent / "data"
EXAMPLE_MODELS = ("duffing", "pendulum", "cubic_pendulum")

#: The independent generalized plant of the Duffing example. CI runs with a copy of shared/
#: beside the clone; the committed copy in tests/data is the fallback (it is a published fact).
REFERENCE_NAME = "duffing_generalized_plant.json"


def reference_generalized_plant() -> dict:
    shared = ROOT.parent / "shared" / "reference" / REFERENCE_NAME
    path = shared if shared.is_file() else DATA / REFERENCE_NAME
    return json.loads(path.read_text())


def load_example(name: str):
    """'duffing' is the built-in model; the others come from examples/."""
    from generator.model import builtin_model, load_model
    return builtin_model() if name == "duffing" else load_model(EXAMPLES / f"{name}.toml")


class DesignCache:
    """(IncrementalController, RealizedController, DesignReport) per (model, design, preset,
    overrides), synthesized (and verified, with check=True) once per session."""

    def __init__(self):
        self._plants = {}
        self._designs = {}

    def plant(self, model: str = "duffing"):
        if model not in self._plants:
            self._plants[model] = load_example(model)
        return self._plants[model]

    def get(self, design: str, preset: str = "default", *, model: str = "duffing",
            check: bool = True, **overrides):
        from generator.synthesis.design import design_controller, with_verification
        from generator.synthesis.verify import verify

        key = (model, design, preset, tuple(sorted(overrides.items())))
        if key not in self._designs:
            with warnings.catch_warnings():
                # 'optimal_inaccurate' is a warning by design; the verification decides
                warnings.simplefilter("ignore", RuntimeWarning)
                self._designs[key] = design_controller(self.plant(model), design, preset,
                                                       check=False, **overrides)
        inc, realized, report = self._designs[key]
        if check and report.verification is None:
            # DesignReport is frozen: keep the verified report in the cache instead
            import dataclasses
            report = dataclasses.replace(report, verification=verify(report.generalized_plant,
                                                                     realized))
            inc, realized = with_verification(inc, report.verification)   # the record's figure
            self._designs[key] = (inc, realized, report)
        return inc, realized, report


@pytest.fixture(scope="session")
def designs() -> DesignCache:
    return DesignCache()


@pytest.fixture(scope="session")
def duffing(designs):
    return designs.plant("duffing")
