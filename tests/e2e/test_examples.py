"""Every example model runs its own [experiment] (examples/*.toml; results in examples/README.md):
synthesis, both FMUs, every case for every design, the co-simulations checked against the
reference simulations, and the verdicts the README states."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from testkit import EXAMPLES

from generator.cli_tables import format_experiment_summary
from generator.experiment.cases import experiment_plan
from generator.experiment.job import run_model_experiment
from generator.model import load_model
from generator.sim.closed_loop import closed_loop_connections
from generator.workflow import build_fmus


def run_example(designs, name: str, out: Path, *, stop_time: float | None = None, **overrides) -> dict:
    """`lpvfmu generate examples/<name>.toml` through the library, the designs verified (the
    session's: the pendulums' are shared with tests/synthesis and tests/fmu)."""
    plant = designs.plant(name)
    plan = experiment_plan(plant, stop_time=stop_time)
    designed = {d: designs.get(d, "default", model=name, **overrides) for d in plant.designs}
    for design, (_, _, report) in designed.items():
        assert report.verification.passed, (design, [c for c in report.verification.checks()
                                                     if c.state == "fail"])
    built = build_fmus(plant, designed, out)
    summary = run_model_experiment(plant, plan, built.fmus(), built.controllers, out,
                                   progress=False)
    assert summary["passed"], format_experiment_summary(summary)
    return summary


def verdicts(summary: dict) -> dict[str, dict]:
    return {f"{r['design']}_{r['case']}": r["verdicts"] for r in summary["runs"]}


@pytest.mark.slow
def test_pendulum(designs, tmp_path):
    summary = run_example(designs, "pendulum", tmp_path)
    assert set(verdicts(summary)) == {"l2_d0", "l2_d2", "li2_d0", "li2_d2"}
    assert all(v == {"tracks": True, "rho_inside_P": True} for v in verdicts(summary).values())


@pytest.mark.slow
def test_cubic_pendulum(designs, tmp_path):
    summary = run_example(designs, "cubic_pendulum", tmp_path)
    assert all(v == {"tracks": True, "rho_inside_P": True} for v in verdicts(summary).values())


@pytest.mark.slow
def test_inverted_pendulum_open_loop_unstable(designs, tmp_path):
    plant = load_model(EXAMPLES / "inverted_pendulum.toml")
    # unstable about the upright position: the model's own linearization at x = 0, u = 0 has a
    # pole in the right half-plane, at -c/2 + sqrt(c^2/4 + g/l) with c = b/(m l^2) (2.89 rad/s)
    origin = {s: 0.0 for s in plant.x + plant.u}
    A = np.array(plant.f.jacobian(plant.x).subs(origin), dtype=float)
    assert np.allclose(np.array(plant.f.subs(origin), dtype=float), 0.0)     # an equilibrium
    p = plant.parameters
    c = p["b"] / (p["m"] * p["l"] ** 2)
    unstable = max(np.linalg.eigvals(A).real)
    assert unstable > 2.0 and abs(unstable - (-c / 2 + np.sqrt(c ** 2 / 4 + p["g"] / p["l"]))) <= 1e-12
    summary = run_example(designs, "inverted_pendulum", tmp_path)
    assert all(v == {"tracks": True, "rho_inside_P": True} for v in verdicts(summary).values())
    for run in summary["runs"]:
        assert run["deviation"]["sampled_data"]["max_abs_dy"] <= 1e-9


@pytest.mark.slow
def test_coupled_duffing_mimo(designs, tmp_path):
    # the LMIs on the 4 vertices of P (affine in rho, so they hold on all of P); the default
    # 5x5 grid takes about 80 s of clarabel time per design on this machine
    summary = run_example(designs, "coupled_duffing", tmp_path, points="vertices")
    assert all(v == {"tracks": True, "rho_inside_P": True} for v in verdicts(summary).values())
    run = summary["runs"][0]
    assert set(run["metrics"]["per_output"]) == {"y1", "y2"}
    assert run["reference_signal"] == ["step:0:0.3:2", "step:0:-0.2:8"]
    header = (tmp_path / "experiment" / "l2_loaded" / "trajectory.csv").read_text().split("\n")[0]
    assert header.split(",") == ["time", "r_y1", "r_y2", "d1", "d2", "y1", "y2", "p1", "v1", "p2",
                                 "v2", "u1", "u2", "rho1", "rho2"]


@pytest.mark.slow
def test_mass_chain_ten_states(designs, tmp_path):
    plant = load_model(EXAMPLES / "mass_chain.toml")
    assert len(plant.states) == 10
    # a fast variant: the first 20 s of the 40 s experiment
    summary = run_example(designs, "mass_chain", tmp_path, stop_time=20.0)
    assert set(verdicts(summary)) == {"l2_d0", "l2_d2", "li2_d0", "li2_d2"}
    assert all(v["rho_inside_P"] for v in verdicts(summary).values())
    # 12 states in the generalized plant; gamma measured 0.861 (l2) and 0.917 (li2)
    assert all(0.0 < g < 1.5 for g in summary["gamma"].values()), summary["gamma"]


@pytest.mark.slow
def test_unbalanced_disk_swings_near_the_top_within_its_limits(designs, tmp_path):
    summary = run_example(designs, "unbalanced_disk", tmp_path)
    assert set(verdicts(summary)) == {"l2_d0", "l2_d02", "li2_d0", "li2_d02"}
    assert all(v == {"tracks": True, "rho_inside_P": True} for v in verdicts(summary).values())
    for run in summary["runs"]:
        assert run["checks"]["u_within_limits"]
        # the angle reached and held is 2.6 rad: sin(2.6) m g l of the 1.5 N m is needed
        assert run["metrics"]["max_abs_e_last"] <= 0.02 * 2.6


@pytest.mark.slow
def test_reactor_tracks_its_temperature_with_the_conversion_measured_only(designs, tmp_path):
    summary = run_example(designs, "reactor", tmp_path)
    assert set(verdicts(summary)) == {"li2_d0", "li2_d02"}
    assert all(v == {"tracks": True, "rho_inside_P": True} for v in verdicts(summary).values())
    run = next(r for r in summary["runs"] if r["case"] == "d0")
    assert run["reference_signal"] == "step:1.0499:1.4:2"
    header = (tmp_path / "experiment" / "li2_d0" / "trajectory.csv").read_text().split("\n")[0]
    columns = header.split(",")
    # one reference (the temperature's); the conversion c goes plant -> controller
    assert "r_T" in columns and "r_c" not in columns and "c" in columns
    conns, refs, _ = closed_loop_connections(tmp_path / "reactor_plant.fmu",
                                             tmp_path / "reactor_li2_controller.fmu")
    assert refs == ["r_T"] and ("plant.c", "controller.c") in conns
