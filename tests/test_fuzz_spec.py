"""Property-based fuzzing of the spec input: random TOML documents, mutations of the example
specs and random expression strings. The only outcomes allowed are a loaded spec (or a design)
and the project's own errors, which the CLI maps to exit code 2: anything else (ValueError,
RecursionError, OverflowError, a CasADi RuntimeError, ...) escaping is a bug.

Reproducible: every test runs a bounded number of examples, derandomized.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import generator
from conftest import EXAMPLES
from generator.spec import expressions
from generator.spec.expressions import ExpressionError
from generator.spec.reader import SpecError

def fuzz(examples: int) -> settings:
    """Bounded, derandomized (reproducible in CI), no deadline, no example database."""
    return settings(max_examples=examples, derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])

KEYS = ["name", "description", "parameters", "system", "states", "fields", "brackets", "S1",
        "S2", "S3", "pair", "triple", "K", "navigation", "target", "workspace", "obstacles",
        "kappa", "potential", "bounds", "control", "epsilon", "gamma", "substeps",
        "simulation", "x0", "duration"]


# -- a TOML writer for what the strategies generate (inline tables, so any nesting works) -------
def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)               # a JSON string is a TOML basic string
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    assert isinstance(value, dict)
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"


def toml_document(doc: dict[str, Any]) -> str:
    return "".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in doc.items())


# -- strategies ------------------------------------------------------------------------------
TOKENS = ["x1", "x2", "x3", "a", "pi", "e", "0", "1", "2.5", "1e308", "1e-320", "64", "65",
          "100000000", "+", "-", "*", "/", "**", "^", "(", ")", ",", "sin", "cos", "atan2",
          "sqrt", "log", "exp", "abs", "floor", "__import__", "'os'", ".", "real", "[", "]",
          "lambda", ":", "for", "in", "if", "else", "f'{x1}'", "<", "%", "@", "~", "not",
          "\x00", "\\", "\n", "#", "1j", "True", "None", "...", "="]
tokens = st.lists(st.sampled_from(TOKENS), min_size=1, max_size=30).map(" ".join)
atoms = st.sampled_from(["x1", "x2", "x3", "a", "pi", "e", "0", "1", "-1", "2.5", "0.0", "1e308",
                         "1e-320", "64", "1e400", "y", "__class__"])
well_formed = st.recursive(atoms, lambda e: st.one_of(
    st.tuples(e, st.sampled_from(["+", "-", "*", "/", "**", "^"]), e).map(
        lambda t: f"({t[0]} {t[1]} {t[2]})"),
    st.tuples(st.sampled_from(sorted(expressions.FUNCTIONS) + ["floor"]), e).map(
        lambda t: f"{t[0]}({t[1]})"),
    st.tuples(e, e).map(lambda t: f"atan2({t[0]}, {t[1]})"),
    e.map(lambda t: f"-{t}")), max_leaves=12)
expression_text = st.one_of(well_formed, tokens, st.text(max_size=60))

scalars = st.one_of(st.integers(), st.integers(min_value=-(2 ** 3000), max_value=2 ** 3000),
                    st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                    expression_text, st.text(max_size=20))
keys = st.one_of(st.sampled_from(KEYS), st.text(max_size=10))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(keys, inner, max_size=5)), max_leaves=20)
documents = st.dictionaries(keys, values, max_size=8)


def _loads_or_spec_error(path: Path) -> Any:
    try:
        spec = generator.load_spec(path)
    except SpecError as exc:
        assert str(path) in str(exc) and len(str(exc).splitlines()) == 1
        event("loader: SpecError")
        return None
    event("loader: Spec")
    return spec


@fuzz(300)
@given(documents)
def test_random_toml_documents_load_or_raise_spec_error(tmp_path_factory, doc):
    path = tmp_path_factory.mktemp("doc") / "fuzz.toml"
    path.write_text(toml_document(doc), encoding="utf-8", errors="surrogatepass")
    _loads_or_spec_error(path)


@fuzz(200)
@given(st.binary(max_size=300) | st.text(max_size=300).map(lambda t: t.encode("utf-8", "replace")))
def test_arbitrary_bytes_load_or_raise_spec_error(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("raw") / "fuzz.toml"
    path.write_bytes(raw)
    _loads_or_spec_error(path)


# -- mutations of the examples ---------------------------------------------------------------
def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path and array index path in a parsed document."""
    out = [prefix] if prefix else []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(
        node, list) else ()
    for key, child in items:
        out += _paths(child, (*prefix, key))
    return out


def _mutate(doc: dict[str, Any], path: tuple, how: str, new: Any, junk: str) -> None:
    *parents, last = path
    node = doc
    for key in parents:
        node = node[key]
    if how == "drop":
        del node[last]
    elif how == "replace":
        node[last] = new
    elif how == "garble" and isinstance(node[last], str):
        text = node[last]
        cut = len(junk) % (len(text) + 1)
        node[last] = text[:cut] + junk + text[cut:]
    elif how == "garble" and isinstance(node[last], (int, float)) and not isinstance(
            node[last], bool):
        node[last] = [0, -node[last], 1e-300, 1e300, 2 ** 70, math.nan][len(junk) % 6]


