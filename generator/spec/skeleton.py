"""The commented spec skeleton of ``nhoa-gen init NAME``: a unicycle around one obstacle.

Every section and key of the reader's table (:data:`generator.spec.reader.SECTIONS`) appears,
in its order and with its help text: the required ones with the unicycle's values, the optional
ones commented out, either with the reader's default (``(default)``) or with a value that fits
the unicycle (``(example)``), and the potential kinds' keys of the registry.
"""
from __future__ import annotations

import math
from typing import Any

from . import potentials
from .reader import SECTIONS, Key

DESCRIPTION = "A unicycle in the plane, around one obstacle"
# The unicycle: x' = cos(theta) u1, y' = sin(theta) u1, theta' = u2; [f1, f2] = (sin, -cos, 0)
# makes F invertible everywhere. The workspace bounds theta too, so that the free space is
# bounded (it is sampled for the rank condition). From x0 the run reaches the target.
VALUES: dict[str, dict[str, Any]] = {
    "system": {"states": ["x", "y", "theta"],
               "fields": [["cos(theta)", "sin(theta)", "0"], ["0", "0", "1"]]},
    "navigation": {"target": [2, 0, 0], "workspace": "16 - x**2 - y**2 - theta**2",
                   "obstacles": ["x**2 + (y + 0.6)**2 - 0.25"]},
    "control": {"epsilon": 0.2, "gamma": 0.5},
    "simulation": {"x0": [-2, 0, 0]},
}
EXAMPLES: dict[str, dict[str, Any]] = {      # the optional keys without a default
    "parameters": {"radius": 0.5},
    "brackets": {"S1": [1, 2], "S2": [{"pair": [1, 2], "K": 1}], "S3": []},
    "navigation": {"bounds": [[-4, 4], [-4, 4], [-4, 4]], "waypoints": [[0, 1.5, 0]]},
    "control": {"u_max": 50},
    "simulation": {"duration": 200},
}
HEADER = """\
# A nhoa-gen spec (Grushkovskaya & Zuyev's obstacle-avoiding oscillating feedback).
# `nhoa-gen check FILE` derives the design, `nhoa-gen run FILE` does everything. Expressions
# use the states, [parameters], + - * / ** ^, pi, e and the functions of the README. The
# equation labels (eq. Sigma, eq. p_nav, ...) are those of docs/paper-notes.md; the format is
# described by docs/spec.schema.json (`nhoa-gen schema`). A key commented out with "(default)"
# shows the value used when it is left out, one with "(example)" an optional key in use.
"""


_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
            "\r": "\\r"}


def _basic_string(text: str) -> str:
    """``text`` as a TOML basic string: quotes, backslashes and control characters escaped."""
    def escaped(c: str) -> str:
        if c in _ESCAPES:
            return _ESCAPES[c]
        if c.isprintable():
            return c
        return f"\\u{ord(c):04x}" if ord(c) <= 0xFFFF else f"\\U{ord(c):08x}"
    return '"' + "".join(escaped(c) for c in text) + '"'


def toml_value(value: Any) -> str:
    """``value`` (numbers, strings, arrays, inline tables) as TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return _basic_string(value)
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    return "[" + ", ".join(toml_value(v) for v in value) + "]"


def _lines(key: Key, values: dict[str, Any], examples: dict[str, Any]) -> list[str]:
    """The key's help as a comment, then the key: set, or commented out with its default or an
    example."""
    if key.name in values:
        return [f"# {key.help}", f"{key.name} = {toml_value(values[key.name])}"]
    if key.name in examples:
        return [f"# {key.help}", f"# {key.name} = {toml_value(examples[key.name])}    # (example)"]
    if key.default is not None:
        return [f"# {key.help}", f"# {key.name} = {toml_value(key.default)}    # (default)"]
    raise AssertionError(f"{key.name}: no value for the skeleton")   # pragma: no cover


def skeleton(name: str) -> str:
    """The spec text of model ``name`` (a valid C identifier: the caller checked it)."""
    values = VALUES | {"": {"name": name, "description": DESCRIPTION}}
    out = [HEADER]
    for section in SECTIONS:
        own, examples = values.get(section.name, {}), EXAMPLES.get(section.name, {})
        if section.name:
            header = f"[{section.name}]"
            out += [f"# {section.help}",
                    header if section.required else f"# {header}    # (example)"]
        if section.free is not None:
            out += [f"# {k} = {toml_value(v)}    # (example)" for k, v in examples.items()]
        out += [line for key in section.keys for line in _lines(key, own, examples)]
        if section.name == "navigation":
            out += [line for kind in potentials.KINDS.values() for key in sorted(kind.keys)
                    for line in (f"# selects the {kind.name!r} potential instead of eq. p_nav",
                                 f"# {key} = ...")]
        out.append("")
    return "\n".join(out)
