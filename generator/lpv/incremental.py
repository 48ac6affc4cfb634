"""Stage 2: the incremental form (Gateaux derivative) of the plant, paper eq. (delta P).

    delta x' = Abar(x, u) delta x + Bbar2(x, u) delta u
    delta y  = Cbar2(x) delta x

computed by symbolic differentiation of f and h2 (numeric parameters). The performance channel
of the paper's tracking wiring is z = [W1 (r - y); W2 u], so Cbar1 / Dbar12 of the unweighted
performance outputs are -Cbar2 and I; the weights are added by genplant.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from ..model.plant import Plant


@dataclass(frozen=True)
class IncrementalForm:
    """The Jacobians of the plant along a trajectory (sympy matrices in x and u)."""

    plant: Plant
    Abar: sp.Matrix      # df/dx
    Bbar2: sp.Matrix     # df/du
    Cbar2: sp.Matrix     # dh2/dx

    def entries(self):
        """(matrix name, i, j, expression) of every entry, for embeddings and checks."""
        for name in ("Abar", "Bbar2", "Cbar2"):
            M = getattr(self, name)
            for i in range(M.rows):
                for j in range(M.cols):
                    yield name, i, j, M[i, j]


def incremental_form(plant: Plant) -> IncrementalForm:
    """The Gateaux derivative of the plant (paper, Section 3.2)."""
    x = sp.Matrix(plant.x)
    u = sp.Matrix(plant.u)
    f, h2 = plant.f, plant.h2
    return IncrementalForm(plant, f.jacobian(x), f.jacobian(u), h2.jacobian(x))
