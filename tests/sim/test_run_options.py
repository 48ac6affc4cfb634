"""RunOptions: one rule for every run, validated once, errors naming the field."""

from __future__ import annotations

import dataclasses

import pytest

from generator.errors import OptionError, RunOptionError, SimulationError
from generator.sim.options import MAX_STEPS, MIN_STEPS, RunOptions


def test_valid_options_are_frozen_floats_with_their_step_counts():
    opt = RunOptions(stop_time=20, step_size=1e-3, record_interval=1e-2)
    assert (opt.stop_time, opt.step_size, opt.mode, opt.start_time) == (20.0, 1e-3, "gauss-seidel", 0.0)
    assert isinstance(opt.stop_time, float) and opt.n_steps == 20000 and opt.record_every == 10
    assert RunOptions(stop_time=1.0, step_size=0.1).n_steps == 10      # 1.0 / 0.1 is not exact
    with pytest.raises(dataclasses.FrozenInstanceError):
        opt.step_size = 1.0


@pytest.mark.parametrize("kwargs, field, text", [
    (dict(stop_time=1.0, step_size=0.0), "step_size", "step size must be positive, got 0"),
    (dict(stop_time=1.0, step_size=float("nan")), "step_size", "step size must be a finite number"),
    (dict(stop_time="1", step_size=1e-3), "stop_time", "stop time must be a finite number, got '1'"),
    (dict(stop_time=True, step_size=1e-3), "stop_time", "stop time must be a finite number"),
    (dict(stop_time=0.0, step_size=1e-3), "stop_time", "stop time 0 must be after start time 0"),
    (dict(stop_time=1.0005, step_size=1e-3), "stop_time", "must be a multiple (>= 10) of the step size"),
    (dict(stop_time=9e-3, step_size=1e-3), "stop_time", "must be a multiple (>= 10) of the step size"),
    (dict(stop_time=1e9, step_size=1e-3), "stop_time", f"more than the limit {MAX_STEPS:.0e}"),
    (dict(stop_time=1.0, step_size=1e-3, mode="seidel"), "mode", "unknown exchange mode 'seidel'"),
    (dict(stop_time=1.0, step_size=1e-3, record_interval=1.5e-3), "record_interval",
     "must be a positive multiple of the step size"),
])
def test_each_error_names_its_field(kwargs, field, text):
    with pytest.raises(RunOptionError) as info:
        RunOptions(**kwargs)
    err = info.value
    assert isinstance(err, OptionError) and isinstance(err, SimulationError)
    assert err.field == field and text in err.detail and str(err) == f"{field}: {err.detail}"


def test_the_fewest_steps_is_a_run():
    assert RunOptions(stop_time=MIN_STEPS * 1e-3, step_size=1e-3).n_steps == MIN_STEPS
