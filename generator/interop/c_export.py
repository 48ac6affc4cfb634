"""`lpvfmu export c`: the controller as a standalone C99 library (no FMI, no allocation, no stdio).

The library's arithmetic is the controller FMU's: its .c file includes the same template
(templates/cores/controller_math.c.j2) rendered from the same context
(fmu.controller_sources.controller_math_context), and the same zero-order-hold kernel
(cores/zoh.c.j2) under a prefix, so in double it computes bit for bit what the FMU computes.
It is built from the controller JSON beside the controller FMU (its decision data are exact).

Files, for `<p>` = `<model>_<design>`: `<p>.h`, `<p>.c`, `<p>_zoh.c`, `<p>_zoh.h`, `main.c`,
`CMakeLists.txt`, `README.md`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Mapping

from ..designs import class_of
from ..errors import ExportError, ExportOptionError, LpvFmuError
from ..files import check_output_folder, staged_folder
from ..fmu.codegen import template
from ..fmu.controller_sources import (
    controller_header_lines,
    controller_math_context,
    unsaturated_output_name,
    zoh_kernel_files,
)
from ..fmu.text import c_double, model_identifier
from ..model.experiment import DEFAULT_STEP_SIZE
from ..model.plant import ActuatorLimits
from ..sim.fmi import inspect_fmu
from ..synthesis.realization import RealizedController
from .controller_json import actuator_limits_from_json, load_controller_json

#: <math.h> functions the controller's arithmetic calls besides the scheduling map's
#: (controller_math.c.j2, linalg.c.j2, zoh.c.j2; isfinite is a macro)
KERNEL_MATH_FUNCTIONS = ("fabs", "frexp", "ldexp", "isfinite")

_C_CALL = re.compile(r"\b([A-Za-z_][A-Za-z0-9_]*)\s*\(")


def library_prefix(model: str, design: str) -> str:
    """`<model>_<design>` as a C identifier: the file names and the prefix of every symbol."""
    return model_identifier(f"{model}_{design}".lower())


def default_step_size(fmus_dir: Path, model: str, design: str) -> float:
    """The controller FMU's default experiment step, else the default (1 ms)."""
    fmu = fmus_dir / f"{model}_{design}_controller.fmu"
    if fmu.is_file():
        try:
            experiment = inspect_fmu(fmu, "controller").model_description.defaultExperiment
        except LpvFmuError as exc:
            raise ExportError(str(exc)) from None
        if experiment is not None and experiment.stepSize:
            return float(experiment.stepSize)
    return DEFAULT_STEP_SIZE


