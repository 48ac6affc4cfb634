"""What a synthesized design guarantees, as one structured record; every text says only this.

The LMIs bound the L2 gain gamma of the LPV closed loop they are written for (the generalized plant
of the design's embedding with dK(rho)). What that means for the loop that runs depends on the
design's realization (`Design.guarantee_kind` in `generator/designs.py`):

* `l2_gain` (design l2: dK runs as is on the primal embedding): ||z||_2 <= gamma ||w||_2 for w in L2
  from rest, while rho stays in P.
* `velocity_gain` (design li2: the paper's primal realization K of dK). Write v := x~_k + B_k e (the
  paper's dx_k); K is x~_k' = A_k(rho) v, x^_k' = C_k(rho) v, u = x^_k + D_k e. Along any C1
  trajectory, v' = A_k(rho) v + B_k e' and u' = C_k(rho) v + D_k e' exactly, for any rho(t) (B_k,
  D_k constant): (x', v, w', z') is a trajectory of dP * dK along the loop's own rho(t). Hence
  ||z'||_2^2 <= gamma^2 ||w'||_2^2 + zeta(0)^T P zeta(0), zeta = [x'; v], for w in C1 with w' in
  L2. It is not an incremental L2 gain: the Gateaux derivative of K is K_rho(t) + Delta2 (the
  hidden coupling [dA_k/drho drho] v, drho = psi'(y) dy), and K_rho(t) differs from dK_rho(t) when
  rho varies (Delta1) -- Koelewijn, Weiland, Toth, arXiv 2402.09870 separate the two notions.
* `incremental_gain` (a realization whose Gateaux derivative is dK): ||z_a - z_b||_2 <= gamma
  ||w_a - w_b||_2 for w_a, w_b in L2 from the same initial state.

The rate scope follows the Lyapunov choice of the LMIs: `any` (constant Lyapunov matrix: quadratic
stability), `bounded` (|rho_i'| <= nu, affine_x with nu > 0), `frozen` (nu = 0: the rate term is
dropped; no rate of rho is covered, not even a slow one). Every guarantee is for the
continuous-time loop; the FMUs run sampled (rho and e held over h, u a staircase), which the
`SampledDataFigure` (lifting.py) measures beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Mapping

from ..designs import Design
from ..errors import SynthesisError

KINDS = ("l2_gain", "velocity_gain", "incremental_gain")
SIGNAL_CLASSES = {"l2_gain": "L2", "velocity_gain": "C1 with derivative in L2",
                  "incremental_gain": "L2 (pairs from the same initial state)"}
RATE_SCOPES = ("frozen", "bounded", "any")
REGION = "rho in P"
TIME_DOMAIN = "continuous-time loop"
#: the campaign's kind of ratio that each guarantee bounds (campaign/report.py)
CAMPAIGN_KIND = {"l2_gain": "gain", "velocity_gain": "velocity", "incremental_gain": "incremental"}
#: step-size advice: the largest h of this list whose sampled-data norm is within ADVICE_RTOL of gamma
ADVICE_STEPS = (1e-3, 3e-4, 1e-4, 3e-5)
ADVICE_RTOL = 0.05
REFERENCE = ("Koelewijn, Weiland, Toth, Convex equilibrium-free stability and performance analysis "
             "of discrete-time nonlinear systems, arXiv 2402.09870")


@dataclass(frozen=True)
class SampledDataFigure:
    """The L2-induced norm of the loop as the FMU runs it (ZOH at step h, exogenous inputs held
    over a step as the co-simulation master holds them) at frozen rho, maximized over the
    verification grid; and the same at the advice steps."""

    h: float
    norm: float
    rho: tuple[float, ...]            # where the maximum over the grid is
    points: int                       # grid points evaluated
    advice: tuple[tuple[float, float], ...] = ()     # (h, norm) per advice step
    gamma: float = float("nan")

    @property
    def advised_step(self) -> float | None:
        """The largest advice step whose norm stays within ADVICE_RTOL of gamma (None: none)."""
        ok = [h for h, n in self.advice if n <= self.gamma * (1 + ADVICE_RTOL)]
        return max(ok) if ok else None

    def text(self) -> str:
        return (f"sampled-data L2-induced norm at frozen rho with the FMU's zero-order hold at "
                f"h = {_seconds(self.h)}: {self.norm:.4g} = {self.norm / self.gamma:.3g} gamma "
                f"(max over {self.points} points of P, at rho = {_vector(self.rho)}; inputs held "
                f"over a step; a measured figure, not part of the guarantee)")

    def advice_text(self) -> str:
        listed = ", ".join(f"{_seconds(h)}: {n:.4g}" for h, n in self.advice)
        best = self.advised_step
        head = (f"step-size advice: h <= {_seconds(best)} keeps it within {ADVICE_RTOL:.0%} of "
                f"gamma" if best is not None else
                f"step-size advice: no step of the list keeps it within {ADVICE_RTOL:.0%} of gamma")
        return f"{head} ({listed})"

    def to_json(self) -> dict:
        return {"h": self.h, "norm": self.norm, "rho": list(self.rho), "points": self.points,
                "gamma": self.gamma,
                "advice": [{"h": h, "norm": n} for h, n in self.advice],
                "advised_step": self.advised_step, "advice_rtol": ADVICE_RTOL,
                "held": "rho, e and the exogenous inputs held over h, u a staircase"}

    @classmethod
    def from_json(cls, d: Mapping) -> SampledDataFigure:
        return cls(h=float(d["h"]), norm=float(d["norm"]), rho=tuple(map(float, d["rho"])),
                   points=int(d["points"]), gamma=float(d.get("gamma", float("nan"))),
                   advice=tuple((float(a["h"]), float(a["norm"])) for a in d.get("advice", ())))


@dataclass(frozen=True)
class Guarantee:
    """What gamma bounds, for which signals, rates of rho, region and time domain."""

    kind: str                          # one of KINDS
    rate_scope: str                    # 'frozen' | 'bounded' | 'any'
    rate_bound: float | None = None    # nu for 'bounded'
    lmi_points: str = ""               # where the LMIs are imposed (grid / vertices)
    sampled: SampledDataFigure | None = None
    region: str = REGION
    time_domain: str = TIME_DOMAIN
    saturation: str = ""               # the actuator limits of the model ("" : none)
    #: a `--sampled` design (synthesis/sampled.py): the step h it was synthesized for; gamma is
    #: then a bound of the sampled-data loop at h (held samples, u held, exact energy of z)
    step: float | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise SynthesisError(f"unknown guarantee kind '{self.kind}' (kinds are {', '.join(KINDS)})")
        if self.rate_scope not in RATE_SCOPES:
            raise SynthesisError(f"unknown rate scope '{self.rate_scope}'")

    @property
    def signal_class(self) -> str:
        return SIGNAL_CLASSES[self.kind]

    @property
    def campaign_kind(self) -> str:
        """The campaign's ratio this guarantee bounds: 'gain', 'velocity' or 'incremental'."""
        return CAMPAIGN_KIND[self.kind]

    @property
    def incremental(self) -> bool:
        return self.kind == "incremental_gain"

    def with_sampled(self, figure: SampledDataFigure | None) -> Guarantee:
        return replace(self, sampled=figure)

    def for_sampled(self, h: float) -> Guarantee:
        """The record of the same design synthesized for the sampled-data loop at step h."""
        return replace(self, step=float(h), time_domain=sampled_time_domain(h))

    @property
    def sampled_design(self) -> bool:
        return self.step is not None

    def with_saturation(self, limits: str) -> Guarantee:
        """The record of a plant with actuator limits (`limits`, e.g. 'u <= 8'): the bound is
        for the unsaturated loop and does not hold while an actuator saturates."""
        return replace(self, saturation=limits)

    # ---- the texts: every output says this and nothing more ----------------------------------

    def claim(self) -> str:
        """The inequality gamma bounds, in words."""
        if self.step is not None:
            return self._sampled_claim()
        if self.kind == "l2_gain":
            return "L2 gain <= gamma: ||z||_2 <= gamma ||w||_2 for w in L2 from rest"
        if self.kind == "velocity_gain":
            return ("velocity gain <= gamma: ||dz/dt||_2^2 <= gamma^2 ||dw/dt||_2^2 + "
                    "zeta(0)^T P zeta(0) (zeta = [dx/dt; v], v = x~_k + B_k e) for w in C1 with "
                    "dw/dt in L2")
        return ("incremental L2 gain <= gamma: ||z_a - z_b||_2 <= gamma ||w_a - w_b||_2 for w_a, "
                "w_b in L2 from the same initial state")

    def _sampled_claim(self) -> str:
        h = _seconds(self.step)
        if self.kind == "l2_gain":
            return (f"sampled-data L2 gain <= gamma: ||z||_2 <= gamma ||w||_2 for w held over each "
                    f"step of h = {h}, from rest")
        if self.kind == "velocity_gain":
            return (f"velocity gain on the one-step difference <= gamma: ||z - z(.-h)||_2^2 <= "
                    f"gamma^2 ||w - w(.-h)||_2^2 + zeta_0^T P zeta_0 for w held over each step of "
                    f"h = {h} (zeta_0: the plant's and the controller's first difference; "
                    f"du = dK_rho(de) holds exactly on the controller)")
        return (f"sampled-data incremental L2 gain <= gamma: ||z_a - z_b||_2 <= gamma ||w_a - "
                f"w_b||_2 for w_a, w_b held over each step of h = {h}")

    def assumption_text(self) -> str:
        """What the sampled-data design assumes beyond the LMIs ('' for the others)."""
        if self.step is None:
            return ""
        held = ("the plant's Jacobian frozen over each step at the controller's rho_n" if
                self.kind != "l2_gain" else "the plant's rho frozen over each step at rho_n")
        return (f"the LMIs hold for the lifted LPV loop with {held} and u_n computed from y_n "
                f"of the same step (the Gauss-Seidel exchange; Jacobi adds a step of delay the "
                f"design does not include); the plant's rho varies within a step (an "
                f"O(h |d rho/dt|) gap the LMIs do not cover; the campaign measures it)")

    def rate_text(self) -> str:
        if self.rate_scope == "any" and self.step is not None:
            return "for any sequence rho_n (constant Lyapunov matrix)"
        if self.rate_scope == "any":
            return "for any rate of rho(t) (constant Lyapunov matrix: quadratic stability)"
        if self.rate_scope == "bounded":
            return f"for |d rho_i/dt| <= {self.rate_bound:g}"
        return "for frozen rho only (nu = 0: the rate term is dropped, no rate of rho is covered)"

    def text(self, with_sampled: bool = True) -> str:
        """One line: the CLI's guarantee line, the FMU description's, the JSON's `guarantee`
        (with_sampled=False: without the sampled-data figure, which the verification prints)."""
        parts = [f"{self.claim()}, {self.rate_text()}, while {self.region}; for the "
                 f"{self.time_domain}"]
        if self.lmi_points:
            parts.append(self.lmi_points)
        if self.step is not None:
            parts.append(self.assumption_text())
        if self.saturation:
            parts.append(f"not while an actuator saturates ({self.saturation}): the bound is for the "
                         f"unsaturated loop, and each run records its time saturated")
        if self.sampled is not None and with_sampled and self.step is None:
            parts.append(f"as the FMU runs it: {self.sampled.text()}")
        elif self.sampled is not None and with_sampled:
            parts.append(f"deployed controller checked: lifted closed-loop norm at frozen rho "
                         f"{self.sampled.norm:.4g} <= gamma (max over {self.sampled.points} "
                         f"points of P)")
        return "; ".join(parts)

    def to_json(self) -> dict:
        """The structured record (the controller JSON's `guarantee_record`, the .mat's)."""
        return {"kind": self.kind, "signal_class": self.signal_class,
                "rate_scope": self.rate_scope, "rate_bound": self.rate_bound,
                "region": self.region, "time_domain": self.time_domain,
                "lmi_points": self.lmi_points, "campaign_kind": self.campaign_kind,
                "sampled_data": None if self.sampled is None else self.sampled.to_json(),
                **({"saturation": self.saturation} if self.saturation else {}),
                **({"step": self.step, "assumption": self.assumption_text()}
                   if self.step is not None else {}),
                "text": self.text()}

    @classmethod
    def from_json(cls, d: Mapping) -> Guarantee:
        s = d.get("sampled_data")
        nu = d.get("rate_bound")
        return cls(kind=str(d["kind"]), rate_scope=str(d["rate_scope"]),
                   rate_bound=None if nu is None else float(nu),
                   lmi_points=str(d.get("lmi_points", "")),
                   sampled=None if s is None else SampledDataFigure.from_json(s),
                   region=str(d.get("region", REGION)),
                   time_domain=str(d.get("time_domain", TIME_DOMAIN)),
                   saturation=str(d.get("saturation", "")),
                   step=None if d.get("step") is None else float(d["step"]))


