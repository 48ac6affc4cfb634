"""The paper's experiment through fmpy, its metrics and figures, and the `simulate` command.

Experiment (paper, section "Simulation Results"): reference step 0 -> 0.3 at t = 5 s, horizon
20 s, physical input disturbance d_in = 0 and a constant 6 N from t = 0, for the L2 and the Li2
controller. Each run is co-simulated from the generated FMUs (cosim.py) and compared with the
two reference simulations of reference.py. Output under `<out>/experiment/`:

    <design>_d<0|6>/trajectory.csv   time, r, d_in, y, u, rho, x1, x2 (the model's names)
    <design>_d<0|6>/report.json      metrics, deviations from both references, FMI versions, ...
    tracking_no_disturbance.png, tracking_disturbance.png, control_input_disturbance.png,
    process_sensitivity_l2.png, summary.json

Metrics (of the co-simulation): overshoot in % of the step, 2 % settling time after the step
(time after which |y - r| stays within 2 % of the step height until the end), max |e| and
peak-to-peak e over the last 5 s, max raw rho and the time rho spent outside P (a step counts
when rho at its start is outside P: the controller holds rho over the step), range of u.
"""

from __future__ import annotations

import json
import math
import time as _time
from pathlib import Path
from typing import Mapping

import numpy as np

from .atomic import atomic_output
from .cosim import (CoSimResult, IncompleteSimulation, Signal, closed_loop_connections,
                    parse_signal, simulate_closed_loop)
from .errors import LpvFmuError, SimulationError
from .model import Plant
from .realization import RealizedController
from .reference import compare, continuous_reference, sampled_data_reference

PAPER_REFERENCE = "step:0:0.3:5"
PAPER_DISTURBANCES = (0.0, 6.0)
SAMPLED_DATA_TOL = 1e-7          # m, acceptance: co-simulation vs reference (b)
CONTINUOUS_TOL_AT_1E4 = 1e-3     # m, acceptance: co-simulation vs reference (a) at h = 1e-4
SETTLING_BAND = 0.02             # 2 % of the step height
WINDOW = 5.0                     # s, the last seconds for max |e| and peak-to-peak e
TRACK_TOL = 0.02                 # "tracks": max |e| over the window <= 2 % of the step height
OSCILLATION_P2P = 3.0            # "large oscillations": peak-to-peak e after the step >= 3 step heights
#                                 (a well-damped step response swings e by about one step height)


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------

def step_of(signal: Signal) -> tuple[float, float, float] | None:
    """(before, after, time) of a step signal, else None."""
    if signal.kind == "step":
        v0, v1, t = signal.params
        return float(v0), float(v1), float(t)
    return None


def closed_loop_metrics(time: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray,
                        rho: np.ndarray, *, lower, upper, step: tuple[float, float, float] | None,
                        window: float = WINDOW) -> dict:
    """The experiment's metrics; r, y: (N, ny), u: (N, nu), rho: (N, n_rho) raw values.
    With several outputs/inputs every number is the worst over them."""
    time = np.asarray(time, float)
    r, y, u, rho = (np.atleast_2d(np.asarray(a, float).T).T for a in (r, y, u, rho))
    e = r - y
    out: dict = {}
    if step is not None and len(time):
        v0, v1, ts = step
        height = v1 - v0
        after = time >= ts - 1e-12 * max(1.0, abs(ts))
        if height != 0 and np.any(after):
            yy = y[after]
            over = np.max((yy - v1) / height) * 100.0
            out["overshoot_percent"] = float(max(0.0, over))
            out["peak_to_peak_e_after_step"] = float(np.max(np.ptp(e[after], axis=0)))
            outside_band = np.any(np.abs(yy - v1) > SETTLING_BAND * abs(height), axis=1)
            if outside_band[-1]:
                out["settling_time"] = None          # not settled by the end of the run
            else:
                idx = np.nonzero(outside_band)[0]
                t_after = time[after]
                out["settling_time"] = float((t_after[idx[-1] + 1] if len(idx) else t_after[0]) - ts)
        else:
            out["overshoot_percent"] = out["settling_time"] = None
        out["step_height"] = float(height)
    else:
        out["overshoot_percent"] = out["settling_time"] = out["step_height"] = None
    if len(time):
        last = time >= time[-1] - window - 1e-12
        ew = e[last]
        out["window"] = [float(time[last][0]), float(time[-1])]
        out["max_abs_e_last"] = float(np.max(np.abs(ew)))
        out["peak_to_peak_e_last"] = float(np.max(np.ptp(ew, axis=0)))
        out["max_rho"] = float(np.max(rho)) if rho.size else None
        out["min_rho"] = float(np.min(rho)) if rho.size else None
        outside = np.any((rho < np.asarray(lower)) | (rho > np.asarray(upper)), axis=1)
        dt = np.diff(time)
        out["time_rho_outside"] = float(np.sum(dt[outside[:-1]])) if len(dt) else 0.0
        out["u_min"], out["u_max"] = float(np.min(u)), float(np.max(u))
        out["final_y"] = [float(v) for v in y[-1]]
    return out


