"""One closed-loop run: co-simulation of the FMUs, the reference simulations, the comparisons,
and trajectory.csv + report.json of the run.
"""

from __future__ import annotations

import hashlib
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..designs import class_of
from ..errors import IncompleteSimulation, RunOptionError, SimulationError
from ..files import check_output_folder, staged_folder, write_json
from ..interop.engine_c import check_engine
from ..interop.engine_c import cosimulate as compiled_cosimulate
from ..model.names import reference_input_name
from ..model.plant import Plant
from ..sim.closed_loop import check_controller_record, closed_loop_connections
from ..sim.fmi import inspect_fmu
from ..sim.master import cosimulate
from ..sim.options import RunOptions
from ..sim.plan import DEFAULT_MODE
from ..sim.results import CoSimResult
from ..sim.signals import Signal, parse_signal
from ..synthesis.realization import RealizedController
from .metrics import closed_loop_metrics, step_of, transient
from .reference import compare
from .reference_injection import references_for
from .reference_sampled import NO_CONTINUOUS
from .scenario import WINDOW, WINDOW_FRACTION, WOUND_UP_FACTOR

#: the reference of a measured-only output in the reference simulations (it has no input)
ZERO_SIGNAL = parse_signal(0.0)


def trajectory_columns(result: CoSimResult, signal_keys) -> dict[str, str]:
    """CSV header (the model's names) -> recorded key. Order: the signals (r, d_in), the
    plant's outputs (y first, then the states), the controller's outputs (u, rho)."""
    signal_keys = [k for k in signal_keys if k in result.values]
    plant_out = [k for k in result.values if k.startswith("plant.") and k not in signal_keys]
    ctrl_out = [k for k in result.values if k.startswith("controller.") and k not in signal_keys]
    signal_keys = sorted(signal_keys, key=lambda k: not k.startswith("controller."))
    cols: dict[str, str] = {}
    for k in signal_keys + plant_out + ctrl_out:
        name = k.split(".", 1)[1]
        cols[name if name not in cols else k.replace(".", "_")] = k
    return cols


