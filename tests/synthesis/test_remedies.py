"""Remedies of a failed synthesis (synthesis/remedies.py) on a plant whose first solve fails:
tests/data/stiff_disk.toml (a 100 rad/s disk with the Duffing's weights)."""

import dataclasses
import re
import warnings

import pytest
from testkit import DATA

from generator.errors import (
    InfeasibleError,
    LmiInfeasibleError,
    SolverTroubleError,
    SynthesisError,
)
from generator.lpv.embedding import resolve_design
from generator.lpv.genplant import generalized_plant
from generator.model import load_model, model_from_dict
from generator.synthesis.design import design_controller
from generator.synthesis.lmi import synthesize
from generator.synthesis.options import preset_options
from generator.synthesis.remedies import MAX_REMEDIES, synthesize_with_remedies

STIFF = DATA / "stiff_disk.toml"


@pytest.fixture(scope="module")
def stiff_gp():
    plant = load_model(STIFF)
    return generalized_plant(plant, *resolve_design(plant, "li2"))


def _settings(text: str) -> set[str]:
    """Every 'field = value' a message names."""
    return set(re.findall(r"(\w+ = [\w.']+)", text))


def test_the_two_old_hints_each_fail_and_pointed_to_the_other(stiff_gp):
    """The failure reproduced without remedies: the default options, coupling 1.5 and the halved
    grid each stop with a numerical error, and each old message named the other's option."""
    hints = {}
    for overrides in ({}, {"coupling": 1.5}, {"grid_points": 5}):
        with pytest.raises(SolverTroubleError) as err:
            synthesize(stiff_gp, preset_options("default", **overrides))
        hints[tuple(overrides)] = str(err.value)
    assert "--grid-points 5" in hints[("coupling",)]
    assert "--coupling 1.5" in hints[("grid_points",)]


def test_a_failed_synthesis_tries_its_remedies_in_order_and_uses_the_first_that_works(stiff_gp):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result, _, attempts = synthesize_with_remedies(stiff_gp, preset_options("default"))
    assert [a.remedy.setting for a in attempts] == ["coupling = 1.5", "grid_points = 5",
                                                   "lyapunov = 'constant'"]
    assert [a.succeeded for a in attempts] == [False, False, True]
    assert result.options.lyapunov == "constant" and result.options.coupling == 1.1
    assert result.options.grid_points is None
    assert result.gamma > 0
    text = " ".join(str(w.message) for w in caught)
    assert "tried coupling = 1.5 -> the solver stopped with a numerical error" in text
    assert f"lyapunov = 'constant' -> gamma = {result.gamma:.4g}" in text


def test_a_remedy_whose_controller_fails_its_verification_does_not_count():
    """With the Lyapunov choice fixed, the last remedy (the grid's corners) gives a gamma and a
    loop that is unstable between the corners: the design fails, saying so."""
    plant = load_model(STIFF)
    with pytest.raises(SolverTroubleError) as err, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        design_controller(plant, "li2", lyapunov="affine_y")
    text = str(err.value)
    assert re.search(r"grid_points = 2 -> gamma = [0-9.]+, but its verification failed "
                     r"\(frozen closed loop stable", text), text


@pytest.mark.parametrize("overrides, used", [({"coupling": 1.5}, "lyapunov = 'constant'"),
                                             ({"grid_points": 5}, "lyapunov = 'constant'"),
                                             ({"grid_points": 2}, None)])
def test_each_old_hint_now_ends_with_a_verified_controller(overrides, used):
    """The user's option stands; the tool's remedies vary the others; the controller that comes
    out passes its verification (its guarantee text names the options that gave it)."""
    plant = load_model(STIFF)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        inc, _, report = design_controller(plant, "li2", **overrides)
    for field, value in overrides.items():
        assert getattr(report.synthesis.options, field) == value
    messages = " ".join(str(w.message) for w in caught)
    if used is None:
        # the first synthesis succeeded: no remedy ran, its verification (failed: the corners
        # alone leave the loop unstable between them) is reported as it is
        assert "tried" not in messages
        assert not report.verification.passed
        return
    assert f"the controller uses {used}" in messages
    assert report.verification.passed
    # the controller's record says which remedies ran and what each gave
    assert inc.solver["remedies"][-1].startswith(f"{used} -> gamma = ")
    assert all(" -> " in r for r in inc.solver["remedies"])
    assert "any rate of rho" in inc.guarantee.text()  # the constant Lyapunov matrix's guarantee