def rate_scope_of(options: Mapping) -> tuple[str, float | None]:
    """('any', None) for a constant Lyapunov matrix, ('bounded', nu) for affine_x with nu > 0,
    ('frozen', None) otherwise (nu = 0: the LMIs dropped the rate term)."""
    lyap = options.get("lyapunov")
    nu = float(options.get("rate_bound") or 0.0)
    if lyap == "constant":
        return "any", None
    if nu > 0:
        return "bounded", nu
    return "frozen", None


def guarantee_of(design: Design, options: Mapping, lmi_points: str = "") -> Guarantee:
    """The record of `design` synthesized with `options` (a SynthesisOptions as a dict;
    `SynthesisOptions.guarantee` adds where the LMIs were imposed)."""
    scope, nu = rate_scope_of(options)
    return Guarantee(kind=design.guarantee_kind, rate_scope=scope, rate_bound=nu,
                     lmi_points=lmi_points)


def sampled_time_domain(h: float) -> str:
    """The time domain of a `--sampled` design's guarantee."""
    return (f"sampled-data loop at h = {_seconds(h)} (plant and weights continuous, y sampled, "
            f"u and w held over each step, z's energy exact over the step)")


def _seconds(h: float) -> str:
    """1 ms, 0.3 ms, 0.1 ms, 30 us (us below 0.1 ms)."""
    return f"{h * 1e6:.3g} us" if h < 1e-4 * (1 - 1e-9) else f"{h * 1e3:.3g} ms"


def _vector(rho) -> str:
    return "[" + ", ".join(f"{r:.3g}" for r in rho) + "]"
