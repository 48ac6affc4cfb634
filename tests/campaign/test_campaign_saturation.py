"""Campaign rows of a model with actuator limits: the time saturated is a column, and a run that
saturated is not covered by the guarantee (the bound is for the unsaturated loop)."""

from __future__ import annotations

from generator.campaign.report import applies


def test_a_saturated_run_is_not_covered():
    metrics = {"rho_in_P": True, "max_rho_rate": 0.0}
    assert applies("gain", metrics, ("gain",), ("any", None))
    assert applies("gain", dict(metrics, time_saturated=0.0), ("gain",), ("any", None))
    assert not applies("gain", dict(metrics, time_saturated=0.03), ("gain",), ("any", None))
    assert not applies("incremental", dict(metrics, time_saturated=1e-3), ("incremental",), ("any", None))
