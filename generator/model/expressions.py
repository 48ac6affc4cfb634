"""Whitelisted expression parser: model-file text -> sympy, without evaluating user code.

The text is parsed by Python's own parser (`ast.parse(text, mode="eval")`, which only builds a
syntax tree and runs nothing); the tree is then walked and every node must be one of

    number        int or float literal (not bool, complex or str); floats are taken exactly
    name          a declared symbol
    a + b, a - b, a * b, a / b, a ** b, -a, +a, ( ... )
    f(a)          one positional argument, f one of ALLOWED_FUNCTIONS

The sympy expression is built here from the nodes (sympify is never called on user text).
Anything else raises ModelError naming the file, the field and what is wrong.

Numbers are exact (0.1 is 1/10) as long as C can read them that way: a rational number of the
result whose numerator or denominator is 2^63 or more (an integer literal such as
9223372036854775808, a float literal such as 1e20, a product such as 10**19 * 3) is replaced by
the nearest double -- what a C compiler would compute from a double literal -- because C has
no integer constant that large (see `C_INTEGER_LIMIT`).
"""

from __future__ import annotations

import ast
import difflib
import math
from typing import Callable, Mapping

import sympy as sp
from sympy.printing.str import StrPrinter

from ..errors import ModelError

#: Functions an expression may call, each with exactly one argument.
#: sinc(x) = sin(x)/x with sinc(0) = 1 (unnormalized, as sympy.sinc).
ALLOWED_FUNCTIONS: Mapping[str, Callable[[sp.Expr], sp.Expr]] = {
    "sin": sp.sin, "cos": sp.cos, "tan": sp.tan,
    "asin": sp.asin, "acos": sp.acos, "atan": sp.atan,
    "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh,
    "exp": sp.exp, "log": sp.log, "sqrt": sp.sqrt, "abs": sp.Abs, "sinc": sp.sinc,
}

# A literal power like 10**10**10 would be evaluated exactly by sympy (and hang); these bound it.
MAX_SYMBOLIC_EXPONENT = 100
MAX_NUMBER_LOG10 = 300
MAX_LENGTH = 10_000
#: exact numbers with a numerator or denominator this large become doubles (no C integer type
#: holds them; the C printer would write them as integer constants)
C_INTEGER_LIMIT = 2**63

_BINARY = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_BAD_BINARY = {
    ast.BitXor: "'^' is not allowed (write powers as '**')",
    ast.FloorDiv: "'//' is not allowed (use '/')",
    ast.Mod: "'%' is not allowed",
    ast.MatMult: "'@' is not allowed",
    ast.BitAnd: "'&' is not allowed", ast.BitOr: "'|' is not allowed",
    ast.LShift: "'<<' is not allowed", ast.RShift: "'>>' is not allowed",
}
_BAD_NODES = {
    ast.Attribute: "attribute access is not allowed",
    ast.Subscript: "subscripts (indexing) are not allowed",
    ast.Lambda: "lambda expressions are not allowed",
    ast.ListComp: "comprehensions are not allowed", ast.SetComp: "comprehensions are not allowed",
    ast.DictComp: "comprehensions are not allowed",
    ast.GeneratorExp: "comprehensions are not allowed",
    ast.Compare: "comparisons are not allowed",
    ast.BoolOp: "boolean operators ('and', 'or') are not allowed",
    ast.IfExp: "conditional expressions ('... if ... else ...') are not allowed",
    ast.NamedExpr: "assignment expressions (':=') are not allowed",
    ast.JoinedStr: "strings are not allowed",
    ast.List: "lists are not allowed", ast.Tuple: "tuples are not allowed (one expression only)",
    ast.Set: "sets are not allowed", ast.Dict: "dicts are not allowed",
    ast.Starred: "'*' unpacking is not allowed",
    ast.Await: "'await' is not allowed", ast.Yield: "'yield' is not allowed",
    ast.YieldFrom: "'yield' is not allowed",
}


