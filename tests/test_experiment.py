"""The paper's experiment (generator/experiment.py): metrics, the claim, the frozen-rho process
sensitivity against the L2 bound, the `simulate` command with every kind of bad input, and the
full 20 s experiment (slow)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_cosim import artifacts

from generator.errors import SimulationError
from generator.experiment.metrics import closed_loop_metrics
from generator.experiment.paper import assess_claim, format_summary_table, run_paper_experiment
from generator.experiment.sensitivity import process_sensitivity


@pytest.fixture(scope="module")
def built():
    return artifacts()


# ------------------------------------------------------------------------------------------
# metrics
# ------------------------------------------------------------------------------------------

def test_metrics_of_known_step_responses():
    t = np.arange(0, 20.0 + 1e-9, 1e-3)
    ts, a, w = 5.0, 0.8, 3.0
    s = np.clip(t - ts, 0, None)
    r = np.where(t >= ts, 0.3, 0.0)
    y = 0.3 * (1 - np.exp(-a * s) * (np.cos(w * s) + a / w * np.sin(w * s)))
    u = np.sin(t)
    rho = y ** 2
    m = closed_loop_metrics(t, r, y, u, rho, lower=[0.0], upper=[0.1], step=(0.0, 0.3, ts))
    # second-order response: overshoot exp(-a pi / w)
    assert m["overshoot_percent"] == pytest.approx(100 * np.exp(-a * np.pi / w), rel=1e-4)
    # the 2 % band: the envelope exp(-a s) sqrt(1 + (a/w)^2) crosses 0.02 at most there
    bound = np.log(np.sqrt(1 + (a / w) ** 2) / 0.02) / a
    assert 0.8 * bound < m["settling_time"] <= bound + 1e-3
    last = t >= 15.0
    assert m["max_abs_e_last"] == pytest.approx(np.max(np.abs(r - y)[last]))
    assert m["peak_to_peak_e_last"] == pytest.approx(np.ptp((r - y)[last]))
    assert m["peak_to_peak_e_after_step"] == pytest.approx(np.ptp((r - y)[t >= ts]))
    assert m["max_rho"] == pytest.approx(np.max(y) ** 2)
    outside = (rho > 0.1)[:-1]
    assert m["time_rho_outside"] == pytest.approx(1e-3 * outside.sum(), rel=1e-9)
    assert m["u_min"] == pytest.approx(-1, abs=1e-6) and m["u_max"] == pytest.approx(1, abs=1e-6)


def test_metrics_of_a_loop_that_does_not_settle():
    t = np.arange(0, 10.0 + 1e-9, 1e-2)
    y = 0.3 + 0.1 * np.sin(5 * t)
    m = closed_loop_metrics(t, np.full_like(t, 0.3), y, 0 * t, y ** 2, lower=[0.0], upper=[2.0],
                            step=(0.0, 0.3, 0.0))
    assert m["settling_time"] is None
    assert m["peak_to_peak_e_last"] == pytest.approx(0.2, rel=1e-3)
    assert m["time_rho_outside"] == 0.0


def _run(design, dist, **metrics):
    base = dict(step_height=0.3, max_abs_e_last=1e-5, peak_to_peak_e_last=1e-5,
                peak_to_peak_e_after_step=0.4, settling_time=3.0,
                overshoot_percent=20.0, max_rho=0.3, time_rho_outside=0.0, u_min=-1, u_max=1)
    base.update(metrics)
    return {"design": design, "disturbance_N": dist, "complete": True, "metrics": base}


def test_claim_is_decided_from_the_numbers():
    runs = {("l2", 0.0): _run("l2", 0.0), ("li2", 0.0): _run("li2", 0.0),
            ("l2", 6.0): _run("l2", 6.0, peak_to_peak_e_after_step=7.0, max_rho=15.0,
                              time_rho_outside=2.0, settling_time=None),
            ("li2", 6.0): _run("li2", 6.0)}
    claim = assess_claim(runs)
    assert claim["reproduced"] and "reproduced" in claim["statement"]
    assert len(claim["evidence"]) == 4 and "max rho = 15" in claim["evidence"][2]
    # an L2 loop that rejects the disturbance contradicts the paper
    runs[("l2", 6.0)] = _run("l2", 6.0)
    claim = assess_claim(runs)
    assert not claim["reproduced"]
    assert "l2_oscillates_with_6N" in claim["statement"]
    del runs[("li2", 6.0)]
    assert "could not be assessed" in assess_claim(runs)["statement"]


# ------------------------------------------------------------------------------------------
# process sensitivity of the L2 loop at frozen rho
# ------------------------------------------------------------------------------------------

def test_process_sensitivity_respects_the_l2_bound(built):
    plant, controllers, _ = built
    # the LMIs hold on the 11-point grid of P: there the frozen loop's weighted gain <= gamma,
    # so |d_in -> e| <= gamma / |W1 W3| at every frequency
    rhos = np.linspace(0.0, 2.0, 11)
    w = np.logspace(-7, 4, 230)
    sens = process_sensitivity(plant, controllers["l2"], rhos, w)
    assert all(sens["stable"])
    assert np.all(sens["magnitude"] <= sens["gamma"] * sens["bound"] * (1 + 1e-6))
    # a low-pass W1 with DC gain 1e4 and W3 = 1.5: the bound tends to 1/(1e4 * 1.5) at DC
    assert sens["bound"][0] == pytest.approx(1 / 1.5e4, rel=1e-3)
    # the d_in -> e DC gain matches the magnitude curve's low-frequency end
    np.testing.assert_allclose(sens["dc_gain"], sens["magnitude"][:, 0], rtol=1e-3)


# ------------------------------------------------------------------------------------------
# lpvfmu simulate
# ------------------------------------------------------------------------------------------

def _args(fmus, out, **kw):
    a = dict(plant=str(fmus["plant2"]), controller=str(fmus["li2_3"]), stop_time=6.0,
             step_size=1e-3, reference="step:0:0.3:5", disturbance="6", mode="gauss-seidel",
             out=str(out), model=None)
    a.update(kw)
    return a


def simulate_command(args: dict) -> int:
    """`lpvfmu simulate` through the CLI's entry point."""
    from generator.cli import main
    argv = ["simulate", "--no-progress"]
    for key, value in args.items():
        if value is not None:
            argv += [f"--{key.replace('_', '-')}", str(value)]
    return main(argv)


