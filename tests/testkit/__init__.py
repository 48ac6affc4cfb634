"""Helpers shared by the test files: paths, the example models and hand-made controllers.

Not a test module: test files import from here (or get a fixture from conftest.py), never from
another test file (tests/test_architecture.py checks it). What costs time to build (designs,
FMUs) is cached once per session by the fixtures in tests/conftest.py, not here.
"""

from __future__ import annotations

import json
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
ROOT = TESTS.parent
EXAMPLES = ROOT / "examples"
TEMPLATES = ROOT / "templates"
DATA = TESTS / "data"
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
