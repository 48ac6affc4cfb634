"""Every way a synthesis can fail names its cause in one line (issue 9 scope 4, issue 10 scope 2):
plants that no controller can stabilize, tracking with too few inputs, data the solver cannot
carry, options out of range (found before any LMI is built), and solver outcomes other than
'optimal' / 'optimal_inaccurate'; plus the fixes of issue 10 (eliminated and scaled LMIs) on the
plants that failed before."""

import copy
import dataclasses
import re
import sys
import time
import tomllib
import warnings

import cvxpy as cp
import numpy as np
import pytest
from testkit import EXAMPLES, ROOT

from generator.errors import InfeasibleError, SynthesisError
from generator.lpv.affine import Affine
from generator.lpv.embedding import resolve_design
from generator.lpv.genplant import generalized_plant
from generator.model import model_from_dict
from generator.synthesis import lmi as synthesis
from generator.synthesis.design import design_controller
from generator.synthesis.lmi import build_controller, synthesize
from generator.synthesis.options import preset_options
from generator.synthesis.realization import realize
from generator.synthesis.solvability import check_generalized_plant
from generator.synthesis.verify import lmi_residual, verify

DUFFING = tomllib.loads((EXAMPLES / "duffing.toml").read_text())


@pytest.fixture
def duffing_plant(duffing):
    return duffing


def edited(**edits) -> dict:
    """A copy of the Duffing model with `edits` applied: section -> {key: value or None}."""
    data = copy.deepcopy(DUFFING)
    for section, entries in edits.items():
        for key, value in entries.items():
            if value is None:
                data[section].pop(key)
            else:
                data[section][key] = value
    return data


def one_line(exc) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


@pytest.fixture
def no_solver(monkeypatch):
    """Fail the test if an LMI solver is started."""
    def refuse(self, *args, **kwargs):
        raise AssertionError("the LMI solver was started")
    monkeypatch.setattr(cp.Problem, "solve", refuse)


# ------------------------------------------------------------ plants without a controller
@pytest.mark.parametrize("design", ["l2", "li2"])
def test_unstable_mode_the_output_does_not_see_is_not_detectable(no_solver, design):
    plant = model_from_dict(edited(states={"x3": {"derivative": "x3 + u"}}))
    gp = generalized_plant(plant, *resolve_design(plant, design))
    with pytest.raises(InfeasibleError) as info:
        synthesize(gp, preset_options("default"))
    assert re.search(r"not detectable at rho = \[0\]: its mode at s = 1 \(mostly state 'x3'\) is "
                     r"not seen in the measured error", one_line(info))


def test_weight_with_an_integrator_names_the_weight(no_solver, duffing_plant):
    """The model check refuses a weight pole at 0; a generalized plant built otherwise (API) is
    refused by the detectability test, which names the weight."""
    gp = generalized_plant(duffing_plant, *resolve_design(duffing_plant, "l2"))
    i = gp.state_names.index("x_W1_0")
    A0 = gp.A.terms[0].copy()
    A0[i, i] = 0.0                       # W1 = c / s: an exact integrator
    gp = dataclasses.replace(gp, A=Affine((A0,) + gp.A.terms[1:]))
    with pytest.raises(InfeasibleError) as info:
        synthesize(gp, preset_options("default"))
    text = one_line(info)
    assert "not detectable" in text and "x_W1_0" in text and "weight W1" in text


def test_a_seen_plant_mode_beside_an_unseen_weight_pole_is_detectable(no_solver):
    """A plant integrator (s = 0 at rho = 0) next to W1's slow pole, with W2's pole at 1e6 rad/s:
    the singular-value test alone, relative to |A|, called the integrator undetectable; the
    eigenvector test sees it in e. The W1 state itself stays unseen (it is a performance filter)."""
    from generator.synthesis.solvability import RANK_REL

    data = tomllib.loads((ROOT / "tests" / "data" / "stiff_disk.toml").read_text())
    data["generalized_plant"].update(W1={"dc_gain": 1e4, "crossover": 100.0, "hf_gain": 0.5},
                                     W2={"dc_gain": 0.01, "crossover": 1e5, "hf_gain": 10.0})
    plant = model_from_dict(data)
    gp = generalized_plant(plant, *resolve_design(plant, "li2"))
    A, C2 = gp.A([0.0]), gp.C2([0.0])
    assert np.min(np.abs(np.linalg.eigvals(A))) < 1e-12                 # the integrator
    sv = np.linalg.svd(np.vstack([A, C2]), compute_uv=False)
    assert sv[-1] <= RANK_REL * sv[0]             # what the singular-value test alone concluded
    check_generalized_plant(gp, np.array([[0.0], [1.0]]))


