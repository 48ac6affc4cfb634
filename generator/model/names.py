"""The one naming policy of model variables: what a name may be so that it is safe in the
generated C, in the FMU's variables and in the numeric code, and what text a description or a
unit may hold.

Two kinds of rule live here:

* names the generated code or the expression grammar uses itself (C keywords, math.h names,
  modules of the numeric code, Python keywords): `reserved_name_problem`; the model's own
  name only prefixes identifiers: `model_name_problem`;
* names of the FMU variables lpvfmu generates beside the model's own (``<state>_start``,
  ``solver_rtol``, the controller's reference inputs ``r`` / ``r_<output>``, ``xk0_<i>``, ...).
  They depend on the model, so `generated_name_clash` takes the model's states and outputs;
  `fmu/codegen.py` names those variables with the builders below (`state_start_name`,
  `reference_input_name`, `controller_state_start_name`), so the rule and the names cannot
  drift apart.
"""

from __future__ import annotations

import keyword
import re
import unicodedata
from typing import Iterable

from .expressions import ALLOWED_FUNCTIONS

C99_KEYWORDS = frozenset("""
    auto break case char const continue default do double else enum extern float for goto if
    inline int long register restrict return short signed sizeof static struct switch typedef
    union unsigned void volatile while _Bool _Complex _Imaginary""".split())


_MATH_BASE = """
    acos asin atan atan2 cos sin tan acosh asinh atanh cosh sinh tanh exp exp2 expm1 frexp
    ldexp log log10 log1p log2 logb ilogb modf scalbn scalbln cbrt fabs hypot pow sqrt erf erfc
    lgamma tgamma ceil floor nearbyint rint lrint llrint round lround llround trunc fmod
    remainder remquo copysign nan nextafter nexttoward fdim fmax fmin fma""".split()


MATH_H_NAMES = frozenset(
    _MATH_BASE + [n + "f" for n in _MATH_BASE] + [n + "l" for n in _MATH_BASE]
    + """isnan isinf isfinite isnormal signbit fpclassify isgreater isless islessgreater
    isunordered HUGE_VAL HUGE_VALF HUGE_VALL INFINITY NAN M_PI M_E""".split())


#: Names the generated C code and the FMI interface use themselves.
GENERATED_CODE_NAMES = frozenset(
    """time r e rho_clipped abs sinc main NULL size_t printf malloc calloc realloc free memcpy
    memset exit""".split()) | frozenset(ALLOWED_FUNCTIONS)


# Not reserved: the macros of the C headers the FMUs include (EOF, M_SQRT2, linux, ...) and the
# templates' own identifiers (Instance, ModelData, N_STATES, ...). The generated C never writes
# a model name bare -- a value reference is vr_<name>, a local v_<name> (fmu/text.py) -- so
# none of them can clash (tests/test_codegen_text.py compiles a model named with them).

#: Module names that sympy.lambdify's generated Python refers to (a symbol of that name breaks it).
NUMERIC_CODE_NAMES = frozenset("numpy math mpmath scipy sympy builtins".split())


#: fmi*/FMI*: the FMI headers' names; lpv_/LPVFMU_: kept for the generator; vr_: the value
#: reference constants; _: the C implementation's
RESERVED_PREFIXES = ("fmi", "FMI", "lpv_", "LPVFMU_", "vr_", "_")


RESERVED_NAMES = C99_KEYWORDS | MATH_H_NAMES | GENERATED_CODE_NAMES | NUMERIC_CODE_NAMES


MAX_NAME_LENGTH = 63  # significant characters of an internal C99 identifier


_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def reserved_name_problem(name: object) -> str | None:
    """Why `name` cannot name a model variable (None if it can)."""
    if not isinstance(name, str) or not _C_IDENTIFIER.match(name):
        return (f"name {name!r} is not a valid C identifier (letters, digits and '_', "
                f"not starting with a digit)")
    if len(name) > MAX_NAME_LENGTH:
        return f"name '{name}' is longer than {MAX_NAME_LENGTH} characters"
    if name in C99_KEYWORDS:
        return f"name '{name}' is a C keyword"
    if name in MATH_H_NAMES:
        return f"name '{name}' is reserved (a math.h name)"
    if name in GENERATED_CODE_NAMES:
        return f"name '{name}' is reserved (used by the generated code or the expression grammar)"
    if name in NUMERIC_CODE_NAMES:
        return f"name '{name}' is reserved (used by the numeric code)"
    for prefix in RESERVED_PREFIXES:
        if name.startswith(prefix):
            return f"name '{name}' is reserved (it starts with the reserved prefix '{prefix}')"
    if keyword.iskeyword(name) or keyword.issoftkeyword(name):
        return f"name '{name}' is a Python keyword and cannot be used in expressions"
    return None


