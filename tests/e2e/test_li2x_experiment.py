"""`lpvfmu generate --design li2x`: the paper's experiment through the li2x FMUs (issue 17):
tracks with and without the 6 N disturbance, rho inside P, the co-simulation on its references."""

import json

import pytest

from generator.cli import main


@pytest.mark.slow
def test_generate_li2x_tracks_the_papers_experiment(tmp_path, capsys):
    out = tmp_path / "fmus"
    assert main(["generate", "--design", "li2x", "--out", str(out)]) == 0
    capsys.readouterr()
    for case in ("d0", "d6"):
        rep = json.loads((out / "experiment" / f"li2x_{case}" / "report.json").read_text())
        m = rep["metrics"]
        assert rep["complete"] and m["max_abs_e_last"] <= 0.006, (case, m["max_abs_e_last"])
        assert m["time_rho_outside"] == 0.0 and m["rho_clipped_steps"] == 0
        assert 0.0 <= m["min_rho"] <= m["max_rho"] <= 2.0
        assert rep["deviation"]["sampled_data"]["max_abs_dy"] <= 1e-9
    data = json.loads((out / "duffing_li2x_controller.json").read_text())
    assert data["guarantee_record"]["kind"] == "incremental_gain"
    assert data["guarantee_record"]["rate_scope"] == "any"
    assert data["verification"]["passed"] is True
