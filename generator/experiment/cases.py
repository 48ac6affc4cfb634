"""The runs of a model's experiment: its `[experiment]` table (or the default one) as signals.

`experiment_plan(plant)` parses every signal of the table (a text that does not parse is a
ModelError naming the field and line) and, for a model without the table, builds the default
experiment: a step of `DEFAULT_STEP_FRACTION` of the range of each measured output inside which
every scheduling variable of every design stays in its range P, no disturbance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sympy as sp

from ..errors import LpvFmuError, ModelError, RunOptionError
from ..model.experiment import DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME, NOMINAL_CASE, SignalSpec
from ..model.loader import field_error
from ..model.plant import Plant
from ..sim.options import RunOptions
from ..sim.plan import DEFAULT_MODE
from ..sim.signals import Signal, parse_signal
from .scenario import DEFAULT_STEP_AT, DEFAULT_STEP_FRACTION


@dataclass(frozen=True, eq=False)
class RunCase:
    """One case: a reference per measured output, a disturbance per disturbance input (in the
    model's order)."""

    name: str
    reference: tuple[Signal, ...]
    disturbance: tuple[Signal, ...]


@dataclass(frozen=True, eq=False)
class ExperimentPlan:
    """What `generate` runs for every design: the cases, each run with `options` (horizon,
    step, exchange mode). `declared`: from the model's [experiment] (else the default);
    `note`: how the default was chosen (printed by the CLI); `max_excursion`: the model's
    bound on the peak |e| after a reference change (None: runner.transient's default)."""

    options: RunOptions
    cases: tuple[RunCase, ...]
    declared: bool
    note: str | None = None
    max_excursion: float | None = None

    @property
    def stop_time(self) -> float:
        return self.options.stop_time

    @property
    def step_size(self) -> float:
        return self.options.step_size


def experiment_plan(plant: Plant, *, stop_time: float | None = None,
                    step_size: float | None = None, mode: str = DEFAULT_MODE) -> ExperimentPlan:
    """The experiment of `plant`, its signals parsed and its `RunOptions` built (the API edge
    of `generate`'s runs); `stop_time` / `step_size` override the model's. Raises ModelError (a
    signal or a horizon of the model file that does not fit, naming its field and line) or
    RunOptionError (bad overrides, naming the keyword), both before anything runs."""
    exp = plant.experiment
    if exp is None:
        options = _run_options(plant, stop_time, step_size, mode, DEFAULT_STOP_TIME, DEFAULT_STEP_SIZE)
        case, note = default_case(plant, options.stop_time)
        return ExperimentPlan(options, (case,), declared=False, note=note)
    options = _run_options(plant, stop_time, step_size, mode, exp.stop_time, exp.step_size)
    base = _model_folder(plant)
    cases = tuple(RunCase(c.name, tuple(_parse(plant, s, base) for s in c.reference),
                          tuple(_parse(plant, s, base) for s in c.disturbance))
                  for c in exp.cases)
    return ExperimentPlan(options, cases, declared=True, max_excursion=exp.max_excursion)


def _run_options(plant: Plant, stop_time, step_size, mode, model_stop, model_step) -> RunOptions:
    """The runs' options. With an override, an error names the keyword (the user's input);
    without, the model's own horizon and step that break the rule of a run are the model
    file's error (its [experiment] table)."""
    try:
        return RunOptions(stop_time=model_stop if stop_time is None else stop_time,
                          step_size=model_step if step_size is None else step_size, mode=mode)
    except RunOptionError as exc:
        if plant.experiment is None or stop_time is not None or step_size is not None \
                or exc.field not in ("stop_time", "step_size"):
            raise
        # the model file's own horizon and step break the rule: name the file, field and line
        raise field_error(plant, f"experiment.{exc.field}", exc.detail) from None


def _model_folder(plant: Plant) -> Path | None:
    source = Path(plant.source)
    return source.parent if plant.source and source.is_file() else None


def _parse(plant: Plant, spec: SignalSpec, base: Path | None) -> Signal:
    label = "<signal>"
    try:
        return parse_signal(_csv_relative_to(spec.text, base), name=label)
    except LpvFmuError as exc:
        message = str(exc).removeprefix(f"{label}: ")
        raise ModelError(message, source=plant.source, field=spec.field, line=spec.line) from None


def _csv_relative_to(text: str, base: Path | None) -> str:
    """A CSV signal's relative path made relative to the model file's folder (the forms
    `csv:PATH[:linear|:hold]` and `PATH.csv[:linear|:hold]` of `parse_signal`)."""
    if base is None:
        return text
    body, suffix = text.strip(), ""
    for option in (":linear", ":hold"):
        if body.endswith(option):
            body, suffix = body[: -len(option)], option
    prefix = "csv:" if body.startswith("csv:") else ""
    if not prefix and not body.lower().endswith(".csv"):
        return text
    path = Path(body[len(prefix):])
    return text if path.is_absolute() else f"{prefix}{base / path}{suffix}"


# ------------------------------------------------------------------------------------------
# the default experiment
# ------------------------------------------------------------------------------------------

#: how far (in the output's units) the search for the edge of an output's range looks
_SEARCH_LIMIT = 1e6


def output_ranges(plant: Plant) -> list[tuple[float | None, float | None] | None]:
    """Per measured output, the interval around its start value y0 (the other outputs at
    theirs) in which every scheduling variable of every design lies in its range P: the
    outputs the controllers are scheduled for. An end is None where the maps do not bound the
    output on that side (e.g. rho = sin(y) on [-1, 1]); the entry is None when y0 itself is
    outside."""
    y_syms = list(plant.y)
    subs_x = {plant.symbol(s.name): s.start for s in plant.states}
    y0 = np.array([float(plant.h2[i].subs(subs_x)) for i in range(len(y_syms))])
    checks = []
    for spec in plant.designs.values():
        for s in spec.scheduling:
            if not plant.numeric(s.map).free_symbols <= set(y_syms):
                continue    # a map of the control inputs (li2) does not bound y by itself
            fun = sp.lambdify(y_syms, plant.numeric(s.map), modules="numpy")
            checks.append((fun, s.lower, s.upper))

    def inside(points: np.ndarray) -> np.ndarray:
        ok = np.ones(len(points), bool)
        with np.errstate(all="ignore"):
            for fun, lo, hi in checks:
                v = np.broadcast_to(np.asarray(fun(*points.T), float), (len(points),))
                ok &= np.isfinite(v) & (v >= lo) & (v <= hi)
        return ok

    if not inside(y0[None, :])[0]:
        return [None] * len(y_syms)
    ts = np.concatenate([[0.0], np.geomspace(1e-9, _SEARCH_LIMIT, 4000)])
    ranges: list[tuple[float | None, float | None] | None] = []
    for i in range(len(y_syms)):
        ends: list[float | None] = []
        for direction in (-1.0, 1.0):
            def point(t, i=i, direction=direction):
                t = np.atleast_1d(t)
                p = np.tile(y0, (len(t), 1))
                p[:, i] += direction * t
                return p
            ok = inside(point(ts))
            if ok.all():
                ends.append(None)
                continue
            first_out = int(np.argmin(ok))
            lo, hi = ts[first_out - 1], ts[first_out]
            for _ in range(60):       # bisection: the edge to about 1e-18 relative
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if inside(point(mid))[0] else (lo, mid)
            ends.append(float(y0[i] + direction * lo))
        ranges.append((ends[0], ends[1]))
    return ranges


def default_case(plant: Plant, stop_time: float) -> tuple[RunCase, str]:
    """The default case of a model without [experiment] and the note that says what it is."""
    subs_x = {plant.symbol(s.name): s.start for s in plant.states}
    step_at = DEFAULT_STEP_AT * stop_time
    refs, parts = [], []
    for out, expr, rng in zip(plant.outputs, plant.h2, output_ranges(plant)):
        if not out.tracked:     # a measured-only output has no reference
            continue
        y0 = float(expr.subs(subs_x))
        if rng is None:
            height, why = 1.0, "a unit step: the start values put a scheduling variable outside P"
        elif None in rng:
            height, why = 1.0, "a unit step: the scheduling ranges do not bound this output"
        else:
            width = rng[1] - rng[0]
            height = float(f"{DEFAULT_STEP_FRACTION * width:.3g}")
            if y0 + height > rng[1]:     # towards the side with room
                height = -height
            why = (f"{DEFAULT_STEP_FRACTION * 100:g} % of [{rng[0]:.4g}, {rng[1]:.4g}], the "
                   f"range that keeps every scheduling variable in P")
        text = f"step:{y0:.10g}:{y0 + height:.10g}:{step_at:g}"
        refs.append(parse_signal(text, name=f"reference {out.name}"))
        parts.append(f"{out.name}: {text} ({why})")
    dists = tuple(parse_signal(0.0) for _ in plant.disturbances)
    note = (f"{plant.source}: no [experiment] table, so the default experiment runs: "
            + "; ".join(parts) + f"; no disturbance; {stop_time:g} s")
    return RunCase(NOMINAL_CASE, tuple(refs), dists), note
