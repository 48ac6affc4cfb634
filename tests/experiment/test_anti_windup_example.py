"""The anti-windup example (examples/anti_windup.py, README "Actuator limits and anti-windup"):
the built-in Duffing with u <= 8 N, the 0.5 m step at t = 5 s and the 6 N disturbance over 20 s.
The issue's claims on it: with clamp the li2 loop settles (max |e| over the last 5 s <= 0.006 m)
and overshoots no more than with none; the README's reason why the same comparison says nothing
for l2 (its loop without a limit does not survive the disturbance); and the example itself
still runs through the FMUs."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from testkit import EXAMPLES

SETTLED = 0.006     # m, the bound on max |e| over the last 5 s


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("anti_windup_example", EXAMPLES / "anti_windup.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_li2_clamp_settles_and_overshoots_no_more_than_none(example, designs):
    designed = designs.get("li2", check=False)
    clamp = example.reference_metrics(designed, "clamp")
    none = example.reference_metrics(designed, "none")
    assert clamp["max_abs_e_last"] <= SETTLED, clamp
    assert clamp["overshoot_percent"] <= none["overshoot_percent"], (clamp, none)
    assert clamp["u_max"] <= example.U_MAX < example.reference_metrics(designed, example.NO_LIMIT)["u_max"]


def test_l2_loop_without_a_limit_does_not_settle_there(example, designs):
    unlimited = example.reference_metrics(designs.get("l2", check=False), example.NO_LIMIT)
    # the README's reason: the l2 design's loop leaves the reference by metres (u over 1 kN)
    assert unlimited is None or (unlimited["max_abs_e_last"] > 1.0 and unlimited["u_max"] > 1e3), unlimited


@pytest.mark.slow
def test_example_runs_through_the_fmus(example, tmp_path):
    results = example.run(tmp_path, ["li2"], laws=("clamp",), stop_time=6.0)
    report, result = results["li2", "clamp"]
    assert report["complete"] and report["deviation"]["sampled_data"]["max_abs_dy"] <= 1e-7
    u = np.asarray(result["controller.u"])
    assert np.max(u) <= example.U_MAX < np.max(np.asarray(result["controller.u_unsat"]))
    assert (tmp_path / "clamp" / "li2_d6" / "trajectory.csv").is_file()


def test_disk_rows_of_the_sweep(example):
    """The disk-like case of the sweep (a step near the upright, +-10 V): clamp lets the li2
    controller wind up and spins the disk the wrong way; the li2 default (back-calculation)
    tracks within the excursion bound."""
    import warnings

    import generator as lpv
    from generator.designs import DESIGNS
    from generator.experiment.runner import transient
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        designed = lpv.design_controller(lpv.load_model(example.DISK), "li2", check=False)
    clamp = example.disk_metrics(designed, "clamp", 10.0, 2.5)
    default = example.disk_metrics(designed, DESIGNS["li2"].default_anti_windup, 10.0, 2.5)
    assert clamp["peak_abs_e_after_change"] > 20.0 and transient(clamp)["tracks"] is False
    assert default["peak_abs_e_after_change"] <= 2 * 2.5 and transient(default)["tracks"] is True
