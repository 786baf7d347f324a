"""Spec text never reaches a generated file as code (issue 13, items 1, 2 and 7).

Expressions are printed from their parsed tree, every other spec text (the description, the spec's
file name) is escaped for the language of the file it lands in, a ``#`` in an expression and a
non-printable character in the file name are refused, and model names whose macros would collide
with the system headers' are refused up front. Each bad input: exit 2, one line naming the field.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

import cli
import generator
from generator.codegen import package as codegen
from generator.codegen.backend import C, Backend
from generator.codegen.escape import c_comment, hash_comment, md_code, md_text

# A fully actuated system in the plane with a custom potential: designed in a fraction of a second.
SMALL = """name = "plane"
description = "A point in the plane"

[parameters]
c = "1/2"

[system]
states = ["x", "y"]
fields = [["1", "0"], ["0", "1"]]

[brackets]
S1 = [1, 2]

[navigation]
target = [1, 0]
workspace = "9 - x**2 - y**2"
obstacles = ["(x + 1)**2 + y**2 - 0.25"]
potential = "c*(x - 1)**2 + c*y**2"

[control]
epsilon = 0.5
gamma = 0.5
substeps = 10

[simulation]
x0 = [-2, 0]
duration = 5
"""

INJECTION = ('x**2 + y**2 # */ int system(const char *); __attribute__((constructor)) static void '
             'pwn(void) { system(\\"echo INJECTED > pwned.txt\\"); } /*')


def run_cli(tmp_path: Path, capsys, text: str, file_name: str = "s.toml") -> tuple[int, str, Path]:
    spec = tmp_path / file_name
    spec.write_text(text)
    out = tmp_path / "out"
    code = cli.main(["generate", str(spec), "-o", str(out)])
    return code, capsys.readouterr().err, out


def assert_refused(code: int, err: str, out: Path, field: str) -> None:
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert f": {field}: " in err, err
    assert not out.exists()


def test_the_issues_injection_is_refused_naming_the_field(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text = SMALL.replace('potential = "c*(x - 1)**2 + c*y**2"', f'potential = "{INJECTION}"')
    code, err, out = run_cli(tmp_path, capsys, text)
    assert_refused(code, err, out, "navigation.potential")
    assert "'#'" in err
    assert not (tmp_path / "pwned.txt").exists()


# every spec field that holds an expression or a constant expression, with the text to replace
EXPRESSION_FIELDS = [
    ("system.fields[0][0]", 'fields = [["1", "0"]', 'fields = [["1 # */", "0"]'),
    ("navigation.workspace", 'workspace = "9 - x**2 - y**2"', 'workspace = "9 - x**2 - y**2 #"'),
    ("navigation.obstacles[0]", '"(x + 1)**2 + y**2 - 0.25"', '"(x + 1)**2 + y**2 - 0.25 #x"'),
    ("navigation.potential", 'potential = "c*(x - 1)**2 + c*y**2"', 'potential = "x**2 #*/"'),
    ("parameters.c", 'c = "1/2"', 'c = "1/2 # half"'),
    ("navigation.target[0]", "target = [1, 0]", 'target = ["1 #", 0]'),
    ("simulation.x0[1]", "x0 = [-2, 0]", 'x0 = [-2, "0 # zero"]'),
]


@pytest.mark.parametrize("field, old, new", EXPRESSION_FIELDS,
                         ids=[f[0] for f in EXPRESSION_FIELDS])
def test_a_hash_in_any_expression_is_refused(tmp_path, capsys, field, old, new):
    assert SMALL.count(old) == 1
    code, err, out = run_cli(tmp_path, capsys, SMALL.replace(old, new))
    assert_refused(code, err, out, field)


@pytest.mark.parametrize("file_name", ["a\nint pwn;\n.toml", "a\rb.toml", "a\u2028b.toml",
                                       "a\x85b.toml", "a\x1bb.toml"])
def test_a_spec_file_name_with_a_non_printable_character_is_refused(tmp_path, capsys, file_name):
    code, err, out = run_cli(tmp_path, capsys, SMALL, file_name)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "file name" in err, err
    assert not out.exists()


@pytest.mark.parametrize("name", ["x", "r", "w", "f", "X", "dbl", "pymacconfig", "py_release_level",
                                  "have_stdio"])
def test_names_whose_macros_collide_with_system_headers_are_refused(tmp_path, capsys, name):
    code, err, out = run_cli(tmp_path, capsys, SMALL.replace('name = "plane"', f'name = "{name}"'))
    assert_refused(code, err, out, "name")


def test_expressions_reach_the_package_printed_from_the_tree(tmp_path):
    text = SMALL.replace('"c*(x - 1)**2 + c*y**2"', '"c*(x-1)^2  +\tc*y**2"')
    path = tmp_path / "s.toml"
    path.write_text(text)
    files = codegen.render(generator.design(generator.load_spec(path)))
    canonical = "c * (x - 1) ** 2 + c * y ** 2"
    assert (f"grad P(x) of the custom potential {canonical} (xstar not read: this potential does "
            "not move with the target). ") in files["plane.c"]
    assert f"the custom potential {md_text(canonical)}, " in files["README.md"]
    for name, body in files.items():
        assert "(x-1)^2" not in body and "\t" not in body.replace("\n\t", "\n"), name


HOSTILE = "*/ int pwn; /* // \\\n#x ??/\n$(shell id) `a` <b>&amp; [l](u) \u2028\x85\x00\u202e"


def test_description_and_file_name_are_escaped_for_each_language(tmp_path):
    path = tmp_path / "a*b ??= `$(id)` #1 \\.toml"
    path.write_text(SMALL.replace('"A point in the plane"', json.dumps(HOSTILE)))
    spec = generator.load_spec(path)
    assert spec.description == HOSTILE
    files = codegen.render(generator.design(spec))
    for name, body in files.items():
        if name.endswith((".c", ".h")):
            comments = re.findall(r"/\*.*?\*/|//[^\n]*", body, flags=re.S)
            assert all("??" not in c and not c.endswith("\\") for c in comments), name
            assert "pwn" not in body, name
        assert "\x00" not in body and "\u2028" not in body and "\x85" not in body, name
    readme = files["README.md"]
    assert "<b>" not in readme and "\\<b\\>" in readme and md_text(HOSTILE) in readme
    assert files["README.md"].count("\n") == codegen.render(
        generator.design(generator.load_spec(_benign(tmp_path)))).get("README.md").count("\n")


def _benign(tmp_path: Path) -> Path:
    path = tmp_path / "benign.toml"
    path.write_text(SMALL)
    return path


@pytest.mark.parametrize("text", [HOSTILE, "*/", "/*", "a\\", "??/", "?\\?", "x\ny", "\u2029",
                                  "\x00", "a**/b", "//"])
def test_the_comment_filters_leave_no_way_out_of_a_comment(text):
    c = c_comment(text)
    assert c.isprintable() and c.isascii()
    assert "*/" not in c and "/*" not in c and "??" not in c and not c.endswith("\\")
    assert "\\\n" not in c
    h = hash_comment(text)
    assert h.isprintable() and h.isascii() and not h.endswith("\\")


@pytest.mark.parametrize("text", ["a`b", "``", "x ` y", "plain"])
def test_md_code_spans_cannot_be_closed_early(text):
    span = md_code(text)
    fence = re.match(r"`+", span).group(0)
    inner = span[len(fence):-len(fence)]
    assert span.endswith(fence) and fence not in inner.strip()
    assert inner.strip() == text


def test_a_build_failure_is_one_line_and_exit_1(tmp_path, capfd, monkeypatch):
    from generator.runtime import bindings
    monkeypatch.setattr(bindings, "CFLAGS", [*bindings.CFLAGS, "-include", "no_such_header_q.h"])
    spec = tmp_path / "s.toml"
    spec.write_text(SMALL.replace('"A point in the plane"', '"a build that fails"'))
    code = cli.main(["simulate", str(spec), "--duration", "1"])
    err = capfd.readouterr().err
    ours = [line for line in err.splitlines() if line.startswith("nhoa-gen")]
    assert code == 1 and "Traceback" not in err, err
    assert len(ours) == 1 and "cannot build" in ours[0] and "plane" in ours[0], err


def test_a_template_that_prints_spec_text_raw_is_refused(tmp_path, monkeypatch):
    """The environment's guard: a template printing the description without a filter fails."""
    templates = tmp_path / "c"
    shutil.copytree(C.template_dir(), templates)
    readme = templates / "README.md.j2"
    text = readme.read_text()
    assert text.count("{{ m.description | md_text }}") == 1
    readme.write_text(text.replace("{{ m.description | md_text }}", "{{ m.description }}"))
    monkeypatch.setattr(Backend, "template_dir", lambda self: templates)
    design = generator.design(generator.load_spec(_benign(tmp_path)))
    with pytest.raises(TypeError, match="printed without an escaping filter"):
        codegen.render(design)
