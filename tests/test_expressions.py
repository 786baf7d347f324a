"""The whitelisted expression parser: what it accepts, what it refuses, and that it never evals."""
from __future__ import annotations

import math
import re

import pytest

from generator.spec import expressions
from generator.spec.expressions import ExpressionError, evaluate_float, parse


@pytest.mark.parametrize("text, value", [
    ("1 + x^2", 5.0),
    ("x**2", 4.0),
    ("-x**2", -4.0),
    ("sin(pi/2) + cos(0)", 2.0),
    ("atan2(1, 1)", math.pi / 4),
    ("sqrt(abs(-x*8))", 4.0),
    ("exp(log(x))", 2.0),
    ("e", math.e),
    ("(x - 0.5)**2/8", 2.25 / 8),
])
def test_accepts_the_documented_grammar(text, value):
    assert evaluate_float(parse(text), {"x": 2.0}) == pytest.approx(value, rel=1e-15)


@pytest.mark.parametrize("text, words", [
    ("__import__('os').system('echo hi')", "not allowed"),
    ("__import__('os')", "'__import__' is not allowed"),
    ("x.real", "attribute access"),
    ("x[0]", "subscripts"),
    ("lambda: 1", "lambda"),
    ("[y for y in x]", "comprehensions"),
    ("f'{x}'", "f-strings"),
    ("open('f')", "'open' is not allowed"),
    ("sin(x, x)", "takes 1 argument"),
    ("sin(x=1)", "keyword"),
    ("x < 1", "comparisons"),
    ("x % 2", "Mod"),
    ("x**100000000", "exponent"),
    ("'abc'", "not a real number"),
    ("1 +", "syntax error"),
    ("", "empty"),
    ("sin", "without a call"),
    ("(" * 300 + "x" + ")" * 300, "syntax error|nests deeper"),
    ("-" * 300 + "x", "nests deeper"),
])
def test_refuses_everything_else(text, words):
    with pytest.raises(ExpressionError, match=words):
        parse(text)


def test_unknown_names_are_reported_on_evaluation():
    with pytest.raises(ExpressionError, match="unknown name 'y'"):
        evaluate_float(parse("x + y"), {"x": 1.0})


def test_names_are_collected():
    assert parse("a*sin(x1) + pi").names == {"a", "x1", "pi"}


def test_division_by_zero_and_overflow_are_expression_errors():
    with pytest.raises(ExpressionError, match="division by zero"):
        evaluate_float(parse("1/(x - 2)"), {"x": 2.0})
    with pytest.raises(ExpressionError):
        evaluate_float(parse("exp(x)"), {"x": 1e6})


def test_backends_see_the_same_tree():
    seen = []
    backend = expressions.Backend(number=lambda v: ("num", v), constants={"pi": "PI", "e": "E"},
                                  functions={"sin": lambda a: ("sin", a)},
                                  power=lambda a, b: ("pow", a, b))
    expr = parse("sin(x)^2")
    seen.append(expressions.evaluate(expr, {"x": "X"}, backend))
    assert seen == [("pow", ("sin", "X"), ("num", 2))]


@pytest.mark.parametrize("text, degree", [
    ("(x**64)**64", "4096"), ("x**(10**8)", "1e+08"), ("x**8*x**64*x**64*x**64*x**64", "264"),
    ("(x*y)**60*x**60*y**60*x**20", "260"), ("sin(x**16)**17", "272"),
    ("(x**2 + 1)**(2**7)", "256"),
])
def test_degree_cap_catches_powers_the_literal_check_misses(text, degree):
    if degree == "256":                                       # exactly at the limit: allowed
        assert parse(text).names == {"x"}
        return
    with pytest.raises(ExpressionError, match=rf"has degree up to {re.escape(degree)} "
                                              rf"\(limit {expressions.MAX_DEGREE}\)"):
        parse(text)


@pytest.mark.parametrize("text", ["sqrt(x**2 + y**2)", "(x**2 + y**2)**(1/2)", "x**y",
                                  "exp(x)**64", "2**60 * x"])
def test_degree_cap_accepts_ordinary_expressions(text):
    assert parse(text).names <= {"x", "y"}


@pytest.mark.parametrize("text", ["x\x00", "\x00"])
def test_null_bytes_are_expression_errors(text):
    with pytest.raises(ExpressionError, match="syntax error"):
        parse(text)
