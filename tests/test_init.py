"""``nhoa-gen init NAME``: a commented spec skeleton that passes check and the schema, lists
every key of the format, and refuses to overwrite or to take a name that is no C identifier."""
from __future__ import annotations

import dataclasses
import json
import re
import tomllib

import jsonschema
import pytest

import cli
import generator
from generator.spec.reader import SECTIONS


@pytest.fixture
def skeleton(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["init", "unicycle"]) == 0
    return tmp_path / "unicycle.toml"


def test_the_skeleton_passes_check_and_the_schema(skeleton, capsys):
    text = skeleton.read_text()
    assert 'name = "unicycle"' in text
    assert sum(line.lstrip().startswith("#") for line in text.splitlines()) >= 20
    capsys.readouterr()
    assert cli.main(["check", str(skeleton)]) == 0
    assert "rank condition holds" in capsys.readouterr().out
    from generator.spec.schema import json_schema
    jsonschema.Draft202012Validator(json_schema()).validate(tomllib.loads(text))


def test_the_skeleton_reaches_its_target(skeleton, capsys):
    capsys.readouterr()
    assert cli.main(["simulate", str(skeleton), "--duration", "200", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["final_distance"] < 1e-3, result


def test_every_key_of_the_format_is_in_the_skeleton(skeleton):
    text = skeleton.read_text()
    for section in SECTIONS:
        if section.name:
            assert re.search(rf"^(# )?\[{section.name}\]", text, re.M), section.name
        for key in section.keys:
            assert re.search(rf"^(# )?{key.name} = ", text, re.M), key.name
    assert re.search(r"^# potential = ", text, re.M)      # the potential kinds' keys


def uncomment(text: str, marker: str) -> str:
    return "\n".join(line[2:] if line.startswith("# ") and line.endswith(marker) else line
                     for line in text.splitlines())


def test_the_defaults_it_shows_are_the_readers(skeleton, tmp_path):
    """Uncommenting every key shown with its default changes nothing the reader reads."""
    plain = generator.load_spec(skeleton)
    text = uncomment(skeleton.read_text(), "(default)")
    assert text != skeleton.read_text()
    changed = tmp_path / "defaults.toml"
    changed.write_text(text)
    spec = generator.load_spec(changed)
    assert dataclasses.replace(spec, path=plain.path, sha256=plain.sha256) == plain


def test_its_examples_are_valid_too(skeleton, tmp_path, capsys):
    """Uncommenting every optional key shown with an example still passes check."""
    text = uncomment(uncomment(skeleton.read_text(), "(default)"), "(example)")
    changed = tmp_path / "examples.toml"
    changed.write_text(text)
    spec = generator.load_spec(changed)
    assert spec.bounds is not None and spec.waypoints.points and spec.given
    assert cli.main(["check", str(changed)]) == 0


def test_it_refuses_to_overwrite_without_force(skeleton, capsys):
    skeleton.write_text("mine")
    assert cli.main(["init", "unicycle"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unicycle.toml: exists; use --force to overwrite it" in err[0], err
    assert skeleton.read_text() == "mine"
    assert cli.main(["init", "unicycle", "--force"]) == 0
    assert skeleton.read_text().startswith("#")


@pytest.mark.parametrize("name, words", [
    ("int", "'int' is a C keyword"),
    ("my model", "'my model' is not a C identifier"),
    ("math", "'math' names a C standard header"),
    ("_x", "'_x' may not start with '_'"),
])
def test_a_bad_name_writes_nothing(name, words, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["init", name]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"init: NAME: {words}" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_output_names_the_file(tmp_path, capsys):
    target = tmp_path / "specs" / "car.toml"
    assert cli.main(["init", "car", "-o", str(target)]) == 2     # a missing directory
    assert "-o: directory" in capsys.readouterr().err
    target.parent.mkdir()
    assert cli.main(["init", "car", "-o", str(target)]) == 0
    assert generator.load_spec(target).name == "car"


@pytest.mark.parametrize("text", ['plain', 'a "quoted" \\ back', "tab\tnew\nline\x00\x7f",
                                  "é ☃ \U0001f600", "\u2028"])
def test_skeleton_strings_are_toml_basic_strings(text):
    """The skeleton writes strings as TOML basic strings that read back as the same text."""
    import tomllib

    from generator.spec.skeleton import toml_value
    assert tomllib.loads(f"k = {toml_value(text)}\n")["k"] == text