def parse_expression(text: str, allowed: Mapping[str, sp.Symbol], *, source: str,
                     field: str) -> sp.Expr:
    """Parse `text` into a sympy expression over the symbols in `allowed`.

    Parameters
    ----------
    text : the expression, e.g. ``"(-k1*x1 - k2*x1**3 - d*x2 + u)/m"``
    allowed : declared name -> sympy symbol; any other name is an error
    source, field : where the text came from (file, dotted field), used in error messages

    Raises
    ------
    ModelError : on any syntax outside the grammar above, or an undeclared name.

    Examples
    --------
    >>> x = sp.Symbol("x", real=True)
    >>> parse_expression("2*sin(x)**2", {"x": x}, source="m.toml", field="outputs.y.expression")
    2*sin(x)**2
    """
    def fail(message: str) -> ModelError:
        return ModelError(message, source=source, field=field)

    if not isinstance(text, str):
        raise fail(f"expected an expression string, got {type(text).__name__}")
    if not text.strip():
        raise fail("empty expression")
    if len(text) > MAX_LENGTH:
        raise fail(f"expression is longer than {MAX_LENGTH} characters")
    # TOML multi-line strings: let the expression span lines, as inside parentheses.
    code = f"(\n{text}\n)" if "\n" in text else text.strip()
    try:
        tree = ast.parse(code, mode="eval")
    except SyntaxError as exc:
        where = f" at column {exc.offset}" if exc.offset and "\n" not in text else ""
        raise fail(f"invalid expression syntax{where}: {exc.msg} in {_quote(text)}") from None
    except (RecursionError, MemoryError):
        raise fail("expression is nested too deeply") from None
    except ValueError as exc:        # NUL bytes, an integer literal of > 4300 digits
        raise fail(f"invalid expression ({exc})") from None
    try:
        expr = _Builder(allowed, fail).build(tree.body)
    except RecursionError:
        raise fail("expression is nested too deeply") from None
    if expr.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise fail(f"expression {_quote(text)} is infinite or undefined (division by zero?)")
    if expr.has(sp.I):
        raise fail(f"expression {_quote(text)} is not real (root or log of a negative number?)")
    return _huge_rationals_as_doubles(expr, fail)


def _quote(text: str, limit: int = 80) -> str:
    """`text` quoted for an error message, shortened to `limit` characters."""
    text = " ".join(text.split())
    return repr(text if len(text) <= limit else text[:limit - 3] + "...")


def _huge_rationals_as_doubles(expr: sp.Expr, fail: Callable[[str], ModelError]) -> sp.Expr:
    """Every rational of `expr` with |numerator| or denominator >= C_INTEGER_LIMIT replaced by
    the nearest double (a sympy Float of 53 bits)."""
    huge = [a for a in expr.atoms(sp.Rational)
            if abs(a.p) >= C_INTEGER_LIMIT or a.q >= C_INTEGER_LIMIT]
    if not huge:
        return expr
    doubles = {}
    for a in huge:
        try:
            value = float(a)
        except OverflowError:
            value = math.inf
        if not math.isfinite(value):
            raise fail("number out of range (beyond the largest double, ~1.8e308)")
        doubles[a] = sp.Float(value)
    return expr.xreplace(doubles)


