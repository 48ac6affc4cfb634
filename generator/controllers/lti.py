"""The LTI baseline class (design lti): one linear time-invariant output-feedback H-infinity
controller for all of P on the incremental embedding, the comparison baseline of li2x.

The controller reads r and y (two degrees of freedom) and is constant:

    x_k' = A_k x_k + B_r r + B_y y,    u = C_k x_k + D_r r + D_y y.

Synthesis: robust, not at one frozen rho. It is li2x's class (synthesis/injection.py) without
scheduled gains: the bounded-real LMIs of the closed loop with constant Lyapunov matrices X, Y
in the change of variables with N = I, M' = I - Y X, where constant A_k means
A^(rho) = A^_0 + sum_l rho_l Y A_l X (A_l: the generalized plant's rho-terms; B2, C2 and the
other matrices are constant for this class, as for li2x). The term is bilinear in (X, Y), so the
same two convex steps alternate from the X of the preset's LPV design: Y fixed or X fixed, each
feasible at the previous solution (gamma never increases). The LMIs are affine in rho and
imposed on the vertices of P, which covers all of P.

What gamma means: X, Y give one constant Lyapunov matrix of the closed loop, which is affine in
rho; the LTI controller is its own Gateaux derivative (no realization gap), so gamma bounds the
incremental L2 gain of the nonlinear loop for any rate of rho while rho stays in P (the paper's
Thm 1 with a constant metric). The verification re-evaluates these LMIs on a fine grid of P and
takes the frozen H-infinity norms there (li2x's checks).

Everything downstream is li2x's: the controller is an `InjectionController` with no channels,
so its FMU (cores/controller_injection.c.j2), its JSON and its references are li2x's code, which
compute the same constant matrices at every rho.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..errors import SynthesisError
from ..lazy import lazy_module
from ..lpv.affine import Affine
from ..lpv.genplant import generalized_plant
from ..model.experiment import DEFAULT_STEP_SIZE
from ..synthesis import verify as verification
from ..synthesis.design import DesignReport, limits_text, with_verification
from ..synthesis.guarantee import guarantee_of
from ..synthesis.injection import (
    InjectionController,
    InjectionSynthesis,
    RealizedInjection,
    _check_class,
    _Step,
    alternate,
    measurement,
)
from ..synthesis.lmi import SynthesisResult, bounded_real_lmi
from ..synthesis.options import preset_options
from .injection import InjectionClass

#: cvxpy on first use (a JSON reader of this class does not pay for the solver stack)
cp = lazy_module("cvxpy")


class _LtiStep(_Step):
    """li2x's two convex steps with no scheduled gains: A^(rho) = A^_0 + sum rho_l Y A_l X."""

    def __init__(self, gp, coupling: float, eps: float):
        super().__init__(gp, (), coupling, eps)

    def _problem(self, X, Y, v, bh, dh) -> cp.Problem:
        A = self.gp.A
        Aterms = [Y @ A.terms[1 + l] @ X for l in range(self.gp.n_rho)]
        n = self.n
        zero = np.zeros((n, n))
        cons = []
        for rho in self.vertices:
            P = dict(self.gp.at(rho))
            P["C2"], P["D21"] = self.Cm, self.D21m
            Ah = v["Ah0"]
            for r, T in zip(rho, Aterms):
                if r:
                    Ah = Ah + float(r) * T
            M = bounded_real_lmi(P, X, Y, Ah, v["Bh0"], v["Ch0"], v["Dh0"], v["gamma"], zero, zero)
            cons.append(M << -self.eps * np.eye(M.shape[0]))
        I = np.eye(n)
        cons.append(cp.bmat([[X, self.coupling * I], [self.coupling * I, Y]]) >> 0)
        return cp.Problem(cp.Minimize(v["gamma"]), cons)


def synthesize_lti(gp, options) -> tuple[InjectionSynthesis, dict]:
    """The alternation of the module docstring: (InjectionSynthesis, controller matrices)."""
    _check_class(gp)
    t0 = time.perf_counter()
    start, best, history, status = alternate(
        gp, options, lambda eps: _LtiStep(gp, options.coupling, eps),
        "lti: the first convex step (X of the LPV design fixed) failed with solver status "
        "'{status}': no LTI controller satisfies the LMIs over P from this start")
    X, Y = best["X"], best["Y"]
    Bh0, Dh0, Ah0, Ch0 = (best[k] for k in ("Bh0", "Dh0", "Ah0", "Ch0"))
    n, ny = gp.order, gp.C2.shape[0]
    B2 = gp.B2.terms[0]
    S = np.eye(n) - Y @ X                                     # M' = I - Y X
    Dk = Dh0
    Bk = Bh0 - Y @ B2 @ Dk
    Cm = measurement(gp)[0]
    # realization.py's formula with A^ = A^_0 + sum rho_l Y A_l X: the rho-terms cancel
    Ck = np.linalg.solve(S.T, (Ch0 - Dk @ Cm @ X).T).T
    Ak = np.linalg.solve(S.T, (Ah0 - Bk @ Cm @ X - Y @ B2 @ Ch0 - Y @ gp.A.terms[0] @ X).T).T
    k = gp.n_rho
    result = InjectionSynthesis(gamma=float(best["gamma"]), gamma_lpv=float(start.gamma),
                                history=tuple(history), iterations=len(history),
                                solve_time=time.perf_counter() - t0, X=X, Y=Y, status=status)
    mats = dict(Ak=Ak, Ck=Ck, Br=Bk[:, :ny], Dr=Dk[:, :ny], By=Affine.constant(Bk[:, ny:], k),
                Dy=Affine.constant(Dk[:, ny:], k))
    return result, mats


