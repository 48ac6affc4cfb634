"""The generated FMUs of one closed loop, as the exports see them, and the connections between them.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from ..designs import Design, design_of
from ..errors import ExportError, LpvFmuError
from ..files import atomic_output
from ..sim.fmi import inspect_fmu

#: instance names of the exported loop's components
SIGNALS_INSTANCE = "signals"
PLANT_INSTANCE = "plant"
CONTROLLER_INSTANCE = "controller"


@dataclass(frozen=True)
class LoopFmus:
    """`<model>_plant.fmu`, `<model>_<design>_controller.fmu` and the controller's JSON."""

    model: str
    design: Design
    plant: Path
    controller: Path
    controller_json: Path
    plant_fmi: int
    controller_fmi: int

    @property
    def fmi_versions(self) -> tuple[int, int]:
        return self.plant_fmi, self.controller_fmi


def find_loop_fmus(folder: str | Path, model: str, design: str | Design) -> LoopFmus:
    """Locate and check the generated FMUs of `model` / `design` in `folder`."""
    folder = Path(folder)
    if not isinstance(design, Design):
        design = design_of(design, "design")
    if not folder.is_dir():
        raise ExportError(f"{folder}: no such folder; generate the FMUs first "
                          f"(lpvfmu generate --out {folder})")
    plant = folder / f"{model}_plant.fmu"
    controller = folder / f"{model}_{design.name}_controller.fmu"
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
    _check_loop(plant, controller)
    return LoopFmus(model, design, plant, controller,
                    folder / f"{model}_{design.name}_controller.json", versions[0], versions[1])


def _check_loop(plant: Path, controller: Path) -> None:
    """Both FMUs loaded, instantiated and run at rest once here before they are packed: a
    broken binary is one error naming the FMU, not an export that fails where it is used."""
    import zipfile

    import fmpy

    from ..sim.closed_loop import closed_loop_connections
    from .engine_c import check_fmus_at_rest

    fmus = {PLANT_INSTANCE: plant, CONTROLLER_INSTANCE: controller}
    for path in fmus.values():
        # an FMU built for other platforms only (--platforms win64) is packed unchecked: it
        # cannot run here
        with zipfile.ZipFile(path) as zf:
            if not any(n.startswith((f"binaries/{fmpy.platform}/", f"binaries/{fmpy.platform_tuple}/"))
                       for n in zf.namelist()):
                return
    try:
        connections, refs, dists = closed_loop_connections(plant, controller)
        experiment = inspect_fmu(controller, CONTROLLER_INSTANCE).model_description.defaultExperiment
        h = float(experiment.stepSize) if experiment is not None and experiment.stepSize else 1e-3
        inputs = [f"{CONTROLLER_INSTANCE}.{n}" for n in refs] + \
            [f"{PLANT_INSTANCE}.{n}" for n in dists]
        check_fmus_at_rest(fmus, connections, inputs, step_size=h)
    except LpvFmuError as exc:
        raise ExportError(str(exc)) from None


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
def atomic_target(path: Path):
    """Yield a temporary path in the target's folder; move it to `path` only on success."""
    path = check_target(path)
    try:
        with atomic_output(path) as tmp:
            yield tmp
    except OSError as exc:
        raise ExportError(f"{path}: cannot write ({exc.strerror})") from None
