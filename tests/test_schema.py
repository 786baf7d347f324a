"""The JSON Schema of the spec format: written from the reader's key table, printed by
``nhoa-gen schema``, committed as docs/spec.schema.json, and true to every example and to the
reader (the keys it accepts, the values it refuses)."""
from __future__ import annotations

import json
import tomllib

import jsonschema
import pytest

import cli
import generator
from conftest import EXAMPLES, ROOT

COMMITTED = ROOT / "docs" / "spec.schema.json"
BASE = (EXAMPLES / "rigid_body.toml").read_text()


@pytest.fixture(scope="module")
def schema():
    from generator.spec.schema import json_schema
    return json_schema()


def validator(schema):
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_the_command_prints_the_committed_schema(capsys):
    assert cli.main(["schema"]) == 0
    printed = capsys.readouterr().out
    assert json.loads(printed) == json.loads(COMMITTED.read_text()), (
        "docs/spec.schema.json is stale: nhoa-gen schema > docs/spec.schema.json")
    assert printed == COMMITTED.read_text()


@pytest.mark.parametrize("example", sorted(p.name for p in EXAMPLES.glob("*.toml")))
def test_every_example_is_valid(schema, example):
    doc = tomllib.loads((EXAMPLES / example).read_text())
    errors = [e.message for e in validator(schema).iter_errors(doc)]
    assert errors == []


# (text replaced, replacement): specs the reader refuses; the schema must refuse them too
REFUSED = [
    ("epsilon = 0.5", "epsilom = 0.5"),                   # unknown key
    ("[simulation]", "[simulaton]"),                      # unknown section
    ("epsilon = 0.5", 'epsilon = "0.5"'),                 # a string for a number
    ("epsilon = 0.5", "epsilon = 1e9"),                   # out of range
    ("substeps = 100", "substeps = 0"),
    ("substeps = 100", "substeps = 2.5"),
    ("gamma = 0.5", 'gamma = 0.5\nsafeguard = "bogus"'),  # not a choice
    ('name = "rigid_body"', 'name = "rigid body"'),       # not an identifier
    ('name = "rigid_body"\n', ""),                         # a required key
    ('states = ["x1", "x2", "x3"]', 'states = ["x1", "x1", "x3"]'),
    ("S1 = [1, 2]", "S1 = [0, 2]"),                       # inputs are 1-based
    ("triple = [1, 2, 1], K = [1, 3]", "triple = [1, 2, 1], K = 3"),
    ("triple = [1, 2, 1], K = [1, 3]", "triple = [1, 2, 1], K = [3, 3]"),
    ("S2 = []", "S2 = [[2, 2]]"),
    ("triple = [1, 2, 1]", "tripel = [1, 2, 1]"),
    ("kappa = 2 ", "kappa = -2 "),
    ("kappa = 2 ", 'kappa = 2\nwaypoints = "some"'),
]


@pytest.mark.parametrize("old, new", REFUSED)
def test_what_the_reader_refuses_the_schema_refuses(schema, tmp_path, old, new):
    assert old in BASE
    text = BASE.replace(old, new, 1)
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(generator.SpecError):
        generator.load_spec(path)
    assert list(validator(schema).iter_errors(tomllib.loads(text))), new


def test_the_schema_has_exactly_the_keys_the_reader_accepts(schema, tmp_path):
    """Each key of the schema, added with a value of the wrong kind, fails in the reader for
    its value, not as an unknown key; the reader's own key check agrees with the schema."""
    sections = {name: set(sub.get("properties", {})) for name, sub in
                schema["properties"].items() if sub.get("type") == "object"}
    assert "potential" in sections["navigation"]          # the potential kinds' keys too
    assert "epsilon" in sections["control"] and "x0" in sections["simulation"]
    doc = tomllib.loads(BASE)
    for section, keys in sections.items():
        for key in sorted(keys):
            text = BASE if section in doc else BASE + f"\n[{section}]\n"
            text = text.replace(f"[{section}]\n", f"[{section}]\n{key} = {{ zz = 1 }}\n", 1)
            if key in doc.get(section, {}):
                continue                                   # a duplicate key is a TOML error
            path = tmp_path / "k.toml"
            path.write_text(text)
            with pytest.raises(generator.SpecError) as exc:
                generator.load_spec(path)
            assert "unknown key" not in str(exc.value) or ".zz:" in str(exc.value), (
                section, key, str(exc.value))
    for key in set(schema["properties"]) - set(sections):
        assert key in ("name", "description")