def run_closed_loop(plant_fmu: Path, controller_fmu: Path, out_dir: Path, *,
                    reference, disturbance, options: RunOptions, plant: Plant | None = None,
                    controller: RealizedController | None = None,
                    progress: bool | None = None, continuous: bool = True,
                    extra: Mapping | None = None, deviation_note: str | None = None,
                    window: float = WINDOW, wiring=None,
                    engine: str = "fmpy", transient_bound: float | None = None) -> tuple[dict, CoSimResult]:
    """Co-simulate, compare with the references (when plant and controller are given), write
    out_dir/trajectory.csv and out_dir/report.json; returns (report, result). On a co-simulation
    failure the partial trajectory and a report with "complete": false are written and the
    SimulationError is raised.

    `reference`: one signal (Signal, description or number) for every reference input of the
    controller, or a sequence of them, one per measured output of `plant` (in its order; the
    controller's inputs are `r` for one output, `r_<output>` for several); `disturbance`: one
    signal for every disturbance input of the plant FMU, or one per `plant.disturbances`.
    `window`: the last seconds over which max |e| and peak-to-peak e are measured. `options`:
    the run's horizon, step and mode (validated where they were built); `wiring`: the loop's
    `closed_loop_connections` when the caller has them already.
    `engine`: 'fmpy' (the master of sim/master.py, the reference) or 'c' (the compiled engine,
    interop/engine_c.py: the same trajectory, bit for bit). `transient_bound`: the model's
    `max_excursion` of the verdict in words, report["transient"] (`metrics.transient`; an
    experiment's judge decides it again with its plan).

    The two files are written together, when everything is computed (`_write_run`): an error
    before the first step, or Ctrl-C at any time, leaves `out_dir` as it was; the report holds
    the SHA-256 of its trajectory ("trajectory_sha256")."""
    out_dir = Path(out_dir)
    stop_time, step_size, mode = options.stop_time, options.step_size, options.mode
    fmpy = check_engine(engine) == "fmpy"
    # argument errors before anything is written; every signal parsed here, once
    reference, disturbance = _parsed(reference, "reference"), _parsed(disturbance, "disturbance")
    h = None if controller is None else class_of(controller).step_size(controller)
    if h is not None and abs(step_size - h) > 1e-9 * h:
        raise RunOptionError("step_size", f"the controller was synthesized for the sampled-data "
                             f"loop at h = {h:g} s and runs at that step only", f"{step_size:g}")
    check_output_folder(out_dir)
    conns, ref_names, dist_names = wiring or closed_loop_connections(plant_fmu, controller_fmu)
    ref_sigs = _signals_by_input(reference, ref_names, _reference_inputs(plant), "reference")
    dist_sigs = _signals_by_input(disturbance, dist_names,
                                  [d.name for d in plant.disturbances] if plant else None,
                                  "disturbance")
    report: dict = {
        "complete": False, "error": None, "plant_fmu": str(plant_fmu),
        "controller_fmu": str(controller_fmu), "mode": mode, "engine": engine,
        "step_size": step_size, "stop_time": stop_time,
        "reference_signal": _descriptions(reference, ref_sigs),
        "disturbance_signal": _descriptions(disturbance, dist_sigs), **dict(extra or {})}
    refs = [f"controller.{n}" for n in ref_names]
    ys = [src for src, dst in conns if src.startswith("plant.")]
    us = [src for src, dst in conns if src.startswith("controller.")]
    signal_keys = refs + [f"plant.{n}" for n in dist_names]
    signals = {f"controller.{n}": ref_sigs[n] for n in ref_names}
    signals.update({f"plant.{n}": dist_sigs[n] for n in dist_names})
    t0 = _time.perf_counter()
    try:
        fmus = {"plant": plant_fmu, "controller": controller_fmu}
        if fmpy:
            result = cosimulate(fmus, conns, options, signals=signals, progress=progress)
        else:       # the compiled engine's API takes the loose options (the same RunOptions rule)
            result = compiled_cosimulate(fmus, conns, stop_time=stop_time, step_size=step_size,
                                         signals=signals, mode=mode, progress=progress)
    except IncompleteSimulation as exc:
        report.update(_run_info(exc.partial, error=str(exc)))
        _write_run(out_dir, exc.partial, report, signal_keys)
        raise
    # a SimulationError before the first step (an FMU that does not load, an algebraic loop)
    # propagates with nothing written: there is no trajectory to report on
    report["wall_time"] = {"cosimulation": _time.perf_counter() - t0}
    report.update(_run_info(result, error=None))
    # raw scheduling values: the controller's outputs other than its control inputs
    # (rho_clipped is a counter, read at the end)
    # (and the control inputs before the actuator limits, <u>_unsat, of a model with limits)
    unsat = [f"{k}_unsat" for k in us if f"{k}_unsat" in result.values]
    rhos = [k for k in result.values if k.startswith("controller.") and k not in us
            and k not in signal_keys and k not in unsat]
    lower = upper = None
    if controller is not None:
        lower, upper = controller.incremental.lower, controller.incremental.upper
    # each measured output with its reference, in the order the controller reads them
    y_names = [k.split(".", 1)[1] for k in ys]
    # the tracked outputs: those with a reference input (a measured-only output has none)
    tracked = [(y, reference_input_name(y, len(y_names))) for y in y_names
               if reference_input_name(y, len(y_names)) in ref_names]
    r_names = [r for _, r in tracked]
    if not tracked or len(r_names) != len(ref_names):
        raise SimulationError(f"the controller's reference inputs {', '.join(ref_names)} are "
                              f"not one per tracked output of {', '.join(y_names)}")
    report["metrics"] = _metrics_of(result, [f"controller.{r}" for r in r_names],
                                    [f"plant.{y}" for y, _ in tracked], us, rhos,
                                    [ref_sigs[r] for r in r_names], lower, upper, window)
    wound = None
    if unsat:
        report["metrics"]["time_saturated"] = time_saturated(result, us)
        report["metrics"]["max_abs_u_unsat"] = float(max(np.max(np.abs(result[k])) for k in unsat))
        if plant is not None:
            wound = wound_up(result, us, plant)
    report["transient"] = transient(report["metrics"], transient_bound)
    if plant is not None and controller is not None:
        # one reference per measured output, 0 for a measured-only one (e = -y: what the
        # controller reads for it)
        n_y = len(plant.outputs)
        ref_list = [ref_sigs[reference_input_name(o.name, n_y)] if o.tracked else ZERO_SIGNAL
                    for o in plant.outputs]
        dist_list = [dist_sigs[d.name] for d in plant.disturbances]
        t1 = _time.perf_counter()
        # its class's references (a --sampled controller has no continuous one)
        sampled_data_reference, continuous_reference = references_for(controller)
        cont = None
        try:
            sampled = sampled_data_reference(plant, controller, reference=ref_list,
                                             disturbance=dist_list, stop_time=stop_time,
                                             step_size=step_size, timing=mode)
        except SimulationError as exc:
            # the reference's own failure (its plant integration gave up on a loop that ran
            # away): reported with the reason; the run has no sampled-data check then
            sampled = None
            report["sampled_data_reference_note"] = \
                f"failed: {str(exc).removeprefix('sampled-data reference: ')}"
        report["wall_time"]["sampled_data_reference"] = _time.perf_counter() - t1
        report["deviation"] = ({"sampled_data": compare(result, sampled).to_dict()}
                               if sampled is not None else {})
        if continuous and continuous_reference is None:       # a --sampled controller
            report["continuous_reference_note"] = NO_CONTINUOUS
        elif continuous:
            t2 = _time.perf_counter()
            try:
                cont = continuous_reference(plant, controller, reference=ref_list,
                                            disturbance=dist_list, stop_time=stop_time,
                                            t_eval=result.time)
            except SimulationError as exc:
                # the reference's own failure (a loop held at an actuator limit switches without
                # end; a stiff loop past the solver's budget): reported, not the FMUs' failure
                cont = None
                report["continuous_reference_note"] = \
                    f"failed: {str(exc).removeprefix('continuous reference: ')}"
            report["wall_time"]["continuous_reference"] = _time.perf_counter() - t2
            if cont is not None:
                report["deviation"]["continuous"] = compare(result, cont).to_dict()
                report["continuous_reference"] = {k: v for k, v in cont.stats.items()}
        if wound is not None:       # the comparisons as checked: before the wind-up
            report["wound_up"] = wound
            report["deviation_checked_until"] = {
                kind: compare(result, ref, until=wound["time"]).to_dict()
                for kind, ref in (("sampled_data", sampled), ("continuous", cont)) if ref is not None}
    else:
        report["deviation"] = None
        report["deviation_note"] = deviation_note or ("no reference simulations: no "
                                                      "model/controller JSON for the FMUs")
    _write_run(out_dir, result, report, signal_keys)
    return report, result


