"""The guarantee record (synthesis/guarantee.py): its fields follow the design's guarantee kind and
the Lyapunov choice, and its texts say exactly that (no slow-rate claim for nu = 0)."""

import pytest

from generator.designs import DESIGNS
from generator.errors import SynthesisError
from generator.synthesis.guarantee import KINDS, Guarantee, SampledDataFigure, guarantee_of


def test_every_design_has_a_known_kind():
    assert {d.guarantee_kind for d in DESIGNS.values()} <= set(KINDS)
    assert DESIGNS["l2"].guarantee_kind == "l2_gain"
    assert DESIGNS["li2"].guarantee_kind == "velocity_gain"


@pytest.mark.parametrize("options, scope, nu", [
    ({"lyapunov": "constant", "points": "vertices"}, "any", None),
    ({"lyapunov": "affine_x", "rate_bound": 2.5}, "bounded", 2.5),
    ({"lyapunov": "affine_y", "rate_bound": 0.0}, "frozen", None),
    ({"lyapunov": "affine_x", "rate_bound": 0.0}, "frozen", None),
])
def test_rate_scope_follows_the_lyapunov_choice(options, scope, nu):
    g = guarantee_of(DESIGNS["li2"], options)
    assert (g.rate_scope, g.rate_bound) == (scope, nu)
    text = g.text()
    assert "slowly" not in text
    if scope == "frozen":
        assert "frozen rho only" in text
    if scope == "bounded":
        assert "|d rho_i/dt| <= 2.5" in text
    if scope == "any":
        assert "any rate of rho" in text


def test_the_velocity_record_states_its_signal_class_region_and_time_domain():
    g = guarantee_of(DESIGNS["li2"], {"lyapunov": "constant", "points": "vertices"})
    assert g.kind == "velocity_gain" and g.signal_class == "C1 with derivative in L2"
    assert g.region == "rho in P" and g.time_domain == "continuous-time loop"
    assert g.campaign_kind == "velocity" and not g.incremental
    assert "||dz/dt||_2^2 <= gamma^2 ||dw/dt||_2^2 + zeta(0)^T P zeta(0)" in g.text()
    assert "continuous-time loop" in g.text()


def test_json_round_trip_with_the_sampled_figure():
    fig = SampledDataFigure(h=1e-3, norm=3.66, rho=(0.0,), points=41, gamma=1.43,
                            advice=((1e-3, 3.66), (3e-4, 2.12), (1e-4, 1.47), (3e-5, 1.30)))
    g = guarantee_of(DESIGNS["l2"], {"points": "grid"}).with_sampled(fig)
    back = Guarantee.from_json(g.to_json())
    assert back == g and back.text() == g.text()
    assert fig.advised_step == 1e-4          # 1.47 <= 1.05 * 1.43, 2.12 is not
    assert "h = 1 ms: 3.66" in g.text() and "h <= 0.1 ms" in fig.advice_text()
    assert "3.66" not in g.text(with_sampled=False)


def test_unknown_kind_is_one_clear_error():
    with pytest.raises(SynthesisError, match="unknown guarantee kind 'fast_gain'"):
        Guarantee(kind="fast_gain", rate_scope="any")
