"""The whitelisted expression parser: what it accepts, what it refuses, and that it never evals."""
from __future__ import annotations

import math

import pytest

from generator import expressions
from generator.expressions import ExpressionError, evaluate_float, parse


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
