"""The generated FMUs of one closed loop, as the exports see them, and the connections between them.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from ..errors import LpvFmuError
from ..files import atomic_output
from ..sim.closed_loop import closed_loop_connections
from ..sim.fmi import inspect_fmu

if TYPE_CHECKING:     # signal_source imports this module
    from .signal_source import SignalChannel


EXPORT_KINDS = ("ssp", "container", "mat")


#: the paper's experiment: reference step 0 -> 0.3 at t = 5 s, 20 s horizon, h = 1 ms
DEFAULT_REFERENCE = "step:0:0.3:5"


DEFAULT_STOP_TIME = 20.0


DEFAULT_STEP_SIZE = 1e-3


SIGNALS_INSTANCE = "signals"


PLANT_INSTANCE = "plant"


CONTROLLER_INSTANCE = "controller"


class ExportError(LpvFmuError):
    """An export that cannot be made from the given FMUs or into the given target."""


@dataclass(frozen=True)
class LoopFmus:
    """`<model>_plant.fmu`, `<model>_<design>_controller.fmu` and the controller's JSON."""

    model: str
    design: str
    plant: Path
    controller: Path
    controller_json: Path
    plant_fmi: int
    controller_fmi: int

    @property
    def fmi_versions(self) -> tuple[int, int]:
        return self.plant_fmi, self.controller_fmi


def find_loop_fmus(folder: str | Path, model: str = "duffing", design: str = "li2") -> LoopFmus:
    """Locate and check the generated FMUs of `model` / `design` in `folder`."""
    folder = Path(folder)
    if design not in ("l2", "li2"):
        raise ExportError(f"unknown design '{design}' (use l2 or li2)")
    if not folder.is_dir():
        raise ExportError(f"{folder}: no such folder; generate the FMUs first "
                          f"(lpvfmu generate --out {folder})")
    plant = folder / f"{model}_plant.fmu"
    controller = folder / f"{model}_{design}_controller.fmu"
    for path in (plant, controller):
        if not path.is_file():
            raise ExportError(f"{path}: not found; generate the FMUs first "
                              f"(lpvfmu generate --design {design} --out {folder})")
    versions = []
    for path, instance in ((plant, PLANT_INSTANCE), (controller, CONTROLLER_INSTANCE)):
        try:
            versions.append(inspect_fmu(path, instance).fmi_major)
        except LpvFmuError as exc:
            raise ExportError(str(exc)) from None
    return LoopFmus(model, design, plant, controller,
                    folder / f"{model}_{design}_controller.json", versions[0], versions[1])


@dataclass(frozen=True)
class Connection:
    start_element: str
    start_connector: str
    end_element: str
    end_connector: str


def loop_connections(loop: LoopFmus, channels: Sequence[SignalChannel]) -> tuple[Connection, ...]:
    """signals -> (controller r, plant d_in), plant -> controller, controller -> plant.

    This order is the Gauss-Seidel order of the closed loop (the plant's outputs have no direct
    feedthrough, checked): an importer that transfers connections one by one in this order (the
    container FMU) computes u(t_k) from y(t_k) and r(t_k), like our master's default mode."""
    try:
        conns, refs, dists = closed_loop_connections(loop.plant, loop.controller)
    except LpvFmuError as exc:
        raise ExportError(str(exc)) from None
    plant = inspect_fmu(loop.plant, PLANT_INSTANCE)
    for src, _ in conns:
        inst, name = src.split(".", 1)
        if inst == PLANT_INSTANCE and plant.variables[name].depends_on:
            raise ExportError(f"{loop.plant}: output '{name}' depends directly on the inputs "
                              f"{', '.join(plant.variables[name].depends_on)}; the exported loop "
                              f"needs a plant without direct feedthrough")
    names = {c.name for c in channels}
    out = [Connection(SIGNALS_INSTANCE, n, CONTROLLER_INSTANCE, n) for n in refs if n in names]
    out += [Connection(SIGNALS_INSTANCE, n, PLANT_INSTANCE, n) for n in dists if n in names]
    for inst_first in (PLANT_INSTANCE, CONTROLLER_INSTANCE):
        for src, dst in conns:
            (si, sn), (di, dn) = src.split(".", 1), dst.split(".", 1)
            if si == inst_first:
                out.append(Connection(si, sn, di, dn))
    return tuple(out)


def check_target(path: str | Path) -> Path:
    """Fail early (before any build) on a target that cannot be written."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ExportError(f"{path}: the target folder '{folder}' does not exist")
    if path.is_dir():
        raise ExportError(f"{path}: is a folder, expected a file name")
    try:        # a real write test: permission bits do not bind root, read-only mounts do
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise ExportError(f"{path}: cannot write into '{folder}' ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)
    return path


@contextmanager
def _atomic_target(path: Path):
    """Yield a temporary path in the target's folder; move it to `path` only on success."""
    path = check_target(path)
    try:
        with atomic_output(path) as tmp:
            yield tmp
    except OSError as exc:
        raise ExportError(f"{path}: cannot write ({exc.strerror})") from None


def default_target(kind: str, model: str, design: str) -> Path:
    suffix = {"ssp": "_loop.ssp", "container": "_loop.fmu", "mat": "_controller.mat"}[kind]
    return Path(f"{model}_{design}{suffix}")
