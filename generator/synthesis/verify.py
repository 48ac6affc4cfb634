"""Stage 7: verification of a synthesized controller on a fine grid of P.

* frozen closed loop stable and its H-infinity norm (Hamiltonian method) <= gamma (1 + 1e-3);
* the LMIs' largest eigenvalue on the fine grid, relative to the LMI matrix's norm (a grid design
  may violate them slightly between its points: reported, never hidden);
* B_k and D_k identical at every grid point (<= 1e-12 relative);
* the realized K's frozen transfer function equal to dK's over 1e-2 ... 1e4 rad/s;
* the sampled-data L2-induced norm at frozen rho of the loop as the FMU runs it at step h
  (lifting.py; an info line beside gamma, it does not fail a design) and the step-size advice;
* the realization along a time-varying rho(t): K's response to a time-shifted input (the
  Gateaux derivative along the trajectory's own velocity, the direction the paper's realization is
  built on: delta u_k = d/dt u_k) equals dK's response to d e/dt (paper Thm 1 / eq. for K).
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..designs import class_of, controller_class
from ..lpv.genplant import GeneralizedPlant
from ..model.experiment import DEFAULT_STEP_SIZE
from .guarantee import ADVICE_STEPS, SampledDataFigure
from .hinf import closed_loop, hinf_norm
from .injection import RealizedInjection, exact_gateaux_check, lmi_decision, measurement
from .lifting import sampled_data_figure
from .lmi import bounded_real_lmi
from .realization import IncrementalController, RealizedController, primal_state_space

HINF_RTOL = 1e-7
GAMMA_TOL = 1e-3
BK_TOL = 1e-12
TF_TOL = 1e-8
GATEAUX_TOL = 1e-5            # the loosest the Gateaux check's derived tolerance may be
GATEAUX_ODE_RTOL = 1e-10      # the integration of K and dK in the Gateaux check
GATEAUX_ODE_ATOL = 1e-12
GATEAUX_SAFETY = 10.0         # global over local error: measured 4e-4..2e-3 x rtol x conditioning
EXACT_GATEAUX_TOL = 1e-6      # li2x: the Gateaux derivative of K against dK (issue 17)
LMI_REL_TOL = 1e-6            # li2x: the LMIs' largest eigenvalue on the fine grid, relative
#: a controller pole faster than this multiple of the bandwidth W1 asks for is warned about: it
#: comes from the weights, not from the loop's needs, and it sets the FMU's step (docs/weights.md)
FAST_POLE_RATIO = 100.0


@dataclass(frozen=True)
class Check:
    """One line of the verification: its name, what was measured, and 'pass', 'fail', 'info' or
    'warn' (a measured figure outside what is advisable; it does not fail the design)."""

    name: str
    measured: str
    state: str

    @classmethod
    def of(cls, name: str, measured: str, passed: bool | None) -> Check:
        """A thresholded check; passed=None: not applicable to this design ('info')."""
        return cls(name, measured, "info" if passed is None else "pass" if passed else "fail")


def checks_text(title: str, checks: list[Check], passed: bool, width: int = 100) -> str:
    """A verification on one screen: its verdict, then one line per check (cut to `width`)."""
    lines = [f"{title}: {'passed' if passed else 'FAILED'}"]
    for c in checks:
        line = f"  {c.state:<5} {c.name}: {c.measured}"
        lines.append(line if len(line) <= width else line[:width - 3] + "...")
    return "\n".join(lines)


def checks_html(title: str, checks: list[Check], passed: bool) -> str:
    """The same as a table (a notebook's rendering)."""
    import html
    rows = "".join(f"<tr><td>{html.escape(c.state)}</td><td style='text-align:left'>"
                   f"{html.escape(c.name)}</td><td style='text-align:left'>"
                   f"{html.escape(c.measured)}</td></tr>" for c in checks)
    return (f"<div><b>{html.escape(title)}: {'passed' if passed else 'FAILED'}</b>"
            f"<table>{rows}</table></div>")


@dataclass
class Verification:
    gamma: float
    points: int
    worst_hinf: float
    worst_hinf_rho: list
    all_stable: bool
    lmi_max_eig_rel: float
    lmi_max_eig_rho: list
    bk_max_rel: float
    tf_max_rel: float | None         # None for l2: dK itself runs, there is no realization
    gateaux_max_rel: float | None
    fastest_pole: float
    fastest_pole_rho: list
    slowest_closed_loop_pole: float
    gateaux_tol: float = GATEAUX_TOL  # the tolerance derived for the Gateaux check
    rows: list = field(default_factory=list)    # per grid point: rho, hinf, max Re(pole cl), fastest Ak pole
    sampled: SampledDataFigure | None = None    # the loop as the FMU runs it at step h (lifting.py)
    structure: str = "lpv"           # 'injection' for li2x (synthesis/injection.py)
    exact_gateaux_max_rel: float | None = None   # li2x: |dK response - Gateaux derivative of K|
    bandwidth: float | None = None   # where W1 crosses 1 (rad/s; GeneralizedPlant.bandwidth)

    @property
    def passed(self) -> bool:
        return all(c.state != "fail" for c in self.checks())

    def checks(self) -> list[Check]:
        """Every line of the verification: 'pass' or 'fail' for a check with a threshold,
        'info' for a measured figure that no threshold judges (the lines of its class)."""
        return controller_class(self.structure).checks(self)

    def __repr__(self) -> str:
        return checks_text(f"Verification on {self.points} points", self.checks(), self.passed)

    def _repr_html_(self) -> str:
        return checks_html(f"Verification on {self.points} points", self.checks(), self.passed)

    def _pole_warning(self) -> list[Check]:
        """A 'warn' line when the fastest controller pole is more than FAST_POLE_RATIO times the
        bandwidth W1 asks for (nothing otherwise: the line above already gives the pole)."""
        if not self.bandwidth or -self.fastest_pole <= FAST_POLE_RATIO * self.bandwidth:
            return []
        return [Check(f"controller pole within {FAST_POLE_RATIO:g}x the W1 crossover",
                      f"fastest pole {self.fastest_pole:.4g} rad/s = "
                      f"{-self.fastest_pole / self.bandwidth:.0f}x the {self.bandwidth:.3g} rad/s "
                      f"where |W1| crosses 1: faster than the loop asks for, it comes from the "
                      f"weights (W2's roll-off, usually) and sets the step the sampled-data "
                      f"figure needs; weights for this plant: docs/weights.md",
                      "warn")]

    def to_json(self) -> dict:
        # the bandwidth reaches the file only through the warning's line, where it matters
        d = {k: v for k, v in self.__dict__.items() if k not in ("rows", "sampled", "bandwidth")}
        d["sampled"] = None if self.sampled is None else self.sampled.to_json()
        d["passed"] = self.passed
        d["checks"] = [{"check": c.name, "measured": c.measured, "state": c.state}
                       for c in self.checks()]
        d["rows"] = self.rows
        return d


def _frozen_loop_checks(ver: Verification) -> list[Check]:
    """The first lines of every verification on the frozen-rho grid: stability and the H-inf
    norm against gamma."""
    return [
        Check.of("frozen closed loop stable", f"{ver.points} points, slowest pole "
                 f"{ver.slowest_closed_loop_pole:.3g}", ver.all_stable),
        Check.of("frozen Hinf <= gamma (1 + 1e-3)", f"max {ver.worst_hinf:.6f} at rho="
                 f"{_fmt(ver.worst_hinf_rho)} (gamma {ver.gamma:.6f})",
                 ver.worst_hinf <= ver.gamma * (1 + GAMMA_TOL)),
    ]


def lpv_checks(ver: Verification) -> list[Check]:
    """The lines of an l2/li2 verification (`verify_lpv`)."""
    return _frozen_loop_checks(ver) + [
        Check("LMI max eigenvalue / |LMI| on fine grid", f"{ver.lmi_max_eig_rel:+.3g} at rho="
              f"{_fmt(ver.lmi_max_eig_rho)} (between grid points the LMIs are not imposed)",
              "info"),
        Check.of("B_k independent of rho", f"{ver.bk_max_rel:.2g} rel", ver.bk_max_rel <= BK_TOL),
        Check("D_k independent of rho", "D_k = D^, a constant decision variable: constant "
              "by construction, not measured", "info"),
        Check.of("K(jw) = dK(jw), 1e-2..1e4 rad/s", _rel(ver.tf_max_rel),
                 None if ver.tf_max_rel is None else ver.tf_max_rel <= TF_TOL),
        Check.of("d/dt K(e) = dK(de/dt) along rho(t)", _rel(ver.gateaux_max_rel) + (
                 "" if ver.gateaux_max_rel is None else f" (tolerance {ver.gateaux_tol:.2g})"),
                 None if ver.gateaux_max_rel is None else ver.gateaux_max_rel <= ver.gateaux_tol),
        Check("fastest frozen controller pole", f"{ver.fastest_pole:.4g} rad/s at rho="
              f"{_fmt(ver.fastest_pole_rho)}", "info"),
    ] + ver._pole_warning() + ([] if ver.sampled is None else [
        Check("sampled-data norm (FMU's ZOH, beside gamma)", ver.sampled.text(), "info"),
        Check("step size", ver.sampled.advice_text(), "info")])


def injection_checks(ver: Verification) -> list[Check]:
    """The lines of a li2x verification (`verify_injection`)."""
    return _frozen_loop_checks(ver) + [
        Check.of("LMI max eigenvalue / |LMI| <= 1e-6 on fine grid",
                 f"{ver.lmi_max_eig_rel:+.3g} at rho={_fmt(ver.lmi_max_eig_rho)} (affine "
                 f"in rho: the vertices cover P)", ver.lmi_max_eig_rel <= LMI_REL_TOL),
        Check.of("Gateaux derivative of K = dK (perturbation moving rho)",
                 _rel(ver.exact_gateaux_max_rel),
                 None if ver.exact_gateaux_max_rel is None
                 else ver.exact_gateaux_max_rel <= EXACT_GATEAUX_TOL),
        Check("fastest controller pole", f"{ver.fastest_pole:.4g} rad/s (A_k constant)",
              "info"),
    ] + ver._pole_warning() + ([] if ver.sampled is None else [
        Check("sampled-data norm (FMU's ZOH, beside gamma)", ver.sampled.text(), "info"),
        Check("step size", ver.sampled.advice_text(), "info")])


def _rel(x) -> str:
    return "n/a (l2: dK runs as is)" if x is None else f"{x:.2g} rel"


def _fmt(rho) -> str:
    return "[" + ", ".join(f"{r:.3g}" for r in rho) + "]"


def verification_grid(gp: GeneralizedPlant) -> np.ndarray:
    """>= 41 points for one scheduling variable, >= 11 per axis for more."""
    return gp.lpv.scheduling.grid(41 if gp.n_rho == 1 else 11)


def lmi_residual(gp: GeneralizedPlant, ctrl: IncrementalController, rho, rate) -> float:
    """Largest eigenvalue of the LMI matrix at (rho, rho_dot) relative to its norm."""
    d = ctrl.decision
    P = gp.at(rho)
    dX = sum((r * T for r, T in zip(rate, d.X.terms[1:])), np.zeros(d.X.shape))
    dY = sum((r * T for r, T in zip(rate, d.Y.terms[1:])), np.zeros(d.Y.shape))
    L = bounded_real_lmi(P, d.X(rho), d.Y(rho), d.Ahat(rho), d.Bhat, d.Chat(rho), d.Dhat,
                         ctrl.gamma, dX, dY, bmat=np.block)
    ev = np.linalg.eigvalsh(L)
    return float(ev[-1] / np.max(np.abs(ev)))


def _frequency_check(ctrl: IncrementalController, grid) -> float:
    worst = 0.0
    s = 1j * np.logspace(-2, 4, 61)[:, None, None]
    for rho in grid[:: max(1, len(grid) // 11)]:
        Ak, Bk, Ck, Dk = ctrl.matrices(rho)
        AK, BK, CK, DK = primal_state_space(Ak, Bk, Ck, Dk)
        # every frequency in one batched solve: (s I - A)^-1 B for the stack of s
        g_inc = Ck @ np.linalg.solve(s * np.eye(len(Ak)) - Ak, Bk) + Dk
        g_k = CK @ np.linalg.solve(s * np.eye(len(AK)) - AK, BK) + DK
        rel = (np.abs(g_k - g_inc).max(axis=(1, 2))
               / np.maximum(np.abs(g_inc).max(axis=(1, 2)), 1e-300))
        worst = max(worst, float(rel.max()))
    return float(worst)


def gateaux_check(realized: RealizedController, t_end: float = 3.0) -> tuple[float, float]:
    """(max |d/dt u_K - u_dK| / max |u_dK|, its tolerance) along a time-varying rho(t).

    d/dt u_K is K's own time derivative on its integrated trajectory, d/dt x^_k + D_k de/dt with
    d/dt x^_k the right-hand side of K (analytic: a finite difference of u_K with a step of 1e-3
    s had a truncation error of ~1e-5 relative on slow loops, which failed correct controllers).
    What remains is the integration error of the two state vectors, so the tolerance follows
    from the solver's tolerances and the conditioning of the comparison: a relative state error
    eps moves the outputs by up to eps |C_k| max(|x~ + B_k e|, |dx_k|), here relative to
    max |u_dK|; `GATEAUX_SAFETY` covers the global error of many steps. Never looser than
    `GATEAUX_TOL`."""
    inc = realized.incremental
    lo, hi = inc.lower, inc.upper
    n_rho = len(lo)
    phases = np.arange(n_rho)

    def rho(t):
        return lo + (hi - lo) * (0.5 + 0.45 * np.sin(1.7 * t + phases))

    def e(t):
        return np.full(len(inc.input_names), 0.3 * np.sin(1.1 * t) + 0.1 * np.cos(2.7 * t))

    def edot(t):
        return np.full(len(inc.input_names), 0.33 * np.cos(1.1 * t) - 0.27 * np.sin(2.7 * t))

    nK = realized.n_states if realized.primal_form else inc.order + len(inc.output_names)
    nk = inc.order

    last = [None, None]        # (t, matrices at rho(t)): the solver asks for the Jacobian at
    #                            the time of its last right-hand side

    def matrices_at(t):
        if last[0] != t:
            last[0], last[1] = t, inc.matrices(rho(t))
        return last[1]

    def rhs(t, z):
        # K (paper's eq. for K: x~' = Ak (x~ + Bk e), x^' = Ck (x~ + Bk e)) and dK driven by
        # de/dt, integrated together on one time grid
        Ak, Bk, Ck, _ = matrices_at(t)
        v = z[:nk] + Bk @ e(t)
        return np.concatenate([Ak @ v, Ck @ v, Ak @ z[nK:] + Bk @ edot(t)])

    def jac(t, z):  # noqa: ARG001
        Ak, _, Ck, _ = matrices_at(t)
        J = np.zeros((nK + nk, nK + nk))
        J[:nk, :nk], J[nk:nK, :nk], J[nK:, nK:] = Ak, Ck, Ak
        return J

    Bk = inc.Bk
    z0 = np.concatenate([np.zeros(nK), Bk @ e(0.0)])      # dx_k(0) = x~_k(0) + B_k u_k(0)
    ts = np.linspace(0.5, t_end, 100)
    # LSODA switches to BDF on the stiff (fast-pole) stretches: 10x cheaper than Radau here.
    # Through odeint, which steps in Fortran (solve_ivp's 'LSODA' is the same solver driven
    # step by step from Python); the values at ts by the solver's interpolation in both.
    from scipy.integrate import ODEintWarning, odeint  # only a verification needs it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ODEintWarning)          # reported below
        Z, info = odeint(rhs, z0, np.concatenate([[0.0], ts]), Dfun=jac, tfirst=True,
                         rtol=GATEAUX_ODE_RTOL, atol=GATEAUX_ODE_ATOL, mxstep=10**6,
                         full_output=True, printmessg=False)
    if info["message"] != "Integration successful." or not np.all(np.isfinite(Z)):
        return float("inf"), GATEAUX_TOL     # fails the check: K and dK could not be compared
    du_K, du_inc, scale = [], [], 0.0
    for t, z in zip(ts, Z[1:]):
        last[0] = None                       # the matrices at this t, not the solver's last
        Ak, Bk_, Ck, Dk = matrices_at(t)
        du_K.append(rhs(t, z)[nk:nK] + inc.Dk @ edot(t))   # d/dt (x^_k + D_k e), D_k constant
        du_inc.append(Ck @ z[nK:] + Dk @ edot(t))
        v = z[:nk] + Bk_ @ e(t)
        scale = max(scale, np.abs(Ck).sum(axis=1).max() * max(np.abs(v).max(), np.abs(z[nK:]).max()))
    du_K, du_inc = np.array(du_K), np.array(du_inc)
    peak = max(float(np.max(np.abs(du_inc))), 1e-300)
    tol = min(GATEAUX_TOL, GATEAUX_SAFETY * (GATEAUX_ODE_RTOL * scale + GATEAUX_ODE_ATOL) / peak)
    return float(np.max(np.abs(du_K - du_inc)) / peak), float(tol)


#: the sampled-data figure's step-size advice is evaluated on every ADVICE_STRIDE-th grid point
ADVICE_STRIDE = 10


def verify(gp: GeneralizedPlant, realized: RealizedController,
           step_size: float = DEFAULT_STEP_SIZE, advice_steps=None) -> Verification:
    """The verification of `realized` by its class; `step_size`: the FMU's communication step
    h of the sampled-data figure, `advice_steps` the steps of its advice (default
    ADVICE_STEPS)."""
    return class_of(realized).verify(gp, realized, step_size, advice_steps)


def verify_lpv(gp: GeneralizedPlant, realized: RealizedController,
               step_size: float = DEFAULT_STEP_SIZE, advice_steps=None) -> Verification:
    """The checks of the module docstring for an l2/li2 controller."""
    ctrl = realized.incremental
    grid = verification_grid(gp)
    nu = ctrl.options.get("rate_bound", 0.0)
    affine = ctrl.options.get("lyapunov") != "constant"
    rates = list(itertools.product(*[(-nu, nu)] * gp.n_rho)) if (nu > 0 and affine) else [(0.0,) * gp.n_rho]
    rows = []
    worst_h, worst_rho, stable = 0.0, grid[0], True
    lmi_worst, lmi_rho = -np.inf, grid[0]
    bk_worst = 0.0
    fastest, fastest_rho, slowest_cl = 0.0, grid[0], -np.inf
    scale_bk = max(np.abs(ctrl.Bk).max(), 1e-300)
    for rho in grid:
        Ak, Bk, Ck, Dk = ctrl.matrices(rho)
        cl = closed_loop(gp.at(rho), Ak, Bk, Ck, Dk)
        cl_poles = np.linalg.eigvals(cl[0])
        slowest_cl = max(slowest_cl, float(cl_poles.real.max()))
        h, _ = hinf_norm(*cl, rtol=HINF_RTOL)
        h *= 1 + 2 * HINF_RTOL                   # certified upper bound of the norm
        stable &= bool(np.all(cl_poles.real < 0))
        if h > worst_h:
            worst_h, worst_rho = h, rho
        for rate in rates:
            r = lmi_residual(gp, ctrl, rho, rate)
            if r > lmi_worst:
                lmi_worst, lmi_rho = r, rho
        d = ctrl.decision
        bk_rho = d.Bhat - d.Y(rho) @ gp.B2(rho) @ d.Dhat
        bk_worst = max(bk_worst, float(np.abs(bk_rho - ctrl.Bk).max() / scale_bk))
        pk = np.linalg.eigvals(Ak)
        fast = float(pk.real.min())
        if fast < fastest:
            fastest, fastest_rho = fast, rho
        rows.append({"rho": rho.tolist(), "hinf": h, "closed_loop_max_re": float(cl_poles.real.max()),
                     "fastest_controller_pole": fast})
    tf = _frequency_check(ctrl, grid) if realized.primal_form else None
    gat, gat_tol = gateaux_check(realized) if realized.primal_form else (None, GATEAUX_TOL)
    return Verification(gamma=ctrl.gamma, points=len(grid), worst_hinf=worst_h,
                        worst_hinf_rho=list(map(float, worst_rho)), all_stable=stable,
                        lmi_max_eig_rel=float(lmi_worst), lmi_max_eig_rho=list(map(float, lmi_rho)),
                        bk_max_rel=bk_worst, tf_max_rel=tf, gateaux_max_rel=gat, gateaux_tol=gat_tol,
                        fastest_pole=fastest, fastest_pole_rho=list(map(float, fastest_rho)),
                        slowest_closed_loop_pole=slowest_cl, rows=rows, bandwidth=gp.bandwidth,
                        sampled=sampled_data_figure(
                            gp, realized, step_size, grid=grid, advice_grid=grid[::ADVICE_STRIDE],
                            advice_steps=ADVICE_STEPS if advice_steps is None else advice_steps))



class _MeasuringRY:
    """The generalized plant with the li2x measurement m = [r; y] (injection.measurement)."""

    def __init__(self, gp: GeneralizedPlant):
        self.gp = gp
        self.C2, self.D21 = measurement(gp)

    def at(self, rho) -> dict:
        P = dict(self.gp.at(rho))
        P["C2"], P["D21"] = self.C2, self.D21
        return P


def verify_injection(gp: GeneralizedPlant, realized: RealizedInjection,
                     step_size: float = DEFAULT_STEP_SIZE, advice_steps=None):
    """The verification of a li2x controller (verify.Verification with structure 'injection')."""
    inc = realized.incremental
    grid = verification_grid(gp)
    Cm, D21m = measurement(gp)
    rows = []
    worst_h, worst_rho, stable, slowest = 0.0, grid[0], True, -np.inf
    lmi_worst, lmi_rho = -np.inf, grid[0]
    X, Y = inc.synthesis.X, inc.synthesis.Y
    zero = np.zeros_like(X)
    for rho in grid:
        P = dict(gp.at(rho))
        P["C2"], P["D21"] = Cm, D21m
        Ak, Bk, Ck, Dk = inc.matrices(rho)
        cl = closed_loop(P, Ak, Bk, Ck, Dk)
        poles = np.linalg.eigvals(cl[0])
        slowest = max(slowest, float(poles.real.max()))
        stable &= bool(np.all(poles.real < 0))
        h, _ = hinf_norm(*cl, rtol=HINF_RTOL)
        h *= 1 + 2 * HINF_RTOL
        if h > worst_h:
            worst_h, worst_rho = h, rho
        L = bounded_real_lmi(P, X, Y, *lmi_decision(gp, inc, rho), inc.gamma, zero, zero,
                             bmat=np.block)
        ev = np.linalg.eigvalsh(L)
        rel = float(ev[-1] / np.max(np.abs(ev)))
        if rel > lmi_worst:
            lmi_worst, lmi_rho = rel, rho
        rows.append({"rho": rho.tolist(), "hinf": h, "closed_loop_max_re": float(poles.real.max()),
                     "fastest_controller_pole": float(np.linalg.eigvals(inc.Ak).real.min())})
    fastest = float(np.linalg.eigvals(inc.Ak).real.min())
    return Verification(gamma=inc.gamma, points=len(grid), worst_hinf=worst_h,
                        worst_hinf_rho=list(map(float, worst_rho)), all_stable=stable,
                        lmi_max_eig_rel=lmi_worst, lmi_max_eig_rho=list(map(float, lmi_rho)),
                        bk_max_rel=0.0, tf_max_rel=None, gateaux_max_rel=None,
                        fastest_pole=fastest, fastest_pole_rho=list(map(float, grid[0])),
                        slowest_closed_loop_pole=slowest, rows=rows, structure="injection",
                        bandwidth=gp.bandwidth,
                        exact_gateaux_max_rel=exact_gateaux_check(realized),
                        sampled=sampled_data_figure(
                            _MeasuringRY(gp), realized, step_size, grid=grid,
                            advice_grid=grid[::ADVICE_STRIDE],
                            advice_steps=ADVICE_STEPS if advice_steps is None else advice_steps))
