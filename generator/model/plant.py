"""Stage 1: the plant model (equations, weights, wiring, per-design scheduling).

The dataclasses here are the typed output of this stage. A model comes from a TOML file
(`load_model`), from a dict (`model_from_dict`, the Python API) or is the built-in Duffing
oscillator (`builtin_model`). Expressions are sympy expressions over real symbols named as in
the model; parameters stay symbolic (the plant FMU exposes them), `Plant.numeric` substitutes
their values.
"""

from __future__ import annotations

import dataclasses
import hashlib
import html
import json
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import Mapping, NamedTuple, Sequence

import numpy as np
import sympy as sp

from ..errors import OptionError
from .experiment import Experiment
from .expressions import expression_to_text

#: the width a one-screen repr keeps its lines to
REPR_WIDTH = 100


def source_name(source: str | None) -> str:
    """How a generated file names the model's source: the file's name only (an absolute path
    would leak the builder's folders and make the artefact depend on where the file lies);
    '<builtin:duffing>', '<dict>' as they are."""
    if not source:
        return "(built-in / Python API)"
    return source if source.startswith("<") else PurePath(source).name


@dataclass(frozen=True)
class Variable:
    """A state, control input, disturbance input or measured output of the plant."""

    name: str
    start: float = 0.0
    unit: str = ""
    description: str = ""
    #: [lo, hi] of the operating region (automatic scheduling samples it); None: not given
    range: tuple[float, float] | None = None


#: the anti-windup laws of an actuator limit (docs/model_reference.md, [inputs.<name>])
ANTI_WINDUP = ("clamp", "back_calculation", "none")
#: what each law does, in the guarantee record's words
ANTI_WINDUP_MEANING = {
    "clamp": "the integrator's step dropped while it drives u further past the limit",
    "back_calculation": "the integrated output pulled back to the limit with time constant T_t",
    "none": "the controller's state runs on as without the limit (it winds up)"}
#: the back-calculation's tracking time constant T_t (s) when the model gives none
DEFAULT_TRACKING_TIME = 0.05


@dataclass(frozen=True)
class ActuatorLimits:
    """Saturation of a control input: min <= u <= max (either may be infinite), optionally
    |du/dt| <= rate_max, and the controller's anti-windup (ANTI_WINDUP): 'clamp' (conditional
    integration: while u saturates, the controller state's step along the direction that moves
    u further out is dropped), 'back_calculation' (the state is pulled along that direction by
    (1 - exp(-h / tracking_time)) of the excess per step) or 'none'; None (not given): the
    default of the controller class that runs (`law`)."""

    min: float = -float("inf")
    max: float = float("inf")
    rate_max: float | None = None
    anti_windup: str | None = None
    tracking_time: float = DEFAULT_TRACKING_TIME

    def law(self, design) -> str:
        """The anti-windup law a controller of `design` (a designs.Design) applies."""
        return self.anti_windup or design.default_anti_windup

    def resolved(self, design) -> ActuatorLimits:
        """These limits with the law of `design` written out (what its controller files store)."""
        return dataclasses.replace(self, anti_windup=self.law(design))

    def saturate(self, u: float) -> float:
        return min(max(u, self.min), self.max)

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("min", "max") if abs(getattr(self, k)) != float("inf")}
        if self.rate_max is not None:
            out["rate_max"] = self.rate_max
        if self.anti_windup is not None:
            out["anti_windup"] = self.anti_windup
        # T_t: always with back-calculation; with the default law only when it was given
        if self.anti_windup == "back_calculation" or (
                self.anti_windup is None and self.tracking_time != DEFAULT_TRACKING_TIME):
            out["tracking_time"] = self.tracking_time
        return out


@dataclass(frozen=True)
class Input(Variable):
    """A control input, with its actuator limits if the model gives any."""

    limits: ActuatorLimits | None = None


@dataclass(frozen=True)
class Disturbance(Variable):
    """A physical input disturbance added to the control input `adds_to` (e.g. a force in N)."""

    adds_to: str = ""


@dataclass(frozen=True)
class ParameterBounds:
    """The physical range of a parameter (`m = { value = 1.0, positive = true }` in the model
    file): what a campaign's --parameters range must stay inside."""

    min: float | None = None
    max: float | None = None
    positive: bool = False

    def problem(self, value: float) -> str | None:
        """Why `value` is outside the range (None if it is inside)."""
        if self.positive and not value > 0.0:
            return "must be positive"
        if self.min is not None and value < self.min:
            return f"must be >= {self.min:g}"
        if self.max is not None and value > self.max:
            return f"must be <= {self.max:g}"
        return None

    def to_dict(self) -> dict:
        return {k: v for k, v in (("min", self.min), ("max", self.max)) if v is not None} | (
            {"positive": True} if self.positive else {})