def model_name_problem(name: object) -> str | None:
    """Why `name` cannot name the model (None if it can). The name only ever prefixes C
    identifiers (<name>_plant, <name>_li2_controller: the model identifiers, the FMI 2 function
    prefix, the file names), so only what breaks such an identifier is refused: no C identifier,
    too long, or a prefix reserved for the C implementation or the FMI headers."""
    if not isinstance(name, str) or not _C_IDENTIFIER.match(name):
        return (f"name {name!r} is not a valid C identifier (letters, digits and '_', "
                f"not starting with a digit)")
    if len(name) > MAX_NAME_LENGTH:
        return f"name '{name}' is longer than {MAX_NAME_LENGTH} characters"
    for prefix in RESERVED_PREFIXES:
        if name.startswith(prefix):
            return f"name '{name}' is reserved (it starts with the reserved prefix '{prefix}')"
    return None


# ---- FMU variables generated beside the model's own ---------------------------------------

#: Variables every generated FMU or the loop has whatever the model: the independent
#: variable, the plant's solver tolerances, the controller's clipping counter and the single
#: reference input of a one-output controller.
GENERATED_VARIABLE_NAMES = frozenset({"time", "solver_rtol", "solver_atol", "rho_clipped", "r"})

_CONTROLLER_STATE_START = re.compile(r"xk0_\d+\Z")


def state_start_name(state: str) -> str:
    """The plant FMU's parameter holding the initial value of `state`."""
    return f"{state}_start"


def reference_input_name(output: str, n_outputs: int) -> str:
    """The controller FMU's reference input for measured output `output`: ``r`` for a
    single-output controller, ``r_<output>`` otherwise."""
    return "r" if n_outputs == 1 else f"r_{output}"


def controller_state_start_name(index: int) -> str:
    """The controller FMU's parameter holding the initial value of its state `index` (0-based;
    the name counts from 1, as the paper's x_k[1])."""
    return f"xk0_{index + 1}"


def generated_name_clash(name: str, *, states: Iterable[str], outputs: Iterable[str]) -> str | None:
    """Why a model variable `name` would collide with an FMU variable lpvfmu generates for this
    model (None if it does not). The closed loop connects the FMUs by name, so a plant
    variable named like a controller input would be wired to it.

    Every name of the model is checked against every generated name of both FMUs: the state
    start parameters ``<state>_start``, the reference inputs ``r_<output>`` (reserved for every
    output, also when a single-output controller calls its input ``r``), ``xk0_<i>`` and the
    fixed names of `GENERATED_VARIABLE_NAMES`.
    """
    if name in GENERATED_VARIABLE_NAMES:
        return f"name '{name}' is reserved (a variable of the generated FMUs)"
    if _CONTROLLER_STATE_START.match(name):
        return (f"name '{name}' is reserved (the controller FMU names its initial states "
                f"xk0_1, xk0_2, ...)")
    for state in states:
        if name == state_start_name(state):
            return (f"name '{name}' is reserved (the plant FMU's parameter for the initial value "
                    f"of state '{state}')")
    for output in outputs:
        if name == f"r_{output}":
            return (f"name '{name}' is reserved (the controller FMU's reference input for "
                    f"measured output '{output}')")
    return None


# ---- descriptions and units --------------------------------------------------------------

MAX_TEXT_LENGTH = 1000


def text_problem(text: str) -> str | None:
    """Why `text` cannot be a description or a unit (None if it can): one line of printable
    text, at most MAX_TEXT_LENGTH characters. Control, format (e.g. bidirectional overrides),
    surrogate, private-use and unassigned characters and line/paragraph separators are
    rejected; each output language escapes the rest (XML, C comments and strings)."""
    if len(text) > MAX_TEXT_LENGTH:
        return f"text is longer than {MAX_TEXT_LENGTH} characters"
    for i, ch in enumerate(text):
        category = unicodedata.category(ch)
        if category[0] == "C" or category in ("Zl", "Zp"):
            label = unicodedata.name(ch, None) or {"\n": "line feed", "\r": "carriage return",
                                                 "\t": "tab", "\0": "NUL"}.get(ch, "")
            label = f" ({label.lower()})" if label else ""
            return (f"control or non-printable character U+{ord(ch):04X}{label} at position "
                    f"{i + 1}: descriptions and units are one line of printable text")
    return None