class _Builder:
    def __init__(self, allowed: Mapping[str, sp.Symbol], fail: Callable[[str], ModelError]):
        self.allowed, self.fail = allowed, fail

    def build(self, node: ast.AST) -> sp.Expr:
        if isinstance(node, ast.Constant):
            return self.number(node.value)
        if isinstance(node, ast.Name):
            return self.name(node.id)
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return -self.build(node.operand)
            if isinstance(node.op, ast.UAdd):
                return self.build(node.operand)
            op = {ast.Not: "'not'", ast.Invert: "'~'"}.get(type(node.op), "this unary operator")
            raise self.fail(f"{op} is not allowed")
        if isinstance(node, ast.BinOp):
            if type(node.op) not in _BINARY:
                raise self.fail(_BAD_BINARY.get(type(node.op), "this operator is not allowed"))
            a, b = self.build(node.left), self.build(node.right)
            if isinstance(node.op, ast.Add):
                return a + b
            if isinstance(node.op, ast.Sub):
                return a - b
            if isinstance(node.op, ast.Mult):
                return a * b
            if isinstance(node.op, ast.Div):
                if b.is_zero:
                    raise self.fail("division by zero")
                return a / b
            return self.power(a, b)
        if isinstance(node, ast.Call):
            return self.call(node)
        raise self.fail(_BAD_NODES.get(type(node), f"{type(node).__name__} is not allowed"))

    def number(self, value) -> sp.Expr:
        if isinstance(value, bool):
            raise self.fail("booleans are not allowed")
        if isinstance(value, int):
            if value.bit_length() > 1024:      # > ~1.8e308: not even a double
                raise self.fail("number out of range (beyond the largest double, ~1.8e308)")
            return sp.Integer(value)
        if isinstance(value, float):
            if not math.isfinite(value):
                raise self.fail("number out of range")
            return sp.Rational(repr(value))  # exact decimal value as written: 0.1 -> 1/10
        if isinstance(value, complex):
            raise self.fail("complex numbers are not allowed")
        if isinstance(value, (str, bytes)):
            raise self.fail("strings are not allowed")
        raise self.fail(f"{value!r} is not allowed")

    def name(self, name: str) -> sp.Expr:
        if name in self.allowed:
            return self.allowed[name]
        if name in ALLOWED_FUNCTIONS:
            raise self.fail(f"'{name}' is a function; call it as {name}(...)")
        near = difflib.get_close_matches(name, list(self.allowed), n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        raise self.fail(f"undeclared symbol '{name}'{hint}")

    def call(self, node: ast.Call) -> sp.Expr:
        if isinstance(node.func, ast.Attribute):
            raise self.fail("attribute access is not allowed")
        if not isinstance(node.func, ast.Name):
            raise self.fail(_BAD_NODES.get(type(node.func),
                                           "only calls of the allowed functions by name are allowed"))
        name = node.func.id
        if name not in ALLOWED_FUNCTIONS:
            what = "symbol" if name in self.allowed else "function"
            raise self.fail(f"unknown function '{name}' (allowed: {', '.join(ALLOWED_FUNCTIONS)})"
                            if what == "function" else f"'{name}' is a symbol, not a function")
        if node.keywords:
            raise self.fail(f"keyword arguments are not allowed in {name}()")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.fail("'*' unpacking is not allowed")
        if len(node.args) != 1:
            raise self.fail(f"{name}() takes exactly one argument ({len(node.args)} given)")
        return ALLOWED_FUNCTIONS[name](self.build(node.args[0]))

    def power(self, base: sp.Expr, exponent: sp.Expr) -> sp.Expr:
        if exponent.is_number:
            if base.is_number:
                if base.is_zero:
                    if exponent.is_negative or exponent.is_zero:
                        raise self.fail("0 raised to a non-positive power")
                    return base ** exponent
                try:
                    size = abs(complex(exponent)) * math.log10(abs(complex(base)))
                except (OverflowError, TypeError, ValueError):
                    size = math.inf
                if not abs(size) <= MAX_NUMBER_LOG10:
                    raise self.fail("number out of range")
                if base.is_negative and not exponent.is_integer:
                    raise self.fail("a negative number raised to a fractional power is not real")
            elif not abs(complex(exponent)) <= MAX_SYMBOLIC_EXPONENT:
                raise self.fail(f"exponent {exponent} is too large (at most "
                                f"{MAX_SYMBOLIC_EXPONENT} in magnitude)")
        return base ** exponent


class _GrammarPrinter(StrPrinter):
    """Prints sympy expressions in the model-file grammar (so that they parse back)."""

    def _print_Abs(self, expr):
        return f"abs({self._print(expr.args[0])})"

    def _print_Exp1(self, expr):  # noqa: ARG002 (sympy's printer signature)
        return "exp(1)"

    def _print_Pi(self, expr):  # noqa: ARG002 (sympy's printer signature)
        return "(4*atan(1))"  # sympy evaluates atan(1) to pi/4, so this parses back to pi

    def __init__(self, digits: int | None = None):
        super().__init__()
        self.digits = digits

    def _print_Float(self, expr):
        value = float(expr)
        if self.digits is None:
            return repr(value)
        short = f"{value:.{self.digits}g}"
        return short if any(c in short for c in ".en") else short + ".0"   # stays a float


def expression_to_text(expr: sp.Expr, digits: int | None = None) -> str:
    """`expr` as text of the model-file grammar; parse_expression reads it back.

    Parameters
    ----------
    expr : sympy.Expr
        The expression.
    digits : int, optional
        Significant digits of each number, for messages a person reads (``-0.4905*sqrt(2)``
        rather than the ``-0.49050000000000005*sqrt(2)`` of a product's rounding). None
        (the default, every file written) prints the shortest text that reads back the
        same float, so a written expression round-trips exactly.
    """
    return _GrammarPrinter(digits).doprint(expr)
