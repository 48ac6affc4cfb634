"""Controller data for MATLAB from a folder of generated FMUs (format in matexport.py).
"""

from __future__ import annotations

from pathlib import Path

from .container import build_container_fmu
from .loop import (
    DEFAULT_REFERENCE,
    DEFAULT_STEP_SIZE,
    DEFAULT_STOP_TIME,
    EXPORT_KINDS,
    ExportError,
    LoopFmus,
    check_target,
    default_target,
    find_loop_fmus,
)
from .signal_source import Experiment
from .ssp import write_ssp


def export_mat(out_path: str | Path, loop: LoopFmus) -> Path:
    """The controller's .mat file (generator/matexport.py), built from the controller JSON
    beside the controller FMU (the decision data there are exact; see controller_json)."""
    from .controller_json import load_controller_json
    from .matexport import write_controller_mat
    check_target(out_path)
    if not loop.controller_json.is_file():
        raise ExportError(f"{loop.controller_json}: not found; the .mat export reads the "
                          f"controller JSON written by 'lpvfmu generate'")
    incremental, realized = load_controller_json(loop.controller_json)
    return write_controller_mat(out_path, incremental, model=loop.model, realized=realized)


def export_command(args) -> int:
    """`lpvfmu export KIND`. args: kind (ssp|container|mat), fmus (folder, default fmus/),
    design (l2|li2), model (default duffing), disturbance (N or a signal description, default 0),
    out (target file; default <model>_<design>_loop.ssp / _loop.fmu / _controller.mat in the
    current folder), stop_time, step_size; optional: reference (signal description, default
    step:0:0.3:5), fmi (container FMI version). Raises LpvFmuError (exit 2) on bad input;
    returns 0 on success."""
    kind = getattr(args, "kind", None)
    if kind not in EXPORT_KINDS:
        raise ExportError(f"unknown export kind '{kind}' (use {', '.join(EXPORT_KINDS)})")
    model = getattr(args, "model", None) or "duffing"
    design = getattr(args, "design", None) or "li2"
    loop = find_loop_fmus(getattr(args, "fmus", None) or "fmus", model, design)
    out = Path(getattr(args, "out", None) or default_target(kind, model, design))
    if kind == "mat":
        export_mat(out, loop)
    else:
        stop_time = getattr(args, "stop_time", None)
        step_size = getattr(args, "step_size", None)
        experiment = Experiment(stop_time=DEFAULT_STOP_TIME if stop_time is None else stop_time,
                                step_size=DEFAULT_STEP_SIZE if step_size is None else step_size)
        reference = getattr(args, "reference", None) or DEFAULT_REFERENCE
        disturbance = getattr(args, "disturbance", None)
        disturbance = 0.0 if disturbance is None else disturbance
        if kind == "ssp":
            write_ssp(out, loop, reference=reference, disturbance=disturbance,
                      experiment=experiment)
        else:
            build_container_fmu(out, loop, reference=reference, disturbance=disturbance,
                                experiment=experiment, fmi_version=getattr(args, "fmi", None))
    print(f"wrote {out}")
    return 0