def time_saturated(result: CoSimResult, us: Sequence[str]) -> float:
    """Seconds during which some control input is held at its actuator limit (u != u_unsat over
    the step that starts at the sample): the bound of the guarantee does not hold then."""
    if len(result.time) < 2:
        return 0.0
    saturated = np.zeros(len(result.time), dtype=bool)
    for k in us:
        if f"{k}_unsat" in result.values:
            saturated |= result[k] != result[f"{k}_unsat"]
    return float(np.sum(np.diff(result.time)[saturated[:-1]]))


def wound_up(result: CoSimResult, us: Sequence[str], plant: Plant) -> dict | None:
    """The first sample at which some control input's unsaturated value exceeds
    WOUND_UP_FACTOR times its actuator limit's size ({"time", "input", "u_unsat"}), else None."""
    first = None
    for k in us:
        name = k.split(".", 1)[1]
        lim = plant.input_limits.get(name)
        if lim is None or f"{k}_unsat" not in result.values:
            continue
        size = max([abs(v) for v in (lim.min, lim.max) if np.isfinite(v)] + [1.0])
        over = np.nonzero(np.abs(result[f"{k}_unsat"]) > WOUND_UP_FACTOR * size)[0]
        if len(over) and (first is None or result.time[over[0]] < first["time"]):
            first = {"time": float(result.time[over[0]]), "input": name,
                     "u_unsat": float(result[f"{k}_unsat"][over[0]])}
    return first