# --------------------------------------------------------------------------------------------
# One closed-loop run
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# Process sensitivity at frozen rho (paper's figure of d_i -> z1)
# --------------------------------------------------------------------------------------------

def _tf_at(tf, s: np.ndarray) -> np.ndarray:
    return np.polyval(tf.num, s) / np.polyval(tf.den, s)


def process_sensitivity(plant: Plant, controller: RealizedController, rho_values, omega) -> dict:
    """|physical input disturbance d_in -> tracking error e| of the frozen-rho closed loop of
    the generalized plant's LPV model with the controller, and the inverse weights
    W1^-1 W3^-1 (the L2 bound divided by gamma). The generalized plant's disturbance d_i enters
    as W3 d_i, so d_in -> e = (d_i -> e) / W3. Output 0 / input 0 (SISO plots)."""
    from .genplant import generalized_plant
    from .hinf import closed_loop

    if controller.primal_form:
        raise SimulationError("process sensitivity: frozen-rho analysis of the l2 controller "
                              "(dK itself) only")
    gp = generalized_plant(plant, controller.design)
    ny = len(plant.outputs)
    s = 1j * np.asarray(omega, float)
    w3 = _tf_at(plant.wiring.W3[0], s)
    w1 = _tf_at(plant.wiring.W1[0], s)
    mags, stable, dc = [], [], []
    for rho in rho_values:
        P = gp.at(np.atleast_1d(rho))
        # the measured error e = C2 x + D21 w as the only output of the closed loop
        Pe = dict(P, C1=P["C2"], D11=P["D21"], D12=P["D22"])
        A, B, C, D = closed_loop(Pe, *controller.state_space(np.atleast_1d(rho)))
        b, d = B[:, ny], D[0, ny]
        n = A.shape[0]
        T = np.array([C[0] @ np.linalg.solve(si * np.eye(n) - A, b) + d for si in s])
        stable.append(bool(np.all(np.linalg.eigvals(A).real < 0)))
        T0 = C[0] @ np.linalg.solve(-A, b) + d
        dc.append(float(abs(T0 / _tf_at(plant.wiring.W3[0], np.array([0.0]))[0])))
        mags.append(np.abs(T / w3))
    bound = 1.0 / np.abs(w1 * w3)
    return {"omega": np.asarray(omega, float), "rho": [float(r) for r in rho_values],
            "magnitude": np.array(mags), "bound": bound, "stable": stable,
            "dc_gain": dc, "gamma": float(controller.incremental.gamma)}


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------

COLORS = {"l2": "#0072BD", "li2": "#D95319", "reference": "#EDB120", "bound": "#D95319"}
LABELS = {"l2": r"$\mathcal{L}_2$ controller", "li2": r"$\mathcal{L}_{i2}$ controller"}


def _save(fig, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=130)
    return path