def test_two_outputs_with_one_input(no_solver):
    data = edited(outputs={"y2": {"expression": "x2"}})
    loaded = model_from_dict(data)
    gp = generalized_plant(loaded, *resolve_design(loaded, "l2"))
    with pytest.raises(SynthesisError) as info:
        synthesize(gp, preset_options("default"))
    text = one_line(info)
    # W1's gain at 0 rad/s is 2.506 / 2.506e-4 = 1e4: the bound sigma_2(diag(W1, W1)) = 1e4
    match = re.search(r"2 tracked outputs but only 1 control input.* gamma >= ([0-9.e+]+)", text)
    assert match and float(match.group(1)) == pytest.approx(1e4, rel=1e-3)


def test_two_outputs_with_one_input_and_a_low_tracking_weight_is_not_refused():
    """The bound is sigma_{nu+1}(W1(jw)): with W1 = 0.1 on both outputs it is 0.1, no reason
    to refuse."""
    data = edited(outputs={"y2": {"expression": "x2"}},
                   generalized_plant={"W1": 0.1})
    loaded = model_from_dict(data)
    check_generalized_plant(generalized_plant(loaded, *resolve_design(loaded, "l2")), np.array([[0.0]]))


# ------------------------------------------------------------ data the solver cannot carry
def test_tiny_mass_gives_entries_out_of_range(no_solver):
    data = edited(parameters={"m": 1e-300})
    with pytest.raises(SynthesisError) as info:
        design_controller(model_from_dict(data, source="tiny.toml"), "l2", "default")
    text = one_line(info)
    assert text.startswith("tiny.toml: design 'l2': entry A[x2, x1]")
    assert re.search(r"magnitude 5e\+299 > 1e\+10", text)


def test_non_finite_entry_is_named(no_solver, duffing_plant):
    gp = generalized_plant(duffing_plant, *resolve_design(duffing_plant, "li2"))
    A1 = gp.A.terms[1].copy()
    A1[1, 0] = -np.inf
    gp = dataclasses.replace(gp, A=Affine((gp.A.terms[0], A1)))
    with pytest.raises(SynthesisError) as info:
        synthesize(gp, preset_options("default"))
    assert "entry A[x2, x1] (coefficient of rho) of the generalized plant is not finite" \
        in one_line(info)


# ------------------------------------------------------------------------------ options
@pytest.mark.parametrize("overrides, message", [
    (dict(rate_bound=float("nan"), lyapunov="affine_x"), "rate bound nu must be finite, got nan"),
    (dict(rate_bound=float("inf"), lyapunov="affine_x"), "rate bound nu must be finite, got inf"),
    (dict(rate_bound=1e7, lyapunov="affine_x"), "rate bound nu must be <= 1e+06"),
    (dict(rate_bound="1", lyapunov="affine_x"), "rate bound nu must be a number, got '1'"),
    (dict(rate_bound=True, lyapunov="affine_x"), "rate bound nu must be a number, got True"),
    (dict(coupling=float("nan")), "coupling beta must be finite, got nan"),
    (dict(coupling=float("inf")), "coupling beta must be finite, got inf"),
    (dict(coupling=1e3), "coupling beta must be <= 100"),
    (dict(strictness=float("nan")), "strictness must be finite"),
    (dict(strictness=-1e-9), "strictness must be in [0, 0.001]"),
    (dict(grid_points=1.5), "grid_points must be an integer, got 1.5"),
    (dict(grid_points=True), "grid_points must be an integer, got True"),
    (dict(grid_points=100000), "grid_points 100000 gives 100000^1 x 1 = 100000 LMI points, more "
                               "than the limit of 1000: use grid_points <= 1000"),
])
def test_numeric_options_are_validated_before_any_lmi(no_solver, duffing_plant, overrides,
                                                      message):
    gp = generalized_plant(duffing_plant, *resolve_design(duffing_plant, "l2"))
    t = time.perf_counter()
    with pytest.raises(SynthesisError) as info:
        synthesize(gp, preset_options("default", **overrides))
    assert message in one_line(info)
    assert time.perf_counter() - t < 1.0


