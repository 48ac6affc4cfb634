"""synthesis.design.design_controllers: the designs of generate in worker processes give the
objects and numbers of one design after the other, and a design's error as it was raised."""

import numpy as np
import pytest

from generator.errors import LpvFmuError
from generator.synthesis.design import design_controllers


def test_designs_in_workers_equal_the_designs_one_by_one(designs, duffing):
    got = design_controllers(duffing, ["li2", "li2x"], check=False, workers=2)
    assert list(got) == ["li2", "li2x"]
    for name, (inc, realized, report) in got.items():
        want_inc, want_realized, _ = designs.get(name, check=False)
        assert inc.gamma == want_inc.gamma and report.verification is None
        if name == "li2x":
            for a, b in zip(realized.gains(), want_realized.gains()):
                assert np.array_equal(a, b)
            # the lambdified input map is made again in the worker's copy
            assert np.array_equal(realized.input_map([0.3], [0.2]),
                                  want_realized.input_map([0.3], [0.2]))
        else:
            for a, b in zip(realized.state_space(np.array([0.7])),
                            want_realized.state_space(np.array([0.7]))):
                assert np.array_equal(a, b)


def test_an_error_in_a_worker_is_raised_as_it_was(duffing):
    with pytest.raises(LpvFmuError) as caught:
        design_controllers(duffing, ["l2", "no_such_design"], check=False, workers=2)
    with pytest.raises(LpvFmuError) as serial:
        design_controllers(duffing, ["l2", "no_such_design"], check=False, workers=1)
    assert type(caught.value) is type(serial.value)
    assert str(caught.value) == str(serial.value) and "no_such_design" in str(serial.value)