@dataclass(frozen=True)
class Output(Variable):
    """A measured output y_i = h2_i(x). `tracked`: it has a reference and a tracking weight
    (W1); a measured-only output (`tracked = false`) is fed back and may be scheduled on, but
    has neither."""

    expression: sp.Expr = sp.S.Zero
    tracked: bool = True


@dataclass(frozen=True)
class TransferFunction:
    """A SISO weighting filter num(s)/den(s), coefficients in descending powers of s."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    @property
    def is_static(self) -> bool:
        return len(self.den) == 1


@dataclass(frozen=True)
class Wiring:
    """How the generalized plant is built. Only the paper's 'tracking' wiring exists so far:
    w = [r; d_i], z = [W1 e; W2 u], controller input e = r - y, plant input u + W3 d_i.
    W1 has one filter per tracked output, W2 and W3 one per control input."""

    kind: str
    W1: tuple[TransferFunction, ...]
    W2: tuple[TransferFunction, ...]
    W3: tuple[TransferFunction, ...]


@dataclass(frozen=True)
class SchedulingVariable:
    """rho_i = map(y, u) on the interval [lower, upper]; the map uses measured outputs and, for
    the designs whose controller output does not depend on rho (`designs.input_scheduling_refusal`),
    control inputs: the controller computes it from its own u."""

    name: str
    map: sp.Expr
    lower: float
    upper: float


@dataclass(frozen=True)
class DesignSpec:
    """Per design ('l2' on the primal embedding, 'li2' on the incremental one): the scheduling
    variables and, optionally, embedding entries written by the user in terms of rho, keyed
    'A[i,j]', 'B2[i,j]', 'C1[i,j]', 'D12[i,j]' or 'C2[i,j]' (matrices of f, h1, h2 as in the
    paper's eq. for delta P; 0-based indices)."""

    name: str
    scheduling: tuple[SchedulingVariable, ...]
    embedding: Mapping[str, sp.Expr] = field(default_factory=dict)
    #: `scheduling = "auto"` (or no scheduling): the tool chooses it (lpv/autoschedule.py);
    #: `scheduling` is then empty here and filled in by `lpv.embedding.resolve_design`
    auto: bool = False
    #: the lpv stage's choice (lpv.autoschedule.AutoScheduling) once made, else None
    chosen: object = None


class Jacobian(NamedTuple):
    """The plant's own Jacobians at one point (x, u): a deviation (dx, du) from it moves as
    dx' = A dx + B du, dy = C dx + D du to first order (D = 0: y = h2(x) does not read u).
    Unpacks as (A, B, C, D), e.g. `control.ss(*plant.jacobian(x, u))`."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


def shorten(text: str, width: int = REPR_WIDTH) -> str:
    """`text` cut to `width` characters, with an ellipsis where it was cut."""
    return text if len(text) <= width else text[:width - 3] + "..."


@dataclass(frozen=True)
class Plant:
    """A nonlinear plant x' = f(x, u), y = h2(x), as its model file says it: the equations,
    the weights and wiring of the generalized plant, and the designs it declares.

    Attributes
    ----------
    name, description, source : str
        The model's name, its description and where it was read from.
    parameters : mapping of str to float
        The parameters' values (the expressions keep them as symbols).
    states, inputs, disturbances, outputs : tuple
        The variables, in the model file's order (`Variable`, `Input` with its actuator limits,
        `Disturbance`, `Output` with its expression h2).
    derivatives : tuple of sympy expressions
        f(x, u), one per state.
    wiring : Wiring
        The weights W1, W2, W3 of the generalized plant.
    designs : mapping of str to DesignSpec
        The designs the model declares (e.g. 'l2', 'li2', 'li2x'), with their scheduling:
        iterate over it to design every one (`for d in plant.designs`).
    experiment : Experiment or None
        The model's [experiment] table.

    Examples
    --------
    >>> import generator as lpv
    >>> plant = lpv.builtin_model()
    >>> list(plant.designs)
    ['l2', 'li2', 'li2x']
    >>> A, B, C, D = plant.jacobian([0.0, 0.0], [0.0])
    """

    name: str
    description: str
    source: str
    parameters: Mapping[str, float]
    states: tuple[Variable, ...]
    inputs: tuple[Variable, ...]          # Input (with limits) from the loader
    disturbances: tuple[Disturbance, ...]
    derivatives: tuple[sp.Expr, ...]
    outputs: tuple[Output, ...]
    wiring: Wiring
    designs: Mapping[str, DesignSpec]
    experiment: Experiment | None = None   # the [experiment] table, if the file has one
    parameter_bounds: Mapping[str, ParameterBounds] = field(default_factory=dict)  # declared ranges
    #: [model] operating_point: x*, u* by name (absent names 0) with f(x*, u*) = 0, the origin
    #: of the L2 design's coordinates (empty: the origin itself)
    operating_point: Mapping[str, float] = field(default_factory=dict)

    # -- symbols ---------------------------------------------------------------------------
    @staticmethod
    def symbol(name: str) -> sp.Symbol:
        """The real sympy symbol a model's expressions use for `name`."""
        return sp.Symbol(name, real=True)

    @property
    def x(self) -> tuple[sp.Symbol, ...]:
        """The states' symbols."""
        return tuple(self.symbol(v.name) for v in self.states)

    @property
    def u(self) -> tuple[sp.Symbol, ...]:
        """The control inputs' symbols."""
        return tuple(self.symbol(v.name) for v in self.inputs)

    @property
    def y(self) -> tuple[sp.Symbol, ...]:
        """The measured outputs' symbols."""
        return tuple(self.symbol(v.name) for v in self.outputs)

    def jacobian(self, x: Sequence[float] | Mapping[str, float],
                 u: Sequence[float] | Mapping[str, float]) -> Jacobian:
        """The Jacobians of the plant itself (not of the generalized plant, which adds the
        weights) at the state `x` and control input `u`: A = df/dx, B = df/du, C = dh2/dx, D = 0.

        Parameters
        ----------
        x, u : sequence of float or mapping of name to float
            The point, in the model's order of states and control inputs (or by name).

        Returns
        -------
        Jacobian
            (A, B, C, D) as float arrays, n_x x n_x, n_x x n_u, n_y x n_x, n_y x n_u.

        Raises
        ------
        OptionError
            `x` or `u` of the wrong length, with an unknown name or a value that is not finite.
        """
        point = {**self._point("x", x, self.states), **self._point("u", u, self.inputs)}
        f, h2 = self.f, self.h2
        mats = (f.jacobian(self.x), f.jacobian(self.u), h2.jacobian(self.x))
        A, B, C = (np.array(m.subs(point).evalf(), dtype=float).reshape(m.shape) for m in mats)
        return Jacobian(A, B, C, np.zeros((len(self.outputs), len(self.inputs))))

    def _point(self, what: str, given, variables) -> dict:
        names = [v.name for v in variables]
        if isinstance(given, Mapping):
            unknown = sorted(set(given) - set(names))
            missing = [n for n in names if n not in given]
            if unknown or missing:
                raise OptionError(what, f"expected values of {', '.join(names)}"
                                  + (f"; unknown {', '.join(unknown)}" if unknown else "")
                                  + (f"; missing {', '.join(missing)}" if missing else ""))
            values = [given[n] for n in names]
        else:
            values = list(np.atleast_1d(np.asarray(given, dtype=object)).reshape(-1))
        try:
            values = [float(v) for v in values]
        except (TypeError, ValueError):
            raise OptionError(what, "expected numbers", repr(given)) from None
        if len(values) != len(names) or not all(np.isfinite(values)):
            raise OptionError(what, f"expected {len(names)} finite number(s) "
                              f"({', '.join(names)})", repr(given))
        return {self.symbol(n): v for n, v in zip(names, values)}

    def _summary(self) -> list[tuple[str, str]]:
        """(label, text) rows of the one-screen repr and of the notebook's table."""
        def names(vs, unit=True):
            return ", ".join(v.name + (f" [{v.unit}]" if unit and v.unit else "") for v in vs) or "-"

        limits = "; ".join(f"{n}: {lim.min:g} <= {n} <= {lim.max:g}" + (
            f", |d{n}/dt| <= {lim.rate_max:g}" if lim.rate_max else "")
            for n, lim in self.input_limits.items())
        rows = [("states", names(self.states)), ("inputs", names(self.inputs)),
                ("disturbances", ", ".join(f"{d.name} (adds to {d.adds_to})"
                                           for d in self.disturbances) or "-"),
                ("outputs", ", ".join(f"{o.name} = {expression_to_text(o.expression)}"
                                      + ("" if o.tracked else " (not tracked)")
                                      for o in self.outputs)),
                ("parameters", ", ".join(f"{k} = {v:g}" for k, v in self.parameters.items()) or "-")]
        if limits:
            rows.append(("actuator limits", limits))
        rows += [(f"{v.name}'", expression_to_text(e)) for v, e in
                 zip(self.states, self.derivatives)][:4]
        if len(self.states) > 4:
            rows.append(("", f"... ({len(self.states) - 4} more states)"))
        rows += [(f"design {d}", "; ".join(
            f"{s.name} = {expression_to_text(s.map)} in [{s.lower:g}, {s.upper:g}]"
            for s in spec.scheduling) or "no scheduling") for d, spec in self.designs.items()]
        if not self.designs:
            rows.append(("designs", "none declared"))
        return rows

    def __repr__(self) -> str:
        head = f"Plant {self.name!r} from {self.source_name}" + (
            f": {self.description}" if self.description else "")
        lines = [shorten(head)] + [shorten(f"  {label:<16}{text}") for label, text in self._summary()]
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        rows = "".join(f"<tr><th style='text-align:left'>{html.escape(label)}</th>"
                       f"<td style='text-align:left'><code>{html.escape(text)}</code></td></tr>"
                       for label, text in self._summary())
        return (f"<div><b>Plant {html.escape(self.name)}</b> from "
                f"<code>{html.escape(self.source_name)}</code>"
                f"{': ' + html.escape(self.description) if self.description else ''}"
                f"<table>{rows}</table></div>")

    @property
    def tracked_outputs(self) -> tuple[Output, ...]:
        """The outputs with a reference and a tracking weight (`tracked = true`, the default)."""
        return tuple(o for o in self.outputs if o.tracked)

    def numeric(self, expr: sp.Expr) -> sp.Expr:
        """`expr` with the parameters replaced by their values."""
        return sp.sympify(expr).subs({self.symbol(k): v for k, v in self.parameters.items()})

    @property
    def f(self) -> sp.Matrix:
        """f(x, u) with numeric parameters."""
        return sp.Matrix([self.numeric(e) for e in self.derivatives])

    @property
    def h2(self) -> sp.Matrix:
        """h2(x) with numeric parameters."""
        return sp.Matrix([self.numeric(o.expression) for o in self.outputs])

    def to_dict(self) -> dict:
        """The model as a dict in the layout of the TOML file (`model_from_dict` reads it back)."""
        def variable(v: Variable, **extra) -> dict:
            out = dict(extra)
            out.update({k: getattr(v, k) for k in ("start", "unit", "description")
                        if getattr(v, k) != Variable.__dataclass_fields__[k].default})
            if v.range is not None:
                out["range"] = list(v.range)
            return out

        def weights(tfs: tuple[TransferFunction, ...]) -> list[dict]:
            return [{"num": list(tf.num), "den": list(tf.den)} for tf in tfs]

        text = expression_to_text
        return {
            "model": {"name": self.name, "description": self.description,
                      **({"operating_point": dict(self.operating_point)}
                         if self.operating_point else {})},
            "parameters": {k: ({"value": v, **self.parameter_bounds[k].to_dict()}
                               if k in self.parameter_bounds else v)
                           for k, v in self.parameters.items()},
            "states": {v.name: variable(v, derivative=text(f))
                       for v, f in zip(self.states, self.derivatives)},
            "inputs": {v.name: variable(v, **(v.limits.to_dict() if getattr(v, "limits", None) else {}))
                       for v in self.inputs},
            "disturbances": {v.name: variable(v, adds_to=v.adds_to) for v in self.disturbances},
            "outputs": {o.name: {"expression": text(o.expression),
                                 **{k: getattr(o, k) for k in ("unit", "description")
                                    if getattr(o, k)},
                                 **({} if o.tracked else {"tracked": False}),
                                 **({"range": list(o.range)} if o.range is not None else {})}
                        for o in self.outputs},
            "generalized_plant": {"wiring": self.wiring.kind, "W1": weights(self.wiring.W1),
                                  "W2": weights(self.wiring.W2), "W3": weights(self.wiring.W3)},
            "designs": {d: {"scheduling": "auto" if spec.auto else
                            {s.name: {"map": text(s.map), "range": [s.lower, s.upper]}
                             for s in spec.scheduling},
                            "embedding": {k: text(e) for k, e in spec.embedding.items()}}
                        for d, spec in self.designs.items()},
            **({"experiment": self.experiment.to_dict()} if self.experiment is not None else {}),
        }

    @property
    def source_name(self) -> str:
        """The model file's name (`source_name`): what generated files record."""
        return source_name(self.source)

    @property
    def sha256(self) -> str:
        """The model's identity beside its name: SHA-256 of `to_dict()` without the
        [experiment] table (equations, parameters, weights, designs, names, units, actuator
        limits), as canonical JSON. Recorded in every generated FMU and controller JSON; FMUs
        are paired only when it agrees (sim/closed_loop.py)."""
        data = {k: v for k, v in self.to_dict().items() if k != "experiment"}
        text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def input_limits(self) -> dict[str, ActuatorLimits]:
        """The actuator limits by control input name (inputs without limits are absent)."""
        return {v.name: v.limits for v in self.inputs if getattr(v, "limits", None) is not None}

    def scheduling_in_states(self, declaration: DesignSpec) -> sp.Matrix:
        """psi(h2(x)): the scheduling map of a design (its declaration in this model) in the states."""
        sub = dict(zip(self.y, self.h2))
        return sp.Matrix([self.numeric(s.map).subs(sub) for s in declaration.scheduling])
