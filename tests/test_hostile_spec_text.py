"""Hostile strings in every spec field that reaches a generated file (issue 13, Done when).

Hypothesis (derandomized, bounded) puts comment terminators, line breaks, ``#``, quotes,
backslashes, NUL, U+2028/U+2029/U+0085, trigraphs, make and Markdown syntax into one field at a
time and runs ``nhoa-gen generate``. A refused value: exit 2, one line naming the field (or the
file), nothing written. An accepted one: the package compiles, its objects define no symbol the
benign package does not (``nm``), its C sources give the same token sequence as the benign
package's once comments are stripped (after the compiler's own trigraph and line-splice
phases), the Makefile and CMakeLists.txt the same lines outside their comments, the README the
same lines but for those that carry the spec text, and manifest.json the value itself.
"""
from __future__ import annotations

import contextlib
import functools
import io
import json
import re
import subprocess
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, Phase, event, given, settings, strategies as st

import cli
from generator.codegen.escape import md_code, md_text

from test_spec_text import SMALL

PIECES = ["*/", "/*", "//", "\n", "\r\n", "\r", "#", '"', "'", "\\", "\\\n", "\x00", "\u2028",
          "\u2029", "\x85", "??/", "??=", "?" "?'", "$(shell touch pwned)", "$$", "`", "``",
          "<script>", "&amp;", "[a](b)", "![i](j)", " ", "\t", "\f", "\v", "\u202e", "%", "@",
          "*/ int pwn(void) { return 0; } /*", "\n#define plane_step pwn\n",
          "\nall:\n\ttouch pwned\n", "\\\nint pwn;"]
# Random characters that neither extend an identifier (a name with them appended is refused) nor
# are an operator (an expression with one may be legal, with a different tree).
OTHER = st.characters(categories=["Zs", "Zl", "Zp", "Cc", "Cf", "Co", "Po", "Ps", "Pe", "Pd",
                                  "Pi", "Pf", "Sm", "Sc", "Sk", "So"],
                      exclude_characters="+-*/%()[]{},.;:=<>!&|^~@_\xb7\u0387\u2118\u212e")
HOSTILE = st.lists(st.one_of(st.sampled_from(PIECES), OTHER), min_size=1, max_size=4).map("".join)

def toml_str(text: str) -> str:
    """``text`` as a TOML basic string (every character outside printable ASCII escaped)."""
    return '"' + "".join(c if " " <= c <= "~" and c not in '"\\' else
                         f"\\u{ord(c):04x}" if ord(c) < 0x10000 else f"\\U{ord(c):08x}"
                         for c in text) + '"'


# field: how the hostile string h enters the benign spec (SMALL, saved as s.toml). Expressions
# take it inside parentheses, where whitespace is legal, so an accepted one has the same tree.
FIELDS = {
    "description": lambda h: ('"A point in the plane"', toml_str("A point in the plane" + h)),
    "navigation.potential": lambda h: ('"c*(x - 1)**2 + c*y**2"',
                                       toml_str(f"(c*(x - 1)**2 {h}+ c*y**2)")),
    "navigation.workspace": lambda h: ('"9 - x**2 - y**2"', toml_str(f"(9 - x**2{h} - y**2)")),
    "navigation.obstacles[0]": lambda h: ('"(x + 1)**2 + y**2 - 0.25"',
                                          toml_str(f"((x + 1)**2 + y**2{h} - 0.25)")),
    "system.fields[1][1]": lambda h: ('["0", "1"]', f'["0", {toml_str(f"(1{h})")}]'),
    "parameters.c": lambda h: ('c = "1/2"', f'c = {toml_str(f"(1{h}/2)")}'),
    "simulation.x0[0]": lambda h: ("x0 = [-2, 0]", f'x0 = [{toml_str(f"(-2{h})")}, 0]'),
    "name": lambda h: ('name = "plane"', f'name = {toml_str("plane" + h)}'),
    "system.states[1]": lambda h: ('"x", "y"]', f'"x", {toml_str("y" + h)}]'),
    "parameters": lambda h: ('c = "1/2"', f'{toml_str("c" + h)} = "1/2"'),
    "file name": None,
}
C_TOKEN = re.compile(r"""[A-Za-z_]\w*|\.?\d(?:[eEpP][+-]|[\w.])*|"""
                     r""""(?:\\.|[^"\\\n])*"|'(?:\\.|[^'\\\n])*'|"""
                     r"""->|\+\+|--|<<=?|>>=?|[<>=!]=|&&|\|\||##|[-+*/%&|^]=|\.\.\.|\S""")
TRIGRAPHS = {"=": "#", "(": "[", "/": "\\", ")": "]", "'": "^", "<": "{", "!": "|", ">": "}",
             "-": "~"}


def c_tokens(source: str) -> list[str]:
    """The token sequence of a C file as the compiler sees it: trigraphs replaced, line splices
    joined, comments removed (string literals kept whole), a marker at each line end (so a
    preprocessor directive moved onto another line shows)."""
    text = re.sub(r"\?\?([=(/)'<!>-])", lambda m: TRIGRAPHS[m.group(1)], source)
    text = text.replace("\\\n", "")
    text = re.sub(r'"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'|//[^\n]*|/\*.*?\*/',
                  lambda m: m.group(0) if m.group(0)[0] in "\"'" else " ", text, flags=re.S)
    return [tok for line in text.split("\n") for tok in [*C_TOKEN.findall(line), "\\n"]]


