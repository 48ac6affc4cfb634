"""Stage 1: the plant model (equations, weights, wiring, per-design scheduling).

The dataclasses here are the typed output of this stage. A model comes from a TOML file
(`load_model`), from a dict (`model_from_dict`, the Python API) or is the built-in Duffing
oscillator (`builtin_model`). Expressions are sympy expressions over real symbols named as in
the model; parameters stay symbolic (the plant FMU exposes them), `Plant.numeric` substitutes
their values.
"""

from __future__ import annotations

import bisect
import difflib
import importlib.resources
import math
import numbers
import re
import sys
import tomllib
from pathlib import Path
from typing import Mapping

import numpy as np
import sympy as sp

from ..designs import DESIGN_NAMES, design_of, input_scheduling_refusal
from ..errors import ModelError, see_docs
from .experiment import (
    DEFAULT_STEP_SIZE,
    MAX_EXPERIMENT_CASES,
    NOMINAL_CASE,
    Experiment,
    ExperimentCase,
    SignalSpec,
    case_name_problem,
)
from .expressions import parse_expression
from .names import generated_name_clash, model_name_problem, reserved_name_problem, text_problem
from .plant import (
    ANTI_WINDUP,
    DEFAULT_TRACKING_TIME,
    ActuatorLimits,
    DesignSpec,
    Disturbance,
    Input,
    Output,
    ParameterBounds,
    Plant,
    SchedulingVariable,
    TransferFunction,
    Variable,
    Wiring,
)
from .weights import SPEC_KEYS, bandwidth_weights, makeweight, spec_problem

BUILTIN_MODEL_NAME = "duffing"




WIRINGS = ("tracking",)


#: Matrices of delta P whose entries a user may write: name -> (rows, columns) as counts of
#: 'states', 'inputs', 'outputs'. In the tracking wiring the performance output of the plant is
#: the measured output (h1 = h2 = y), so C1 and C2 have one row per measured output.
EMBEDDING_MATRICES = {
    "A": ("states", "states"), "B2": ("states", "inputs"), "C1": ("outputs", "states"),
    "D12": ("outputs", "inputs"), "C2": ("outputs", "states"),
}


# Allowed keys of each table, in the order the reference page documents them.
_TOP_KEYS = ("model", "parameters", "states", "inputs", "disturbances", "outputs",
             "generalized_plant", "designs", "experiment")


_MODEL_KEYS = ("name", "description", "operating_point")
_PARAMETER_KEYS = ("value", "min", "max", "positive")


_STATE_KEYS = ("derivative", "start", "unit", "description", "range")


_INPUT_KEYS = ("start", "unit", "description", "min", "max", "rate_max", "anti_windup", "tracking_time",
               "range")


_DISTURBANCE_KEYS = ("adds_to", "start", "unit", "description")


_OUTPUT_KEYS = ("expression", "tracked", "unit", "description", "range")


_GENPLANT_KEYS = ("wiring", "bandwidth", "W1", "W2", "W3")


_WEIGHT_KEYS = ("num", "den")


_DESIGN_KEYS = ("scheduling", "embedding")


_SCHEDULING_KEYS = ("map", "range")


_EXPERIMENT_KEYS = ("stop_time", "step_size", "reference", "disturbance", "cases", "max_excursion")


_CASE_KEYS = ("reference", "disturbance")


_KIND_LABEL = {"parameters": "a parameter", "states": "a state", "inputs": "a control input",
               "disturbances": "a disturbance", "outputs": "a measured output",
               "scheduling": "a scheduling variable"}


