"""One closed-loop run: co-simulation of the FMUs, the reference simulations, the comparisons,
and trajectory.csv + report.json of the run.
"""

from __future__ import annotations

import json
import math
import time as _time
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import LpvFmuError, SimulationError
from ..files import atomic_output
from ..model.plant import Plant
from ..sim.closed_loop import closed_loop_connections, simulate_closed_loop
from ..sim.results import CoSimResult, IncompleteSimulation
from ..sim.signals import Signal, parse_signal
from ..synthesis.realization import RealizedController
from .metrics import closed_loop_metrics, step_of
from .reference import compare, continuous_reference, sampled_data_reference
from .scenario import WINDOW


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


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def write_json(path: Path, data: dict) -> None:
    """JSON written atomically (temp file + os.replace); NaN/inf become null."""
    with atomic_output(path) as tmp, open(tmp, "w") as fh:
        json.dump(_finite(data), fh, indent=1, default=_json_default)
        fh.write("\n")


def _finite(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def run_closed_loop(plant_fmu: Path, controller_fmu: Path, out_dir: Path, *,
                    reference: Signal | str | float, disturbance: Signal | str | float,
                    stop_time: float, step_size: float, mode: str = "gauss-seidel",
                    plant: Plant | None = None, controller: RealizedController | None = None,
                    progress: bool | None = None, continuous: bool = True,
                    extra: Mapping | None = None) -> tuple[dict, CoSimResult]:
    """Co-simulate, compare with the references (when plant and controller are given), write
    out_dir/trajectory.csv and out_dir/report.json; returns (report, result). On a co-simulation
    failure the partial trajectory and a report with "complete": false are written and the
    SimulationError is raised."""
    out_dir = Path(out_dir)
    ref_sig = parse_signal(reference, name="reference")
    dist_sig = parse_signal(disturbance, name="disturbance")
    report: dict = {
        "complete": False, "error": None, "plant_fmu": str(plant_fmu),
        "controller_fmu": str(controller_fmu), "mode": mode, "step_size": step_size,
        "stop_time": stop_time, "reference_signal": ref_sig.description,
        "disturbance_signal": dist_sig.description, **dict(extra or {})}
    conns, ref_names, dist_names = closed_loop_connections(plant_fmu, controller_fmu)
    refs = [f"controller.{n}" for n in ref_names]
    ys = [src for src, dst in conns if src.startswith("plant.")]
    us = [src for src, dst in conns if src.startswith("controller.")]
    signal_keys = refs + [f"plant.{n}" for n in dist_names]
    t0 = _time.perf_counter()
    try:
        result = simulate_closed_loop(plant_fmu, controller_fmu, reference=ref_sig,
                                      disturbance=dist_sig, stop_time=stop_time,
                                      step_size=step_size, mode=mode, progress=progress)
    except IncompleteSimulation as exc:
        _write_run(out_dir, exc.partial, report, signal_keys, error=str(exc))
        raise
    except SimulationError as exc:
        # failed before the first step: no trajectory (one there is from an earlier run)
        (out_dir / "trajectory.csv").unlink(missing_ok=True)
        report["error"] = str(exc)
        write_json(out_dir / "report.json", report)
        raise
    report["wall_time"] = {"cosimulation": _time.perf_counter() - t0}
    report.update(_write_run(out_dir, result, report, signal_keys, error=None))
    # raw scheduling values: the controller's outputs other than its control inputs
    # (rho_clipped is a counter, read at the end)
    rhos = [k for k in result.values if k.startswith("controller.") and k not in us
            and k not in signal_keys]
    lower = upper = None
    if controller is not None:
        lower, upper = controller.incremental.lower, controller.incremental.upper
    report["metrics"] = _metrics_of(result, refs, ys, us, rhos, ref_sig, lower, upper)
    if plant is not None and controller is not None:
        t1 = _time.perf_counter()
        sampled = sampled_data_reference(plant, controller, reference=ref_sig,
                                         disturbance=dist_sig, stop_time=stop_time,
                                         step_size=step_size, timing=mode)
        report["wall_time"]["sampled_data_reference"] = _time.perf_counter() - t1
        report["deviation"] = {"sampled_data": compare(result, sampled).to_dict()}
        if continuous:
            t2 = _time.perf_counter()
            cont = continuous_reference(plant, controller, reference=ref_sig,
                                        disturbance=dist_sig, stop_time=stop_time,
                                        t_eval=result.time)
            report["wall_time"]["continuous_reference"] = _time.perf_counter() - t2
            report["deviation"]["continuous"] = compare(result, cont).to_dict()
            report["continuous_reference"] = {k: v for k, v in cont.stats.items()}
    else:
        report["deviation"] = None
        report["deviation_note"] = ("no reference simulations: no model/controller JSON "
                                    "for the FMUs")
    write_json(out_dir / "report.json", report)
    return report, result


def _metrics_of(result: CoSimResult, refs, ys, us, rhos, ref_sig: Signal, lower, upper) -> dict:
    col = (lambda keys: np.column_stack([result[k] for k in keys]) if keys
           else np.zeros((len(result.time), 0)))
    if lower is None:
        lower, upper = np.full(len(rhos), -np.inf), np.full(len(rhos), np.inf)
    m = closed_loop_metrics(result.time, col(refs), col(ys), col(us), col(rhos),
                            lower=lower, upper=upper, step=step_of(ref_sig))
    clipped = {k: v for k, v in result.final.items() if k.endswith("rho_clipped")}
    if clipped:
        m["rho_clipped_steps"] = int(max(clipped.values()))
    return m


def _write_run(out_dir: Path, result: CoSimResult, report: dict, signal_keys,
               *, error: str | None) -> dict:
    cols = trajectory_columns(result, signal_keys)
    result.to_csv(out_dir / "trajectory.csv", cols)
    info = {"complete": result.complete and error is None, "error": error,
            "fmi_versions": dict(result.fmi_versions), "steps_done": result.steps_done,
            "recorded_points": len(result.time),
            "final_time": float(result.time[-1]) if len(result.time) else None,
            "fmu_counters": dict(result.final),
            "fmu_log": {k: list(v) for k, v in result.log.items() if v}}
    if error is not None:
        report.update(info)
        write_json(out_dir / "report.json", report)
    return info


def simulate_command(args) -> int:
    """`lpvfmu simulate`: the plant and controller FMUs in closed loop; DIR/trajectory.csv and
    DIR/report.json. The references need the controller's synthesis result: the JSON that
    `generate` writes beside the controller FMU (<stem>.json); without it they are skipped.
    Returns 0 (SimulationError for bad input, exit code 2 from the CLI)."""
    from ..interop.controller_json import load_controller_json
    from ..model.loader import builtin_model, load_model

    out = Path(args.out)
    plant_fmu, ctrl_fmu = Path(args.plant), Path(args.controller)
    json_path = ctrl_fmu.with_suffix(".json")
    plant = controller = note = None
    try:
        closed_loop_connections(plant_fmu, ctrl_fmu)     # both FMUs readable and wired
        if json_path.is_file():
            plant = load_model(args.model) if getattr(args, "model", None) else builtin_model()
            _, controller = load_controller_json(json_path)
        else:
            note = (f"no controller JSON {json_path.name} beside the controller FMU: "
                    f"references skipped")
        report, _ = run_closed_loop(
            plant_fmu, ctrl_fmu, out, reference=args.reference, disturbance=args.disturbance,
            stop_time=args.stop_time, step_size=args.step_size, mode=args.mode, plant=plant,
            controller=controller, progress=False if getattr(args, "no_progress", False) else None,
            extra={"controller_json": str(json_path) if controller else None})
    except LpvFmuError as exc:
        # every failure leaves a report saying so (a partial trajectory is already written)
        rep_path = out / "report.json"
        if not rep_path.is_file() or json.loads(rep_path.read_text()).get("error") != str(exc):
            # failed before the run: a trajectory.csv there is from an earlier run
            (out / "trajectory.csv").unlink(missing_ok=True)
            write_json(rep_path, {"complete": False, "error": str(exc),
                                  "plant_fmu": str(plant_fmu), "controller_fmu": str(ctrl_fmu)})
        raise
    if note:
        report["deviation_note"] = note
        write_json(out / "report.json", report)
    m = report["metrics"]
    dev = report.get("deviation") or {}
    print(f"wrote {out / 'trajectory.csv'} and {out / 'report.json'}")
    print(f"max |e| over the last {WINDOW:g} s: {m.get('max_abs_e_last', float('nan')):.3g}, "
          f"max rho: {m.get('max_rho')}, u in [{m.get('u_min')}, {m.get('u_max')}]")
    for kind, d in dev.items():
        print(f"deviation from the {kind.replace('_', '-')} reference: max |dy| = "
              f"{d['max_abs_dy']:.3g}, max |du| = {d['max_abs_du']:.3g}")
    if note:
        print(note)
    return 0