def outside_comments(text: str) -> list[str]:
    """Makefile / CMakeLists.txt lines with their whole-line ``#`` comments blanked."""
    return ["#" if line.startswith("#") else line for line in text.split("\n")]


def generate(text: str, file_name: str, where: Path) -> tuple[int, str, Path]:
    spec, out = where / file_name, where / "out"
    spec.write_text(text, encoding="utf-8")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["generate", str(spec), "-o", str(out)])
    return code, err.getvalue(), out


def compile_symbols(package: Path) -> set[str]:
    """The symbols the package's C files define, compiled as the Makefile does (objects only)."""
    sources = sorted(p.name for p in package.glob("*.c"))
    subprocess.run(["cc", "-std=c99", "-O0", "-Wall", "-Werror", "-c", *sources], cwd=package,
                   check=True, capture_output=True)
    nm = subprocess.run(["nm", "--defined-only", "-P", *(s[:-2] + ".o" for s in sources)],
                        cwd=package, check=True, capture_output=True, text=True).stdout
    return {line.split()[0] for line in nm.splitlines() if line and not line.endswith(":")}


def read(package: Path) -> dict[str, str]:
    return {p.name: p.read_text(encoding="utf-8") for p in package.iterdir() if p.is_file()}


@functools.cache
def benign() -> tuple[dict[str, str], frozenset[str]]:
    """The package of the benign spec (SMALL as s.toml) and the symbols its objects define."""
    with tempfile.TemporaryDirectory() as tmp:
        code, err, out = generate(SMALL, "s.toml", Path(tmp))
        assert code == 0, err
        return read(out), frozenset(compile_symbols(out))


@settings(max_examples=150, derandomize=True, deadline=None, database=None,
          phases=[Phase.explicit, Phase.generate], suppress_health_check=[HealthCheck.too_slow])
@given(field=st.sampled_from(sorted(FIELDS)), h=HOSTILE)
def test_hostile_spec_text_is_refused_or_reaches_no_file_as_code(field, h):
    files0, symbols0 = benign()
    text, file_name = SMALL, "s.toml"
    if field == "file name":
        file_name = "s" + h.replace("/", "_").replace("\x00", "_") + ".toml"
    else:
        old, new = FIELDS[field](h)
        assert SMALL.count(old) == 1
        text = SMALL.replace(old, new)
    with tempfile.TemporaryDirectory() as tmp:
        code, err, out = generate(text, file_name, Path(tmp))
        event(f"{field}: {'refused' if code else 'accepted'}")
        if code != 0:
            assert code == 2 and len(err.strip().splitlines()) == 1, (field, h, err)
            assert (f": {field}" in err) if field != "file name" else "file name" in err, err
            assert not out.exists()
            return
        assert field in ("description", "file name") or not h.strip(" \t\n\r\f\v\\"), (field, h)
        files = read(out)
        assert sorted(files) == sorted(files0)
        # the spec's sha256 (a string literal of the header) differs with the spec: the same hash
        sha, sha0 = (json.loads(f["manifest.json"])["spec_sha256"] for f in (files, files0))
        for name, body in files.items():
            if name.endswith((".c", ".h")):
                assert c_tokens(body.replace(sha, "SHA")) == c_tokens(
                    files0[name].replace(sha0, "SHA")), (name, field, h)
            elif name in ("Makefile", "CMakeLists.txt"):
                assert outside_comments(body) == outside_comments(files0[name]), (name, h)
                assert not any(line.endswith("\\") for line in body.split("\n")), (name, h)
        readme, readme0 = files["README.md"].split("\n"), files0["README.md"].split("\n")
        assert len(readme) == len(readme0), h
        carriers = {i for i, line in enumerate(readme0) if any(
            text in line for text in ("A point in the plane", "s.toml", "c \\* y", sha0))}
        assert {i for i, (a, b) in enumerate(zip(readme, readme0)) if a != b} <= carriers
        manifest = json.loads(files["manifest.json"])
        if field == "description":
            assert manifest["description"] == "A point in the plane" + h
            assert md_text("A point in the plane" + h) in files["README.md"]
        if field == "file name":
            assert manifest["spec_file"] == file_name
            assert md_code(file_name) in files["README.md"]
        assert compile_symbols(out) <= symbols0, (field, h)


def test_the_token_comparison_sees_an_injection():
    """The comparison above can fail: a comment terminator, a line splice and a trigraph that
    splices, each put into a comment of the benign plane.c, change its token sequence."""
    files0, _ = benign()
    body = files0["plane.c"]
    head = body.split("\n#include <math.h>")[0]
    assert head.rsplit("\n", 1)[1].startswith("// ")          # a // comment before the include
    hacked = [body.replace("/* F(x), row-major", "/* */ int pwn; /* F(x), row-major", 1),
              body.replace(head, head + " \\", 1), body.replace(head, head + " ??/", 1)]
    for text in hacked:
        assert text != body and c_tokens(text) != c_tokens(body)
