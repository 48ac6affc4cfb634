"""Faulty controller FMUs made from a generated one: the generated C source patched before it is
compiled, so that doStep loops forever or crashes from a given time on (the faults a campaign's
watchdog and crash handling must survive)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

#: the line of fmu_do_step (templates/common/fmi_common.c.j2) after which the fault is planted
_ANCHOR = "    time = model_time(inst->data);\n"
_FAULTS = {
    "loop": "{ volatile int spin = 1; while (spin) { } }",
    "crash": "{ volatile double *nowhere = NULL; *nowhere = time; }",
}


def faulty_controller_fmu(controller, plant, out_path: Path, fault: str, *, at: float = 0.5,
                          fmi_version: int = 2, claim: Path | None = None) -> Path:
    """Build the controller FMU of `controller` whose doStep `fault`s ('loop' or 'crash') from
    t >= at. With `claim` (a file that exists), only the run that renames it away first
    faults: exactly one run of a whole campaign, whichever worker runs it."""
    from generator.fmu.build import build_fmu
    from generator.fmu.controller_sources import generate_controller_sources

    sources = generate_controller_sources(controller, plant, fmi_version)
    files = dict(sources.files)
    name = next(k for k, text in files.items() if _ANCHOR in text)
    condition = f"time >= {at!r}"
    if claim is not None:
        path = str(claim).replace("\\", "/")
        condition += f' && rename("{path}", "{path}.taken") == 0'
    files[name] = files[name].replace(
        _ANCHOR, _ANCHOR + f"    if ({condition}) {_FAULTS[fault]}\n", 1)
    if claim is not None and "#include <stdio.h>" not in files[name]:
        files[name] = "#include <stdio.h>\n" + files[name]
    return build_fmu(dataclasses.replace(sources, files=files), Path(out_path))