def load_model(path) -> Plant:
    """Read and validate a model file (TOML, format in docs/model_reference.md).

    Parameters
    ----------
    path : path
        The model file. Its text is parsed, never executed: expressions go through the
        whitelisted grammar of `generator.model.expressions`.

    Returns
    -------
    Plant
        Raises ModelError naming the file, the field (and the line where it can be found).

    Examples
    --------
    >>> from generator import load_model
    >>> load_model("examples/pendulum.toml").name  # doctest: +SKIP
    'pendulum'
    """
    path = Path(path)
    source = str(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ModelError(f"cannot read model file: {exc.strerror or exc}", source=source) from None
    return _load_text(raw, source)


def builtin_model() -> Plant:
    """The built-in default model: the paper's Duffing oscillator (generator/model/duffing.toml).

    Returns
    -------
    Plant
    """
    resource = importlib.resources.files("generator.model").joinpath(f"{BUILTIN_MODEL_NAME}.toml")
    return _load_text(resource.read_bytes(), f"<builtin:{BUILTIN_MODEL_NAME}>")


def model_from_dict(data: dict, source: str = "<dict>") -> Plant:
    """Build a Plant from a dict with the layout of the TOML file (the Python API).

    Expressions are strings (or numbers) as in the file; the validation is the same.

    Parameters
    ----------
    data : dict
        The model, e.g. `plant.to_dict()` of another plant, changed.
    source : str
        How messages and generated files name the model.

    Returns
    -------
    Plant

    Raises
    ------
    ModelError
        Naming the field that is wrong.
    """
    if not isinstance(data, Mapping):
        raise ModelError(f"expected a dict, got {type(data).__name__}", source=source)
    return _Loader(source, None).plant(data)


def _load_text(raw: bytes, source: str) -> Plant:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(f"not UTF-8 text (byte {exc.start})", source=source) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message, line = str(exc), None
        m = re.search(r"\s*\(at line (\d+), column (\d+)\)\s*$", message)
        if m:
            line = int(m.group(1))
            message = f"{message[:m.start()]} (column {m.group(2)})"
        else:
            message = message.replace(" (at end of document)", " at the end of the file")
        raise ModelError(f"malformed TOML: {message}", source=source, line=line) from None
    except ValueError:             # tomllib: an integer literal longer than int's digit limit
        raise ModelError(f"number out of range (an integer literal of more than "
                         f"{sys.get_int_max_str_digits()} digits)", source=source) from None
    return _Loader(source, text).plant(data)


def _float(value) -> float | None:
    """float(value); None for an integer beyond the double range (TOML integers are unbounded)."""
    try:
        return float(value)
    except OverflowError:
        return None


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _describe(value) -> str:
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"{type(value).__name__} {value!r}"


class _Loader:
    """Validates one model's data; `text` (the raw TOML, if any) lets errors name a line."""

    def __init__(self, source: str, text: str | None):
        self.source = source
        self.lines = text.splitlines() if text is not None else None
        self._header_cache: tuple[dict[str, int], list[int]] | None = None
        self.kinds: dict[str, tuple[str, str]] = {}  # name -> (kind, field) for duplicates
        self.state_readers: dict[str, str] = {}        # state -> the first output y = state
        self.parameters: dict[str, float] = {}
        self.state_names: list[str] = []
        self.output_names: list[str] = []

    # -- errors ----------------------------------------------------------------------------
    def error(self, field: str | None, message: str) -> ModelError:
        line = self.line_of(field) if field else None
        return ModelError(message, source=self.source, field=field, line=line)

    def line_of(self, field: str) -> int | None:
        """Line of `field` in the TOML text: cheap search for its table header and key."""
        if self.lines is None:
            return None
        path = [re.sub(r"\[\d+\]$", "", p) for p in _split_field(field)]
        headers, header_lines = self._headers()
        for k in range(len(path), -1, -1):
            if k and ".".join(path[:k]) not in headers:
                continue
            start = headers[".".join(path[:k])] if k else -1
            if k == len(path):
                return start + 1
            after = bisect.bisect_right(header_lines, start)
            end = header_lines[after] if after < len(header_lines) else len(self.lines)
            key = re.escape(path[k])
            pattern = re.compile(rf"""\s*(?:{key}|"{key}"|'{key}')\s*[.=]""")
            for i in range(start + 1, end):
                if pattern.match(self.lines[i]):
                    return i + 1
            if k:
                return start + 1
        return None

    def _headers(self) -> tuple[dict[str, int], list[int]]:
        """The table headers' lines, found once per file: a search per field would make
        loading quadratic in the number of tables (8000 experiment cases took 234 s)."""
        if self._header_cache is None:
            headers: dict[str, int] = {}
            for i, raw in enumerate(self.lines):
                m = _HEADER.match(raw)
                if m:
                    headers.setdefault(_normal_key(m.group(1)), i)
            self._header_cache = headers, sorted(headers.values())
        return self._header_cache

    # -- typed accessors ------------------------------------------------------------------
    def table(self, value, field: str, *, required: bool = True) -> Mapping:
        if value is None:
            if required:
                raise self.error(field, "missing required field")
            return {}
        if not isinstance(value, Mapping):
            raise self.error(field, f"expected a table, got {_describe(value)}")
        return value

    def check_keys(self, table: Mapping, allowed: tuple[str, ...], field: str) -> None:
        for key in table:
            if key not in allowed:
                near = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
                hint = (f" (did you mean '{near[0]}'?)" if near
                        else f" (allowed: {', '.join(allowed)})")
                raise self.error(_join(field, key), f"unknown key '{key}'{hint}")

    def number(self, value, field: str) -> float:
        if not _is_number(value):
            raise self.error(field, f"expected a number, got {_describe(value)}")
        value = _float(value)
        if value is None:
            raise self.error(field, "number out of range (beyond the double range, "
                                    f"|x| > {sys.float_info.max:.4g})")
        if not math.isfinite(value):
            raise self.error(field, "expected a finite number")
        return value

    def text(self, value, field: str) -> str:
        if not isinstance(value, str):
            raise self.error(field, f"expected a string, got {_describe(value)}")
        return value

    def printable(self, value, field: str) -> str:
        """A description or a unit: one line of printable text (names.text_problem)."""
        text = self.text(value, field)
        problem = text_problem(text)
        if problem:
            raise self.error(field, problem)
        return text

    def name(self, name, kind: str, field: str) -> str:
        problem = reserved_name_problem(name)
        if problem:
            raise self.error(field, problem)
        if name in self.kinds:
            other_kind, other_field = self.kinds[name]
            raise self.error(field, f"duplicate name '{name}': already declared as "
                                    f"{_KIND_LABEL[other_kind]} ('{other_field}')")
        if kind != "scheduling":  # scheduling names are per design: two designs may share one
            self.kinds[name] = (kind, field)
        return name

    def generated_clash(self, name: str, field: str) -> None:
        problem = generated_name_clash(name, states=self.state_names, outputs=self.output_names)
        if problem:
            raise self.error(field, problem)

    def finite_after_substitution(self, expr: sp.Expr, field: str) -> None:
        """`expr` with the parameter values substituted must stay finite and real (m = 0 in
        u/m is ComplexInfinity, log(a) with a = 0 is -oo)."""
        values = {Plant.symbol(k): v for k, v in self.parameters.items()
                  if Plant.symbol(k) in expr.free_symbols}
        if not values:
            return
        try:
            numeric = expr.subs(values)
        except (ArithmeticError, ValueError, TypeError) as exc:
            raise self.error(field, f"cannot substitute the parameter values ({exc})") from None
        if numeric.has(sp.zoo, sp.nan, sp.oo, -sp.oo, sp.I):
            zeros = {s: v for s, v in values.items() if v == 0.0}
            given = ", ".join(f"{s} = {v:g}" for s, v in sorted((zeros or values).items(), key=str))
            raise self.error(field, f"the expression is infinite, undefined or not real with "
                                    f"the parameter values ({given}): a division by zero, or "
                                    f"a root or log of a non-positive number?")

    def expression(self, value, namespace: Mapping[str, sp.Symbol], field: str) -> sp.Expr:
        if _is_number(value):
            value = repr(self.number(value, field))
        elif not isinstance(value, str):
            raise self.error(field, f"expected an expression string, got {_describe(value)}")
        try:
            return parse_expression(value, namespace, source=self.source, field=field)
        except ModelError as exc:
            raise self.error(field, exc.detail) from None

    # -- the model -------------------------------------------------------------------------
    def plant(self, data: Mapping) -> Plant:
        self.check_keys(data, _TOP_KEYS, "")
        model = self.table(data.get("model"), "model")
        self.check_keys(model, _MODEL_KEYS, "model")
        if "name" not in model:
            raise self.error("model.name", "missing required field")
        name = model["name"]
        problem = model_name_problem(name)  # the model's name may equal a variable's
        if problem:
            raise self.error("model.name", problem)
        description = self.printable(model.get("description", ""), "model.description")

        parameters = self.parameters = {}
        bounds: dict[str, ParameterBounds] = {}
        for key, value in self.table(data.get("parameters"), "parameters", required=False).items():
            field = f"parameters.{key}"
            self.name(key, "parameters", field)
            if isinstance(value, Mapping):
                parameters[key], declared = self.bounded_parameter(value, field)
                if declared is not None:
                    bounds[key] = declared
            else:
                parameters[key] = self.number(value, field)

        states = self.variables(data, "states", _STATE_KEYS, required_key="derivative")
        inputs = self.variables(data, "inputs", _INPUT_KEYS)
        disturbances_raw = self.variables(data, "disturbances", _DISTURBANCE_KEYS,
                                          required_key="adds_to", at_least_one=False)
        outputs_raw = self.variables(data, "outputs", _OUTPUT_KEYS, required_key="expression")

        self.state_names = [v.name for v, _ in states]
        self.output_names = [v.name for v, _ in outputs_raw]
        for var_name, (_, field) in self.kinds.items():
            self.generated_clash(var_name, field)
        input_names = [v.name for v, _ in inputs]
        disturbances = []
        for var, entry in disturbances_raw:
            field = f"disturbances.{var.name}.adds_to"
            target = self.text(entry["adds_to"], field)
            if target not in input_names:
                raise self.error(field, f"adds_to '{target}' is not a control input "
                                        f"(control inputs: {', '.join(input_names)})")
            disturbances.append(Disturbance(var.name, var.start, var.unit, var.description,
                                            adds_to=target))

        namespace = {n: Plant.symbol(n) for n in self.kinds}
        derivatives = []
        for var, entry in states:
            field = f"states.{var.name}.derivative"
            expr = self.expression(entry["derivative"], namespace, field)
            self.uses(expr, field, ("parameters", "states", "inputs"), self.equation_hint)
            self.finite_after_substitution(expr, field)
            derivatives.append(expr)
        used = {s.name for e in derivatives for s in e.free_symbols}
        inputs = [(Input(v.name, v.start, v.unit, v.description, range=v.range,
                         limits=self.actuator_limits(entry, f"inputs.{v.name}", v.name in used,
                                                     sorted(n for n in input_names if n in used))), entry)
                  for v, entry in inputs]
        outputs = []
        for var, entry in outputs_raw:
            field = f"outputs.{var.name}.expression"
            expr = self.expression(entry["expression"], namespace, field)
            self.uses(expr, field, ("parameters", "states"), self.output_hint)
            self.finite_after_substitution(expr, field)
            tracked = entry.get("tracked", True)
            if not isinstance(tracked, bool):
                raise self.error(f"outputs.{var.name}.tracked",
                                 f"expected true or false, got {_describe(tracked)}")
            outputs.append(Output(var.name, var.start, var.unit, var.description, expression=expr,
                                  tracked=tracked, range=var.range))
            if expr.is_Symbol:              # the output that reads a state, for the map's hint
                self.state_readers.setdefault(expr.name, var.name)
        if not any(o.tracked for o in outputs):
            raise self.error("outputs", "every output has `tracked = false`: at least one output "
                                        "must be tracked (have a reference)")

        point = self.operating_point(model.get("operating_point"), self.state_names, input_names)
        counts = {"states": len(states), "inputs": len(inputs), "outputs": len(outputs),
                  "tracked": sum(o.tracked for o in outputs)}
        wiring = self.wiring(data.get("generalized_plant"), counts)
        designs = self.designs(data.get("designs"), namespace, counts)
        experiment = self.experiment(data.get("experiment"), [o.name for o in outputs if o.tracked],
                                     [d.name for d in disturbances])
        return Plant(name=name, description=description, source=self.source,
                     parameters=parameters, states=tuple(v for v, _ in states),
                     inputs=tuple(v for v, _ in inputs), disturbances=tuple(disturbances),
                     derivatives=tuple(derivatives), outputs=tuple(outputs), wiring=wiring,
                     designs=designs, experiment=experiment, parameter_bounds=bounds,
                     operating_point=point)

    def operating_point(self, value, states: list[str], inputs: list[str]) -> dict[str, float]:
        """`[model] operating_point = { x1 = 0.07, u = -0.02 }`: states and control inputs by
        name (absent ones 0)."""
        if value is None:
            return {}
        table = self.table(value, "model.operating_point")
        point = {}
        for key, number in table.items():
            field = f"model.operating_point.{key}"
            if key not in states and key not in inputs:
                raise self.error(field, f"'{key}' is neither a state nor a control input (states: "
                                        f"{', '.join(states)}; control inputs: {', '.join(inputs)})")
            point[key] = self.number(number, field)
        return point

    def actuator_limits(self, entry: Mapping, field: str, used: bool, used_inputs) -> ActuatorLimits | None:
        """min, max, rate_max, anti_windup, tracking_time of [inputs.<name>] (None: no limit)."""
        given = [k for k in ("min", "max", "rate_max", "anti_windup", "tracking_time") if k in entry]
        if not given:
            return None
        if not used:
            raise self.limit_error(f"{field}.{given[0]}", f"a limit on an unknown input: '{field.split('.', 1)[1]}' "
                                                    f"is not used by any state equation (control inputs "
                                                    f"used: {', '.join(used_inputs) or 'none'})")
        lo = self.number(entry["min"], f"{field}.min") if "min" in entry else -math.inf
        hi = self.number(entry["max"], f"{field}.max") if "max" in entry else math.inf
        if "min" not in entry and "max" not in entry:
            raise self.limit_error(f"{field}.{given[0]}", "needs a limit: give min, max or both")
        if lo >= hi:
            raise self.limit_error(f"{field}.min", f"min = {lo:g} must be below max = {hi:g}")
        rate = None
        if "rate_max" in entry:
            rate = self.number(entry["rate_max"], f"{field}.rate_max")
            if rate <= 0:
                raise self.limit_error(f"{field}.rate_max", f"must be positive, got {rate:g}")
        law = None      # the controller class's default (designs.Design.default_anti_windup)
        if "anti_windup" in entry:
            law = self.text(entry["anti_windup"], f"{field}.anti_windup")
            if law not in ANTI_WINDUP:
                raise self.limit_error(f"{field}.anti_windup", f"unknown value '{law}' (use "
                                                         f"{', '.join(repr(a) for a in ANTI_WINDUP)})")
        tracking = DEFAULT_TRACKING_TIME
        if "tracking_time" in entry:
            if law not in ("back_calculation", None):
                raise self.limit_error(f"{field}.tracking_time", "only with anti_windup = \"back_calculation\" "
                                                           "(or the default law, where it is back_calculation)")
            tracking = self.number(entry["tracking_time"], f"{field}.tracking_time")
            if tracking <= 0:
                raise self.limit_error(f"{field}.tracking_time", f"must be positive, got {tracking:g}")
        return ActuatorLimits(min=lo, max=hi, rate_max=rate, anti_windup=law, tracking_time=tracking)

    def limit_error(self, field: str, message: str) -> ModelError:
        """An error in an actuator limit: the field, and the page that explains the limits."""
        return self.error(field, see_docs(message, "actuator limits"))

    def variables(self, data: Mapping, kind: str, keys: tuple[str, ...], *,
                  required_key: str | None = None, at_least_one: bool = True):
        table = self.table(data.get(kind), kind, required=at_least_one)
        if at_least_one and not table:
            raise self.error(kind, f"at least one entry is required in [{kind}]")
        out = []
        for var_name, entry in table.items():
            field = f"{kind}.{var_name}"
            self.name(var_name, kind, field)
            entry = self.table(entry, field)
            self.check_keys(entry, keys, field)
            if required_key and required_key not in entry:
                raise self.error(f"{field}.{required_key}", "missing required field")
            start = self.number(entry.get("start", 0.0), f"{field}.start")
            unit = self.printable(entry.get("unit", ""), f"{field}.unit")
            description = self.printable(entry.get("description", ""), f"{field}.description")
            # the operating region of automatic scheduling (docs/model_reference.md)
            region = self.range(entry["range"], f"{field}.range") if "range" in entry else None
            out.append((Variable(var_name, start, unit, description, range=region), entry))
        return out

    def uses(self, expr: sp.Expr, field: str, allowed_kinds: tuple[str, ...], hint) -> None:
        for symbol in sorted(expr.free_symbols, key=lambda s: s.name):
            kind = self.kinds[symbol.name][0]
            if kind not in allowed_kinds:
                raise self.error(field, hint(symbol.name, kind))

    def equation_hint(self, name: str, kind: str) -> str:
        if kind == "disturbances":
            return (f"the equation uses disturbance '{name}'; disturbances enter the plant "
                    f"through their control input (u + d), so write the equation in the input")
        return (f"the equation uses {_KIND_LABEL[kind]} '{name}'; write it in the states, "
                f"control inputs and parameters")

    def output_hint(self, name: str, kind: str) -> str:
        if kind in ("inputs", "disturbances"):
            return (f"output expressions may not use inputs (y = h2(x) only), but this one "
                    f"uses '{name}'")
        return f"the output uses {_KIND_LABEL[kind]} '{name}'; write it in states and parameters"

    # -- generalized plant ----------------------------------------------------------------
    def wiring(self, value, counts: Mapping[str, int]) -> Wiring:
        table = self.table(value, "generalized_plant")
        self.check_keys(table, _GENPLANT_KEYS, "generalized_plant")
        kind = self.text(table.get("wiring", "tracking"), "generalized_plant.wiring")
        if kind not in WIRINGS:
            raise self.error("generalized_plant.wiring",
                             f"unknown wiring '{kind}' (supported: {', '.join(WIRINGS)})")
        weights = {}
        derived = {}
        if "bandwidth" in table:
            # W1 and W2 from a target closed-loop bandwidth (model/weights.py); a W1 or W2
            # written beside it wins: the bandwidth only fills what is left out
            bandwidth = self.number(table["bandwidth"], "generalized_plant.bandwidth")
            if not (math.isfinite(bandwidth) and bandwidth > 0):
                raise self.error("generalized_plant.bandwidth", f"the target closed-loop "
                                 f"bandwidth must be a frequency > 0 (rad/s), got {bandwidth:g}")
            derived = dict(zip(("W1", "W2"), bandwidth_weights(bandwidth)))
        for key, count, per in (("W1", counts["tracked"], "tracked output"),
                                ("W2", counts["inputs"], "control input"),
                                ("W3", counts["inputs"], "control input")):
            field = f"generalized_plant.{key}"
            if key not in table and key in derived:
                weights[key] = (derived[key],) * count
                continue
            if key not in table and key != "W3":
                raise self.error(field, "missing required field (or give "
                                        "generalized_plant.bandwidth to derive W1 and W2)")
            spec = table.get(key, 1.0)  # W3 defaults to 1: d_i is the physical disturbance
            if isinstance(spec, (list, tuple)):
                if len(spec) != count:
                    raise self.error(field, f"wrong number of weights: {len(spec)} given, "
                                            f"expected one per {per} ({count}), or a single "
                                            f"number or table for all")
                weights[key] = tuple(self.weight(w, f"{field}[{i}]") for i, w in enumerate(spec))
            else:
                weights[key] = (self.weight(spec, field),) * count
        return Wiring(kind, weights["W1"], weights["W2"], weights["W3"])

    def weight(self, value, field: str) -> TransferFunction:
        if _is_number(value):
            num, den = [self.number(value, field)], [1.0]
        else:
            table = self.table(value, field)
            if any(k in table for k in SPEC_KEYS):
                return self.weight_spec(table, field)
            self.check_keys(table, _WEIGHT_KEYS, field)
            num, den = (self.coefficients(table.get(k), f"{field}.{k}") for k in _WEIGHT_KEYS)
        if den[0] == 0.0:
            raise self.error(f"{field}.den", "the leading denominator coefficient is zero")
        while len(num) > 1 and num[0] == 0.0:
            num = num[1:]
        if num == [0.0]:
            raise self.error(field, see_docs("the weight is identically zero", "weights"))
        if len(num) > len(den):
            raise self.error(field, see_docs(f"improper weight: numerator degree {len(num) - 1} > "
                                             f"denominator degree {len(den) - 1}", "weights"))
        if len(den) > 1:
            poles = np.roots(den)
            unstable = [p for p in poles if p.real >= 0.0]
            if unstable:
                raise self.error(f"{field}.den", see_docs(
                    f"the weight has a pole at {unstable[0]:.4g} in the closed right half plane "
                    f"(weights must be stable)", "weights"))
        return TransferFunction(tuple(num), tuple(den))

    def weight_spec(self, table: Mapping, field: str) -> TransferFunction:
        """A weight written as makeweight's specification (model/weights.py)."""
        mixed = [k for k in _WEIGHT_KEYS if k in table]
        if mixed:
            raise self.error(f"{field}.{mixed[0]}", f"a weight is either num/den or a "
                                                    f"specification ({', '.join(SPEC_KEYS[:3])}), "
                                                    f"not both")
        self.check_keys(table, SPEC_KEYS, field)
        for key in SPEC_KEYS[:3]:
            if key not in table:
                raise self.error(f"{field}.{key}", f"missing required field (a weight by "
                                                   f"specification gives {', '.join(SPEC_KEYS[:3])})")
        dc, wc, hf = (self.number(table[k], f"{field}.{k}") for k in SPEC_KEYS[:3])
        mag = self.number(table.get("crossover_gain", 1.0), f"{field}.crossover_gain")
        order = table.get("order", 1)
        if isinstance(order, bool) or not isinstance(order, numbers.Integral):
            raise self.error(f"{field}.order", f"expected an integer, got {_describe(order)}")
        problem = spec_problem(dc, wc, hf, mag, int(order))
        if problem:
            key = next((k for k in SPEC_KEYS if problem.startswith(k)), None)
            raise self.error(f"{field}.{key}" if key else field, problem)
        return makeweight(dc, wc, hf, mag, int(order))

    def coefficients(self, value, field: str) -> list[float]:
        if value is None:
            raise self.error(field, "missing required field")
        if _is_number(value):
            value = [value]
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if not isinstance(value, (list, tuple)) or not value:
            raise self.error(field, f"expected a non-empty list of numbers (descending powers "
                                    f"of s), got {_describe(value)}")
        return [self.number(c, f"{field}[{i}]") for i, c in enumerate(value)]

    # -- designs --------------------------------------------------------------------------
    def designs(self, value, namespace: Mapping[str, sp.Symbol],
                counts: Mapping[str, int]) -> dict[str, DesignSpec]:
        table = self.table(value, "designs")
        if not table:
            raise self.error("designs", f"at least one design is required "
                                        f"({' or '.join(DESIGN_NAMES)})")
        for key in table:
            if key not in DESIGN_NAMES:
                near = difflib.get_close_matches(str(key), DESIGN_NAMES, n=1, cutoff=0.6)
                hint = f"; did you mean '{near[0]}'?" if near else ""
                raise self.error(f"designs.{key}", f"unknown design '{key}' (designs are "
                                                   f"{', '.join(DESIGN_NAMES)}{hint})")
        return {key: self.design(key, spec, namespace, counts) for key, spec in table.items()}

    def design(self, design: str, value, namespace: Mapping[str, sp.Symbol],
               counts: Mapping[str, int]) -> DesignSpec:
        field = f"designs.{design}"
        table = self.table(value, field)
        self.check_keys(table, _DESIGN_KEYS, field)
        raw = table.get("scheduling", "auto")
        if raw == "auto":
            # the tool chooses the scheduling from the embedding (lpv/autoschedule.py); entries
            # written by the user would need names of scheduling variables not chosen yet
            if table.get("embedding"):
                raise self.error(f"{field}.embedding", "embedding entries need a declared "
                                                       "scheduling (this design's is \"auto\")")
            return DesignSpec(design, (), {}, auto=True)
        if isinstance(raw, str):
            raise self.error(f"{field}.scheduling", f"expected a table of scheduling variables "
                                                    f"or \"auto\", got {raw!r}")
        scheduling_table = self.table(raw, f"{field}.scheduling")
        if not scheduling_table:
            raise self.error(f"{field}.scheduling", "at least one scheduling variable is required")
        scheduling = []
        refusal = input_scheduling_refusal(design_of(design))
        for name, entry in scheduling_table.items():
            sfield = f"{field}.scheduling.{name}"
            self.name(name, "scheduling", sfield)
            self.generated_clash(name, sfield)
            entry = self.table(entry, sfield)
            self.check_keys(entry, _SCHEDULING_KEYS, sfield)
            for key in _SCHEDULING_KEYS:
                if key not in entry:
                    raise self.error(f"{sfield}.{key}", "missing required field")
            expr = self.expression(entry["map"], namespace, f"{sfield}.map")
            measured = False
            for symbol in sorted(expr.free_symbols, key=lambda s: s.name):
                kind = self.kinds[symbol.name][0]
                if kind == "inputs" and refusal:
                    raise self.error(f"{sfield}.map", f"scheduling map uses '{symbol.name}', which "
                                                      f"is not a measured output: {refusal}")
                if kind not in ("outputs", "parameters", "inputs"):
                    reader = self.state_readers.get(symbol.name)
                    hint = (f": output '{reader}' reads it, write the map in '{reader}'" if reader
                            else "")
                    raise self.error(f"{sfield}.map", f"scheduling map uses '{symbol.name}', which "
                                                      f"is not a measured output (the controller "
                                                      f"can only compute maps of measured "
                                                      f"outputs, its own control inputs and "
                                                      f"parameters){hint}")
                measured |= kind in ("outputs", "inputs")
            if not measured:
                raise self.error(f"{sfield}.map", "scheduling map uses no measured output "
                                                  "(a constant scheduling variable)")
            self.finite_after_substitution(expr, f"{sfield}.map")
            lower, upper = self.range(entry["range"], f"{sfield}.range")
            scheduling.append(SchedulingVariable(name, expr, lower, upper))

        rho_namespace = dict(namespace)
        rho_namespace.update({s.name: Plant.symbol(s.name) for s in scheduling})
        allowed = {s.name for s in scheduling} | {
            n for n, (kind, _) in self.kinds.items() if kind == "parameters"}
        embedding = {}
        etable = self.table(table.get("embedding"), f"{field}.embedding", required=False)
        for key, text in etable.items():
            efield = f"{field}.embedding.{key}"
            entry = self.embedding_key(key, efield, counts)
            if entry in embedding:
                raise self.error(efield, f"entry '{entry}' is given twice")
            expr = self.expression(text, rho_namespace, efield)
            for symbol in sorted(expr.free_symbols, key=lambda s: s.name):
                if symbol.name not in allowed:
                    raise self.error(efield, f"embedding entry uses '{symbol.name}', which is "
                                             f"neither a scheduling variable of design "
                                             f"'{design}' nor a parameter")
            self.finite_after_substitution(expr, efield)
            embedding[entry] = expr
        return DesignSpec(design, tuple(scheduling), embedding)

    def range(self, value, field: str) -> tuple[float, float]:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise self.error(field, f"expected [lower, upper], got {_describe(value)}")
        lower, upper = (self.number(v, f"{field}[{i}]") for i, v in enumerate(value))
        if not lower < upper:
            what = "empty" if lower == upper else "inverted"
            raise self.error(field, f"{what} range [{lower:g}, {upper:g}]: lower must be < upper")
        return lower, upper

    def embedding_key(self, key: str, field: str, counts: Mapping[str, int]) -> str:
        m = re.fullmatch(r"\s*([A-Za-z0-9]+)\s*\[\s*(\d+)\s*,\s*(\d+)\s*\]\s*", str(key))
        if not m or m.group(1) not in EMBEDDING_MATRICES:
            raise self.error(field, f"embedding key '{key}' is not of the form M[i,j] with M one "
                                    f"of {', '.join(EMBEDDING_MATRICES)}")
        matrix, i, j = m.group(1), int(m.group(2)), int(m.group(3))
        rows, cols = (counts[k] for k in EMBEDDING_MATRICES[matrix])
        if i >= rows or j >= cols:
            raise self.error(field, f"embedding entry '{key}' is out of range: {matrix} is "
                                    f"{rows}x{cols} (indices start at 0)")
        return f"{matrix}[{i},{j}]"

    # -- experiment -----------------------------------------------------------------------
    def experiment(self, value, outputs: list[str], disturbances: list[str]) -> Experiment | None:
        """The `[experiment]` table (None without one). Signals are checked for their form
        here (a string or number each, one per output / disturbance input); their syntax is
        parsed by the experiment stage, which names the field and line kept in each SignalSpec."""
        if value is None:
            return None
        table = self.table(value, "experiment")
        self.check_keys(table, _EXPERIMENT_KEYS, "experiment")
        for key in ("stop_time", "reference"):
            if key not in table:
                raise self.error(f"experiment.{key}", "missing required field")
        stop_time = self.positive(table["stop_time"], "experiment.stop_time")
        step_size = self.positive(table.get("step_size", DEFAULT_STEP_SIZE),
                                  "experiment.step_size")
        if step_size > stop_time:
            raise self.error("experiment.step_size", f"step size {step_size:g} s is longer than "
                                                     f"the stop time {stop_time:g} s")
        reference = self.signals(table["reference"], "experiment.reference", outputs,
                                 "tracked output")
        disturbance = self.signals(table.get("disturbance", 0.0), "experiment.disturbance",
                                   disturbances, "disturbance input", default="disturbance" not in table)
        excursion = (self.positive(table["max_excursion"], "experiment.max_excursion")
                     if "max_excursion" in table else None)
        if "cases" not in table:
            return Experiment(stop_time, step_size,
                              (ExperimentCase(NOMINAL_CASE, reference, disturbance),), excursion)
        cases_table = self.table(table["cases"], "experiment.cases")
        if not cases_table:
            raise self.error("experiment.cases", "at least one case is required (or leave out "
                                                 "[experiment.cases] for a single run)")
        if len(cases_table) > MAX_EXPERIMENT_CASES:
            raise self.error("experiment.cases", f"{len(cases_table)} cases, more than the limit "
                                                 f"of {MAX_EXPERIMENT_CASES} (each runs for "
                                                 f"every design)")
        cases, folded = [], {}
        for name, entry in cases_table.items():
            field = f"experiment.cases.{name}"
            problem = case_name_problem(name)
            if problem:
                raise self.error(field, problem)
            if name.lower() in folded:  # the run folders must differ on any file system
                raise self.error(field, f"case '{name}' differs from case '{folded[name.lower()]}' "
                                        f"only in letter case (their folders would clash)")
            folded[name.lower()] = name
            entry = self.table(entry, field)
            self.check_keys(entry, _CASE_KEYS, field)
            ref = (self.signals(entry["reference"], f"{field}.reference", outputs,
                                "tracked output") if "reference" in entry else reference)
            dist = (self.signals(entry["disturbance"], f"{field}.disturbance", disturbances,
                                 "disturbance input") if "disturbance" in entry else disturbance)
            cases.append(ExperimentCase(name, ref, dist))
        return Experiment(stop_time, step_size, tuple(cases), excursion)

    def bounded_parameter(self, table: Mapping, field: str) -> tuple[float, ParameterBounds | None]:
        """`{ value = 1.0, min = 0.5, max = 2.0, positive = true }`: the value and its range."""
        self.check_keys(table, _PARAMETER_KEYS, field)
        if "value" not in table:
            raise self.error(f"{field}.value", "missing required field")
        value = self.number(table["value"], f"{field}.value")
        low = self.number(table["min"], f"{field}.min") if "min" in table else None
        high = self.number(table["max"], f"{field}.max") if "max" in table else None
        positive = table.get("positive", False)
        if not isinstance(positive, bool):
            raise self.error(f"{field}.positive", f"expected true or false, got {_describe(positive)}")
        if low is not None and high is not None and not low < high:
            raise self.error(field, f"min {low:g} must be below max {high:g}")
        if low is None and high is None and not positive:
            return value, None
        bounds = ParameterBounds(low, high, positive)
        problem = bounds.problem(value)
        if problem:
            raise self.error(f"{field}.value", f"the value {value:g} {problem} (its declared range)")
        return value, bounds

    def positive(self, value, field: str) -> float:
        number = self.number(value, field)
        if number <= 0.0:
            raise self.error(field, f"expected a positive number, got {number:g}")
        return number

    def signals(self, value, field: str, names: list[str], per: str, *,
                default: bool = False) -> tuple[SignalSpec, ...]:
        """One SignalSpec per entry of `names`: from a list of that length, or one signal for
        all of them."""
        if isinstance(value, (list, tuple)):
            if len(value) != len(names):
                listed = f" ({', '.join(names)})" if names else ""
                raise self.error(field, f"wrong number of signals: {len(value)} given, expected "
                                        f"one per {per}{listed}, or a single signal for all")
            return tuple(self.signal(v, f"{field}[{i}]") for i, v in enumerate(value))
        if not names and not default:
            raise self.error(field, f"the model has no {per}s: give an empty list or leave "
                                    f"the field out")
        spec = self.signal(value, field)
        return (spec,) * len(names)

    def signal(self, value, field: str) -> SignalSpec:
        if _is_number(value):
            number = self.number(value, field)
            text = str(int(value)) if isinstance(value, int) else repr(number)
        elif isinstance(value, str) and value.strip():
            text = value.strip()
        else:
            raise self.error(field, f"expected a signal (a number or a string such as "
                                    f"'step:0:1:5' or 'constant:0'), got {_describe(value)}")
        return SignalSpec(text, field, self.line_of(field))


def field_error(plant: Plant, field: str, message: str) -> ModelError:
    """A ModelError about `field` of `plant`'s model file, with the line when the file can be
    read again (for checks after loading, e.g. the finiteness of the embedding)."""
    line = None
    try:
        path = Path(plant.source)
        if not plant.source.startswith("<") and path.is_file():
            line = _Loader(plant.source, path.read_text(encoding="utf-8")).line_of(field)
    except (OSError, UnicodeDecodeError, ValueError):
        line = None
    return ModelError(message, source=plant.source, field=field, line=line)


_HEADER = re.compile(r"\s*\[\s*([^\[\]]+?)\s*\]\s*(#.*)?$")


def _split_field(field: str) -> list[str]:
    return [p for p in field.split(".") if p]


def _normal_key(dotted: str) -> str:
    return ".".join(p.strip().strip("\"'") for p in dotted.split("."))


def _join(field: str, key) -> str:
    return f"{field}.{key}" if field else str(key)
