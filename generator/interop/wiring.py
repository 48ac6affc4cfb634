"""The connections of an exported loop: signal source -> (controller r, plant d_in), plant ->
controller, controller -> plant, in the Gauss-Seidel order of the closed loop."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from ..errors import ExportError, LpvFmuError
from ..sim.closed_loop import closed_loop_connections
from ..sim.fmi import inspect_fmu
from .loop import CONTROLLER_INSTANCE, PLANT_INSTANCE, SIGNALS_INSTANCE, LoopFmus
from .signal_source import SignalChannel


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
