"""A misspelt key, section, name or choice: one line, exit 2, the closest valid one suggested."""
from __future__ import annotations

import pytest

import cli
from conftest import EXAMPLES

BASE = (EXAMPLES / "rigid_body.toml").read_text()

# (id, text to replace, replacement, the end of the one-line message)
CASES = [
    ("control-key", "epsilon = 0.5", "epsilom = 0.5",
     "control.epsilom: unknown key (did you mean control.epsilon?)"),
    ("navigation-key", "kappa = 2 ", "kapa = 2 ",
     "navigation.kapa: unknown key (did you mean navigation.kappa?)"),
    ("section", "[simulation]", "[simulaton]",
     "simulaton: unknown key (did you mean simulation?)"),
    ("top-key", 'description = "', 'descripton = "',
     "descripton: unknown key (did you mean description?)"),
    ("key-in-the-wrong-section", "kappa = 2 ", "kappa = 2\ngamma = 0.5 ",
     "navigation.gamma: unknown key (did you mean control.gamma?)"),
    ("bracket-entry-key", "triple = [1, 2, 1]", "tripel = [1, 2, 1]",
     "brackets.S3[0].tripel: unknown key (did you mean brackets.S3[0].triple?)"),
    ("state-name", '["0", "1", "x1**2"]', '["0", "1", "xx1**2"]',
     "system.fields[1][2]: unknown name 'xx1' (did you mean 'x1'?)"),
    ("parameter-name", '["0", "1", "x1**2"]', '["0", "1", "mas*x1**2"]',
     "system.fields[1][2]: unknown name 'mas' (did you mean 'mass'?)"),
    ("name-in-a-constant", "target = [0, 0, 3]", 'target = [0, 0, "3*mas"]',
     "navigation.target[2]: unknown name 'mas' (did you mean 'mass'?)"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_a_misspelling_names_the_closest_valid_one(case, tmp_path, capsys):
    _, old, new, message = case
    assert old in BASE
    text = BASE.replace(old, new, 1).replace("[system]", "[parameters]\nmass = 1\n\n[system]")
    path = tmp_path / "rigid.toml"
    path.write_text(text)
    assert cli.main(["check", str(path)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].endswith(f"{path}: {message}"), lines[0]


def test_nothing_close_lists_the_valid_keys(tmp_path, capsys):
    path = tmp_path / "rigid.toml"
    path.write_text(BASE.replace("epsilon = 0.5", "epsilon = 0.5\nzzzz = 1"))
    assert cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "control.zzzz: unknown key (expected one of [" in err and "did you mean" not in err


@pytest.mark.parametrize("argv, words, wanted", [
    (["chek", "x.toml"], "invalid choice: 'chek' (choose from", "check"),
    (["generate", str(EXAMPLES / "rigid_body.toml"), "--precision", "doubel"],
     "argument --precision: invalid choice: 'doubel'", "double"),
    (["cache", "clera"], "invalid choice: 'clera'", "clear"),
])
def test_a_misspelt_choice_suggests_the_closest(argv, words, wanted, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], lines
    assert lines[0].endswith(f"(did you mean {wanted!r}?)"), lines[0]


def test_suggest_is_difflib_closest_and_none_when_far():
    from generator.spec.suggest import closest
    assert closest("epsilom", ["gamma", "epsilon", "substeps"]) == "epsilon"
    assert closest("zzzz", ["gamma", "epsilon"]) is None


def test_a_misspelt_option_suggests_the_closest_of_its_command(capsys):
    spec = str(EXAMPLES / "rigid_body.toml")
    with pytest.raises(SystemExit) as exc:
        cli.main(["simulate", spec, "--epss", "0.1"])
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == ["nhoa-gen: error: unrecognized arguments: --epss 0.1 (did you mean "
                     "'--eps'?)"], lines
    with pytest.raises(SystemExit):
        cli.main(["generate", spec, "--froce"])          # generate's options, not simulate's
    assert capsys.readouterr().err.strip().endswith("(did you mean '--force'?)")
