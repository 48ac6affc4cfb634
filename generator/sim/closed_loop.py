"""The closed loop of a plant FMU and a controller FMU, connected by matching variable names.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

from ..errors import SimulationError
from .fmi import inspect_fmu
from .master import cosimulate
from .results import CoSimResult
from .signals import Signal, parse_signal


def closed_loop_connections(plant_fmu: str | Path, controller_fmu: str | Path
                            ) -> tuple[list[tuple[str, str]], list[str], list[str]]:
    """Connections by matching names: plant outputs -> controller inputs of the same name,
    controller outputs -> plant inputs of the same name. Returns (connections, the controller's
    unconnected inputs (the references), the plant's unconnected inputs (disturbances))."""
    plant = inspect_fmu(plant_fmu, "plant")
    ctrl = inspect_fmu(controller_fmu, "controller")
    p_in = [v.name for v in plant.variables.values() if v.causality == "input"]
    p_out = {v.name for v in plant.variables.values() if v.causality == "output"}
    c_in = [v.name for v in ctrl.variables.values() if v.causality == "input"]
    c_out = {v.name for v in ctrl.variables.values() if v.causality == "output"}
    conns = [(f"plant.{n}", f"controller.{n}") for n in c_in if n in p_out]
    conns += [(f"controller.{n}", f"plant.{n}") for n in p_in if n in c_out]
    if not any(d.startswith("plant.") for _, d in conns) or \
            not any(d.startswith("controller.") for _, d in conns):
        raise SimulationError(
            f"'{plant.path}' (plant) and '{ctrl.path}' (controller) do not form a loop: "
            f"controller outputs {', '.join(sorted(c_out)) or '-'} must feed plant inputs "
            f"{', '.join(p_in) or '-'} and plant outputs {', '.join(sorted(p_out)) or '-'} "
            f"controller inputs {', '.join(c_in) or '-'} (matched by name)")
    refs = [n for n in c_in if n not in p_out]
    dists = [n for n in p_in if n not in c_out]
    return conns, refs, dists


def simulate_closed_loop(plant_fmu: str | Path, controller_fmu: str | Path, *,
                         reference: Signal | str | float, disturbance: Signal | str | float = 0.0,
                         stop_time: float, step_size: float, mode: str = "gauss-seidel",
                         record_interval: float | None = None, progress: bool | None = None,
                         parameters: Mapping[str, float] | None = None) -> CoSimResult:
    """The plant FMU and the controller FMU in closed loop (names matched, see
    `closed_loop_connections`); `reference` drives every unconnected controller input (r),
    `disturbance` every unconnected plant input (d_in)."""
    conns, refs, dists = closed_loop_connections(plant_fmu, controller_fmu)
    signals: dict[str, Signal] = {}
    ref_sig = parse_signal(reference, name="reference")
    dist_sig = parse_signal(disturbance, name="disturbance")
    signals.update({f"controller.{n}": ref_sig for n in refs})
    signals.update({f"plant.{n}": dist_sig for n in dists})
    return cosimulate({"plant": plant_fmu, "controller": controller_fmu}, conns,
                      stop_time=stop_time, step_size=step_size, signals=signals, mode=mode,
                      record_interval=record_interval, progress=progress,
                      parameters=parameters)
