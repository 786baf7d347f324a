"""Spec text in generated files: the escaping filters of the template environment.

Every text of the spec a template prints (the description, the spec's file name, a potential
printed from its tree) goes through one of these filters, for the language of the file it lands
in; the environment refuses a spec text printed without one (:class:`SpecText`). Names (the
model, states, parameters) are checked C identifiers and print as they are.
"""
from __future__ import annotations

import re
from typing import Any


class SpecText(str):
    """Text from the spec (the description, the file name, a printed expression) as the
    templates see it: printable only through an escaping filter."""


#: Manifest fields that hold spec text.
SPEC_TEXT_FIELDS = ("description", "spec_file", "potential_kind")


def _printable(text: str, backslash: bool = True, unicode: bool = False) -> str:
    """``text`` as printable ASCII (with ``unicode``: printable characters): every other
    character (line breaks, NUL, U+2028, U+202E, ...) and, with ``backslash``, the backslash
    itself become ``\\xNN``/``\\uNNNN``/``\\UNNNNNNNN``, so the result has no line break and never
    ends in a backslash (no line splice)."""
    out = []
    for c in text:
        code = ord(c)
        if (" " <= c <= "~" or unicode and c.isprintable()) and (c != "\\" or not backslash):
            out.append(c)
        elif code < 0x100:
            out.append(f"\\x{code:02x}")
        elif code < 0x10000:
            out.append(f"\\u{code:04x}")
        else:
            out.append(f"\\U{code:08x}")
    return "".join(out)


def c_comment(text: str) -> str:
    """``text`` inside a C comment (``//`` or ``/* */``): printable ASCII on one line, a
    backslash only as the start of an escape, and a space breaks every ``*/``, ``/*`` and ``??``
    (a trigraph: ``??/`` is a backslash)."""
    out = _printable(text)
    for pattern, repl in ((r"\*(?=/)", "* "), (r"/(?=\*)", "/ "), (r"\?(?=\?)", "? ")):
        out = re.sub(pattern, repl, out)
    return out


def hash_comment(text: str) -> str:
    """``text`` inside a ``#`` line comment of the Makefile or CMakeLists.txt: printable ASCII on
    one line that never ends in a backslash (make continues a comment after backslash-newline)."""
    return _printable(text)


_MD_SPECIAL = re.compile(r"([\\`*\[\]<>&#|~!])")


def md_text(text: str) -> str:
    """``text`` in Markdown prose: one line (line breaks become spaces, other non-printable
    characters escapes) with every character that starts markup or HTML backslash-escaped."""
    spaced = re.sub(r"[\r\n\t\v\f\x1c-\x1e\x85\u2028\u2029]", " ", text)
    return _printable(_MD_SPECIAL.sub(r"\\\1", spaced), backslash=False, unicode=True)


def md_code(text: str) -> str:
    """``text`` as a Markdown code span: fenced by more backticks than any run inside it."""
    inner = _printable(text, backslash=False, unicode=True)
    fence = "`" * (1 + max((len(run) for run in re.findall(r"`+", inner)), default=0))
    pad = " " if inner.startswith("`") or inner.endswith("`") else ""
    return f"{fence}{pad}{inner}{pad}{fence}"


def refuse_raw_spec_text(value: Any) -> Any:
    """The environment's ``finalize``: a spec text printed without an escaping filter is a bug."""
    if isinstance(value, SpecText):
        raise TypeError(f"spec text {value[:40]!r} printed without an escaping filter")
    return value


FILTERS = {"c_comment": c_comment, "hash_comment": hash_comment, "md_text": md_text,
           "md_code": md_code}