def test_grid_bound_names_the_largest_grid_for_two_axes(no_solver):
    plant = model_from_dict(tomllib.loads((EXAMPLES / "cubic_pendulum.toml").read_text()))
    gp = generalized_plant(plant, *resolve_design(plant, "l2"))
    assert gp.n_rho == 2
    with pytest.raises(SynthesisError, match=r"use grid_points <= 31 for 2 scheduling"):
        synthesize(gp, preset_options("default", grid_points=40))


def test_unknown_option_name():
    with pytest.raises(SynthesisError, match=r"unknown synthesis option\(s\) grid \(choose from "
                                             r"lyapunov, rate_bound, points, grid_points"):
        preset_options("default", grid=5)


# ------------------------------------------------------------------------ solver outcomes
def _solver_returning(monkeypatch, status=None, error=False):
    """Replace clarabel: raise SolverError (error=True) or report `status` after solving."""
    calls = []
    original = cp.Problem.solve

    def solve(self, *args, **kwargs):
        calls.append(kwargs)
        if error:
            raise cp.error.SolverError("Solver 'CLARABEL' failed.")
        value = original(self, *args, **kwargs)
        if status is not None:
            self._status = status
        return value
    monkeypatch.setattr(cp.Problem, "solve", solve)
    return calls


def test_numerical_error_says_what_to_try(monkeypatch, duffing_plant):
    calls = _solver_returning(monkeypatch, error=True)
    gp = generalized_plant(duffing_plant, *resolve_design(duffing_plant, "l2"))
    with pytest.raises(SynthesisError) as info:
        synthesize(gp, preset_options("default"))
    text = one_line(info)
    assert "LMI solver (clarabel) stopped with a numerical error" in text
    assert "time scales span 0.00025 to 8e+04 rad/s" in text
    assert "--coupling 1.5" in text and "--grid-points 5" in text
    assert "Try another solver" not in text
    # every pilot and every final attempt was made before giving up
    assert len(calls) == len(synthesis.PILOT_ATTEMPTS) + len(synthesis.SOLVER_ATTEMPTS)


@pytest.mark.parametrize("status, error, message", [
    (cp.USER_LIMIT, SynthesisError, r"stopped at its iteration limit \([0-9]+ iterations\)"),
    (cp.SOLVER_ERROR, SynthesisError, r"returned status 'solver_error'"),
    (cp.UNBOUNDED, SynthesisError, r"status 'unbounded' \(gamma unbounded below\)"),
    (cp.INFEASIBLE, InfeasibleError, r"infeasible \(solver status 'infeasible'\).*\(the "
                                     r"generalized plant is stabilizable and detectable"),
])
def test_solver_statuses_other_than_optimal_are_errors(monkeypatch, duffing_plant, status, error,
                                                       message):
    _solver_returning(monkeypatch, status=status)
    gp = generalized_plant(duffing_plant, *resolve_design(duffing_plant, "l2"))
    with pytest.raises(error) as info:
        synthesize(gp, preset_options("default", grid_points=3))
    assert re.search(message, one_line(info))


# --------------------------------------------------------------- the formulation (issue 10)
@pytest.mark.parametrize("design", ["l2", "li2"])
@pytest.mark.parametrize("preset", ["paper", "default"])
def test_eliminated_a_hat_satisfies_the_full_lmi_at_every_lmi_point(designs, design, preset):
    inc, _, report = designs.get(design, preset, check=False)
    assert report.synthesis.formulation == "eliminated"
    gp = report.generalized_plant
    for rho in report.synthesis.points:
        assert lmi_residual(gp, inc, rho, (0.0,)) < 1e-8


