"""`lpvfmu export`: the closed loop of generated FMUs for another tool chain, by kind."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from ..designs import DESIGNS, class_for, class_of
from ..errors import ExportError
from ..sim.options import RunOptions

if TYPE_CHECKING:
    from ..sim.signals import Signal

#: the kinds of `lpvfmu export` (c: interop/c_export.py); this module stays light to import (the
#: CLI's parser reads this), the exports import their modules when they run
EXPORT_KINDS = ("ssp", "container", "mat", "c")


def default_target(kind: str, model: str, design: str) -> Path:
    """`<model>_<design>_loop.ssp` / `_loop.fmu` / `_controller.mat` / the folder `_c` (the C
    library) in the current folder."""
    suffix = {"ssp": "_loop.ssp", "container": "_loop.fmu", "mat": "_controller.mat", "c": "_c"}[kind]
    return Path(f"{model}_{design}{suffix}")


def export_mat(out_path: str | Path, loop) -> Path:
    """The controller's .mat file (format in matexport.py), built from the controller JSON
    beside the controller FMU (the decision data there are exact; see controller_json)."""
    from ..sim.closed_loop import check_controller_record
    from ..sim.fmi import inspect_fmu
    from .controller_json import load_controller_json
    from .loop import check_target
    from .matexport import write_controller_mat
    check_target(out_path)
    if not loop.controller_json.is_file():
        raise ExportError(f"{loop.controller_json}: not found; the .mat export reads the "
                          f"controller JSON written by 'lpvfmu generate'")
    incremental, realized = load_controller_json(loop.controller_json)
    reason = class_of(realized).export_refusal("mat")
    if reason:
        raise ExportError(f"{loop.controller_json}: {reason}")
    check_controller_record(inspect_fmu(loop.controller, "controller"),
                            json.loads(loop.controller_json.read_text(encoding="utf-8")),
                            loop.controller_json)
    return write_controller_mat(out_path, incremental, model=loop.model, realized=realized)


def export_loop(kind: str, *, fmus_dir: str | Path, model: str, design: str,
                reference: Signal | str | float, disturbance: Signal | str | float,
                stop_time: float, step_size: float | None, out: str | Path | None = None,
                fmi_version: int | None = None) -> Path:
    """Export the loop of `<fmus_dir>/<model>_plant.fmu` and `<model>_<design>_controller.fmu`.

    Parameters
    ----------
    kind : {'ssp', 'container', 'mat', 'c'}
        An SSP archive, one container FMU of the closed loop, the controller for MATLAB, or the
        controller as a standalone C99 library (a folder; c_export.py).
    reference, disturbance : Signal or str or float
        The exported loop's signals (signal syntax of `lpvfmu simulate`; not used by 'mat').
    stop_time, step_size : float
        The exported loop's default experiment (not used by 'mat'); 'c': step_size is the
        library's fixed step h (None: the controller FMU's default experiment step).
    out : path, optional
        Target file (default: `default_target`).
    fmi_version : int, optional
        FMI version of the container FMU (default: 3 if a component is FMI 3, else 2).

    Returns
    -------
    Path of the written file (folder for 'c'). Raises ExportError (an LpvFmuError) on bad input.
    """
    if kind not in EXPORT_KINDS:
        raise ExportError(f"unknown export kind '{kind}' (use {', '.join(EXPORT_KINDS)})")
    target = Path(out) if out is not None else default_target(kind, model, design)
    # what the design's class cannot export, refused before any file is read
    reason = class_for(str(design)).export_refusal(kind) if str(design) in DESIGNS else None
    if reason:
        raise ExportError(f"export '{kind}': the {design} controller: {reason}")
    if kind == "c":
        from .c_export import export_c
        return export_c(target, fmus_dir=fmus_dir, model=model, design=design, step_size=step_size)
    from .loop import find_loop_fmus
    loop = find_loop_fmus(fmus_dir, model, design)
    if kind == "mat":
        return export_mat(target, loop)
    experiment = RunOptions(stop_time=stop_time, step_size=step_size)   # the default experiment
    if kind == "ssp":
        from .ssp import write_ssp
        return write_ssp(target, loop, reference=reference, disturbance=disturbance,
                         experiment=experiment)
    from .container import build_container_fmu
    return build_container_fmu(target, loop, reference=reference, disturbance=disturbance,
                               experiment=experiment, fmi_version=fmi_version)
