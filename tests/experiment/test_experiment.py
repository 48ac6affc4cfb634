"""The experiment stage (generator/experiment/): metrics, the paper's claim, the frozen-rho
process sensitivity against the L2 bound, the `simulate` command with every kind of bad input,
a model's own [experiment] (its cases, the default one, the checks and verdicts, parallel runs,
`generate` with a user's table) and the full 20 s paper experiment (slow)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from testkit import EXAMPLES

from generator.cli_tables import format_paper_table
from generator.errors import ModelError, SimulationError
from generator.experiment.cases import experiment_plan, output_ranges
from generator.experiment.metrics import closed_loop_metrics
from generator.experiment.paper import (
    assess_claim,
    is_paper_experiment,
    run_paper_experiment,
)
from generator.experiment.runner import run_cases, tracks
from generator.experiment.scenario import PAPER
from generator.experiment.sensitivity import process_sensitivity
from generator.model import builtin_model, load_model
from generator.sim.options import RunOptions


@pytest.fixture(scope="module")
def built(artifacts):
    return artifacts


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

@pytest.mark.slow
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
    from generator.lpv.embedding import resolve_design
    from generator.lpv.genplant import generalized_plant
    plant, controllers, fmus = built
    d = tmp_path_factory.mktemp("with_json")
    ctrl = d / "duffing_li2_controller.fmu"
    shutil.copy(fmus["li2_3"], ctrl)
    write_controller_json(d / "duffing_li2_controller.json", controllers["li2"].incremental, plant,
                          generalized_plant(plant, *resolve_design(plant, "li2")), None)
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
    from generator.errors import IncompleteSimulation
    fmus = built[2]
    out = tmp_path / "run"
    real = exp.cosimulate
    # a softening spring (k2 < 0) with 6 N escapes in finite time: the plant FMU fails mid-run
    monkeypatch.setattr(exp, "cosimulate",
                        lambda *a, **kw: real(*a, **kw, parameters={"plant.k2": -50.0}))
    with pytest.raises(IncompleteSimulation, match="plant failed at t = 0.97"):
        exp.run_closed_loop(fmus["plant2"], fmus["li2_2"], out, reference="step:0:0.3:5",
                            disturbance=6.0, options=RunOptions(stop_time=2.0, step_size=1e-3))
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
    assert summary["passed"], format_paper_table(summary)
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
    table = format_paper_table(summary)
    assert table.count("\n") >= 8 and "l2_d6" in table and "reproduced" in table


# ------------------------------------------------------------------------------------------
# a model's [experiment]: the paper's numbers once, cases, the default, errors
# ------------------------------------------------------------------------------------------

DUFFING_TEXT = (EXAMPLES / "duffing.toml").read_text()
PAPER_TABLE = DUFFING_TEXT[DUFFING_TEXT.index("[experiment]"):]
#: the table of the issue, as a user would write it
USER_TABLE = """[experiment]
stop_time = 15.0
step_size = 1e-3
reference = "step:0:0.3:2"
[experiment.cases.d0]
disturbance = "constant:0"
[experiment.cases.d05]
disturbance = "constant:0.5"
"""


def write_model(tmp_path, table: str, name: str = "model.toml"):
    path = tmp_path / name
    path.write_text(DUFFING_TEXT.replace(PAPER_TABLE, table))
    return path


def test_the_papers_numbers_are_the_builtin_models_experiment():
    # PAPER (the CLI defaults of simulate/export) is read from duffing.toml without the loader:
    # it must say what the validated table says
    exp = builtin_model().experiment
    assert (PAPER.stop_time, PAPER.step_size) == (exp.stop_time, exp.step_size)
    assert PAPER.cases == tuple(c.name for c in exp.cases) == ("d0", "d6")
    assert all(c.reference[0].text == PAPER.reference == "step:0:0.3:5" for c in exp.cases)
    plan = experiment_plan(builtin_model())
    assert PAPER.disturbances == tuple(c.disturbance[0](0.0) for c in plan.cases) == (0.0, 6.0)


def test_which_experiment_is_the_papers(tmp_path):
    assert is_paper_experiment(builtin_model())
    assert is_paper_experiment(load_model(EXAMPLES / "duffing.toml"))   # the same, from a file
    assert not is_paper_experiment(load_model(write_model(tmp_path, USER_TABLE)))
    assert not is_paper_experiment(load_model(write_model(tmp_path, "")))
    other = tmp_path / "k2.toml"
    other.write_text(DUFFING_TEXT.replace("k2 = 5.0", "k2 = 4.0"))
    assert not is_paper_experiment(load_model(other))


def test_plan_of_a_declared_experiment(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "r.csv").write_text("time,value\n0,0\n1,0.2\n")
    table = USER_TABLE.replace('"step:0:0.3:2"', '"r.csv:hold"')
    plan = experiment_plan(load_model(write_model(tmp_path / "sub", table)))
    assert plan.declared and plan.note is None
    assert (plan.stop_time, plan.step_size) == (15.0, 1e-3)
    assert [c.name for c in plan.cases] == ["d0", "d05"]
    # a CSV signal's path is relative to the model file's folder, not the working directory
    ref = plan.cases[0].reference[0]
    assert ref.kind == "table" and ref(0.5) == 0.0 and ref(1.0) == 0.2
    assert plan.cases[1].disturbance[0](3.0) == 0.5
    # the command-line options override the table
    plan = experiment_plan(load_model(write_model(tmp_path, USER_TABLE)), stop_time=4.0,
                           step_size=1e-4)
    assert (plan.stop_time, plan.step_size) == (4.0, 1e-4)


@pytest.mark.parametrize("signal, message", [
    ('"wobble:1"', "unknown signal 'wobble:1'"),
    ('"step:0:0.3"', "'step' takes 3 numbers, got 2"),
    ('"step:0:x:2"', "parameters must be numbers"),
    ('"csv:absent.csv"', "signal file"),
])
def test_a_signal_that_does_not_parse_names_field_and_line(tmp_path, signal, message):
    path = write_model(tmp_path, USER_TABLE.replace('"constant:0.5"', signal))
    with pytest.raises(ModelError) as info:
        experiment_plan(load_model(path))
    err = info.value
    line = 1 + path.read_text().splitlines().index(f"disturbance = {signal}")
    assert (err.field, err.line, err.source) == ("experiment.cases.d05.disturbance", line, str(path))
    assert message in err.detail and str(err).startswith(f"{path}:{line}: field ")


def test_bad_options_of_the_plan_are_errors():
    with pytest.raises(SimulationError, match="step size must be positive"):
        experiment_plan(builtin_model(), step_size=0.0)
    with pytest.raises(SimulationError, match="stop time"):
        experiment_plan(builtin_model(), stop_time=-1.0)


def test_default_experiment_steps_10_percent_of_the_scheduled_range(tmp_path):
    duffing = load_model(write_model(tmp_path, ""))
    # rho = y^2 in [0, 2]: |y| <= sqrt(2)
    ((lo, hi),) = output_ranges(duffing)
    assert lo == pytest.approx(-np.sqrt(2), rel=1e-12) and hi == pytest.approx(np.sqrt(2), rel=1e-12)
    plan = experiment_plan(duffing)
    assert not plan.declared and [c.name for c in plan.cases] == ["nominal"]
    ((ref,),) = [c.reference for c in plan.cases]
    assert (ref.kind, ref.params) == ("step", (0.0, 0.283, 5.0))        # 10 % of 2 sqrt(2)
    assert plan.cases[0].disturbance[0](1.0) == 0.0 and (plan.stop_time, plan.step_size) == (20.0, 1e-3)
    assert "default experiment" in plan.note and "10 % of [-1.414, 1.414]" in plan.note
    # the step sits at a quarter of the horizon
    assert experiment_plan(duffing, stop_time=8.0).cases[0].reference[0].params == (0.0, 0.283, 2.0)
    # the pendulum: cos(y) >= cos(1.5) and sinc(y) >= sinc(1.5), both needed: |y| <= 1.5
    pendulum = dataclasses.replace(load_model(EXAMPLES / "pendulum.toml"), experiment=None)
    assert output_ranges(pendulum)[0] == pytest.approx((-1.5, 1.5), rel=1e-9)
    assert experiment_plan(pendulum).cases[0].reference[0].params == (0.0, 0.3, 5.0)


def test_default_experiment_when_the_ranges_do_not_bound_the_output(tmp_path):
    text = DUFFING_TEXT.replace(PAPER_TABLE, "").replace(
        'scheduling = { rho = { map = "y**2", range = [0.0, 2.0] } }',
        'scheduling = { rho = { map = "atan(y)", range = [-2.0, 2.0] } }')
    (tmp_path / "m.toml").write_text(text)
    plant = load_model(tmp_path / "m.toml")
    assert output_ranges(plant) == [(None, None)]
    plan = experiment_plan(plant)
    assert plan.cases[0].reference[0].params == (0.0, 1.0, 5.0)
    assert "do not bound this output" in plan.note
    # a start value outside P: rho = y^2 = 9 > 2
    (tmp_path / "s.toml").write_text(DUFFING_TEXT.replace(PAPER_TABLE, "").replace(
        'derivative = "x2"\n', 'derivative = "x2"\nstart = 3.0\n'))
    plant = load_model(tmp_path / "s.toml")
    assert output_ranges(plant) == [None]
    assert "start values put a scheduling variable outside P" in experiment_plan(plant).note
    assert experiment_plan(plant).cases[0].reference[0].params == (3.0, 4.0, 5.0)


def test_metrics_per_output_with_their_own_steps():
    t = np.arange(0, 10.0 + 1e-9, 1e-3)
    r = np.column_stack([np.where(t >= 1, 0.3, 0.0), np.where(t >= 4, -0.2, 0.0)])
    y1 = 0.3 * (1 - np.exp(-3 * np.clip(t - 1, 0, None)))
    y2 = np.where(t >= 4, -0.2 - 0.05 * np.sin(8 * t), 0.0)             # never settles
    y = np.column_stack([y1, y2])
    m = closed_loop_metrics(t, r, y, np.zeros((len(t), 2)), y ** 2, lower=[0, 0], upper=[2, 2],
                            step=[(0.0, 0.3, 1.0), (0.0, -0.2, 4.0)], window=2.5,
                            output_names=["a", "b"])
    a, b = m["per_output"]["a"], m["per_output"]["b"]
    assert a["overshoot_percent"] == 0.0 and b["overshoot_percent"] == pytest.approx(25.0, rel=1e-3)
    assert a["settling_time"] == pytest.approx(np.log(50) / 3, abs=2e-3) and b["settling_time"] is None
    assert m["settling_time"] is None and m["overshoot_percent"] == b["overshoot_percent"]
    assert (a["reference_span"], b["reference_span"]) == (pytest.approx(0.3), pytest.approx(0.2))
    assert m["max_abs_e_last"] == pytest.approx(0.05, rel=1e-3) == b["max_abs_e_last"]
    assert m["step_height"] == 0.3 and m["window"] == [7.5, 10.0]
    # tracking: each output against its own step
    assert not tracks(m)
    m["per_output"]["b"]["max_abs_e_last"] = 0.0039          # <= 2 % of 0.2
    assert tracks(m)
    m["per_output"]["b"]["max_abs_e_last"] = 0.0041
    assert not tracks(m)


def test_tracking_verdict_scales():
    assert tracks({"max_abs_e_last": 0.0059, "reference_span": 0.3})
    assert not tracks({"max_abs_e_last": 0.0061, "reference_span": 0.3})
    # an output held at a constant reference is judged against the other's step
    per = {"a": {"max_abs_e_last": 1e-3, "reference_span": 0.5},
           "b": {"max_abs_e_last": 9e-3, "reference_span": 0.0}}
    assert tracks({"per_output": per})
    per["b"]["max_abs_e_last"] = 1.1e-2
    assert not tracks({"per_output": per})
    # no reference moves: nothing to judge
    assert tracks({"max_abs_e_last": 0.1, "reference_span": 0.0}) is None


@pytest.mark.slow
def test_parallel_runs_give_the_same_results_as_serial(built, tmp_path):
    plant, controllers, fmus = built
    plan = experiment_plan(load_model(write_model(tmp_path, USER_TABLE)), stop_time=3.0)
    args = (plant, {"plant": fmus["plant2"], "l2": fmus["l2_2"], "li2": fmus["li2_2"]},
            controllers)
    serial = run_cases(*args, tmp_path / "serial", plan, workers=1, continuous=False)
    parallel = run_cases(*args, tmp_path / "parallel", plan, workers=2, continuous=False)
    names = [f"{o.task.design}_{o.task.case}" for o in parallel]
    assert names == [f"{o.task.design}_{o.task.case}" for o in serial] == \
        ["l2_d0", "l2_d05", "li2_d0", "li2_d05"]
    for name, a, b in zip(names, serial, parallel):
        assert a.error is None and b.error is None
        assert (tmp_path / "serial" / name / "trajectory.csv").read_bytes() == \
            (tmp_path / "parallel" / name / "trajectory.csv").read_bytes()
        assert a.report["metrics"] == b.report["metrics"]
        assert a.report["deviation"] == b.report["deviation"]
        np.testing.assert_array_equal(a.result["plant.y"], b.result["plant.y"])
        assert a.report["deviation"]["sampled_data"]["max_abs_dy"] <= 1e-7


def _generate(argv):
    from generator.cli import main
    return main(["generate", *argv])


@pytest.mark.slow
def test_generate_runs_a_users_experiment(tmp_path, capsys):
    """The issue's acceptance table (a short variant: --stop-time 4)."""
    model = write_model(tmp_path, USER_TABLE)
    out = tmp_path / "out"
    code = _generate([str(model), "--out", str(out), "--stop-time", "4"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "experiment of duffing (declared): 2 case(s), 4 s" in text and "note:" not in text
    exp = out / "experiment"
    for run in ("l2_d0", "l2_d05", "li2_d0", "li2_d05", "li2x_d0", "li2x_d05"):
        header = (exp / run / "trajectory.csv").read_text().splitlines()[0].split(",")
        assert header == ["time", "r", "d_in", "y", "x1", "x2", "u", "rho"]
        data = np.loadtxt(exp / run / "trajectory.csv", delimiter=",", skiprows=1)
        assert data.shape == (4001, 8)
        assert data[:, 1].tolist() == [0.3 if t >= 2.0 - 1e-9 else 0.0 for t in data[:, 0]]
        assert np.all(data[:, 2] == (0.5 if run.endswith("d05") else 0.0))
        rep = json.loads((exp / run / "report.json").read_text())
        assert rep["complete"] and rep["case"] == run.split("_")[1]
        assert rep["deviation"]["sampled_data"]["max_abs_dy"] <= 1e-7
        # the tolerance is relative to the run's scale, max |r|, |y|
        scale = max(np.max(np.abs(data[:, 1])), np.max(np.abs(data[:, 3])))
        assert rep["checks"] == {f"sampled_data_max_dy<={1e-6 * scale:.3g}": True}
        assert rep["verdicts"]["rho_inside_P"] is True
        assert rep["metrics"]["window"] == [3.0, 4.0]
    summary = json.loads((exp / "summary.json").read_text())
    assert summary["kind"] == "model" and summary["passed"] and set(summary["gamma"]) == {"l2", "li2", "li2x"}
    for png in ("tracking_d0.png", "tracking_d05.png"):
        assert (exp / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (exp / "tracking_disturbance.png").exists()


@pytest.mark.slow
def test_generate_without_experiment_prints_the_default(tmp_path, capsys):
    model = write_model(tmp_path, "")
    out = tmp_path / "out"
    assert _generate([str(model), "--out", str(out), "--design", "li2", "--stop-time", "3"]) == 0
    text = capsys.readouterr().out
    assert "note: " in text and "no [experiment] table, so the default experiment runs: " \
        "y: step:0:0.283:0.75" in text
    rep = json.loads((out / "experiment" / "li2_nominal" / "report.json").read_text())
    assert rep["reference_signal"] == "step:0:0.283:0.75" and rep["disturbance_signal"] == "constant:0"


@pytest.mark.parametrize("table, field", [
    (USER_TABLE.replace('"step:0:0.3:2"', '"step:0:0.3"'), "experiment.reference"),
    (USER_TABLE.replace("[experiment.cases.d05]", "[experiment.cases.d05]\nreference = [1, 2]"),
     "experiment.cases.d05.reference"),
    (USER_TABLE.replace("step_size", "step"), "experiment.step"),
    (USER_TABLE.replace("[experiment.cases.d05]", '[experiment.cases."d 5"]'), "experiment.cases.d 5"),
])
def test_a_bad_experiment_stops_generate_before_any_synthesis(tmp_path, capsys, monkeypatch,
                                                             table, field):
    import generator.synthesis.design as design
    monkeypatch.setattr(design, "design_controller",
                        lambda *_a, **_k: pytest.fail("synthesized despite a bad [experiment]"))
    model = write_model(tmp_path, table)
    out = tmp_path / "out"
    assert _generate([str(model), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"lpvfmu: error: {model}:") and f"field '{field}'" in err[0]
    assert not out.exists()