EXAMPLE_DOCS = {p.stem: tomllib.loads(p.read_text()) for p in sorted(EXAMPLES.glob("*.toml"))}
mutation = st.tuples(st.sampled_from(sorted(EXAMPLE_DOCS)), st.integers(0, 10 ** 6),
                     st.sampled_from(["drop", "replace", "garble"]), values, expression_text)


@fuzz(300)
@given(st.lists(mutation, min_size=1, max_size=3))
def test_mutated_examples_load_or_raise_spec_error(tmp_path_factory, mutations):
    doc = json.loads(json.dumps(EXAMPLE_DOCS[mutations[0][0]]))
    for _, pick, how, new, junk in mutations:
        paths = _paths(doc)
        if paths:
            _mutate(doc, paths[pick % len(paths)], how, new, junk)
    path = tmp_path_factory.mktemp("mut") / "fuzz.toml"
    path.write_text(toml_document(doc), encoding="utf-8", errors="surrogatepass")
    _loads_or_spec_error(path)


# The design stage, on cheap mutations of the rigid body (design() takes ~0.1 s): its
# expressions, numbers and index sets. Its own errors are SpecErrors; nothing else may escape.
RIGID = EXAMPLE_DOCS["rigid_body"]
DESIGN_PATHS = [p for p in _paths(RIGID) if p[0] in ("system", "brackets", "navigation",
                                                    "control") and p[-1] != "substeps"]
cheap_value = st.one_of(expression_text, st.integers(-3, 5),
                        st.floats(-10, 10, allow_nan=False), st.lists(st.integers(0, 3),
                                                                      max_size=3),
                        st.sampled_from([1e300, -1e300, 1e-300, -0.0, 2 ** 60, "1e300*x1",
                                         "exp(exp(exp(x2)))", "sqrt(-1 - x1**2)", "x1/0"]))


@fuzz(100)
@given(st.sampled_from(DESIGN_PATHS), st.sampled_from(["drop", "replace", "garble"]),
       cheap_value, st.text(alphabet="x123+-*/^()sincoq .", max_size=8))
def test_mutated_rigid_body_designs_or_raises_spec_error(tmp_path_factory, path, how, new,
                                                         junk):
    doc = json.loads(json.dumps(RIGID))
    _mutate(doc, path, how, new, junk)
    spec_path = tmp_path_factory.mktemp("design") / "fuzz.toml"
    spec_path.write_text(toml_document(doc), encoding="utf-8", errors="surrogatepass")
    spec = _loads_or_spec_error(spec_path)
    if spec is None:
        return
    try:
        d = generator.design(spec, samples=200)
    except SpecError as exc:
        assert str(spec_path) in str(exc) and len(str(exc).splitlines()) == 1
        event("design: SpecError")
        return
    event("design: Design")
    assert d.rank.ok and math.isfinite(d.rank.alpha)


# -- expressions -----------------------------------------------------------------------------
@fuzz(1000)
@given(expression_text)
def test_expressions_parse_or_raise_expression_error(text):
    try:
        expr = expressions.parse(text)
    except ExpressionError:
        return
    env = {"x1": 0.5, "x2": -1.5, "x3": 2.0, "a": 3.0}
    try:
        value = expressions.evaluate_float(expr, env)
    except ExpressionError:
        return
    assert math.isfinite(value)


@fuzz(500)
@given(expression_text)
def test_expressions_build_casadi_or_raise_expression_error(text):
    import casadi as ca

    from generator.symbolic.designer import CASADI

    try:
        expr = expressions.parse(text)
    except ExpressionError:
        return
    x = ca.SX.sym("x", 3)
    env = {"x1": x[0], "x2": x[1], "x3": x[2], "a": ca.DM(3.0)}
    try:
        value = expressions.evaluate(expr, env, CASADI)
    except ExpressionError:
        return
    assert ca.SX(value).shape == (1, 1)


@pytest.mark.parametrize("text", ["1/0", "0**-1", "(-8)**(1/3)", "x1/(1 - 1)", "a/(a - a)"])
def test_constant_arithmetic_in_casadi_is_ieee_not_an_exception(text):
    """Found by the fuzzer: Python float arithmetic raised ZeroDivisionError, or turned complex
    (CasADi then raised NotImplementedError). Now the value is inf or nan, which the design's
    finiteness checks turn into a SpecError."""
    import casadi as ca

    from generator.symbolic.designer import CASADI

    x = ca.SX.sym("x", 1)
    env = {"x1": x[0], "a": ca.DM(2.0)}
    value = ca.SX(expressions.evaluate(expressions.parse(text), env, CASADI))
    assert not math.isfinite(float(ca.Function("f", [x], [value])(1.0)))


def test_a_field_dividing_by_zero_is_a_spec_error_naming_the_fields(tmp_path):
    text = (EXAMPLES / "rigid_body.toml").read_text().replace('"x1**2"]', '"1/(1 - 1)"]')
    path = tmp_path / "div.toml"
    path.write_text(text)
    with pytest.raises(SpecError, match=r"system\.fields: F\(x\) is not finite"):
        generator.design(generator.load_spec(path))