def plot_time(runs: Mapping[str, CoSimResult], key: str, path: Path, *, title: str,
              ylabel: str, reference: str | None = None) -> Path:
    """One signal of several runs over time (and, dashed, the reference)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 3.6))
    ax = fig.add_subplot()
    for design, res in runs.items():
        style = "--" if key.endswith(".u") and design == "li2" else "-"
        ax.plot(res.time, res[key], style, color=COLORS.get(design), lw=1.3,
                label=LABELS.get(design, design))
    if reference:
        any_run = next(iter(runs.values()))
        ax.plot(any_run.time, any_run[reference], "--", color=COLORS["reference"], lw=1.3,
                label="reference $r$")
    ax.set_title(title)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_sensitivity(sens: dict, path: Path) -> Path:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 4.2))
    ax = fig.add_subplot()
    w = sens["omega"]
    for i, (rho, mag) in enumerate(zip(sens["rho"], sens["magnitude"])):
        ax.semilogx(w, 20 * np.log10(mag), color=COLORS["l2"], lw=1.0,
                    alpha=0.45 + 0.55 * i / max(1, len(sens["rho"]) - 1),
                    label=(r"$d_\mathrm{in} \to e$, $\mathcal{L}_2$ closed loop, frozen $\rho$ = "
                           + ", ".join(f"{r:g}" for r in sens["rho"])) if i == 0 else None)
    ax.semilogx(w, 20 * np.log10(sens["bound"]), "--", color=COLORS["bound"], lw=1.5,
                label=r"$W_1^{-1} W_3^{-1}$")
    ax.set_title(r"Process sensitivity ($d_\mathrm{in} \to e$) of the $\mathcal{L}_2$ closed loop "
                 r"at frozen $\rho$")
    ax.set_xlabel("frequency [rad/s]")
    ax.set_ylabel("magnitude [dB]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


# --------------------------------------------------------------------------------------------
# The paper's experiment
# --------------------------------------------------------------------------------------------

def run_paper_experiment(plant: Plant, fmus: dict, controllers: dict, out_dir: Path, *,
                         step_size: float = 1e-3, stop_time: float = 20.0,
                         mode: str = "gauss-seidel", progress: bool | None = None,
                         continuous: bool = True) -> dict:
    """The paper's experiment through fmpy: for each design in `controllers` ('l2', 'li2') and
    each disturbance (0 and 6 N), co-simulate fmus['plant'] with fmus[design], compare with
    the references, write trajectories, reports, figures and summary.json under
    out_dir/experiment/; returns the summary (see `format_summary_table`)."""
    exp_dir = Path(out_dir) / "experiment"
    runs: dict[tuple[str, float], dict] = {}
    results: dict[tuple[str, float], CoSimResult] = {}
    errors = []
    for design, controller in controllers.items():
        for dist in PAPER_DISTURBANCES:
            name = f"{design}_d{dist:g}"
            try:
                rep, result = run_closed_loop(
                    Path(fmus["plant"]), Path(fmus[design]), exp_dir / name,
                    reference=PAPER_REFERENCE, disturbance=dist, stop_time=stop_time,
                    step_size=step_size, mode=mode, plant=plant, controller=controller,
                    progress=progress, continuous=continuous,
                    extra={"design": design, "disturbance_N": dist})
            except SimulationError as exc:
                errors.append(f"{name}: {exc}")
                runs[(design, dist)] = {"design": design, "disturbance_N": dist,
                                        "complete": False, "error": str(exc)}
                continue
            results[(design, dist)] = result
            _add_checks(rep, design, dist, step_size)
            write_json(exp_dir / name / "report.json", rep)
            runs[(design, dist)] = rep

    figures = _figures(plant, controllers, results, exp_dir)
    claim = assess_claim(runs)
    passed = all(r.get("complete") for r in runs.values()) and all(
        c is not False for r in runs.values() for c in r.get("checks", {}).values())
    summary = {"runs": list(runs.values()), "claim": claim, "figures": [str(f) for f in figures],
               "passed": bool(passed), "errors": errors, "step_size": step_size,
               "stop_time": stop_time, "mode": mode, "reference_signal": PAPER_REFERENCE,
               "out_dir": str(exp_dir)}
    write_json(exp_dir / "summary.json", summary)
    return summary


def _add_checks(rep: dict, design: str, dist: float, step_size: float) -> None:
    """The acceptance checks of a run (True/False), or absent where only reported."""
    checks = {}
    dev = rep.get("deviation") or {}
    sd = dev.get("sampled_data")
    # the L2 run with 6 N oscillates with rho far outside P: sensitive, reported only
    if sd is not None and not (design == "l2" and dist != 0):
        checks[f"sampled_data_max_dy<={SAMPLED_DATA_TOL:g}"] = bool(sd["max_abs_dy"] <= SAMPLED_DATA_TOL)
    ct = dev.get("continuous")
    if ct is not None and step_size <= 1e-4 * (1 + 1e-9) and not (design == "l2" and dist != 0):
        checks[f"continuous_max_dy<={CONTINUOUS_TOL_AT_1E4:g}"] = \
            bool(ct["max_abs_dy"] <= CONTINUOUS_TOL_AT_1E4)
    rep["checks"] = checks


def _figures(plant, controllers, results, exp_dir: Path) -> list[Path]:
    figs = []
    for dist, fname, title in ((0.0, "tracking_no_disturbance.png",
                                "Tracking without input disturbance"),
                               (6.0, "tracking_disturbance.png",
                                "Tracking with a constant 6 N input disturbance")):
        runs = {d: results[(d, dist)] for d in controllers if (d, dist) in results}
        if runs:
            figs.append(plot_time(runs, "plant.y", exp_dir / fname, title=title,
                                  ylabel="position $y$ [m]", reference="controller.r"))
    runs = {d: results[(d, 6.0)] for d in controllers if (d, 6.0) in results}
    if runs:
        figs.append(plot_time(runs, "controller.u", exp_dir / "control_input_disturbance.png",
                              title="Control input with a constant 6 N input disturbance",
                              ylabel="control input $u$ [N]"))
    if "l2" in controllers:
        inc = controllers["l2"].incremental
        rhos = np.linspace(inc.lower[0], inc.upper[0], 5)
        sens = process_sensitivity(plant, controllers["l2"], rhos, np.logspace(-4, 4, 400))
        figs.append(plot_sensitivity(sens, exp_dir / "process_sensitivity_l2.png"))
        write_json(exp_dir / "process_sensitivity_l2.json",
                   {"rho": sens["rho"], "stable": sens["stable"],
                    "dc_gain_m_per_N": sens["dc_gain"],
                    "dc_bound_m_per_N": float(sens["bound"][0]),
                    "predicted_steady_error_6N_m": [6.0 * g for g in sens["dc_gain"]],
                    "gamma": sens["gamma"]})
    return figs


def assess_claim(runs: Mapping[tuple[str, float], dict]) -> dict:
    """The paper's claim, decided from the measured metrics: without disturbance both track;
    with 6 N the L2 loop oscillates strongly with rho leaving P while the Li2 loop settles with
    rho inside P."""
    def m(design, dist):
        r = runs.get((design, dist))
        return (r or {}).get("metrics") if r and r.get("complete") else None

    parts, verdicts = [], {}
    for design in ("l2", "li2"):
        mm = m(design, 0.0)
        if mm is None:
            continue
        tol = TRACK_TOL * abs(mm["step_height"] or 1.0)
        ok = mm["max_abs_e_last"] <= tol
        verdicts[f"{design}_tracks_without_disturbance"] = ok
        parts.append(f"{design}, 0 N: max|e| over the last {WINDOW:g} s = "
                     f"{mm['max_abs_e_last']:.3g} m ({'<=' if ok else '>'} {tol:.3g} m), "
                     f"overshoot {_fmt(mm['overshoot_percent'], '.1f')} %, settling time "
                     f"{_fmt(mm['settling_time'], '.2f')} s")
    mm = m("l2", 6.0)
    if mm is not None:
        p2p_tol = OSCILLATION_P2P * abs(mm["step_height"] or 1.0)
        osc = (mm.get("peak_to_peak_e_after_step") or 0.0) >= p2p_tol
        leaves = mm["time_rho_outside"] > 0
        verdicts["l2_oscillates_with_6N"] = osc
        verdicts["l2_rho_leaves_P_with_6N"] = leaves
        parts.append(f"l2, 6 N: peak-to-peak e after the step = "
                     f"{mm.get('peak_to_peak_e_after_step') or 0.0:.3g} m ({'>=' if osc else '<'} "
                     f"{p2p_tol:.3g} m), over the last {WINDOW:g} s {mm['peak_to_peak_e_last']:.3g} m, "
                     f"max rho = {mm['max_rho']:.3g}, rho outside P for "
                     f"{mm['time_rho_outside']:.3g} s, u in [{mm['u_min']:.3g}, {mm['u_max']:.3g}] N")
    mm = m("li2", 6.0)
    if mm is not None:
        tol = TRACK_TOL * abs(mm["step_height"] or 1.0)
        settles = mm["settling_time"] is not None and mm["max_abs_e_last"] <= tol
        inside = mm["time_rho_outside"] == 0
        verdicts["li2_settles_with_6N"] = settles
        verdicts["li2_rho_inside_P_with_6N"] = inside
        parts.append(f"li2, 6 N: settling time {_fmt(mm['settling_time'], '.2f')} s, max|e| over "
                     f"the last {WINDOW:g} s = {mm['max_abs_e_last']:.3g} m, max rho = "
                     f"{mm['max_rho']:.3g} ({'inside' if inside else 'outside'} P), u in "
                     f"[{mm['u_min']:.3g}, {mm['u_max']:.3g}] N")
    reproduced = len(verdicts) == 6 and all(verdicts.values())
    if reproduced:
        head = ("The paper's claim is reproduced: without disturbance both controllers track; "
                "with 6 N the L2 loop oscillates with rho leaving P, the Li2 loop settles with "
                "rho inside P.")
    elif len(verdicts) < 6:
        head = "The paper's claim could not be assessed (runs missing or incomplete)."
    else:
        failed = ", ".join(k for k, v in verdicts.items() if not v)
        head = f"The measured numbers disagree with the paper's claim on: {failed}."
    return {"reproduced": reproduced, "verdicts": verdicts, "statement": head,
            "evidence": parts}


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def format_summary_table(summary: dict) -> str:
    """One line per run (the `generate` command prints it)."""
    head = (f"{'run':<9} {'ok':<4} {'overshoot':>9} {'t_settle':>8} {'max|e|5s':>9} "
            f"{'p2p e 5s':>9} {'max rho':>8} {'t out P':>7} {'u range [N]':>17} "
            f"{'|dy| (b)':>9} {'|dy| (a)':>9}")
    lines = [f"paper's experiment: reference {summary.get('reference_signal')}, "
             f"{summary.get('stop_time'):g} s, h = {summary.get('step_size'):g} s, "
             f"{summary.get('mode')}", head, "-" * len(head)]
    for r in summary["runs"]:
        name = f"{r['design']}_d{r['disturbance_N']:g}"
        if not r.get("complete"):
            lines.append(f"{name:<9} FAIL {r.get('error')}")
            continue
        m = r["metrics"]
        dev = r.get("deviation") or {}
        db = (dev.get("sampled_data") or {}).get("max_abs_dy")
        da = (dev.get("continuous") or {}).get("max_abs_dy")
        ok = "yes" if all(r.get("checks", {}).values()) else "NO"
        lines.append(
            f"{name:<9} {ok:<4} {_fmt(m['overshoot_percent'], '8.1f') + '%':>9} "
            f"{_fmt(m['settling_time'], '7.2f') + ('s' if m['settling_time'] is not None else ''):>8} "
            f"{m['max_abs_e_last']:9.2e} {m['peak_to_peak_e_last']:9.2e} {m['max_rho']:8.3g} "
            f"{m['time_rho_outside']:6.2f}s {'[' + format(m['u_min'], '.3g') + ', ' + format(m['u_max'], '.3g') + ']':>17} "
            f"{_fmt(db, '9.1e'):>9} {_fmt(da, '9.1e'):>9}")
    claim = summary.get("claim") or {}
    if claim:
        lines.append(claim["statement"])
        lines += [f"  {e}" for e in claim.get("evidence", [])]
    lines.append(f"figures: {summary.get('out_dir')}")
    lines.append("comparisons: " + ("passed" if summary.get("passed") else "FAILED"))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# lpvfmu simulate
# --------------------------------------------------------------------------------------------

def simulate_command(args) -> int:
    """`lpvfmu simulate`: the plant and controller FMUs in closed loop; DIR/trajectory.csv and
    DIR/report.json. The references need the controller's synthesis result: the JSON that
    `generate` writes beside the controller FMU (<stem>.json); without it they are skipped.
    Returns 0 (SimulationError for bad input, exit code 2 from the CLI)."""
    from .controller_json import load_controller_json
    from .model import builtin_model, load_model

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