def _reference_inputs(plant: Plant | None) -> list[str] | None:
    if plant is None:
        return None
    names = [o.name for o in plant.outputs]
    return [reference_input_name(o.name, len(names)) for o in plant.outputs if o.tracked]


def _parsed(given, what: str) -> Signal | tuple[Signal, ...]:
    """One signal (a Signal, description or number) or a sequence of them, parsed."""
    if isinstance(given, (list, tuple)):
        return tuple(parse_signal(s, name=f"{what} {k}") for k, s in enumerate(given))
    return parse_signal(given, name=what)


def _signals_by_input(given: Signal | tuple[Signal, ...], fmu_inputs: Sequence[str],
                      model_inputs: Sequence[str] | None, what: str) -> dict[str, Signal]:
    """FMU input -> Signal: one signal for all, or a sequence in the model's order."""
    if isinstance(given, Signal):
        return {n: given for n in fmu_inputs}
    if model_inputs is None:
        raise SimulationError(f"{what}: one signal per input needs the model (give plant=)")
    if len(given) != len(model_inputs):
        raise SimulationError(f"{what}: {len(given)} signals given, the model has "
                              f"{len(model_inputs)} ({', '.join(model_inputs) or 'none'})")
    if sorted(model_inputs) != sorted(fmu_inputs):
        raise SimulationError(f"{what}: the FMUs' inputs {', '.join(fmu_inputs) or '-'} are not "
                              f"the model's {', '.join(model_inputs) or '-'}")
    return dict(zip(model_inputs, given))


def _descriptions(given: Signal | tuple[Signal, ...], sigs: Mapping[str, Signal]) -> str | list[str]:
    """The report's signal description: one string for one input or one signal for all,
    else one per input."""
    if isinstance(given, Signal):
        return given.description
    if len(sigs) != 1:
        return [s.description for s in sigs.values()]
    return next(iter(sigs.values())).description


def _metrics_of(result: CoSimResult, refs, ys, us, rhos, ref_sigs: Sequence[Signal], lower,
                upper, window: float) -> dict:
    col = (lambda keys: np.column_stack([result[k] for k in keys]) if keys
           else np.zeros((len(result.time), 0)))
    if lower is None:
        lower, upper = np.full(len(rhos), -np.inf), np.full(len(rhos), np.inf)
    steps = [step_of(s) for s in ref_sigs]
    m = closed_loop_metrics(result.time, col(refs), col(ys), col(us), col(rhos),
                            lower=lower, upper=upper,
                            step=steps[0] if len(steps) == 1 else steps, window=window,
                            output_names=[k.split(".", 1)[1] for k in ys],
                            rho_names=[k.split(".", 1)[1] for k in rhos])
    clipped = {k: v for k, v in result.final.items() if k.endswith("rho_clipped")}
    if clipped:
        m["rho_clipped_steps"] = int(max(clipped.values()))
    return m


def _run_info(result: CoSimResult, *, error: str | None) -> dict:
    return {"complete": result.complete and error is None, "error": error,
            "fmi_versions": dict(result.fmi_versions), "steps_done": result.steps_done,
            "recorded_points": len(result.time),
            "final_time": float(result.time[-1]) if len(result.time) else None,
            "fmu_counters": dict(result.final),
            "fmu_log": {k: list(v) for k, v in result.log.items() if v}}


