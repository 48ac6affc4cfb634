"""A loop with a `--sampled` controller: the co-simulation of the FMUs equals the Python
sampled-data reference (experiment/reference_sampled.py: the plant between samples, the
controller's difference equation in Python), in both exchange modes; no continuous reference."""

import pytest

from generator.experiment.runs import run_closed_loop
from generator.fmu.build import build_controller_fmu
from generator.sim.options import RunOptions

H = 1e-3


@pytest.mark.parametrize("mode", ["gauss-seidel", "jacobi"])
def test_cosimulation_equals_the_sampled_reference(designs, duffing, built_fmu, tmp_path, mode):
    _, realized, _ = designs.get("li2", sampled=True, step_size=H, check=False)
    ctrl = build_controller_fmu(realized, duffing, tmp_path / "duffing_li2_controller.fmu")
    report, _ = run_closed_loop(built_fmu("plant", 2), ctrl, tmp_path / "run",
                                reference="step:0:0.3:0.5", disturbance=6.0,
                                options=RunOptions(stop_time=3.0, step_size=H, mode=mode),
                                plant=duffing, controller=realized, progress=False)
    dev = report["deviation"]["sampled_data"]
    assert dev["max_abs_dy"] <= 1e-9 and dev["max_abs_du"] <= 1e-8, dev
    assert "continuous" not in report["deviation"]
    assert "no continuous reference" in report["continuous_reference_note"]