def c_library_files(controller: RealizedController, *, model: str, step_size: float,
                    source: str | None = None, json_name: str = "",
                    limits: Mapping[str, ActuatorLimits] | None = None,
                    measured_only: tuple[str, ...] = ()) -> dict[str, str]:
    """The export's files (name -> text) for `controller` with the fixed step `step_size`;
    `measured_only`: the outputs with `tracked = false` (their r is 0)."""
    import math
    if not (math.isfinite(step_size) and step_size > 0):
        raise ExportOptionError("step_size", "the step period must be positive and finite",
                                repr(step_size))
    inc = controller.incremental
    p = library_prefix(model, inc.design.name)
    P = p.upper()
    math_context = controller_math_context(controller, limits)
    calls = set()
    for rv in math_context["rho"]:
        calls.update(_C_CALL.findall(rv["expression"]))
    if math_context["limits"] and math_context["limits"]["back_calculation"]:
        calls.add("exp")
    functions = sorted(set(KERNEL_MATH_FUNCTIONS) | calls)
    limited = math_context["limits"]["limited"] if math_context["limits"] else []
    states = ([f"x~_k[{i + 1}]" for i in range(inc.order)] + [f"x^_k[{i + 1}]" for i in range(len(inc.output_names))]
              if controller.primal_form else [f"x_k[{i + 1}]" for i in range(controller.n_states)])
    library_sources = [f"{p}.c", f"{p}_zoh.c"]
    component = dict(
        math_context,
        title=f"{model} {inc.design.name} controller",
        header_lines=controller_header_lines(
            controller, f"Standalone C99 library of the {model} {inc.design.name} controller "
                        f"(lpvfmu export c, h = {c_double(step_size)} s)", source, module=__name__),
        step_size=c_double(step_size),
        input_doc="measured outputs " + ", ".join(inc.input_names) + " and their references"
                  + (f" (0 for the measured-only {', '.join(measured_only)}: not tracked)"
                     if measured_only else ""),
        output_doc="control inputs " + ", ".join(inc.output_names),
        rho_list=", ".join(f"{n} = {e}" for n, e in zip(inc.scheduling_names, inc.scheduling_maps)) or "none",
        state_doc=", ".join(states),
        math_functions=functions, library_sources=library_sources, json_name=json_name,
        design_line=f"design {inc.design.name}, preset {inc.preset}, gamma = {inc.gamma:.6g}",
        unsat_list=[unsaturated_output_name(u) for u in limited],
        limits_doc="; ".join(f"{u} in [{limits[u].min:g}, {limits[u].max:g}]"
                             + (f", |du/dt| <= {limits[u].rate_max:g}" if limits[u].rate_max else "")
                             + f", anti-windup {limits[u].law(inc.design)}" for u in limited),
    )
    context = dict(component=component, p=p, P=P)
    files = {f"{p}.h": template("export/controller.h.j2").render(**context),
             f"{p}.c": template("export/controller.c.j2").render(**context),
             "main.c": template("export/main.c.j2").render(**context),
             "CMakeLists.txt": template("export/CMakeLists.txt.j2").render(**context),
             "README.md": template("export/README.md.j2").render(**context)}
    files.update(zoh_kernel_files(controller.n_states, len(inc.input_names), prefix=f"{p}_",
                                  real=f"{p}_real", real_header=f"{p}.h"))
    return files


def export_c(out_dir: str | Path, *, fmus_dir: str | Path, model: str, design: str,
             step_size: float | None = None) -> Path:
    """Write the C library of `<fmus_dir>/<model>_<design>_controller.json` into `out_dir`.

    Parameters
    ----------
    out_dir : path
        The library's folder (created; files of the same names replaced, all or none).
    fmus_dir, model, design
        Where the controller comes from: `<model>_<design>_controller.json` in `fmus_dir`.
    step_size : float, optional
        h, fixed at export (default: the controller FMU's default experiment step, else 1 ms).

    Returns
    -------
    The folder. Raises ExportError (an LpvFmuError) on bad input, writing nothing.
    """
    fmus_dir, out_dir = Path(fmus_dir), Path(out_dir)
    try:
        check_output_folder(out_dir)
    except LpvFmuError as exc:
        raise ExportOptionError("out_dir", str(exc)) from None
    json_path = fmus_dir / f"{model}_{design}_controller.json"
    if not json_path.is_file():
        raise ExportError(f"{json_path}: not found; the C export reads the controller JSON written by "
                          f"'lpvfmu generate' or 'lpvfmu synthesize' (--fmus names their folder)")
    _, realized = load_controller_json(json_path)
    reason = class_of(realized).export_refusal("c")
    if reason:
        raise ExportError(f"{json_path}: {reason}")
    limits = actuator_limits_from_json(json.loads(json_path.read_text()), str(json_path))
    if realized.incremental.design.name != design:
        raise ExportError(f"{json_path}: holds the design '{realized.incremental.design.name}', not '{design}'")
    record = json.loads(json_path.read_text())
    source = record.get("source")
    outputs = (record.get("model_definition") or {}).get("outputs") or {}
    measured_only = tuple(y for y, o in outputs.items() if isinstance(o, dict)
                          and o.get("tracked", True) is False)
    if source:
        source = Path(str(source)).name       # no path of the build machine in the sources
    h = step_size if step_size is not None else default_step_size(fmus_dir, model, design)
    files = class_of(realized).c_library(realized, model=model, step_size=h, source=source,
                                         json_name=json_path.name, limits=limits,
                                         measured_only=measured_only)
    with staged_folder(out_dir) as staging:
        for name, text in files.items():
            (staging / name).write_text(text)
    return out_dir