def _write_run(out_dir: Path, result: CoSimResult, report: dict, signal_keys) -> None:
    """trajectory.csv and report.json of one run, moved into `out_dir` together."""
    with staged_folder(out_dir) as stage:
        result.to_csv(stage / "trajectory.csv", trajectory_columns(result, signal_keys))
        report["trajectory_sha256"] = hashlib.sha256(
            (stage / "trajectory.csv").read_bytes()).hexdigest()
        write_json(stage / "report.json", report)


def _plant_of_controller(controller_json: Path, data: dict, model: str | Path | None) -> Plant:
    """The model for the reference simulations: the one the controller JSON names. An explicit
    `model` must be it (name and Plant.sha256); without one, the built-in model, the model the
    JSON holds (model_definition, checked against its model_sha256) or the JSON's source
    file, looked up by its name beside the JSON and then in the current folder (the JSON
    records the file's name only)."""
    from ..errors import ModelError
    from ..model import BUILTIN_MODEL_NAME, builtin_model, load_model, model_from_dict
    named, source = data.get("model"), data.get("source") or ""
    sha = data.get("model_sha256")
    if not isinstance(named, str) or not isinstance(source, str):
        raise SimulationError(f"{controller_json}: not a controller JSON of lpvfmu (no model name)")

    def same(plant: Plant) -> bool:
        return plant.name == named and (not sha or plant.sha256 == sha)

    plant = None
    if model is not None:
        plant = load_model(model)
        if plant.name != named:
            raise RunOptionError("model", f"the model '{plant.name}', but "
                                          f"{controller_json.name} was synthesized for '{named}'",
                                 str(model))
        if not same(plant):
            raise RunOptionError("model", f"differs from the model '{named}' that "
                                          f"{controller_json.name} was synthesized from (sha256 "
                                          f"{plant.sha256[:12]}, the JSON records {str(sha)[:12]}): "
                                          f"the file changed since", str(model))
    elif source.startswith("<builtin:") and named == BUILTIN_MODEL_NAME:
        plant = builtin_model()
    if plant is None and model is None and isinstance(data.get("model_definition"), dict):
        definition = dict(data["model_definition"])
        if isinstance(data.get("model_experiment"), dict):     # not part of the identity
            definition["experiment"] = data["model_experiment"]
        try:
            held = model_from_dict(definition, f"{controller_json}: model_definition")
        except ModelError:
            held = None
        plant = held if held is not None and same(held) and sha else None
    if plant is None and model is None and source and not source.startswith("<"):
        for candidate in (controller_json.parent / source, Path(source)):
            if candidate.is_file():
                found = load_model(candidate)
                if same(found):
                    plant = found
                    break
    if plant is None:
        raise RunOptionError("model", f"{controller_json.name} was synthesized for the model "
                                      f"'{named}' ({source or 'no source recorded'}), not found "
                                      f"beside it or here: give its model file")
    # the same name is not enough: the controller's signals must be the model's
    inputs, outputs = data.get("inputs"), data.get("outputs")
    if inputs != [o.name for o in plant.outputs] or outputs != [v.name for v in plant.inputs]:
        raise SimulationError(
            f"{controller_json.name} does not fit the model '{plant.name}' ({plant.source}): "
            f"controller inputs {inputs} / outputs {outputs}, but the model's measured outputs "
            f"are {[o.name for o in plant.outputs]} and its control inputs "
            f"{[v.name for v in plant.inputs]}")
    return plant


