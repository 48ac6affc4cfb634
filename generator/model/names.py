"""The one naming policy of model variables: what a name may be so that it is safe in the
generated C, in the FMU's variables and in the numeric code, and what text a description or a
unit may hold.

Two kinds of rule live here:

* names the generated code uses itself (C keywords, macros of the headers it includes,
  identifiers of the templates, modules of the numeric code): `reserved_name_problem`;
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


#: Macros (and a few typedef names) of the headers the generated C includes (<math.h>,
#: <stdio.h>, <stdlib.h>, <string.h>, <stddef.h>, <stdarg.h>, the FMI 2 and 3 headers, which
#: pull in <stdint.h> and <stdbool.h>): every name without a leading underscore that
#: `gcc -std=c99 -dM -E` and `gcc -std=gnu99 -dM -E` (glibc) define there -- an importer may
#: recompile the FMU's sources in GNU mode -- plus the standard ones glibc leaves out and the
#: extras of mingw's <math.h>. A variable named EOF is `double (-1) = ...` to the compiler.
C_HEADER_MACROS = frozenset("""
    BIG_ENDIAN BUFSIZ BYTE_ORDER EOF EXIT_FAILURE EXIT_SUCCESS FD_CLR FD_ISSET FD_SET FD_SETSIZE
    FD_ZERO FILENAME_MAX FOPEN_MAX FP_ILOGB0 FP_ILOGBNAN FP_INFINITE FP_NAN FP_NORMAL
    FP_SUBNORMAL FP_ZERO FP_FAST_FMA FP_FAST_FMAF FP_FAST_FMAL HUGE_VAL HUGE_VALF HUGE_VALL
    INFINITY LITTLE_ENDIAN L_ctermid L_tmpnam MATH_ERREXCEPT MATH_ERRNO MB_CUR_MAX M_1_PI M_2_PI
    M_2_SQRTPI M_E M_LN10 M_LN2 M_LOG10E M_LOG2E M_PI M_PI_2 M_PI_4 M_SQRT1_2 M_SQRT2 NAN
    NFDBITS NULL PDP_ENDIAN PTRDIFF_MAX PTRDIFF_MIN P_tmpdir RAND_MAX SEEK_CUR SEEK_END SEEK_SET
    SIG_ATOMIC_MAX SIG_ATOMIC_MIN SIZE_MAX TMP_MAX WCHAR_MAX WCHAR_MIN WCONTINUED WEXITED
    WEXITSTATUS WIFCONTINUED WIFEXITED WIFSIGNALED WIFSTOPPED WINT_MAX WINT_MIN WNOHANG WNOWAIT
    WSTOPPED WSTOPSIG WTERMSIG WUNTRACED alloca be16toh be32toh be64toh bool false fpclassify
    htobe16 htobe32 htobe64 htole16 htole32 htole64 isfinite isgreater isgreaterequal isinf
    isless islessequal islessgreater isnan isnormal isunordered le16toh le32toh le64toh linux
    math_errhandling offsetof signbit stderr stdin stdout true unix va_arg va_copy va_end
    va_start errno EDOM ERANGE EILSEQ DECIMAL_DIG MAXFLOAT HUGE DOMAIN SING OVERFLOW UNDERFLOW
    TLOSS PLOSS X_TLOSS i386
    FILE fpos_t size_t ptrdiff_t wchar_t va_list div_t ldiv_t lldiv_t float_t double_t
    max_align_t""".split())

#: <stdint.h> limit and constant macros (INT8_MAX, UINT_LEAST32_MAX, INTMAX_C, ...) and
#: C99 7.26's reservation of FP_ followed by an upper-case letter for <math.h>
_C_MACRO_PATTERNS = (re.compile(r"U?INT(?:_LEAST|_FAST)?(?:8|16|32|64|MAX|PTR)_(?:MAX|MIN|C)\Z"),
                     re.compile(r"U?INT(?:_LEAST|_FAST)?(?:8|16|32|64)_T\Z|u?int\w*_t\Z"),
                     re.compile(r"FP_[A-Z]"))

#: Identifiers the templates define: macros (include guards, sizes) and the model interface's
#: types and enum constants. (The cores' file-scope functions and tables need no entry: a
#: model name is only ever a local of a function that does not refer to them.)
TEMPLATE_IDENTIFIERS = frozenset("""
    LPVFMU_MODEL_H LPVFMU_MODEL_INTERFACE_H LPVFMU_ZOH_H ANY_STATE GET_STATES SET_STATES
    INSTANCE_OR_ERROR NO_GETTER NO_SETTER SAVED_STATE_SIZE TIME_TOL FMI_VERSION
    MODEL_IDENTIFIER MODEL_IDENTIFIER_STRING N_VARIABLES N_STATES N_INPUTS N_DISTURBANCES
    N_PARAMETERS N_PARAMETERS_DIM N_DIST_DIM N_PAR_DIM MAX_INTERNAL_STEPS N_K N_E N_U N_RHO N_X
    N_AUG N_RHO_DIM PRIMAL_FORM NA NA2 NT ZOH_STATES ZOH_INPUTS
    ValueReference VariableType VariableInfo Causality Variability ModelStatus ModelLog
    ModelLogFunction ModelData SavedState Instance
    TYPE_FLOAT64 TYPE_INT32 CAUSALITY_INDEPENDENT CAUSALITY_PARAMETER CAUSALITY_INPUT
    CAUSALITY_OUTPUT VARIABILITY_FIXED VARIABILITY_TUNABLE VARIABILITY_DISCRETE
    VARIABILITY_CONTINUOUS MODEL_OK MODEL_WARNING MODEL_ERROR""".split())

#: Module names that sympy.lambdify's generated Python refers to (a symbol of that name breaks it).
NUMERIC_CODE_NAMES = frozenset("numpy math mpmath scipy sympy builtins".split())


#: fmi*/FMI*: the FMI headers' names; lpv_/LPVFMU_: kept for the generator; vr_: the value
#: reference constants; _: the C implementation's
RESERVED_PREFIXES = ("fmi", "FMI", "lpv_", "LPVFMU_", "vr_", "_")


RESERVED_NAMES = (C99_KEYWORDS | MATH_H_NAMES | GENERATED_CODE_NAMES | NUMERIC_CODE_NAMES
                  | C_HEADER_MACROS | TEMPLATE_IDENTIFIERS)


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
    if name in C_HEADER_MACROS or any(p.match(name) for p in _C_MACRO_PATTERNS):
        return f"name '{name}' is reserved (a macro or type of the C headers the FMUs include)"
    if name in TEMPLATE_IDENTIFIERS:
        return f"name '{name}' is reserved (an identifier of the generated C code)"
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
