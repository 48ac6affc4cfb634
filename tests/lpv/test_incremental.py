"""The incremental form: the symbolic Jacobians against central finite differences of f and h2."""

import numpy as np
import pytest
import sympy as sp
from testkit import EXAMPLE_MODELS, load_example

from generator.lpv.incremental import incremental_form

FD_STEP = 1e-6
# central differences: truncation ~ h^2 |f'''| and round-off ~ eps |f| / h, both ~1e-10 here
FD_RTOL = 1e-7


def _numeric(plant, expr_matrix):
    fun = sp.lambdify(plant.x + plant.u, expr_matrix, modules="numpy")
    return lambda z: np.array(fun(*z), dtype=float).reshape(expr_matrix.shape)


def _central_difference(fun, z, columns):
    """d fun / d z[columns] by central differences."""
    cols = []
    for j in columns:
        e = np.zeros_like(z)
        e[j] = FD_STEP
        cols.append((fun(z + e) - fun(z - e)).ravel() / (2 * FD_STEP))
    return np.column_stack(cols)


@pytest.mark.parametrize("model", EXAMPLE_MODELS)
def test_jacobians_match_central_differences(model):
    plant = load_example(model)
    inc = incremental_form(plant)
    nx, nu = len(plant.x), len(plant.u)
    f, h2 = _numeric(plant, plant.f), _numeric(plant, plant.h2)
    jac = {name: _numeric(plant, getattr(inc, name)) for name in ("Abar", "Bbar2", "Cbar2")}
    assert inc.Abar.shape == (nx, nx) and inc.Bbar2.shape == (nx, nu)
    assert inc.Cbar2.shape == (len(plant.y), nx)
    rng = np.random.default_rng(7)
    for z in rng.uniform(-2.0, 2.0, size=(25, nx + nu)):
        for name, fun, columns in (("Abar", f, range(nx)), ("Bbar2", f, range(nx, nx + nu)),
                                   ("Cbar2", h2, range(nx))):
            exact = jac[name](z)
            fd = _central_difference(fun, z, columns)
            scale = 1.0 + np.abs(exact).max()
            assert np.abs(fd - exact).max() <= FD_RTOL * scale, (model, name, z)


def test_duffing_jacobian_is_the_papers():
    """delta x2' = (-k1 - 3 k2 x1^2) delta x1 - d delta x2 + delta u (m = 1)."""
    plant = load_example("duffing")
    inc = incremental_form(plant)
    x1 = plant.symbol("x1")
    expected = sp.Matrix([[0, 1], [-0.5 - 15.0 * x1**2, -0.2]])
    assert (inc.Abar - expected).applyfunc(sp.expand) == sp.zeros(2, 2)
    assert np.array(inc.Bbar2, dtype=float).tolist() == [[0.0], [1.0]]
    assert np.array(inc.Cbar2, dtype=float).tolist() == [[1.0, 0.0]]
    keys = [(name, i, j) for name, i, j, _ in inc.entries()]
    assert keys == [("Abar", 0, 0), ("Abar", 0, 1), ("Abar", 1, 0), ("Abar", 1, 1),
                    ("Bbar2", 0, 0), ("Bbar2", 1, 0), ("Cbar2", 0, 0), ("Cbar2", 0, 1)]
