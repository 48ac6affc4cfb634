"""One experiment path: the paper's claim keyed on the designs' kind and the cases'
disturbances, the Monte Carlo judged by the experiment's own verdicts and metrics."""

from __future__ import annotations

import numpy as np
import pytest

from generator.campaign import montecarlo
from generator.campaign.report import GAMMA_RTOL, CampaignSummary
from generator.experiment.metrics import closed_loop_metrics
from generator.experiment.paper import assess_claim
from generator.experiment.runner import rho_inside, settles, tracks
from generator.experiment.scenario import SETTLING_BAND, TRACK_TOL, WINDOW


def _run(design, dist, **metrics):
    base = dict(step_height=0.3, max_abs_e_last=1e-5, peak_to_peak_e_last=1e-5,
                peak_to_peak_e_after_step=0.4, settling_time=3.0, reference_span=0.3,
                overshoot_percent=20.0, max_rho=0.3, time_rho_outside=0.0, u_min=-1, u_max=1)
    base.update(metrics)
    return {"design": design, "disturbance_N": dist, "complete": True, "metrics": base}


def test_the_claim_follows_the_cases_disturbance_not_a_literal():
    """A 4 N case is judged as the 6 N one is: the verdicts carry the case's disturbance."""
    runs = {("l2", 0.0): _run("l2", 0.0), ("li2", 0.0): _run("li2", 0.0),
            ("l2", 4.0): _run("l2", 4.0, peak_to_peak_e_after_step=7.0, time_rho_outside=2.0),
            ("li2", 4.0): _run("li2", 4.0)}
    claim = assess_claim(runs)
    assert claim["reproduced"], claim
    assert set(claim["verdicts"]) == {
        "l2_tracks_without_disturbance", "li2_tracks_without_disturbance",
        "l2_oscillates_with_4N", "l2_rho_leaves_P_with_4N",
        "li2_settles_with_4N", "li2_rho_inside_P_with_4N"}
    assert "with 4 N the L2 loop oscillates" in claim["statement"]


def test_the_claim_needs_both_kinds_of_design():
    """Two incremental-only runs cannot show the contrast the paper claims."""
    runs = {("li2", 0.0): _run("li2", 0.0), ("li2", 6.0): _run("li2", 6.0)}
    claim = assess_claim(runs)
    assert not claim["reproduced"] and "could not be assessed" in claim["statement"]


def _scenario(e_last, settling=2.0, outside=0.0):
    return {"complete": True, "max_abs_e_last": e_last, "settling_time": settling,
            "reference_span": 0.3, "time_rho_outside": outside}


@pytest.mark.parametrize("d0, d6, expected", [
    (_scenario(1e-4), _scenario(1e-4), (True, True, True, True)),
    (_scenario(TRACK_TOL * 0.3 * 1.01), _scenario(1e-4), (False, True, True, False)),
    (_scenario(1e-4), _scenario(1e-4, settling=None), (True, False, True, False)),
    (_scenario(1e-4), _scenario(1e-4, outside=0.01), (True, True, False, False)),
    (_scenario(1e-4), {"complete": False, "error": "x"}, (True, False, False, False)),
])
def test_monte_carlo_verdicts_are_the_experiments(d0, d6, expected):
    v = montecarlo.verdicts({"scenarios": {"d0": d0, "d6": d6}})
    assert (v["tracks_without_disturbance"], v["settles_with_disturbance"], v["rho_inside_P"],
            v["meets_all"]) == expected
    assert v["tracks_without_disturbance"] == bool(tracks(d0))
    if d6.get("complete"):
        assert v["settles_with_disturbance"] == bool(settles(d6))
        assert v["rho_inside_P"] == (rho_inside(d0) and rho_inside(d6))


def test_monte_carlo_metrics_are_the_experiments():
    """scenario_metrics gives experiment.metrics' numbers for the same trajectory."""
    t = np.arange(0, 20.001, 1e-3)
    step = (0.0, 0.3, 5.0)
    r = np.where(t >= 5.0, 0.3, 0.0)[:, None]
    y = r * (1 - np.exp(-np.clip(t - 5.0, 0, None)))[:, None]
    rho = y ** 2

    from types import SimpleNamespace
    run = SimpleNamespace(complete=True, r=r, y=y, u=2 * y, rho=rho)
    cfg = SimpleNamespace(rho_lower=[0.0], rho_upper=[2.0])
    mine = montecarlo.scenario_metrics(cfg, t, run, step)
    theirs = closed_loop_metrics(t, r, y, 2 * y, rho, lower=[0.0], upper=[2.0], step=step,
                                 window=WINDOW)
    assert mine["complete"] and set(montecarlo.SCENARIO_METRICS) <= set(mine)
    for key in montecarlo.SCENARIO_METRICS:
        assert mine[key] == theirs[key], key
    assert mine["settling_time"] == pytest.approx(-np.log(SETTLING_BAND), abs=2e-3)


def test_the_prose_is_built_from_the_thresholds():
    assert f"{TRACK_TOL:.0%}" in montecarlo.VERDICTS_TEXT and f"{WINDOW:g} s" in montecarlo.VERDICTS_TEXT
    assert CampaignSummary.gain_tolerance.fget(None) == f"verdict: ratio <= gamma (1 + {GAMMA_RTOL:g})"
