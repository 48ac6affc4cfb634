"""The integrability of li2x's scheduled gains (synthesis/injection.py, "Integrability"): for
every scheduling map psi_l, the direction c_l with psi_l(y) = g_l(c_l' y) and the antiderivative
G_l, found symbolically. A module of its own so that the plant analysis (`lpvfmu check`,
synthesis/applicability.py) runs this rule without importing the LMI stack."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..errors import ModelError, see_docs
from ..model.expressions import ALLOWED_FUNCTIONS
from ..model.expressions import expression_to_text as text
from ..model.plant import Plant

#: the integrability test: relative spread of the gradient directions of psi_l on samples
CURL_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Channel:
    """One scheduled channel: psi_l(y) = g_l(c_l' y); Phi_l(y) = G_l(c_l' y) = int_0^{c' y} g_l."""

    name: str                      # the scheduling variable
    direction: np.ndarray          # c_l (one entry per measured output)
    antiderivative: sp.Expr        # G_l(c_l' y), an expression of the measured outputs


def integrable_channels(plant: Plant, design, declaration=None,
                        samples: int = 64) -> tuple[Channel, ...]:
    """The direction c_l and the antiderivative G_l(c_l' y) of every scheduling map of `design`
    (as the model declares it); ModelError naming the map when a gain scheduled by it could not
    be integrated."""
    spec = declaration if declaration is not None else plant.designs[str(design)]
    ysyms = list(plant.y)
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1.0, 1.0, size=(samples, len(ysyms)))
    t = sp.Symbol("t_", real=True)
    out = []
    for s in spec.scheduling:
        where = f"designs.{design}.scheduling.{s.name}.map"
        psi = sp.sympify(plant.numeric(s.map))
        grad = [sp.diff(psi, y) for y in ysyms]
        gfun = sp.lambdify(ysyms, grad, modules="numpy")
        with np.errstate(all="ignore"):
            G = np.array([np.broadcast_to(np.asarray(gfun(*p), dtype=float), (len(ysyms),))
                          for p in pts])
        if not np.all(np.isfinite(G)):
            raise ModelError(see_docs(f"li2x: the gradient of {s.name} = {text(s.map)} is not finite on samples "
                             f"of the outputs in [-1, 1]", "li2x"), source=plant.source, field=where)
        u_, sv, vt = np.linalg.svd(G, full_matrices=False)
        if sv[0] == 0.0:
            raise ModelError(see_docs(f"li2x: {s.name} = {text(s.map)} does not depend on the outputs", "li2x"), source=plant.source, field=where)
        if len(sv) > 1 and sv[1] > CURL_TOL * sv[0]:
            raise ModelError(see_docs(
                f"li2x: the gain scheduled by {s.name} = {text(s.map)} cannot be integrated: the map's "
                f"gradient changes direction (it is not a function of one linear combination of "
                f"the outputs), so B_y({s.name}) dy has a curl and no static Phi(y) with "
                f"dPhi/dy = B_y(psi(y)) exists (use li2, or a map of one output or of one "
                f"combination c'y)", "li2x"), source=plant.source, field=where)
        c = vt[0]
        c = c / c[np.argmax(np.abs(c))]          # largest entry 1: c = e_j for a map of y_j
        c[np.abs(c) < 1e-12] = 0.0
        # exact entries where they are integers (1, -1, 0: the common cases), so that sympy
        # integrates exactly (y**3/3 rather than 0.333333333333333*y**3)
        cs = [sp.Integer(round(cj)) if abs(cj - round(cj)) < 1e-12 else sp.Float(cj) for cj in c]
        norm2 = sum(cj ** 2 for cj in cs)
        # g(t) = psi(t c / |c|^2), then c' y = t; psi(y) = g(c' y) and dG(c'y)/dy = psi c are
        # checked on the samples (sympy's simplify would be exact but takes seconds)
        g = psi.subs({y: t * cj / norm2 for y, cj in zip(ysyms, cs)}, simultaneous=True)
        cy = sum(cj * y for y, cj in zip(ysyms, cs) if cj != 0)
        Gt = sp.integrate(g, (t, 0, t))
        if Gt.has(sp.Integral):
            raise ModelError(see_docs(f"li2x: no closed-form antiderivative of {s.name} = {text(s.map)} along "
                             f"c'y", "li2x"), source=plant.source, field=where)
        G_y = Gt.subs(t, cy)
        if G_y.has(sp.Piecewise):       # a case distinction: not writable in the grammar
            raise ModelError(see_docs(f"li2x: the antiderivative of {s.name} = {text(s.map)} along c'y is "
                             f"piecewise (one formula per case of a parameter's value), which "
                             f"the model grammar cannot write, so the controller cannot compute it", "li2x"), source=plant.source, field=where)
        # the FMU's C, the JSON and the references print G with the model grammar's functions
        allowed = set(ALLOWED_FUNCTIONS.values())
        foreign = sorted({str(f.func) for f in G_y.atoms(sp.Function) if f.func not in allowed})
        if foreign:
            raise ModelError(see_docs(f"li2x: the antiderivative of {s.name} = {text(s.map)} along c'y is {text(G_y)}, "
                             f"which uses {', '.join(foreign)} (not a function of the model "
                             f"grammar, so the controller cannot compute it)", "li2x"), source=plant.source, field=where)
        psi_f = sp.lambdify(ysyms, psi, modules="numpy")
        g_f = sp.lambdify(ysyms, g.subs(t, cy), modules="numpy")
        dG_f = sp.lambdify(ysyms, [sp.diff(G_y, y) for y in ysyms], modules="numpy")
        with np.errstate(all="ignore"):
            want = np.array([float(psi_f(*q)) for q in pts])
            dev_g = np.max(np.abs([float(g_f(*q)) for q in pts] - want))
            dG = np.array([np.broadcast_to(np.asarray(dG_f(*q), float), (len(ysyms),)) for q in pts])
        scale = 1.0 + np.max(np.abs(want))
        if not dev_g <= 1e-9 * scale:
            raise ModelError(see_docs(f"li2x: {s.name} = {text(s.map)} is not a function of c'y alone "
                             f"(c = {c.tolist()}): its gain cannot be integrated", "li2x"), source=plant.source, field=where)
        if not np.max(np.abs(dG - want[:, None] * c[None, :])) <= 1e-9 * scale:
            raise ModelError(see_docs(f"li2x: the antiderivative {text(G_y)} of {s.name} = {text(s.map)} along c'y does "
                             f"not reproduce the map (d/dy differs on samples)", "li2x"), source=plant.source, field=where)
        out.append(Channel(s.name, c, G_y))
    return tuple(out)