def simulate(plant_fmu: str | Path, controller_fmu: str | Path, out_dir: str | Path, *,
             reference: Signal | str | float | Mapping | None = None,
             disturbance: Signal | str | float | Mapping | None = None,
             stop_time: float | None = None, step_size: float | None = None,
             mode: str = DEFAULT_MODE, options: RunOptions | None = None,
             model: str | Path | None = None, progress: bool | None = None,
             engine: str = "fmpy", case: str | None = None) -> dict:
    """Co-simulate a plant FMU and a controller FMU in closed loop; write
    out_dir/trajectory.csv and out_dir/report.json and return the report.

    The reference simulations need the controller's synthesis result, the JSON that `generate`
    writes beside the controller FMU (<stem>.json), and the model it names (see
    `_plant_of_controller`); without the JSON they are skipped (the report says so).

    Parameters
    ----------
    plant_fmu, controller_fmu : path
        The generated FMUs (their roles are checked from their variables).
    reference, disturbance : Signal or str or float or mapping, optional
        Signals (`generator.sim.signals.parse_signal`): one for every controller reference
        input / plant disturbance input, or a mapping {measured output or disturbance name:
        signal} for some of them. What is not given comes from `case` of the experiment the
        controller's model declares (its `[experiment]`, else its default experiment).
    stop_time, step_size : float, optional
        Horizon and communication step (s); default: the model's experiment's.
    mode : {'gauss-seidel', 'jacobi'}
        Exchange mode of the master (`generator.sim.plan.EXCHANGE_MODES`).
    options : RunOptions, optional
        The three above as one validated object (then they are not given).
    model : path, optional
        The model file of the controller (must be the one its JSON names).
    engine : {'fmpy', 'c'}
        The co-simulation engine: the fmpy master (the reference) or the compiled one.
    case : str, optional
        The case of the model's experiment the signals not given come from (default: its
        first). `simulate_experiment` runs every case.

    Raises
    ------
    SimulationError
        An LpvFmuError, for bad input.
    IncompleteSimulation
        When an FMU fails mid-run (the partial trajectory and a report saying so are written).
    """
    loaded = _load_pair(plant_fmu, controller_fmu, model)
    needs_plan = (reference is None or disturbance is None or isinstance(reference, Mapping)
                  or isinstance(disturbance, Mapping) or options is None and
                  (stop_time is None or step_size is None))
    run_case, run_options = None, options
    if needs_plan:
        plan = _plan_of(loaded, stop_time, step_size, mode, options)
        run_case = _case_of(plan, case)
        run_options = options or plan.options
    elif options is None:
        run_options = RunOptions(stop_time=stop_time, step_size=step_size, mode=mode)
    return _run_loaded(loaded, out_dir, reference, disturbance, run_options, run_case,
                       progress=progress, engine=engine)


def simulate_experiment(plant_fmu: str | Path, controller_fmu: str | Path, out_dir: str | Path, *,
                        case: str | None = None, stop_time: float | None = None,
                        step_size: float | None = None, mode: str = DEFAULT_MODE,
                        model: str | Path | None = None, progress: bool | None = None,
                        engine: str = "fmpy") -> dict[str, dict]:
    """The experiment the controller's model declares (every case, or `case`), each case
    into out_dir/<case>/ (trajectory.csv, report.json, as `simulate`); `stop_time` /
    `step_size` override the experiment's. Returns {case: report}."""
    loaded = _load_pair(plant_fmu, controller_fmu, model)
    plan = _plan_of(loaded, stop_time, step_size, mode, None)
    cases = [_case_of(plan, case)] if case is not None else list(plan.cases)
    return {c.name: _run_loaded(loaded, Path(out_dir) / c.name, None, None, plan.options, c,
                                progress=progress, engine=engine)
            for c in cases}


@dataclass(frozen=True, eq=False)
class _Pair:
    """Two FMUs of a loop, their wiring, and the controller's model and synthesis result (None
    without the controller JSON: `note` says so)."""

    plant_fmu: Path
    controller_fmu: Path
    json_path: Path
    wiring: tuple
    plant: Plant | None
    controller: RealizedController | None
    note: str | None


