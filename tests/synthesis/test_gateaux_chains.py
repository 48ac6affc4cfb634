"""The Gateaux check (synthesis/verify.py) on chains of masses of 5, 10 and 12 states.

Before issue 15 the check differentiated u_K by a central difference with a step of 1e-3 s
against a tolerance of 1e-5: its truncation error alone (~1e-5) failed these chains' correct
controllers, and generate wrote no FMUs. Now d/dt u_K is K's own right-hand side and the
tolerance follows from the integration tolerances and the comparison's conditioning.
"""

from __future__ import annotations

import pytest

from generator import design_controller
from generator.model import model_from_dict
from generator.synthesis.verify import GATEAUX_TOL, gateaux_check

WEIGHTS = {"wiring": "tracking", "W1": {"num": [0.5012, 2.506], "den": [1.0, 2.506e-4]},
           "W2": {"num": [10.0, 800.0], "den": [1.0, 8.0e4]}, "W3": 1.5}


def chain(n_states: int) -> dict:
    """n_states // 2 masses (linear coupling springs, the first with the Duffing's cubic spring
    to ground, the actuator and the position sensor, as examples/mass_chain.toml); an odd count
    ends in a massless node tied to the last mass by a spring and a damper (one state)."""
    masses, massless = divmod(n_states, 2)
    states = {}
    for i in range(1, masses + 1):
        force = [f"-d*v{i}"] + (["- k1*p1", "- k2*p1**3", "+ u"] if i == 1
                                else [f"- kc*(p{i} - p{i - 1})"])
        if i < masses or massless:
            force.append(f"- kc*(p{i} - p{i + 1})")
        states[f"p{i}"] = {"derivative": f"v{i}"}
        states[f"v{i}"] = {"derivative": f"({' '.join(force)})/m"}
    if massless:
        states[f"p{masses + 1}"] = {"derivative": f"-kc*(p{masses + 1} - p{masses})/d"}
    rho = {"rho": {"map": "y**2", "range": [0.0, 2.0]}}
    return {"model": {"name": f"chain{n_states}"},
            "parameters": {"m": 1.0, "k1": 0.5, "k2": 5.0, "kc": 1.0, "d": 0.2},
            "states": states, "inputs": {"u": {}}, "disturbances": {"d_in": {"adds_to": "u"}},
            "outputs": {"y": {"expression": "p1"}}, "generalized_plant": WEIGHTS,
            "designs": {"li2": {"scheduling": rho}}}


@pytest.mark.slow
@pytest.mark.parametrize("n_states", [5, pytest.param(10, marks=pytest.mark.slow),
                                      pytest.param(12, marks=pytest.mark.slow)])
def test_chain_controllers_pass_the_gateaux_check_and_verify(n_states):
    plant = model_from_dict(chain(n_states))
    assert len(plant.states) == n_states
    inc, realized, report = design_controller(plant, "li2", "default")
    err, tol = gateaux_check(realized)
    # measured 1e-10 .. 1.1e-9 against tolerances of 5e-6 .. 8e-6 (5, 10, 12 states, Duffing)
    assert err <= 1e-8 and 1e-7 <= tol <= GATEAUX_TOL
    assert report.verification.passed, report.verification.checks()
    assert report.verification.gateaux_tol == tol
    assert 0.85 < inc.gamma < 1.0
