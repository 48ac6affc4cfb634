"""The public API (generator/__init__.py) and the example that uses it instead of the CLI."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from testkit import ROOT

import generator


def test_every_public_name_resolves_and_is_documented():
    for name in generator.__all__:
        obj = getattr(generator, name)
        if callable(obj) and name != "__version__":
            assert (obj.__doc__ or "").strip(), f"generator.{name} has no docstring"


def test_unknown_attribute_is_an_attribute_error():
    try:
        generator.no_such_function  # noqa: B018
    except AttributeError as exc:
        assert "no_such_function" in str(exc)
    else:
        raise AssertionError("expected AttributeError")


@pytest.mark.slow
def test_api_example_runs_the_main_job(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "api_example.py"), "--out",
                           str(tmp_path / "out"), "--stop-time", "6"], capture_output=True,
                          text=True, timeout=600, cwd=ROOT,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    gammas = dict(re.findall(r"^(l2|li2|li2x): gamma = ([0-9.]+), verification passed$", proc.stdout, re.M))
    assert set(gammas) == {"l2", "li2", "li2x"}
    # every run co-simulated and matched its sampled-data reference
    devs = re.findall(r"sampled-data reference ([0-9.e+-]+)$", proc.stdout, re.M)
    assert len(devs) == 3 and all(float(d) <= 1e-7 for d in devs)
    assert (tmp_path / "out" / "duffing_plant.fmu").is_file()
