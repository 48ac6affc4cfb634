"""Text into C and XML: one rule per output language, applied where text enters it.

`c_comment` (C comments), `c_string` (C string literals), `xml_text` (every interpolation into
an XML template, applied by the template environment), `xml_comment`; C literals are shortest
round-trip reprs (every double exact) and C expressions come from sympy's C99 printer. Model
names become C identifiers only with a prefix (`vr_<name>` for value references, `v_<name>` for
the locals of the equations), so they cannot collide with C keywords, macros of the C library
or the generated code's own names.
"""

from __future__ import annotations

import math
import re
import unicodedata
from typing import Iterable, Mapping

import numpy as np
import sympy as sp
from sympy.printing.c import C99CodePrinter
from sympy.printing.precedence import PRECEDENCE

from ..errors import BuildError


def c_double(value) -> str:
    """An exact C double literal (Python's shortest round-trip repr, always with . or e)."""
    x = float(value)
    if not math.isfinite(x):
        raise BuildError(f"cannot generate C for the non-finite number {x!r}")
    text = repr(x)
    return text if any(ch in text for ch in ".e") else text + ".0"


def c_string(text: str) -> str:
    """A C string literal for `text`: its UTF-8 bytes, with quotes, backslashes, '?' (trigraphs),
    a '/' next to a '*' (comment delimiters) and every byte outside printable ASCII escaped."""
    data = str(text).encode("utf-8")
    out = []
    for i, byte in enumerate(data):
        ch = chr(byte)
        slash_at_star = ch == "/" and (data[i - 1:i] == b"*" or data[i + 1:i + 2] == b"*")
        if ch in '"\\?':
            out.append("\\" + ch)
        elif 32 <= byte < 127 and not slash_at_star:
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


_UNPRINTABLE = frozenset(("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"))


def c_comment(text: str) -> str:
    """`text` made inert inside a C block comment, on one line: control and format characters
    (newlines, bidirectional overrides, ...) become '?', other spaces ' ', backslashes '/'
    (no line splice), and comment delimiters and trigraphs are split by a space
    ('*/' -> '* /', '/*' -> '/ *', '??' -> '? ?')."""
    out = []
    for ch in str(text):
        category = unicodedata.category(ch)
        out.append("/" if ch == "\\" else "?" if category in _UNPRINTABLE else " " if category == "Zs" else ch)
    line = re.sub(r"\*(?=/)|/(?=\*)", lambda m: m.group() + " ", "".join(out))
    return re.sub(r"\?(?=\?)", "? ", line)


# XML 1.0 cannot hold C0 controls other than tab, LF, CR, nor lone surrogates or U+FFFE/U+FFFF;
# C1 controls and DEL are legal but never wanted in a modelDescription
_XML_REJECTED = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff\ufffe\uffff]")


_XML_ESCAPES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&apos;",
                "\t": "&#9;", "\n": "&#10;", "\r": "&#13;"}


def xml_text(value) -> str:
    """`value` as XML attribute or element text: & < > " ' escaped; tab, line feed and carriage
    return as character references (attribute normalization would turn them into spaces); any
    other control character is a BuildError (XML cannot hold it). Every interpolation into an
    XML template goes through this function (the environment's finalize)."""
    text = str(value)
    bad = _XML_REJECTED.search(text)
    if bad:
        raise BuildError(f"text for the modelDescription.xml contains the control character "
                         f"U+{ord(bad.group()):04X}, which XML cannot hold: {text[:80]!r}")
    return "".join(_XML_ESCAPES.get(ch, ch) for ch in text)


def xml_comment(text: str) -> str:
    """`text` for an XML comment: no '--' and no trailing '-' (the rest is xml_text's)."""
    line = re.sub(r"-(?=-)", "- ", str(text))
    return line + " " if line.endswith("-") else line


_C_CONTROL = re.compile("[\x00-\x09\x0b-\x1f\x7f]")


def c_checked(value) -> str:
    """The C templates' finalize: every interpolation is C the generator made (identifiers,
    literals, expressions) or text through c_comment / c_string; anything that could end or
    open a comment, splice a line or hide a character is refused."""
    text = str(value)
    if ("*/" in text or "/*" in text or "??" in text or "\\\n" in text or _C_CONTROL.search(text)
            or any(unicodedata.category(ch) in _UNPRINTABLE for ch in text if ord(ch) > 127)):
        raise BuildError(f"internal error: text reached the C source without its escaping rule: {text[:80]!r}")
    return text


