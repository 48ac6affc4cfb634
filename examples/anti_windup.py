"""Actuator saturation and anti-windup: the built-in Duffing oscillator with its force limited to
u <= 8 N, a 0.5 m reference step at t = 5 s and the 6 N input disturbance, for each anti-windup
law of the model file (`[inputs.u] max = 8, anti_windup = "clamp" | "back_calculation" | "none"`).

Per design and law: the FMUs (plant and controller saturate u), the co-simulation (fmpy), the
sampled-data reference simulation (with the same limits and law) and the metrics: overshoot,
settling time (2 % band), max |e| over the last 5 s, time saturated, max u; and the same loop
without the limit ("no limit"), the yardstick of what the limit and the law change. Prints the
README's table (markdown) and draws examples/figures/duffing_anti_windup.png.

--sweep runs the sampled-data reference alone (no FMUs) over other limits, steps and
disturbances, per design and law, and prints that table (docs/model_reference.md quotes it);
then the same for an unbalanced disk (tests/data/unbalanced_disk.toml: sin gravity, +-10 V),
li2 steps that end near the upright, where the plant is unstable and a law that lets the
controller wind up spins the disk the wrong way.

    PYTHONPATH=$PWD python examples/anti_windup.py [--out DIR] [--designs li2,l2] [--sweep]
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import warnings
from pathlib import Path

import generator as lpv
from generator.experiment.runs import run_closed_loop
from generator.sim.options import RunOptions

LAWS = ("clamp", "back_calculation", "none")
NO_LIMIT = "no limit"
U_MAX = 8.0
STEP_HEIGHT, STEP_TIME = 0.5, 5.0                 # m, s: the reference step 0 -> 0.5 m at 5 s
REFERENCE = f"step:0:{STEP_HEIGHT:g}:{STEP_TIME:g}"
DISTURBANCE = 6.0
STOP_TIME, STEP_SIZE = 20.0, 1e-3
FIGURE = Path(__file__).resolve().parent / "figures" / "duffing_anti_windup.png"


def limited_duffing(law: str, u_max: float = U_MAX, reference: str = REFERENCE,
                    disturbance: float = DISTURBANCE):
    """The built-in Duffing with u <= u_max and the anti-windup `law`, or without a limit for
    law NO_LIMIT (a model)."""
    data = copy.deepcopy(lpv.builtin_model().to_dict())
    if law != NO_LIMIT:
        data["inputs"]["u"].update(max=u_max, anti_windup=law)
    data["experiment"] = {"stop_time": STOP_TIME, "step_size": STEP_SIZE, "reference": reference,
                          "cases": {"d6": {"disturbance": f"constant:{disturbance:g}"}}}
    limit = "no limit" if law == NO_LIMIT else f"u <= {u_max:g} N, {law}"
    return lpv.model_from_dict(data, source=f"built-in Duffing, {limit}")


def run(out: Path, designs: list[str], laws=LAWS + (NO_LIMIT,), stop_time: float = STOP_TIME) -> dict:
    """(design, law) -> (report, CoSimResult) of the co-simulation in `out`/<law>/<design>_d6."""
    results = {}
    for law in laws:
        plant = limited_duffing(law)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            designed = {d: lpv.design_controller(plant, d, check=False) for d in designs}
        built = lpv.build_fmus(plant, designed, out / law)
        for design in designs:
            report, result = run_closed_loop(
                built.plant_fmu, built.controller_fmus[design], out / law / f"{design}_d6",
                reference=REFERENCE, disturbance=DISTURBANCE,
                options=RunOptions(stop_time=stop_time, step_size=STEP_SIZE), plant=plant,
                controller=designed[design][1], progress=False, continuous=False)
            results[design, law] = (report, result)
    return results


#: (max u [N], reference step [m], disturbance [N]) of the sweep; the first is the example's
SWEEP = ((U_MAX, STEP_HEIGHT, DISTURBANCE), (U_MAX, 0.3, DISTURBANCE), (U_MAX, STEP_HEIGHT, 0.0),
         (10.0, STEP_HEIGHT, DISTURBANCE), (12.0, STEP_HEIGHT, DISTURBANCE), (6.0, 0.3, 0.0))


def reference_metrics(designed, law: str, u_max: float = U_MAX, step: float = STEP_HEIGHT,
                      disturbance: float = DISTURBANCE) -> dict | None:
    """The metrics of the sampled-data reference (no FMUs) of a design's loop with u <= u_max
    and `law` (designed: design_controller's (incremental, realized, report)); None when the
    plant's integration fails (the loop diverged)."""
    from generator.errors import SimulationError
    from generator.experiment.metrics import closed_loop_metrics
    from generator.experiment.reference import sampled_data_reference

    inc, controller = designed[0], designed[1]
    reference = f"step:0:{step:g}:{STEP_TIME:g}"
    plant = limited_duffing(law, u_max, reference, disturbance)
    try:
        res = sampled_data_reference(plant, controller, reference=reference, disturbance=disturbance,
                                     stop_time=STOP_TIME, step_size=STEP_SIZE)
    except SimulationError:
        return None
    return closed_loop_metrics(res.time, res.r, res.y, res.u, res.rho_raw, lower=inc.lower,
                               upper=inc.upper, step=(0.0, step, STEP_TIME))


def sweep(designs: list[str]) -> str:
    """reference_metrics per design, scenario (SWEEP) and law: overshoot / max |e| over the last
    5 s (markdown). One synthesis per design: the limits enter the design only as the guarantee
    record's text, which the reference does not read."""
    laws = (NO_LIMIT,) + LAWS
    lines = ["| design | max u | step | d | " + " | ".join(laws) + " |", "|" + "---|" * (4 + len(laws))]
    for design in designs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            designed = lpv.design_controller(lpv.builtin_model(), design, check=False)
        for u_max, step, dist in SWEEP:
            cells = []
            for law in laws:
                m = reference_metrics(designed, law, u_max, step, dist)
                cells.append("diverged (integration failed)" if m is None else
                             f"{m['overshoot_percent']:.1f} % / {m['max_abs_e_last']:.1e} m")
            lines.append(f"| {design} | {u_max:g} N | {step:g} m | {dist:g} N | " + " | ".join(cells) + " |")
    return "\n".join(lines)


DISK = Path(__file__).resolve().parents[1] / "tests" / "data" / "unbalanced_disk.toml"
#: (limit [V], step [rad]) of the disk's rows: the 2.5 rad step (the model's experiment), a
#: smaller one, one closer to the upright, and the 2.5 rad step with half the voltage
DISK_SWEEP = ((10.0, 2.5), (10.0, 1.5), (10.0, 2.8), (5.0, 2.5))
DISK_STEP_TIME, DISK_STOP_TIME = 1.0, 8.0


def disk_metrics(designed, law: str, limit: float, step: float) -> dict | None:
    """The disk's li2 loop (sampled-data reference) with +-limit V and `law`; None when the
    plant's integration fails."""
    from generator.errors import SimulationError
    from generator.experiment.metrics import closed_loop_metrics
    from generator.experiment.reference import sampled_data_reference

    inc, controller = designed[0], designed[1]
    data = copy.deepcopy(lpv.load_model(DISK).to_dict())
    if law == NO_LIMIT:
        data["inputs"]["u"] = {k: v for k, v in data["inputs"]["u"].items() if k in ("unit", "description")}
    else:
        data["inputs"]["u"].update(min=-limit, max=limit, anti_windup=law)
    plant = lpv.model_from_dict(data, source=f"disk, {law}")
    reference = f"step:0:{step:g}:{DISK_STEP_TIME:g}"
    try:
        res = sampled_data_reference(plant, controller, reference=reference, disturbance=0.0,
                                     stop_time=DISK_STOP_TIME, step_size=STEP_SIZE)
    except SimulationError:
        return None
    return closed_loop_metrics(res.time, res.r, res.y, res.u, res.rho_raw, lower=inc.lower,
                               upper=inc.upper, step=(0.0, step, DISK_STEP_TIME))


def disk_sweep() -> str:
    """disk_metrics per scenario (DISK_SWEEP) and law: undershoot (the wrong-way swing) /
    peak |e| after the step / max |e| over the last 5 s (markdown)."""
    laws = (NO_LIMIT,) + LAWS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        designed = lpv.design_controller(lpv.load_model(DISK), "li2", check=False)
    lines = ["| design | limit | step | " + " | ".join(laws) + " |", "|" + "---|" * (3 + len(laws))]
    for limit, step in DISK_SWEEP:
        cells = []
        for law in laws:
            m = disk_metrics(designed, law, limit, step)
            cells.append("diverged (integration failed)" if m is None else
                         f"{m['undershoot_percent']:.0f} % / {m['peak_abs_e_after_change']:.3g} rad / "
                         f"{m['max_abs_e_last']:.1e} rad")
        lines.append(f"| li2 | ±{limit:g} V | {step:g} rad | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table(results: dict) -> str:
    lines = ["| design | anti-windup | overshoot | settling time | max \\|e\\| last 5 s | time saturated "
             "| max u | \\|Δy\\| sampled-data reference |", "|" + "---|" * 8]
    designs = list(dict.fromkeys(design for design, _ in results))
    for (design, law), (report, _) in sorted(results.items(), key=lambda kv: designs.index(kv[0][0])):
        m, dev = report["metrics"], report["deviation"]["sampled_data"]
        settle = "not settled" if m["settling_time"] is None else f"{m['settling_time']:.2f} s"
        saturated = m.get("time_saturated")
        saturated = "–" if saturated is None else f"{saturated:.2f} s"
        lines.append(f"| {design} | {law} | {m['overshoot_percent']:.1f} % | {settle} | "
                     f"{m['max_abs_e_last']:.2e} m | {saturated} | {m['u_max']:.3g} N | "
                     f"{dev['max_abs_dy']:.1e} m |")
    return "\n".join(lines)


def figure(results: dict, design: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax_y, ax_u) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for law in LAWS + (NO_LIMIT,):
        if (design, law) not in results:
            continue
        _, res = results[design, law]
        ax_y.plot(res.time, res["plant.y"], label=law)
        ax_u.plot(res.time, res["controller.u"], label=f"u ({law})")
    ax_y.plot(res.time, res["controller.r"], "k--", lw=0.8, label="r")
    ax_u.axhline(U_MAX, color="k", lw=0.8, ls=":", label=f"max = {U_MAX:g} N")
    ax_y.set_ylabel("y [m]")
    ax_u.set_ylabel("u [N]")
    ax_u.set_xlabel("t [s]")
    ax_y.set_title(f"Duffing {design}, u <= {U_MAX:g} N, {STEP_HEIGHT:g} m step, {DISTURBANCE:g} N disturbance")
    ax_y.legend(loc="lower right")
    ax_u.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="output folder (default: a temporary one)")
    parser.add_argument("--designs", default="li2,l2")
    parser.add_argument("--figure", default=str(FIGURE))
    parser.add_argument("--sweep", action="store_true", help="the reference over other limits, "
                        "steps and disturbances instead (no FMUs)")
    args = parser.parse_args(argv)
    designs = args.designs.split(",")
    if args.sweep:
        print(sweep(designs))
        print()
        print("unbalanced disk: undershoot / peak |e| after the step / max |e| over the last 5 s")
        print(disk_sweep())
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        results = run(Path(args.out or tmp), designs)
        print(table(results))
        figure(results, designs[0], Path(args.figure))
        print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
