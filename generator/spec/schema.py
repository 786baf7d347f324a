"""The JSON Schema (draft 2020-12) of the spec format, written from the reader's key table.

Editors that read JSON Schema for TOML (taplo, Even Better TOML) complete and check spec files
with it; ``nhoa-gen schema`` prints it and docs/spec.schema.json is the committed copy. The
reader checks more than the schema can say (the lengths n and m, the free space, expressions);
the schema refuses nothing the reader accepts.
"""
from __future__ import annotations

from typing import Any

from . import potentials
from .reader import IDENTIFIER, SECTIONS, Key, Section, keys_of

DIALECT = "https://json-schema.org/draft/2020-12/schema"


def _key(key: Key) -> dict[str, Any]:
    out = dict(key.schema)
    out["description"] = key.help if "description" not in out else \
        f"{key.help} ({out['description']})"
    if key.default is not None:
        out["default"] = key.default
    return out


def _potential_keys() -> dict[str, dict[str, Any]]:
    """The [navigation] keys of the potential kinds (their values are validated by the kind)."""
    return {key: {"description": f"selects the {kind.name!r} potential instead of eq. p_nav "
                                 f"(generator/spec/potentials.py validates it)"}
            for kind in potentials.KINDS.values() for key in sorted(kind.keys)}


def _object(section: Section) -> dict[str, Any]:
    properties = {key.name: _key(key) for key in section.keys}
    if section.name == "navigation":
        properties |= _potential_keys()
    assert set(properties) == keys_of(section.name) - {s.name for s in SECTIONS[1:]}
    out: dict[str, Any] = {"type": "object", "description": section.help,
                           "properties": properties, "additionalProperties": False}
    required = [key.name for key in section.keys if key.required]
    if required:
        out["required"] = required
    return out


def json_schema() -> dict[str, Any]:
    """The spec format as a JSON Schema: every section and key of the reader's table."""
    top, *tables = SECTIONS
    out = _object(top)
    for section in tables:
        if section.free is not None:
            out["properties"][section.name] = {
                "type": "object", "description": section.help,
                "propertyNames": {"pattern": IDENTIFIER},
                "additionalProperties": section.free}
        else:
            out["properties"][section.name] = _object(section)
    out["required"] = out.get("required", []) + [s.name for s in tables if s.required]
    return {"$schema": DIALECT, "title": "nhoa-gen spec",
            **out, "description": "A system spec of nhoa-gen (TOML): nhoa-gen init writes one."}