def simulate_library(args: dict) -> dict:
    from generator.experiment.runs import simulate
    return simulate(args["plant"], args["controller"], args["out"], reference=args["reference"],
                    disturbance=args["disturbance"], stop_time=args["stop_time"],
                    step_size=args["step_size"], mode=args["mode"], model=args["model"],
                    progress=False)


@pytest.fixture(scope="module")
def fmus_with_json(built, tmp_path_factory):
    """The li2 FMI 3 controller FMU with its synthesis JSON beside it (as `generate` writes)."""
    import shutil

    from generator.interop.controller_json import write_controller_json
    from generator.lpv.genplant import generalized_plant
    plant, controllers, fmus = built
    d = tmp_path_factory.mktemp("with_json")
    ctrl = d / "duffing_li2_controller.fmu"
    shutil.copy(fmus["li2_3"], ctrl)
    write_controller_json(d / "duffing_li2_controller.json", controllers["li2"].incremental, plant,
                          generalized_plant(plant, "li2"), None)
    return {**fmus, "li2_3": ctrl}


def test_simulate_command_writes_trajectory_and_report(fmus_with_json, tmp_path, capsys):
    out = tmp_path / "run"
    assert simulate_command(_args(fmus_with_json, out)) == 0
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["time", "r", "d_in", "y", "x1", "x2"] and {"u", "rho"} <= set(header)
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert data.shape == (6001, len(header))
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is True and rep["mode"] == "gauss-seidel" and rep["step_size"] == 1e-3
    assert rep["fmi_versions"] == {"plant": "2.0", "controller": "3.0"}
    assert rep["deviation"]["sampled_data"]["max_abs_dy"] <= 1e-7
    assert rep["deviation"]["continuous"]["max_abs_dy"] <= 5e-3
    assert rep["metrics"]["max_rho"] == pytest.approx(np.max(data[:, header.index("rho")]))
    assert "deviation from the sampled-data reference" in capsys.readouterr().out