def lti_guarantee(design):
    """The record: the design's kind (incremental_gain), any rate of rho (constant X, Y), the
    LMIs on the vertices of P (affine in rho: exact on P)."""
    return guarantee_of(design, {"lyapunov": "constant", "rate_bound": 0.0},
                        "one LTI controller for all of P; LMIs affine in rho, imposed on the "
                        "vertices of P (exact on P)")


class LtiClass(InjectionClass):
    """lti (module docstring)."""

    name = "lti"
    sampled_refusal = ("the LTI baseline is synthesized for the continuous-time loop only (its "
                       "lifted plant is not affine in rho); use --design li2 --sampled")

    limits_refusal = ("actuator limits are implemented for the l2 and li2 controllers, not for "
                      "{design} (it runs in li2x's form, whose FMU core has no anti-windup); "
                      "fix: --design li2, or remove the limits of [inputs.{input}]")

    def export_refusal(self, kind):
        if kind in ("c", "mat"):
            return ("the LTI baseline runs in li2x's form, which this export does not support "
                    "yet; its FMU, the 'ssp' and 'container' exports and its controller JSON "
                    "carry it")
        return None

    def input_scheduling_refusal(self, design):
        return (f"design '{design.name}' is one LTI controller and runs in li2x's form, which "
                f"forms rho from the outputs only: schedule on outputs only")

    def check_design(self, plant, design, declaration, step_size, overrides):
        return ()          # no scheduled gains: nothing of the model to integrate

    def design(self, plant, design, declaration, preset, overrides, *, checked, check, step_size,
               advice_steps, t0):
        options = preset_options(preset, **overrides)
        gp = generalized_plant(plant, design, declaration)
        try:
            result, m = synthesize_lti(gp, options)
        except SynthesisError as exc:
            raise type(exc)(f"{plant.source}: {exc}") from None
        sched = gp.lpv.scheduling
        guarantee = self.guarantee(design, options, gp.n_rho)
        if plant.input_limits:
            guarantee = guarantee.with_saturation(limits_text(plant, design))
        inc = InjectionController(
            design=design, preset=preset, gamma=result.gamma, guarantee=guarantee,
            options={"lyapunov": "constant", "rate_bound": 0.0, "points": "vertices",
                     "coupling": options.coupling, "strictness": options.strictness,
                     "start": "X of the LPV design of the preset"},
            scheduling_names=sched.names, scheduling_maps=sched.maps, lower=sched.lower.copy(),
            upper=sched.upper.copy(), input_names=tuple(o.name for o in plant.outputs),
            output_names=tuple(v.name for v in plant.inputs), channels=(), synthesis=result,
            solver={"status": result.status, "solve_time": result.solve_time,
                    "iterations": result.iterations, "gamma_history": list(result.history),
                    "gamma_lpv_start": result.gamma_lpv,
                    "method": "alternating LMIs (X-step, Y-step), no scheduled gains"},
            **m)
        realized = RealizedInjection(inc)
        t1 = time.perf_counter()
        ver = self.verify(gp, realized, DEFAULT_STEP_SIZE if step_size is None else step_size,
                          advice_steps) if check else None
        if ver is not None:
            inc, realized = with_verification(inc, ver)
        t2 = time.perf_counter()
        s = inc.synthesis
        summary = SynthesisResult(inc.gamma, options, None, sched.vertices(),
                                  f"{s.status} after {s.iterations} alternating LMI steps (gamma "
                                  f"{s.gamma_lpv:.4g} -> {s.gamma:.4g})", s.solve_time, 0.0,
                                  iterations=s.iterations, formulation="alternating")
        return inc, realized, DesignReport(design, preset, gp, summary, ver, t1 - t0, t2 - t1)

    def guarantee(self, design, options, n_rho, checked=None):
        return lti_guarantee(design)

    def verify(self, gp, realized, step_size, advice_steps=None):
        # li2x's checks: the LMIs on the fine grid, frozen norms, the Gateaux identity
        return replace(verification.verify_injection(gp, realized, step_size, advice_steps),
                       structure="lti")


CLASS = LtiClass()