def test_when_every_remedy_fails_it_says_what_each_gave_and_suggests_only_untried_ones(stiff_gp):
    """The user fixed grid_points, lyapunov and coupling: nothing is left for the tool; the
    error suggests the fixed options' remedies and a change of weights, never a tried one."""
    fixed = {"grid_points": 5, "lyapunov": "affine_y"}
    with pytest.raises(SolverTroubleError) as err:
        synthesize_with_remedies(stiff_gp, preset_options("default", **fixed),
                                 fixed=frozenset(fixed))
    text = str(err.value)
    tried, _, rest = text.partition("; still to try: ")
    assert "tried coupling = 1.5 -> the solver stopped with a numerical error" in tried
    assert "none gave a controller" in tried
    assert "grid_points = 2 (half the grid points; not tried: you set grid_points)" in rest
    assert "lyapunov = 'constant'" in rest and "docs/weights.md" in rest
    # a remedy the tool tried is never suggested again
    tried_settings = {s for s in _settings(tried) if s.startswith(("coupling", "grid_points",
                                                                    "lyapunov"))}
    assert tried_settings and not tried_settings & _settings(rest)
    assert "--coupling" not in text and "--grid-points" not in text


def test_remedies_are_bounded(stiff_gp, monkeypatch):
    """However the solver fails, at most MAX_REMEDIES syntheses follow the first."""
    import generator.synthesis.remedies as remedies

    calls = []

    def failing(gp, options):
        calls.append(options)
        raise SolverTroubleError("x", diagnosis="design 'li2': trouble", outcome="trouble")
    monkeypatch.setattr(remedies, "synthesize", failing)
    with pytest.raises(SynthesisError, match="tried coupling = 1.5 -> trouble"):
        synthesize_with_remedies(stiff_gp, preset_options("default"))
    assert 2 <= len(calls) <= 1 + MAX_REMEDIES


def test_a_synthesis_that_succeeds_runs_once_with_its_own_options(designs):
    """The Duffing: no remedy runs, the options and gamma are those of the plain synthesis."""
    _, _, report = designs.get("li2", "default", check=False)
    gp = report.generalized_plant
    result, _, attempts = synthesize_with_remedies(gp, preset_options("default"))
    assert attempts == ()
    assert result.options == report.synthesis.options
    assert result.gamma == pytest.approx(report.synthesis.gamma, rel=1e-12)


def test_an_infeasible_lmi_problem_tries_no_coupling_margin(stiff_gp, monkeypatch):
    """The solver's infeasibility certificate with a coupling margin: the margin is dropped
    (remedy 1 of an infeasible problem), and its result is used."""
    import generator.synthesis.remedies as remedies

    @dataclasses.dataclass(frozen=True)
    class Result:
        gamma: float = 2.5
        remedies: tuple = ()

    def solver(gp, options):
        if options.coupling > 1.0:
            raise LmiInfeasibleError("design 'li2': the LMI problem is infeasible")
        return Result()
    monkeypatch.setattr(remedies, "synthesize", solver)
    with pytest.warns(RuntimeWarning, match=r"failed \(infeasible\); tried coupling = 1 -> "
                                            r"gamma = 2.5: the controller uses coupling = 1"):
        result, _, attempts = synthesize_with_remedies(stiff_gp, preset_options("default"))
    assert isinstance(result, Result) and [a.remedy.setting for a in attempts] == ["coupling = 1"]
    assert result.remedies == ("coupling = 1 -> gamma = 2.5 (used)",)


def test_a_plant_no_controller_stabilizes_is_refused_without_remedies():
    """Not stabilizable is a property of the model, found before any LMI: no remedy runs and the
    message stays the one that names the state."""
    plant = load_model(STIFF)
    data = plant.to_dict()
    data["states"]["x3"] = {"derivative": "x3"}
    with pytest.raises(InfeasibleError) as err:
        design_controller(model_from_dict(data), "li2")
    assert "not stabilizable" in str(err.value) and "tried" not in str(err.value)
