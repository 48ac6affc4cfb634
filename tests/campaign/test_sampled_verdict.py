"""The campaign verdict of a `--sampled` design judges the held ratios (the loop the FMU runs)
against gamma, for every run in scope and the search; the interpolated ratio is reported only."""

from generator.campaign.report import sampled_design_verdict

GAMMA = 2.0
SAMPLED = {"h": 1e-3, "max": GAMMA, "sampled_design": True, "frozen_lifted_norm": 1.7}


def _row(held, interp, applies=True):
    return {"kind": "velocity", "complete": True, "ratio": held, "ratio_u_interpolated": interp,
            "guarantee_applies": applies, "rho_in_P": applies, "max_rho": 0.5, "min_rho": 0.0}


def test_held_ratios_below_gamma_respect_it():
    # an interpolated ratio above gamma does not count: it is not the loop this design is for
    d = sampled_design_verdict("li2", GAMMA, [_row(1.9, 2.5), _row(1.2, 1.0)], None, SAMPLED)
    assert d["passed"] and d["respects_gamma"] and d["max_velocity_ratio_held"] == 1.9
    assert "respects gamma" in d["text"] and "u interpolated (not the loop" in d["text"]


def test_a_held_ratio_above_gamma_fails_and_out_of_scope_runs_do_not_count():
    rows = [_row(1.5, 1.0), _row(2.5, 1.0, applies=False)]
    assert sampled_design_verdict("li2", GAMMA, rows, None, SAMPLED)["passed"]
    search = {"best_ratio": 2.1, "best_ratio_held": 2.1, "best_rho_in_P": True, "kind": "velocity"}
    d = sampled_design_verdict("li2", GAMMA, rows, search, SAMPLED)
    assert not d["passed"] and d["exceeded"] and "EXCEEDS" in d["text"]
    assert d["max_velocity_ratio_held"] == 2.1
