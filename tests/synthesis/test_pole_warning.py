"""The verification's warning when the controller's fastest pole is more than 100x the crossover
of W1 (the bandwidth the weights ask for): a 'warn' line with the numbers, never a failure."""

import tomllib

import pytest
from testkit import DATA

from generator.model import model_from_dict
from generator.synthesis.design import design_controller
from generator.synthesis.verify import FAST_POLE_RATIO

WARNING = f"controller pole within {FAST_POLE_RATIO:g}x the W1 crossover"


def _states(verification) -> dict:
    return {c.name: c for c in verification.checks()}


def test_duffing_li2_poles_are_within_the_bound(designs):
    """li2: fastest pole -84 rad/s, 29x the 2.896 rad/s where the Duffing's W1 crosses 1."""
    _, _, report = designs.get("li2", "default")
    ver = report.verification
    assert ver.bandwidth == pytest.approx(2.896, rel=1e-3)
    assert -ver.fastest_pole < FAST_POLE_RATIO * ver.bandwidth
    assert WARNING not in _states(ver)


def test_duffing_li2x_pole_at_the_w2_roll_off_is_warned_with_its_numbers(designs):
    """li2x keeps the generalized plant's W2 pole (-8e4 rad/s) in its constant A_k: the line
    says how fast and how many times the crossover, and the design still passes."""
    _, _, report = designs.get("li2x", "default")
    ver = report.verification
    ratio = -ver.fastest_pole / ver.bandwidth
    assert ratio > FAST_POLE_RATIO
    line = _states(ver)[WARNING]
    assert line.state == "warn"
    assert f"{ver.fastest_pole:.4g} rad/s = {ratio:.0f}x the 2.9 rad/s" in line.measured
    assert ver.passed
    data = ver.to_json()
    assert "bandwidth" not in data and {"check": WARNING, "measured": line.measured,
                                        "state": "warn"} in data["checks"]


@pytest.mark.filterwarnings("ignore:LMI solver status 'optimal_inaccurate'")
def test_copied_weights_on_an_8_rad_s_disk_are_warned_and_its_bandwidth_is_not():
    """docs/weights.md's disk: the Duffing's weights put li2's fastest pole near -900 rad/s
    (warned); `bandwidth = 8` brings it within 100x the 8 rad/s crossover, and a longer step."""
    data = tomllib.loads((DATA / "torque_disk.toml").read_text())
    copied = design_controller(model_from_dict(data), "li2")[2].verification
    del data["generalized_plant"]["W1"], data["generalized_plant"]["W2"]
    data["generalized_plant"]["bandwidth"] = 8.0
    derived = design_controller(model_from_dict(data), "li2")[2].verification
    assert copied.passed and derived.passed
    assert -copied.fastest_pole > FAST_POLE_RATIO * copied.bandwidth
    assert _states(copied)[WARNING].state == "warn"
    assert derived.bandwidth == pytest.approx(8.0, rel=1e-9)
    assert -derived.fastest_pole < FAST_POLE_RATIO * derived.bandwidth
    assert WARNING not in _states(derived)
    assert derived.sampled.advised_step > copied.sampled.advised_step
