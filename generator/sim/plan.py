"""The exchange plan: in which order outputs are read and inputs set at each communication point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

from ..errors import SimulationError
from .fmi import FmuInfo

#: how outputs and inputs are exchanged at a communication point (sim/master.py); the first is
#: the default
EXCHANGE_MODES = ("gauss-seidel", "jacobi")
DEFAULT_MODE = EXCHANGE_MODES[0]


@dataclass(frozen=True)
class GetOutputs:
    instance: str
    names: tuple[str, ...]


@dataclass(frozen=True)
class SetInputs:
    instance: str
    names: tuple[str, ...]


def exchange_plan(components: Mapping[str, FmuInfo], sources: Mapping[str, str],
                  outputs: Mapping[str, Sequence[str]], mode: str,
                  fed: Sequence[str] = ()) -> list:
    """The ordered get/set operations of one exchange.

    sources: "inst.input" -> "inst.output" (connections); fed: inputs driven by external
    signals (always available); outputs: instance -> the Real outputs read every step. Gauss-Seidel: an output is read only once every input it depends
    on has been set from already-read outputs; inputs are set as late as possible (just before
    an output needs them, else at the end), which keeps the number of FMI calls small.
    """
    driven = set(sources) | set(fed)
    if mode == "jacobi":
        plan: list = [GetOutputs(n, tuple(outs)) for n, outs in outputs.items() if outs]
        for name, comp in components.items():
            ins = tuple(v.name for v in sorted(comp.variables.values(), key=lambda v: v.vr)
                        if v.causality == "input" and v.key in driven)
            if ins:
                plan.append(SetInputs(name, ins))
        return plan

    pending = {n: list(outs) for n, outs in outputs.items()}
    read: set[str] = set()
    set_inputs: set[str] = set()
    plan = []

    def available(inp: str) -> bool:
        src = sources.get(inp)
        return src is None or src in read

    while any(pending.values()):
        progressed = False
        for name, comp in components.items():
            ready = [o for o in pending[name]
                     if all(available(f"{name}.{i}") for i in comp.variables[o].depends_on)]
            if not ready:
                continue
            needed = sorted({i for o in ready for i in comp.variables[o].depends_on
                             if f"{name}.{i}" in driven and f"{name}.{i}" not in set_inputs},
                            key=lambda i: comp.variables[i].vr)
            if needed:
                plan.append(SetInputs(name, tuple(needed)))
                set_inputs.update(f"{name}.{i}" for i in needed)
            plan.append(GetOutputs(name, tuple(ready)))
            read.update(f"{name}.{o}" for o in ready)
            pending[name] = [o for o in pending[name] if o not in ready]
            progressed = True
        if not progressed:
            raise SimulationError("algebraic loop the Gauss-Seidel master cannot order: "
                                  + _find_cycle(components, sources, pending)
                                  + " (every output depends on an input fed by another)")
    for name, comp in components.items():
        rest = tuple(v.name for v in sorted(comp.variables.values(), key=lambda v: v.vr)
                     if v.causality == "input" and v.key in driven and v.key not in set_inputs)
        if rest:
            plan.append(SetInputs(name, rest))
    return plan


def _find_cycle(components, sources, pending) -> str:
    """A readable cycle among the outputs that could not be ordered."""
    # edge: output o -> output o2 when o feeds an input that o2 depends on
    blocked = {f"{n}.{o}" for n, outs in pending.items() for o in outs}
    succ: dict[str, list[str]] = {b: [] for b in blocked}
    via: dict[tuple[str, str], str] = {}
    for b in blocked:
        inst, name = b.split(".", 1)
        for i in components[inst].variables[name].depends_on:
            src = sources.get(f"{inst}.{i}")
            if src in blocked:
                succ[src].append(b)
                via[(src, b)] = f"{inst}.{i}"
    for start in sorted(blocked):
        path, seen = [start], {start}
        node = start
        while succ[node]:
            node = succ[node][0]
            if node in seen:
                cyc = path[path.index(node):] + [node]
                parts = []
                for a, b in zip(cyc, cyc[1:]):
                    parts += [a, via[(a, b)]]
                return " -> ".join(parts + [cyc[-1]])
            path.append(node)
            seen.add(node)
    return ", ".join(sorted(blocked))


def split_key(key: str, what: str) -> tuple[str, str]:
    inst, dot, name = key.partition(".")
    if not dot or not inst or not name:
        raise SimulationError(f"{what}: '{key}' is not of the form instance.variable")
    return inst, name
