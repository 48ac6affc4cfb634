"""The LTI baseline class (controllers/lti.py) on the Duffing with `[designs.lti]` declared:
one constant controller, its gamma bounding the frozen loops over P, its LMIs holding on P, and
the whole pipeline (FMU, JSON, references) reused without a line of its own."""

from __future__ import annotations

import json

import numpy as np
import pytest

from generator.designs import class_of, class_of_json
from generator.interop.controller_json import controller_to_json
from generator.model.loader import builtin_model, model_from_dict
from generator.synthesis.design import design_controller
from generator.synthesis.hinf import closed_loop, hinf_norm
from generator.synthesis.injection import lmi_decision, measurement
from generator.synthesis.lmi import bounded_real_lmi


def _duffing_with_lti():
    data = builtin_model().to_dict()
    data["designs"]["lti"] = data["designs"]["li2x"]
    return model_from_dict(data, source="duffing_lti.toml")


@pytest.fixture(scope="module")
def lti():
    plant = _duffing_with_lti()
    return plant, design_controller(plant, "lti")


def test_the_controller_is_lti_and_verified(lti):
    _, (inc, realized, report) = lti
    assert report.verification.passed
    assert inc.guarantee.kind == "incremental_gain" and inc.guarantee.rate_scope == "any"
    grid = np.linspace(inc.lower, inc.upper, 9)
    first = inc.matrices(grid[0])
    for rho in grid[1:]:
        assert all(np.array_equal(a, b) for a, b in zip(first, inc.matrices(rho)))


def test_gamma_bounds_every_frozen_loop_over_P(lti):
    _, (inc, _, report) = lti
    gp = report.generalized_plant
    Cm, D21m = measurement(gp)
    worst = 0.0
    for rho in np.linspace(inc.lower, inc.upper, 21):
        P = dict(gp.at(rho), C2=Cm, D21=D21m)
        cl = closed_loop(P, *inc.matrices(rho))
        assert np.all(np.linalg.eigvals(cl[0]).real < 0)
        worst = max(worst, hinf_norm(*cl, rtol=1e-9)[0])
    assert worst <= inc.gamma * (1 + 1e-6)


def test_the_lmis_hold_between_the_vertices(lti):
    """The LMIs were imposed on the vertices only; affine in rho, they hold inside P too."""
    _, (inc, _, report) = lti
    gp = report.generalized_plant
    X, Y = inc.synthesis.X, inc.synthesis.Y
    zero = np.zeros_like(X)
    for rho in np.linspace(inc.lower, inc.upper, 13):
        P = dict(gp.at(rho))
        P["C2"], P["D21"] = measurement(gp)
        L = bounded_real_lmi(P, X, Y, *lmi_decision(gp, inc, rho), inc.gamma, zero, zero,
                             bmat=np.block)
        ev = np.linalg.eigvalsh(L)
        assert ev[-1] / np.abs(ev).max() < 1e-7


def test_a_closed_loop_lyapunov_matrix_certifies_gamma(lti):
    """Independently of the change of variables' formulas: X, Y give the closed loop's Lyapunov
    matrix (X_cl [X I; M' 0] = [I Y; 0 I], M' = I - Y X); the bounded-real inequality of the
    actual closed loop (plant at rho, the constant controller) holds with it at gamma."""
    _, (inc, _, report) = lti
    gp = report.generalized_plant
    X, Y = inc.synthesis.X, inc.synthesis.Y
    n = X.shape[0]
    I, Z = np.eye(n), np.zeros((n, n))
    Pcl = np.block([[I, Y], [Z, I]]) @ np.linalg.inv(np.block([[X, I], [I - Y @ X, Z]]))
    assert np.abs(Pcl - Pcl.T).max() <= 1e-9 * np.abs(Pcl).max()
    Pcl = 0.5 * (Pcl + Pcl.T)
    assert np.linalg.eigvalsh(Pcl)[0] > 0
    Cm, D21m = measurement(gp)
    for rho in np.linspace(inc.lower, inc.upper, 13):
        A, B, C, D = closed_loop(dict(gp.at(rho), C2=Cm, D21=D21m), *inc.matrices(rho))
        L = np.block([[A.T @ Pcl + Pcl @ A, Pcl @ B, C.T],
                      [B.T @ Pcl, -inc.gamma * np.eye(B.shape[1]), D.T],
                      [C, D, -inc.gamma * np.eye(C.shape[0])]])
        ev = np.linalg.eigvalsh(0.5 * (L + L.T))
        assert ev[-1] <= 1e-9 * np.abs(ev).max()


def test_its_json_round_trips(lti):
    plant, (inc, realized, report) = lti
    data = json.loads(json.dumps(controller_to_json(inc, plant, report.generalized_plant,
                                                    report.verification)))
    assert data["design"] == "lti" and class_of_json(data) is class_of(inc)
    inc2, realized2 = class_of_json(data).from_json(data, "<test>")
    assert inc2.gamma == inc.gamma
    rho = inc.upper
    for a, b in zip(class_of(realized).frozen(realized, rho), class_of(realized2).frozen(realized2, rho)):
        assert np.array_equal(a, b)


def test_sampled_and_c_export_are_refused_with_reasons():
    plant = _duffing_with_lti()
    from generator.errors import SampledOptionError
    with pytest.raises(SampledOptionError, match="continuous-time loop only"):
        design_controller(plant, "lti", sampled=True, step_size=1e-3)
    from generator.designs import class_for
    assert "does not support" in class_for("lti").export_refusal("c")


@pytest.mark.slow
@pytest.mark.needs_cc
def test_generate_runs_the_baseline_end_to_end(tmp_path):
    """The model's experiment with the LTI FMU: the co-simulation against its sampled-data reference."""
    from pathlib import Path

    import generator.model as models
    from generator.cli import main
    model = tmp_path / "duffing_lti.toml"
    text = (Path(models.__file__).parent / "duffing.toml").read_text()
    model.write_text(text + '\n[designs.lti]\nscheduling = { rho = { map = "y**2", range = [0.0, 2.0] } }\n')
    assert main(["generate", str(model), "--design", "lti", "--out", str(tmp_path / "out")]) == 0
    for case in ("lti_d0", "lti_d6"):
        rep = json.loads((tmp_path / "out" / "experiment" / case / "report.json").read_text())
        # the FMU against the sampled-data reference (Python, no code shared with the C)
        assert rep["deviation"]["sampled_data"]["max_abs_dy"] < 1e-9
        assert rep["deviation"]["sampled_data"]["max_abs_du"] < 1e-6
        assert rep["metrics"]
