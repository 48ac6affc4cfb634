"""The one naming policy of model variables: what a name may be so that it is safe in the
generated C, in the FMU's variables and in the numeric code.
"""

from __future__ import annotations

import keyword
import re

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


#: Module names that sympy.lambdify's generated Python refers to (a symbol of that name breaks it).
NUMERIC_CODE_NAMES = frozenset("numpy math mpmath scipy sympy builtins".split())


RESERVED_PREFIXES = ("fmi", "lpv_", "_")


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
