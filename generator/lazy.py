"""Deferred imports of the heavy libraries a command may not need.

`lazy_module("cvxpy")` is a stand-in that imports the module on its first attribute access, so
that importing a stage module (e.g. synthesis/lmi.py, which a campaign reaches through the
controller JSON's types) does not pay for a solver stack that only a synthesis uses
(`python -X importtime`: cvxpy 0.45 s, scipy.integrate 0.4 s, scipy.signal 0.5-0.9 s).
"""

from __future__ import annotations

import importlib
from types import ModuleType


class _LazyModule:
    __slots__ = ("_name", "_module")

    def __init__(self, name: str):
        self._name = name
        self._module: ModuleType | None = None

    def __getattr__(self, attr: str):
        if self._module is None:
            self._module = importlib.import_module(self._name)
        return getattr(self._module, attr)

    def __repr__(self) -> str:
        state = "imported" if self._module is not None else "not imported yet"
        return f"<lazy module {self._name!r} ({state})>"


def lazy_module(name: str) -> ModuleType:
    """A stand-in for `import name` that imports it on first use (attribute access)."""
    return _LazyModule(name)  # type: ignore[return-value]