def test_simulate_command_without_json_skips_the_references(built, tmp_path):
    out = tmp_path / "run"
    assert simulate_command(_args(built[2], out, stop_time=1.0, mode="jacobi")) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] and rep["deviation"] is None and rep["mode"] == "jacobi"
    assert "references skipped" in rep["deviation_note"]


@pytest.mark.parametrize("change, message", [
    (dict(plant="missing.fmu"), "plant: FMU 'missing.fmu' not found"),
    (dict(step_size=0.0), "step size must be positive"),
    (dict(step_size=-1e-3), "step size must be positive"),
    (dict(reference="wobble:1"), "reference: unknown signal 'wobble:1'"),
    (dict(controller="PLANT"), "do not form a loop"),
])
def test_simulate_bad_input_writes_nothing(built, tmp_path, change, message):
    fmus = built[2]
    if change.get("controller") == "PLANT":
        change = dict(controller=str(fmus["plant3"]))
    if change.get("plant") == "missing.fmu":
        change = dict(plant="missing.fmu")
    out = tmp_path / "run"
    out.mkdir()
    (out / "trajectory.csv").write_text("stale\n")
    with pytest.raises(SimulationError, match=message):
        simulate_library(_args(fmus, out, **change))
    # an argument error writes nothing: an earlier run's files stay as they were
    assert sorted(p.name for p in out.iterdir()) == ["trajectory.csv"]
    assert (out / "trajectory.csv").read_text() == "stale\n"


def test_cli_exits_2_and_writes_nothing_for_a_bad_option(built, tmp_path, capsys):
    from generator.cli import main
    fmus = built[2]
    out = tmp_path / "run"
    code = main(["simulate", "--plant", str(fmus["plant2"]), "--controller", str(fmus["li2_2"]),
                 "--stop-time", "1", "--step-size", "0", "--out", str(out), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "step size must be positive" in err[0]
    assert not out.exists()


def test_partial_trajectory_of_a_failing_run(built, tmp_path, monkeypatch):
    import generator.experiment.runs as exp
    from generator.sim.results import IncompleteSimulation
    fmus = built[2]
    out = tmp_path / "run"
    real = exp.simulate_closed_loop
    # a softening spring (k2 < 0) with 6 N escapes in finite time: the plant FMU fails mid-run
    monkeypatch.setattr(exp, "simulate_closed_loop",
                        lambda *a, **kw: real(*a, **kw, parameters={"plant.k2": -50.0}))
    with pytest.raises(IncompleteSimulation, match="plant failed at t = 0.97"):
        exp.run_closed_loop(fmus["plant2"], fmus["li2_2"], out, reference="step:0:0.3:5",
                            disturbance=6.0, stop_time=2.0, step_size=1e-3)
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False and "failed at t = 0.97" in rep["error"]
    assert rep["steps_done"] == rep["recorded_points"] - 1
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert 900 < len(data) < 1000 and data[-1, 0] == pytest.approx(0.975, abs=2e-3)


# ------------------------------------------------------------------------------------------
# the experiment
# ------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_paper_experiment_reproduces_the_claim(built, tmp_path):
    plant, controllers, fmus = built
    summary = run_paper_experiment(plant, {"plant": fmus["plant3"], "l2": fmus["l2_3"],
                                           "li2": fmus["li2_3"]}, controllers, tmp_path)
    exp = tmp_path / "experiment"
    assert summary["passed"], format_summary_table(summary)
    assert summary["claim"]["reproduced"], summary["claim"]
    for name in ("l2_d0", "l2_d6", "li2_d0", "li2_d6"):
        rep = json.loads((exp / name / "report.json").read_text())
        assert rep["complete"] and rep["fmi_versions"]["controller"] == "3.0"
        assert len((exp / name / "trajectory.csv").read_text().splitlines()) == 20002
        if name != "l2_d6":
            assert rep["deviation"]["sampled_data"]["max_abs_dy"] <= 1e-7
    for png in ("tracking_no_disturbance", "tracking_disturbance", "control_input_disturbance",
                "process_sensitivity_l2"):
        data = (exp / f"{png}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20000
    table = format_summary_table(summary)
    assert table.count("\n") >= 8 and "l2_d6" in table and "reproduced" in table