def _load_pair(plant_fmu, controller_fmu, model) -> _Pair:
    import json as _json

    from ..interop.controller_json import controller_from_json

    plant_fmu, ctrl_fmu = Path(plant_fmu), Path(controller_fmu)
    json_path = ctrl_fmu.with_suffix(".json")
    plant = controller = note = None
    wiring = closed_loop_connections(plant_fmu, ctrl_fmu)     # both FMUs readable and wired
    if json_path.is_file():
        try:
            data = _json.loads(json_path.read_text())
        except (OSError, ValueError) as exc:
            raise SimulationError(f"{json_path}: not a controller JSON ({exc})") from None
        if not isinstance(data, dict):
            raise SimulationError(f"{json_path}: not a controller JSON (expected an object)")
        check_controller_record(inspect_fmu(ctrl_fmu, "controller"), data, json_path)
        plant = _plant_of_controller(json_path, data, model)
        _, controller = controller_from_json(data, str(json_path))
    elif model is not None:
        raise RunOptionError("model", f"the reference simulations also need the controller "
                                      f"JSON {json_path.name} beside the controller FMU, which "
                                      f"is missing", str(model))
    else:
        note = (f"no controller JSON {json_path.name} beside the controller FMU: "
                f"references skipped")
    return _Pair(plant_fmu, ctrl_fmu, json_path, wiring, plant, controller, note)


def _plan_of(loaded: _Pair, stop_time, step_size, mode, options):
    """The experiment of the controller's model, with the given horizon and step."""
    from .cases import experiment_plan
    if loaded.plant is None:
        raise RunOptionError("reference", f"without the controller JSON "
                             f"{loaded.json_path.name} beside the controller FMU its model, and "
                             f"so its experiment, is unknown: give the reference, the "
                             f"disturbance, the stop time and the step size")
    if options is not None:
        stop_time, step_size, mode = options.stop_time, options.step_size, options.mode
    return experiment_plan(loaded.plant, stop_time=stop_time, step_size=step_size, mode=mode)


def _case_of(plan, name: str | None):
    if name is None:
        return plan.cases[0]
    for c in plan.cases:
        if c.name == name:
            return c
    raise RunOptionError("case", f"no case '{name}' in the model's experiment (its cases: "
                                 f"{', '.join(c.name for c in plan.cases)})", name)


def _per_name(given, names: Sequence[str], defaults: Sequence[Signal] | None, what: str,
              field: str):
    """The signal(s) of a run: `given` as is, or a mapping {name: signal} over `names` with
    the rest from `defaults` (the case's), or the defaults when nothing is given."""
    if given is None:
        return tuple(defaults) if defaults is not None else None
    if not isinstance(given, Mapping):
        return given
    unknown = [k for k in given if k not in names]
    if unknown:
        raise RunOptionError(field, f"no {what} '{unknown[0]}' in the model (its {what}s: "
                                    f"{', '.join(names) or 'none'})", str(unknown[0]))
    return tuple(parse_signal(given[n], name=f"{field} {n}") if n in given else defaults[k]
                 for k, n in enumerate(names))


def _run_loaded(loaded: _Pair, out_dir, reference, disturbance, options: RunOptions, case,
                *, progress, engine) -> dict:
    plant = loaded.plant
    if plant is not None:
        # one reference per tracked output (a measured-only output has none)
        reference = _per_name(reference, [o.name for o in plant.outputs if o.tracked],
                              case.reference if case else None, "tracked output", "reference")
        disturbance = _per_name(disturbance, [d.name for d in plant.disturbances],
                                case.disturbance if case else None, "disturbance", "disturbance")
    if reference is None or disturbance is None or isinstance(reference, Mapping) \
            or isinstance(disturbance, Mapping):
        raise RunOptionError("reference", "per-output signals and the model's experiment need "
                                          "the controller JSON beside the controller FMU")
    reference, disturbance = _parsed(reference, "reference"), _parsed(disturbance, "disturbance")
    extra = {"controller_json": str(loaded.json_path) if loaded.controller else None}
    if case is not None:
        extra["case"] = case.name
    report, _ = run_closed_loop(
        loaded.plant_fmu, loaded.controller_fmu, Path(out_dir), reference=reference,
        disturbance=disturbance, options=options, plant=plant, controller=loaded.controller,
        progress=progress, wiring=loaded.wiring, engine=engine, extra=extra,
        deviation_note=loaded.note, window=options.stop_time * WINDOW_FRACTION, transient_bound=(
            plant.experiment.max_excursion if plant is not None and plant.experiment else None))
    return report
