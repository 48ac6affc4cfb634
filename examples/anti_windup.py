"""Actuator saturation and anti-windup: the built-in Duffing oscillator with its force limited to
u <= 8 N, a 0.5 m reference step at t = 5 s and the 6 N input disturbance, for each anti-windup
law of the model file (`[inputs.u] max = 8, anti_windup = "clamp" | "back_calculation" | "none"`).

Per design and law: the FMUs (plant and controller saturate u), the co-simulation (fmpy), the
sampled-data reference simulation (with the same limits and law) and the metrics: overshoot,
settling time (2 % band), max |e| over the last 5 s, time saturated, max u. Prints the README's
table (markdown) and draws examples/figures/duffing_anti_windup.png.

    PYTHONPATH=$PWD python examples/anti_windup.py [--out DIR] [--designs li2,l2]
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import warnings
from pathlib import Path

import generator as lpv
from generator.experiment.runs import run_closed_loop

LAWS = ("clamp", "back_calculation", "none")
U_MAX = 8.0
REFERENCE = "step:0:0.5:5"
DISTURBANCE = 6.0
STOP_TIME, STEP_SIZE = 20.0, 1e-3
FIGURE = Path(__file__).resolve().parent / "figures" / "duffing_anti_windup.png"


def limited_duffing(law: str):
    """The built-in Duffing with u <= U_MAX and the anti-windup `law` (a model dict)."""
    data = copy.deepcopy(lpv.builtin_model().to_dict())
    data["inputs"]["u"].update(max=U_MAX, anti_windup=law)
    data["experiment"] = {"stop_time": STOP_TIME, "step_size": STEP_SIZE, "reference": REFERENCE,
                          "cases": {"d6": {"disturbance": f"constant:{DISTURBANCE:g}"}}}
    return lpv.model_from_dict(data, source=f"built-in Duffing, u <= {U_MAX:g} N, {law}")


def run(out: Path, designs: list[str]) -> dict:
    results = {}
    for law in LAWS:
        plant = limited_duffing(law)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            designed = {d: lpv.design_controller(plant, d, check=False) for d in designs}
        built = lpv.build_fmus(plant, designed, out / law)
        for design in designs:
            report, result = run_closed_loop(
                built.plant_fmu, built.controller_fmus[design], out / law / f"{design}_d6",
                reference=REFERENCE, disturbance=DISTURBANCE, stop_time=STOP_TIME,
                step_size=STEP_SIZE, plant=plant, controller=designed[design][1], progress=False,
                continuous=False)
            results[design, law] = (report, result)
    return results


def table(results: dict) -> str:
    lines = ["| design | anti-windup | overshoot | settling time | max \\|e\\| last 5 s | time saturated "
             "| max u | \\|Δy\\| sampled-data reference |", "|" + "---|" * 8]
    for (design, law), (report, _) in results.items():
        m, dev = report["metrics"], report["deviation"]["sampled_data"]
        settle = "not settled" if m["settling_time"] is None else f"{m['settling_time']:.2f} s"
        lines.append(f"| {design} | {law} | {m['overshoot_percent']:.1f} % | {settle} | "
                     f"{m['max_abs_e_last']:.2e} m | {m['time_saturated']:.2f} s | {m['u_max']:.3g} N | "
                     f"{dev['max_abs_dy']:.1e} m |")
    return "\n".join(lines)


def figure(results: dict, design: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax_y, ax_u) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for law in LAWS:
        _, res = results[design, law]
        ax_y.plot(res.time, res["plant.y"], label=law)
        ax_u.plot(res.time, res["controller.u"], label=f"u ({law})")
    ax_y.plot(res.time, res["controller.r"], "k--", lw=0.8, label="r")
    ax_u.axhline(U_MAX, color="k", lw=0.8, ls=":", label=f"max = {U_MAX:g} N")
    ax_y.set_ylabel("y [m]")
    ax_u.set_ylabel("u [N]")
    ax_u.set_xlabel("t [s]")
    ax_y.set_title(f"Duffing {design}, u <= {U_MAX:g} N, 0.5 m step, 6 N disturbance")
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
    args = parser.parse_args(argv)
    designs = args.designs.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        results = run(Path(args.out or tmp), designs)
        print(table(results))
        figure(results, designs[0], Path(args.figure))
        print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
