"""The whitelisted expression grammar: what it builds and what it rejects (generator.expressions)."""

import math

import pytest
import sympy as sp

from generator.errors import ModelError
from generator.model import Plant
from generator.model.expressions import ALLOWED_FUNCTIONS, expression_to_text, parse_expression

x, y, k = (Plant.symbol(n) for n in ("x", "y", "k"))
NAMES = {"x": x, "y": y, "k": k}
FIELD = "states.x2.derivative"


def parse(text):
    return parse_expression(text, NAMES, source="model.toml", field=FIELD)


@pytest.mark.parametrize("text, expected", [
    ("x", x),
    ("-x + +y", -x + y),
    ("(x + y) * k / 2", (x + y) * k / 2),
    ("x**3 - k*x", x**3 - k * x),
    ("2.506e-4 * x", sp.Rational(2506, 10**7) * x),
    ("0.1", sp.Rational(1, 10)),
    ("x**0.5", sp.sqrt(x)),
    ("sin(x) + cos(y) + tan(k)", sp.sin(x) + sp.cos(y) + sp.tan(k)),
    ("asin(x) + acos(x) + atan(x)", sp.asin(x) + sp.acos(x) + sp.atan(x)),
    ("sinh(x) + cosh(x) + tanh(x)", sp.sinh(x) + sp.cosh(x) + sp.tanh(x)),
    ("exp(x) * log(y) / sqrt(k)", sp.exp(x) * sp.log(y) / sp.sqrt(k)),
    ("abs(x)", sp.Abs(x)),
    ("sinc(x)", sp.sinc(x)),
    ("(x\n + y)", x + y),
    ("x\n + y", x + y),  # multi-line TOML strings
])
def test_good_expressions(text, expected):
    assert sp.simplify(parse(text) - expected) == 0


def test_symbols_are_the_declared_real_symbols():
    expr = parse("x*y")
    assert expr.free_symbols == {x, y}
    assert all(s.is_real for s in expr.free_symbols)


def test_sinc_is_sin_over_x_with_value_one_at_zero():
    expr = parse("sinc(x)")
    assert expr.subs(x, 0) == 1
    for value in (0.3, -1.5, 2.0):
        assert float(expr.subs(x, value)) == pytest.approx(math.sin(value) / value, rel=1e-14)


@pytest.mark.parametrize("text, message", [
    ("__import__('os')", "unknown function '__import__'"),
    ("__import__('os').system('touch /tmp/lpvfmu_pwned')", "attribute access is not allowed"),
    ("x.real", "attribute access is not allowed"),
    ("x[0]", "subscripts"),
    ("lambda: 1", "lambda expressions are not allowed"),
    ("(lambda q: q)(x)", "lambda expressions are not allowed"),
    ("(sin)(x)(y)", "only calls of the allowed functions"),
    ("[q for q in x]", "comprehensions are not allowed"),
    ("sum(q for q in x)", "unknown function 'sum'"),
    ("sin(x=1)", "keyword arguments are not allowed"),
    ("'abc'", "strings are not allowed"),
    ("x < 1", "comparisons are not allowed"),
    ("x and y", "boolean operators"),
    ("not x", "'not' is not allowed"),
    ("x if y else k", "conditional expressions"),
    ("foo(x)", "unknown function 'foo' (allowed: " + ", ".join(ALLOWED_FUNCTIONS) + ")"),
    ("eval('1')", "unknown function 'eval'"),
    ("z + x", "undeclared symbol 'z'"),
    ("sin", "'sin' is a function"),
    ("x(1)", "'x' is a symbol, not a function"),
    ("sin(x, y)", "sin() takes exactly one argument (2 given)"),
    ("sin()", "sin() takes exactly one argument (0 given)"),
    ("sin(*x)", "'*' unpacking is not allowed"),
    ("True", "booleans are not allowed"),
    ("1j", "complex numbers are not allowed"),
    ("x ^ 2", "'^' is not allowed (write powers as '**')"),
    ("x // 2", "'//' is not allowed"),
    ("x % 2", "'%' is not allowed"),
    ("(x, y)", "tuples are not allowed"),
    ("[x]", "lists are not allowed"),
    ("{x: 1}", "dicts are not allowed"),
    ("(q := 1)", "assignment expressions"),
    ("f'{x}'", "strings are not allowed"),
    ("x = 1", "invalid expression syntax"),
    ("import os", "invalid expression syntax"),
    ("x +", "invalid expression syntax"),
    ("", "empty expression"),
    ("   ", "empty expression"),
    ("1/0", "division by zero"),
    ("x/(k - k)", "division by zero"),
    ("log(0)", "infinite or undefined"),
    ("sqrt(-1)", "not real"),
    ("(-8)**(1/3)", "not real"),
    ("1e999", "number out of range"),
    ("10**10**10", "number out of range"),
    ("x**1000", "exponent 1000 is too large"),
])
def test_bad_expressions_are_rejected_with_file_field_and_reason(text, message):
    with pytest.raises(ModelError) as info:
        parse(text)
    error = info.value
    assert message in error.detail
    assert error.field == FIELD and error.source == "model.toml"
    assert str(error).startswith(f"model.toml: field '{FIELD}': ")
    assert "\n" not in str(error)


def test_rejected_code_is_never_run(tmp_path):
    marker = tmp_path / "ran"
    with pytest.raises(ModelError):
        parse(f"__import__('pathlib').Path({str(marker)!r}).touch()")
    assert not marker.exists()


def test_non_string_input_is_rejected():
    with pytest.raises(ModelError, match="expected an expression string"):
        parse(["x"])


def test_undeclared_symbol_suggests_a_near_name():
    names = {"theta": Plant.symbol("theta")}
    with pytest.raises(ModelError, match=r"undeclared symbol 'thetta' \(did you mean 'theta'\?\)"):
        parse_expression("thetta", names, source="m", field="f")


@pytest.mark.parametrize("text", [
    "(-k*x - 5*x**3 - 0.2*y + 1)/2", "asin(1)*x", "exp(1) + abs(x)**(1/3)", "1e-20*x + 2.5e30",
    "sinc(x)/sqrt(y)", "-x**-2", "cos(sqrt(2))*tanh(k)",
])
def test_printing_parses_back_to_the_same_expression(text):
    expr = parse(text)
    assert parse(expression_to_text(expr)) == expr
