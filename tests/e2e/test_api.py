"""The public API (generator/__init__.py) and the example that uses it instead of the CLI."""

from __future__ import annotations

import inspect
import re
import subprocess
import sys

import pytest
from testkit import ROOT

import generator


def _documented_members(cls) -> dict:
    """The public methods and properties `cls` defines itself (or inherits from a class of
    ours), not the dataclass fields (documented in the class's Attributes section)."""
    fields = set(getattr(cls, "__dataclass_fields__", {}))
    out = {}
    for klass in cls.__mro__:
        if not klass.__module__.startswith("generator"):
            continue
        for name, value in vars(klass).items():
            if not name.startswith("_") and name not in fields and name not in out \
                    and (callable(value) or isinstance(value, (property, staticmethod, classmethod))):
                out[name] = value
    return out


def _takes_parameters(func) -> bool:
    func = getattr(func, "__func__", func)
    try:
        params = inspect.signature(func).parameters
    except (TypeError, ValueError):
        return False
    return any(p not in ("self", "cls") for p in params)


def test_the_public_api_is_at_most_twenty_names():
    assert len(generator.__all__) <= 20, generator.__all__
    assert len(set(generator.__all__)) == len(generator.__all__)
    assert dir(generator) == sorted(generator.__all__)     # what completion offers
    # the CLI's plumbing stays in its modules
    for internal in ("checks_state", "deviations", "TRACK_TOL", "WINDOW", "check_output_folder",
                     "check_target", "PRESETS", "EXCHANGE_MODES"):
        assert internal not in generator.__all__
        with pytest.raises(AttributeError):
            getattr(generator, internal)


def test_every_public_name_resolves_and_is_documented():
    """numpydoc: every public name has a docstring; a function that takes parameters has its
    Parameters and Returns sections; a class documents every public method and property, and
    a method that takes parameters has its Parameters section."""
    missing = []
    for name in generator.__all__:
        obj = getattr(generator, name)
        if name == "__version__":
            assert re.fullmatch(r"\d+\.\d+\.\d+", obj)
            continue
        doc = inspect.getdoc(obj) or ""
        if not doc.strip() or (not inspect.isclass(obj) and doc == inspect.getdoc(type(obj))):
            missing.append(f"{name}: no docstring")
            continue
        if inspect.isfunction(obj) and _takes_parameters(obj):
            missing += [f"{name}: no {s} section" for s in ("Parameters", "Returns")
                        if f"{s}\n---" not in doc]
        if inspect.isclass(obj):
            for member, value in _documented_members(obj).items():
                target = value.fget if isinstance(value, property) else value
                mdoc = inspect.getdoc(target) or ""
                if not mdoc.strip():
                    missing.append(f"{name}.{member}: no docstring")
                elif not isinstance(value, property) and _takes_parameters(target) \
                        and member not in _ONE_LINE_METHODS and "Parameters\n---" not in mdoc:
                    missing.append(f"{name}.{member}: no Parameters section")
    assert not missing, "\n".join(missing)


#: methods whose one argument the one-line docstring names (a Parameters section would repeat it)
_ONE_LINE_METHODS = {"symbol", "numeric", "scheduling_in_states"}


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
