"""The whole transient judged: undershoot (the wrong-way excursion), the peak |e| after the
reference change, every scheduling variable's range; "tracks" needs the run to settle AND its
peak |e| to stay within the bound (2x the step, or `[experiment] max_excursion`). The disk-like
plant of tests/data (sin gravity, +-10 V) spins the wrong way with clamp, and the verdict says
so; with the default law (li2: back-calculation) it tracks."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
from testkit import DATA

from generator.errors import ModelError
from generator.experiment.metrics import closed_loop_metrics
from generator.experiment.runner import transient
from generator.model import load_model, model_from_dict

DISK = DATA / "unbalanced_disk.toml"


def _step_run(dip: float, *, t_end: float = 10.0):
    """A unit step at t = 1 s answered by a dip to -dip at t = 2 s, then settling at 1."""
    t = np.arange(0.0, t_end, 1e-3)
    r = np.where(t >= 1.0, 1.0, 0.0)
    y = np.where(t < 1.0, 0.0, np.interp(t, [1.0, 2.0, 4.0, t_end], [0.0, -dip, 1.0, 1.0]))
    rho = np.column_stack([np.cos(y), np.sin(y)])
    return closed_loop_metrics(t, r, y, 2 * y, rho, lower=[-1.0, -1.0], upper=[1.0, 1.0],
                               step=(0.0, 1.0, 1.0), window=2.5, rho_names=["c", "s"])


def test_undershoot_and_peak_error_are_measured():
    m = _step_run(0.5)
    assert m["undershoot_percent"] == pytest.approx(50.0, abs=1e-9)
    assert m["overshoot_percent"] == 0.0
    assert m["peak_abs_e_after_change"] == pytest.approx(1.5, abs=1e-9)     # e = 1 - (-0.5)
    # y rises from -0.5 at 2 s to 1 at 4 s: into the 2 % band at y = 0.98
    assert m["settling_time"] == pytest.approx(2.0 + 2.0 * 1.48 / 1.5 - 1.0, abs=2e-3)
    # every scheduling variable's own range (cos(y) dips to cos(1) = 0.54 at y = 1)
    assert m["rho"]["c"]["max"] == 1.0 and m["rho"]["c"]["min"] == pytest.approx(np.cos(1.0), abs=1e-6)
    assert m["rho"]["s"]["min"] == pytest.approx(np.sin(-0.5), abs=1e-6)
    judged = transient(m)
    assert judged["tracks"] is True and judged["text"] == "tracks"


def test_a_settled_run_after_a_large_excursion_does_not_track():
    m = _step_run(2.5)                 # peak |e| 3.5 > 2 x the step
    judged = transient(m)
    assert judged["settles"] is True and judged["within_bound"] is False and judged["tracks"] is False
    assert judged["text"] == "settles after an excursion of 3.5 (peak |e| after the reference change; bound 2)"
    assert transient(m, max_excursion=4.0)["tracks"] is True     # the model's own bound
    assert transient(m, max_excursion=3.0)["tracks"] is False


def test_a_run_that_does_not_settle_says_so():
    m = _step_run(0.5, t_end=3.0)      # still rising at the end
    judged = transient(m)
    assert judged["tracks"] is False and judged["text"].startswith("does not settle: max|e|")


def test_max_excursion_is_read_and_checked():
    data = load_model(DISK).to_dict()
    data["experiment"]["max_excursion"] = 1.5
    plant = model_from_dict(copy.deepcopy(data), source="disk")
    assert plant.experiment.max_excursion == 1.5
    from generator.experiment.cases import experiment_plan
    assert experiment_plan(plant).max_excursion == 1.5
    data["experiment"]["max_excursion"] = -1.0
    with pytest.raises(ModelError, match="experiment.max_excursion"):
        model_from_dict(data, source="disk")


def _disk_experiment(law: str | None, out):
    """The disk's declared experiment (8 s, step 0 -> 2.5 rad at 1 s) through the one
    experiment path, li2 with the given anti-windup law (None: the default)."""
    import generator as lpv
    from generator.experiment.cases import experiment_plan
    from generator.experiment.runner import run_experiment
    data = load_model(DISK).to_dict()
    if law is not None:
        data["inputs"]["u"]["anti_windup"] = law
    plant = model_from_dict(data, source=f"disk, {law or 'default law'}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        designed = {"li2": lpv.design_controller(plant, "li2", check=False)}
    built = lpv.build_fmus(plant, designed, out)
    return run_experiment(plant, built.fmus(), built.controllers, out, experiment_plan(plant))


@pytest.mark.slow
def test_disk_spins_with_clamp_and_the_verdict_says_so(tmp_path):
    from generator.cli_tables import format_experiment_table
    summary = _disk_experiment("clamp", tmp_path / "clamp")
    run = summary["runs"][0]
    assert run["complete"], run.get("error")
    m = run["metrics"]
    # the wrong-way spin: y far below the start, beyond several turns
    assert m["undershoot_percent"] > 100 * 3 * 2 * np.pi / 2.5
    assert m["peak_abs_e_after_change"] > 20.0 > run["transient"]["per_output"][""]["bound"]
    assert run["verdicts"]["tracks"] is False
    assert "the controller wound up" in run["transient"]["text"]
    assert m["u_min"] == -10.0 and m["u_max"] == 10.0 and m["time_saturated"] > 1.0
    # the comparison is checked where it is meaningful (before the wind-up), at today's tolerance
    assert run["wound_up"]["time"] > 1.0
    assert run["checks"]["u_within_limits"] is True
    assert all(run["checks"].values()), run["checks"]
    # the continuous reference stops within its budget, reported as its own failure
    assert run["wall_time"]["continuous_reference"] < 2.0
    if "continuous_reference_note" in run:
        assert run["continuous_reference_note"].startswith("failed: ")
    table = format_experiment_table(summary)
    assert "li2_d0: does not settle" in table and " NO " in table
    assert "ok: " not in table      # no legend of a state that did not occur


@pytest.mark.slow
def test_disk_tracks_with_the_default_law(tmp_path):
    summary = _disk_experiment(None, tmp_path / "default")
    run = summary["runs"][0]
    assert run["complete"] and run["verdicts"] == {"tracks": True, "rho_inside_P": True}
    m = run["metrics"]
    assert m["undershoot_percent"] < 1.0 and m["overshoot_percent"] < 5.0
    assert m["peak_abs_e_after_change"] <= 2 * 2.5
    assert "wound_up" not in run and all(run["checks"].values()), run["checks"]
    assert summary["passed"] is True


def test_a_failed_reference_is_reported_as_its_own_failure(tmp_path, monkeypatch):
    """A reference that fails (here made to) is an info note with its reason: no check of
    the FMUs fails because of it and the run does not read 'pass' in its place."""
    import generator as lpv
    from generator.errors import SimulationError
    from generator.experiment import runs
    from generator.experiment.runner import add_checks, checks_state
    from generator.sim.options import RunOptions
    plant = load_model(DISK)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        designed = {"li2": lpv.design_controller(plant, "li2", check=False)}
    built = lpv.build_fmus(plant, designed, tmp_path / "fmus")

    def failing(*_a, **_k):
        raise SimulationError("sampled-data reference: plant integration failed on [1, 1.001] s: made up")

    def failing_continuous(*_a, **_k):
        raise SimulationError("continuous reference: made up too")

    monkeypatch.setattr(runs, "references_for", lambda controller: (failing, failing_continuous))
    report, result = runs.run_closed_loop(
        built.plant_fmu, built.controller_fmus["li2"], tmp_path / "run", reference="step:0:1:0.5",
        disturbance=0.0, options=RunOptions(stop_time=2.0, step_size=1e-3), plant=plant,
        controller=designed["li2"][1], progress=False)
    assert report["complete"]
    assert report["sampled_data_reference_note"] == "failed: plant integration failed on [1, 1.001] s: made up"
    assert report["continuous_reference_note"] == "failed: made up too"
    add_checks(report, result, plant, 1e-3)
    assert not any(k.startswith(("sampled_data", "continuous")) for k in report["checks"])
    # u within its limits is the one check made: the comparisons are not, so the run reads info
    assert report["checks"] == {"u_within_limits": True}
    assert report["unchecked"] == ["sampled-data reference failed: plant integration failed on "
                                   "[1, 1.001] s: made up"]
    assert checks_state(report) == "info"


def test_a_step_after_the_horizon_is_not_judged():
    """Two outputs, the second's reference steps after the run ends: its step figures are
    not available (None, not a KeyError), the verdict says it is not judged, the first output
    is judged as before."""
    t = np.arange(0.0, 4.0, 1e-3)
    r = np.column_stack([np.where(t >= 1.0, 1.0, 0.0), np.zeros_like(t)])
    y1 = np.where(t < 1.0, 0.0, np.interp(t, [1.0, 2.0, 3.0, 4.0], [0.0, 1.2, 1.0, 1.0]))
    y = np.column_stack([y1, 0.01 * np.sin(t)])
    m = closed_loop_metrics(t, r, y, y[:, :1], y[:, :1], lower=[-2.0], upper=[2.0],
                            step=[(0.0, 1.0, 1.0), (0.0, -0.2, 8.0)], window=1.0,
                            output_names=["y1", "y2"])
    late = m["per_output"]["y2"]
    assert late["step_after_end"] is True and late["peak_to_peak_e_after_step"] is None
    assert late["overshoot_percent"] is None and late["settling_time"] is None
    # the worst over the outputs: not available where one output has nothing to judge
    assert m["peak_to_peak_e_after_step"] is None and m["settling_time"] is None
    assert m["per_output"]["y1"]["overshoot_percent"] == pytest.approx(20.0, abs=1e-6)
    v = transient(m)
    assert v["per_output"]["y2"]["settles"] is None
    assert "y2: not judged: its reference steps after the end of the run" in v["text"]
    assert v["per_output"]["y1"]["settles"] is True and v["tracks"] is True
    # only the late step: nothing judged, no verdict
    m2 = closed_loop_metrics(t, r[:, 1:], y[:, 1:], y[:, :1], y[:, :1], lower=[-2.0],
                             upper=[2.0], step=(0.0, -0.2, 8.0), window=1.0)
    assert m2["peak_to_peak_e_after_step"] is None and transient(m2)["tracks"] is None