def c_matrix(M) -> str:
    """A C initializer {{...}, ...} for a 2-D array."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    rows = ["{" + ", ".join(c_double(v) for v in row) + "}" for row in M]
    return "{\n    " + ",\n    ".join(rows) + "\n}"


def xml_number(value) -> str:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    return repr(float(value))


class _CPrinter(C99CodePrinter):
    """C99 printer with products for small integer powers and literal constants (no M_PI,
    which strict C99 does not define)."""

    # sympy writes sqrt(2), log(2), pi/2, ... as math.h macros (M_SQRT2, M_LN2, M_PI_2) that
    # strict C99 does not define: with none, they are printed as calls and literals
    math_macros: dict = {}

    def _print_Pow(self, expr):
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 2 <= int(exp) <= 4:
            b = self.parenthesize(base, PRECEDENCE["Mul"], strict=False)   # symbols bare, sums bracketed
            return "(" + "*".join([b] * int(exp)) + ")"
        return super()._print_Pow(expr)

    def _print_Pi(self, expr):  # noqa: ARG002
        return c_double(math.pi)

    def _print_Exp1(self, expr):  # noqa: ARG002
        return c_double(math.e)

    # numbers: an integer outside int's range would be a C integer constant of another type
    # (or none at all, >= 2^63): it is printed as the double C would convert it to
    def _print_Integer(self, expr):
        n = int(expr)
        return str(n) if abs(n) < 2 ** 31 else _c_double_of(expr)

    def _print_Rational(self, expr):
        if max(abs(int(expr.p)), int(expr.q)) < 2 ** 53:
            return super()._print_Rational(expr)
        return _c_double_of(expr)

    def _print_Float(self, expr):
        return _c_double_of(expr)

    def _print_NaN(self, expr):  # noqa: ARG002
        raise BuildError("cannot generate C for an expression that is not a number (nan)")

    _print_Infinity = _print_NegativeInfinity = _print_ComplexInfinity = _print_NaN


def _c_double_of(number) -> str:
    try:
        value = float(number)
    except OverflowError:
        value = math.inf
    if not math.isfinite(value):
        raise BuildError(f"cannot generate C for the number {str(number)[:40]}: it exceeds the double range")
    return c_double(value)


def c_expression(expr, names: Mapping[str, str], where: str) -> str:
    """`expr` in C, its symbols renamed by `names` (model name -> C local); unknown symbols
    raise BuildError naming `where`."""
    expr = sp.sympify(expr)
    unknown = sorted(s.name for s in expr.free_symbols if s.name not in names)
    if unknown:
        raise BuildError(f"{where}: unknown symbol(s) {', '.join(unknown)} in {expr}")
    expr = expr.subs({s: sp.Symbol(names[s.name], real=True) for s in expr.free_symbols}, simultaneous=True)
    text = _CPrinter().doprint(expr)
    if "\n" in text:
        text = " ".join(line.strip() for line in text.splitlines())
    return text


def symbol_names(expr) -> set[str]:
    return {s.name for s in sp.sympify(expr).free_symbols}


_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def c_value_reference(name: str, vr: int) -> str:
    """The C name of a variable's value reference (an enum constant in model.h): vr_<name> when
    the name is a C identifier, else vrn<vr>_<its letters and digits> ('der(x1)'), never equal
    to a vr_ name. The prefix keeps model names apart from every C keyword and macro."""
    if _IDENT.match(name):
        return "vr_" + name
    return f"vrn{vr}_" + re.sub(r"[^A-Za-z0-9]", "_", name)


def c_local(name: str, where: str) -> str:
    """The C local holding a model variable in the rendered equations: v_<name> (model names are
    C identifiers; no name of the cores' own or of the C library starts with v_)."""
    if not _IDENT.match(name):
        raise BuildError(f"{where}: '{name}' is not a C identifier")
    return "v_" + name


def reject_clashes(where: str, model_names: Iterable[str], generated: Mapping[str, str]) -> None:
    """A model name equal to the name of a variable the generator adds to the FMU."""
    for name in model_names:
        if name in generated:
            raise BuildError(f"{where}: the model name '{name}' is also the FMU's {generated[name]}; rename it")


def model_identifier(text: str) -> str:
    ident = re.sub(r"[^A-Za-z0-9_]", "_", text)
    if not ident or ident[0].isdigit():
        ident = "m_" + ident
    return ident