def test_scaling_reaches_a_lower_gamma_than_the_unscaled_solve(monkeypatch, duffing_plant):
    """The congruence scaling changes only the numbers the solver sees: unscaled, clarabel's
    tolerances stop it higher (the old figures) -- both controllers are valid."""
    gp = generalized_plant(duffing_plant, *resolve_design(duffing_plant, "li2"))
    scaled = synthesize(gp, preset_options("default"))
    monkeypatch.setattr(synthesis._LmiProblem, "pilot_scalings", lambda self, cones: None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        unscaled = synthesize(gp, preset_options("default"))
    assert scaled.gamma < 0.99 * unscaled.gamma
    assert scaled.iterations < unscaled.iterations


def test_full_lmi_when_the_output_gain_depends_on_rho(duffing_plant):
    """A sensor gain 1 + rho / 20 makes C1 and C2 depend on rho: A^ stays a decision variable
    (its eliminated form would be quadratic in rho), and the controller still verifies."""
    gp = generalized_plant(duffing_plant, *resolve_design(duffing_plant, "l2"))
    C1_1, C2_1 = np.zeros_like(gp.C1.terms[0]), np.zeros_like(gp.C2.terms[0])
    C1_1[0, 0] = gp.C1.terms[0][0, 0] / 20
    C2_1[0, 0] = gp.C2.terms[0][0, 0] / 20
    gp = dataclasses.replace(gp, C1=Affine((gp.C1.terms[0], C1_1)),
                             C2=Affine((gp.C2.terms[0], C2_1)))
    result = synthesize(gp, preset_options("default"))
    assert result.formulation == "full"
    inc = build_controller(gp, result, preset="default", input_names=["y"],
                           output_names=["u"])
    ver = verify(gp, realize(inc))
    assert ver.passed, ver.checks()


def _chain(masses: int) -> dict:
    import importlib.util
    spec = importlib.util.spec_from_file_location("bench_synthesis",
                                                  ROOT / "bench" / "bench_synthesis.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, bench)        # its dataclasses look their module up
    spec.loader.exec_module(bench)
    return bench.chain_model(masses)


@pytest.mark.slow
def test_chain_of_four_masses_synthesizes_and_verifies():
    """8 plant states (order 10): clarabel stopped with NumericalError at its first iteration
    before issue 10."""
    inc, _, report = design_controller(model_from_dict(_chain(4)), "li2", "default")
    assert report.generalized_plant.order == 10
    assert report.synthesis.status in ("optimal", "optimal_inaccurate")
    assert report.verification.passed, report.verification.checks()
    assert 0.85 < inc.gamma < 1.0


def test_solution_that_violates_its_lmis_is_kept_with_a_warning(monkeypatch, duffing_plant):
    """A solver that reports 'optimal' for a point violating its LMIs (here gamma lowered by 10 %
    after the solve): every attempt is made, then the solution is returned with one warning --
    the verification decides (it rejects this one: tests/test_cli_synthesize.py)."""
    original = cp.Problem.solve
    calls = []

    def solve(self, *args, **kwargs):
        value = original(self, *args, **kwargs)
        calls.append(kwargs)
        for v in self.variables():
            v.value = v.value * np.where(np.arange(v.size) == 0, 0.9, 1.0)
        return value
    monkeypatch.setattr(cp.Problem, "solve", solve)
    gp = generalized_plant(duffing_plant, *resolve_design(duffing_plant, "l2"))
    with pytest.warns(RuntimeWarning, match=r"status 'optimal', its solution violates the LMIs by "
                                            r"up to [0-9.e-]+ \(relative\): the verification"):
        result = synthesize(gp, preset_options("default", grid_points=3))
    assert len(calls) == 1 + len(synthesis.SOLVER_ATTEMPTS)      # the pilot, then every attempt
    assert result.status == "optimal"
