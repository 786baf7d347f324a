"""Spec expressions: a whitelisted walk over Python's ``ast``, with pluggable back ends.

Spec text is never ``eval``-ed. :func:`parse` checks the syntax tree against a whitelist
(numbers, names, ``+ - * / **``, unary signs and a fixed set of functions) and
:func:`evaluate` walks it with a :class:`Backend`: CasADi SX for the design, sympy for the
reference, plain floats for constants. One tree, so every back end reads the text the same way.
This module imports no numeric library itself.
"""
from __future__ import annotations

import ast
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

#: Functions a spec expression may call, with their number of arguments.
FUNCTIONS: dict[str, int] = {
    "sin": 1, "cos": 1, "tan": 1, "asin": 1, "acos": 1, "atan": 1, "atan2": 2,
    "sinh": 1, "cosh": 1, "tanh": 1, "exp": 1, "log": 1, "sqrt": 1, "abs": 1,
}
#: Named constants every expression knows.
CONSTANTS: tuple[str, ...] = ("pi", "e")
#: Names a state or parameter may not take.
RESERVED: frozenset[str] = frozenset(FUNCTIONS) | frozenset(CONSTANTS)

MAX_LENGTH = 20_000      # characters in one expression
MAX_DEPTH = 200          # nesting of the syntax tree
MAX_EXPONENT = 64        # largest |literal exponent| in a power
MAX_DEGREE = 256         # bound on the polynomial degree: nested powers and products of powers


class ExpressionError(ValueError):
    """An expression is malformed or uses something outside the whitelist."""


@dataclass(frozen=True)
class Backend:
    """How to build values: numbers, constants, arithmetic and the whitelisted functions."""

    number: Callable[[int | float], Any]
    constants: Mapping[str, Any]
    functions: Mapping[str, Callable[..., Any]]
    power: Callable[[Any, Any], Any] = lambda a, b: a ** b


@dataclass(frozen=True)
class Expression:
    """A parsed, whitelisted expression and the names it reads."""

    text: str
    tree: ast.expr
    names: frozenset[str]


_BINOPS: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
}
_REFUSED: dict[type, str] = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscripts",
    ast.Lambda: "lambda",
    ast.ListComp: "comprehensions", ast.SetComp: "comprehensions",
    ast.DictComp: "comprehensions", ast.GeneratorExp: "comprehensions",
    ast.JoinedStr: "f-strings", ast.FormattedValue: "f-strings",
    ast.Compare: "comparisons", ast.BoolOp: "boolean operators", ast.IfExp: "conditionals",
    ast.NamedExpr: "assignment", ast.Starred: "starred arguments",
    ast.List: "lists", ast.Tuple: "tuples", ast.Dict: "dicts", ast.Set: "sets",
}


def parse(text: str) -> Expression:
    """Parse ``text`` (``^`` accepted for ``**``) and check it against the whitelist."""
    if not isinstance(text, str):
        raise ExpressionError(f"expected an expression string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression is {len(text)} characters long (limit {MAX_LENGTH})")
    if not text.strip():
        raise ExpressionError("expression is empty")
    if "#" in text:         # a Python comment: invisible to the whitelist, so refused
        raise ExpressionError("'#' is not allowed in an expression (no comments)")
    source = text.replace("^", "**").strip()
    try:
        tree = ast.parse(source, mode="eval").body
    except SyntaxError as exc:
        raise ExpressionError(f"syntax error in {_short(text)}: {exc.msg}") from None
    except (RecursionError, MemoryError):
        raise ExpressionError(f"expression nests deeper than {MAX_DEPTH} levels") from None
    except ValueError as exc:         # e.g. null bytes (Python < 3.12)
        raise ExpressionError(f"syntax error in {_short(text)}: {exc}") from None
    names: set[str] = set()
    _check(tree, names, 0)
    degree = _degree(tree)
    if degree > MAX_DEGREE:
        raise ExpressionError(f"{_short(text)} has degree up to {degree:g} (limit {MAX_DEGREE}): "
                              f"nested powers or products of powers are too large")
    return Expression(text=text, tree=tree, names=frozenset(names))


def canonical(expr: Expression) -> str:
    """The expression printed from its tree (``x ** 2 + y``): what generated files show, never
    the source text. Printable ASCII for every expression the spec reader accepts (its names are
    ASCII identifiers, its literals finite numbers)."""
    return ast.unparse(expr.tree)


def _short(text: str, limit: int = 60) -> str:
    """``text`` quoted for a message, cut to ``limit`` characters."""
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _check(node: ast.AST, names: set[str], depth: int) -> None:
    if depth > MAX_DEPTH:
        raise ExpressionError(f"expression nests deeper than {MAX_DEPTH} levels")
    if isinstance(node, ast.Constant):
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ExpressionError(f"literal {_short(repr(value))} is not a real number")
        try:
            finite = math.isfinite(float(value))
        except OverflowError:
            finite = False
        if not finite:
            raise ExpressionError(f"literal {_short(repr(value))} is not a finite double")
        return
    if isinstance(node, ast.Name):
        if node.id.startswith("__"):
            raise ExpressionError(f"name {node.id!r} is not allowed")
        if node.id in FUNCTIONS:
            raise ExpressionError(f"function {node.id!r} used without a call")
        names.add(node.id)
        return
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
        _check(node.operand, names, depth + 1)
        return
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
        exponent = _literal(node.right)
        if exponent is not None and abs(exponent) > MAX_EXPONENT:
            raise ExpressionError(f"exponent {exponent:g} is too large (limit {MAX_EXPONENT})")
    if isinstance(node, ast.BinOp) and (type(node.op) in _BINOPS or isinstance(node.op, ast.Pow)):
        _check(node.left, names, depth + 1)
        _check(node.right, names, depth + 1)
        return
    if isinstance(node, ast.Call):
        _check_call(node, names, depth)
        return
    what = _REFUSED.get(type(node))
    if what is None and isinstance(node, (ast.BinOp, ast.UnaryOp)):
        what = f"operator {type(node.op).__name__}"
    raise ExpressionError(f"{what or type(node).__name__} not allowed in an expression")


