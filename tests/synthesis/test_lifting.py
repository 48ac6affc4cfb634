"""The sampled-data norm by lifting (synthesis/lifting.py): a closed-form case, convergence of
fast sampling in N, convergence to the continuous H-infinity norm as h -> 0, bad h."""

import numpy as np
import pytest

from generator.errors import SynthesisError
from generator.synthesis.hinf import closed_loop, hinf_norm
from generator.synthesis.lifting import sampled_data_norm

NO_CONTROLLER = (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.zeros((1, 1)))


def _lag(a):
    """x' = -a x + w, z = x - w / a (DC gain 0: the held input's steps make the norm)."""
    return dict(A=[[-a]], B1=[[1.0]], B2=[[0.0]], C1=[[1.0]], D11=[[-1 / a]], D12=[[0.0]],
                C2=[[0.0]], D21=[[0.0]])


def test_lifting_norm_equals_the_closed_form_case():
    # held w_n = (-1)^n: x_n = (-1)^n X with X = g / (1 + phi); on a step z = -e^{-a t}(X + 1/a),
    # so ||z||^2 / ||w||^2 = (X + 1/a)^2 (1 - e^{-2 a h}) / (2 a h) at the Nyquist frequency,
    # where this high-pass lifted system peaks
    a, h = 50.0, 1e-2
    phi = np.exp(-a * h)
    X = (1 - phi) / a / (1 + phi)
    closed = np.sqrt((X + 1 / a) ** 2 * (1 - np.exp(-2 * a * h)) / (2 * a * h))
    assert sampled_data_norm(_lag(a), NO_CONTROLLER, h) == pytest.approx(closed, rel=1e-9)


def test_fast_sampling_converges_in_n_to_the_exact_lift():
    a, h = 50.0, 1e-2
    exact = sampled_data_norm(_lag(a), NO_CONTROLLER, h)
    errors = [abs(sampled_data_norm(_lag(a), NO_CONTROLLER, h, samples=n) - exact) / exact
              for n in (10, 100, 1000)]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-3
    assert errors[1] / errors[2] == pytest.approx(10, rel=0.2)       # first order in 1 / N


def test_sampled_norm_tends_to_the_continuous_hinf_norm(designs):
    inc, _, report = designs.get("li2", check=False)
    P = report.generalized_plant.at([0.0])
    Ak, Bk, Ck, Dk = inc.matrices([0.0])
    cont = hinf_norm(*closed_loop(P, Ak, Bk, Ck, Dk), rtol=1e-9)[0]
    norms = [sampled_data_norm(P, (Ak, Bk, Ck, Dk), h) for h in (1e-3, 1e-4, 1e-5, 1e-6)]
    assert norms[0] > norms[1] > norms[2] > norms[3] >= cont * (1 - 1e-6)
    assert norms[3] == pytest.approx(cont, rel=1e-3)


@pytest.mark.parametrize("h", [0.0, -1e-3, float("nan")])
def test_a_non_positive_step_is_one_clear_error(h):
    with pytest.raises(SynthesisError, match="sampled-data step h must be positive"):
        sampled_data_norm(_lag(1.0), NO_CONTROLLER, h)