def _check_call(node: ast.Call, names: set[str], depth: int) -> None:
    func = node.func
    if not isinstance(func, ast.Name):
        raise ExpressionError("calls are not allowed except of the whitelisted functions")
    if func.id not in FUNCTIONS:
        raise ExpressionError(
            f"call of {func.id!r} is not allowed (functions: {', '.join(FUNCTIONS)})")
    if node.keywords:
        raise ExpressionError(f"{func.id}() takes no keyword arguments")
    if len(node.args) != FUNCTIONS[func.id]:
        raise ExpressionError(
            f"{func.id}() takes {FUNCTIONS[func.id]} argument(s), got {len(node.args)}")
    for arg in node.args:
        _check(arg, names, depth + 1)


def _degree(node: ast.AST) -> float:
    """An upper bound on the polynomial degree of a checked tree (a function of a non-constant
    argument counts as its argument's degree), what an expansion of it would have to handle.
    Constant exponents count by their value, so ``x**(10**8)`` and ``(x**64)**64`` count."""
    if isinstance(node, ast.Constant):
        return 0.0
    if isinstance(node, ast.Name):
        return 0.0 if node.id in CONSTANTS else 1.0
    if isinstance(node, ast.UnaryOp):
        return _degree(node.operand)
    if isinstance(node, ast.Call):
        return max(_degree(arg) for arg in node.args)
    assert isinstance(node, ast.BinOp)
    left, right = _degree(node.left), _degree(node.right)
    if isinstance(node.op, (ast.Add, ast.Sub)):
        return max(left, right)
    if isinstance(node.op, (ast.Mult, ast.Div)):
        return left + right
    if right:                         # x^y: not a polynomial in y, count it as a product
        return left + right
    exponent = _constant(node.right)
    return left * max(1.0, abs(exponent)) if left else 0.0


def _constant(node: ast.AST) -> float:
    """The value of a constant subtree, ``inf`` where it is not a finite number."""
    try:
        value = float(_eval(node, {}, FLOAT))
    except (ArithmeticError, ExpressionError):
        return math.inf
    return value if math.isfinite(value) else math.inf


def _literal(node: ast.AST) -> float | None:
    """The value of a (signed) numeric literal, else None."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
        return float(node.value)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
        inner = _literal(node.operand)
        if inner is not None:
            return -inner if isinstance(node.op, ast.USub) else inner
    return None


def evaluate(expr: Expression, env: Mapping[str, Any], backend: Backend) -> Any:
    """Evaluate a parsed expression; ``env`` maps state and parameter names to values."""
    missing = sorted(expr.names - set(env) - set(backend.constants))
    if missing:
        raise ExpressionError(f"unknown name {missing[0]!r}")
    return _eval(expr.tree, env, backend)


def _eval(node: ast.AST, env: Mapping[str, Any], backend: Backend) -> Any:
    if isinstance(node, ast.Constant):
        assert isinstance(node.value, (int, float)), "parse admits only int and float literals"
        return backend.number(node.value)
    if isinstance(node, ast.Name):
        return env[node.id] if node.id in env else backend.constants[node.id]
    if isinstance(node, ast.UnaryOp):
        value = _eval(node.operand, env, backend)
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.BinOp):
        left = _eval(node.left, env, backend)
        right = _eval(node.right, env, backend)
        if isinstance(node.op, ast.Pow):
            return backend.power(left, right)
        return _BINOPS[type(node.op)](left, right)
    assert isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
    args = [_eval(arg, env, backend) for arg in node.args]
    return backend.functions[node.func.id](*args)


def _float_power(a: float, b: float) -> float:
    try:
        return math.pow(a, b)
    except (OverflowError, ValueError, ZeroDivisionError):
        raise ExpressionError(f"{a!r} ** {b!r} is not a finite real number") from None


def _float_call(fn: Callable[..., float]) -> Callable[..., float]:
    def call(*args: float) -> float:
        try:
            return fn(*args)
        except (OverflowError, ValueError):
            raise ExpressionError(
                f"{fn.__name__}{tuple(args)!r} is not a finite real number") from None
    return call


#: Plain floats, for constants and for quick checks of a spec (x0 inside the free space).
FLOAT = Backend(
    number=float,
    constants={"pi": math.pi, "e": math.e},
    functions={name: _float_call(getattr(math, "fabs" if name == "abs" else name))
               for name in FUNCTIONS},
    power=_float_power,
)


def evaluate_float(expr: Expression, env: Mapping[str, float]) -> float:
    """Evaluate to a finite float (for constants and point checks)."""
    try:
        value = evaluate(expr, env, FLOAT)
    except ZeroDivisionError:
        raise ExpressionError(f"division by zero in {_short(expr.text)}") from None
    except OverflowError:
        raise ExpressionError(f"{_short(expr.text)} overflows") from None
    if not math.isfinite(value):
        raise ExpressionError(f"{_short(expr.text)} evaluates to {value}, not a finite number")
    return float(value)
