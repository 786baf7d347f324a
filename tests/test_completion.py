"""``nhoa-gen completion bash|zsh|fish``: scripts written from the argparse parser; bash runs
the bash one and completes subcommands, options, choices and spec files."""
from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

import cli
from conftest import ROOT
from generator.targets import TARGETS


@pytest.fixture(scope="module")
def bash_script(tmp_path_factory):
    path = tmp_path_factory.mktemp("completion") / "nhoa-gen.bash"
    with open(path, "w") as file:
        proc = subprocess.run([sys.executable, "cli.py", "completion", "bash"], stdout=file,
                              cwd=ROOT)
    assert proc.returncode == 0
    return path


def complete(script, words: list[str], cwd) -> list[str]:
    """What bash offers for the last word of ``nhoa-gen WORDS`` (COMPREPLY, sorted)."""
    line = " ".join(["nhoa-gen", *words])
    program = (f"source {script}\n"
               f"COMP_WORDS=(nhoa-gen {' '.join(repr(w) for w in words)})\n"
               f"COMP_CWORD={len(words)}\nCOMP_LINE={line!r}\nCOMP_POINT={len(line)}\n"
               f"_nhoa_gen nhoa-gen {words[-1]!r} {(['nhoa-gen', *words])[-2]!r}\n"
               'printf "%s\\n" "${COMPREPLY[@]}"\n')
    proc = subprocess.run(["bash", "--norc", "--noprofile", "-c", program], cwd=cwd,
                          capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    return sorted(w for w in proc.stdout.splitlines() if w)


@pytest.mark.parametrize("words, offered", [
    (["ch"], ["check"]),
    (["s"], ["schema", "simulate", "sweep"]),
    (["simulate", "a.toml", "--back"], ["--backend"]),
    (["simulate", "a.toml", "--backend", ""], ["c", "casadi", "reference"]),
    (["generate", "a.toml", "--precision", "d"], ["double"]),
    (["cache", ""], ["clear", "info"]),
    (["completion", ""], ["bash", "fish", "zsh"]),
    (["run", "a.toml", "--an"], ["--animate"]),
    (["--ver"], ["--version"]),
])
def test_bash_completes_commands_options_and_choices(bash_script, tmp_path, words, offered):
    assert complete(bash_script, words, tmp_path) == offered


def test_bash_completes_the_targets_of_the_table(bash_script, tmp_path):
    assert complete(bash_script, ["target-test", "a.toml", "--target", ""], tmp_path) == \
        sorted(TARGETS)


def test_bash_offers_spec_files_and_directories(bash_script, tmp_path):
    (tmp_path / "unicycle.toml").write_text("")
    (tmp_path / "notes.txt").write_text("")
    (tmp_path / "specs").mkdir()
    assert complete(bash_script, ["check", ""], tmp_path) == ["specs", "unicycle.toml"]
    assert complete(bash_script, ["run", "u"], tmp_path) == ["unicycle.toml"]
    # an option's value is a file name: -o offers every file
    assert complete(bash_script, ["simulate", "unicycle.toml", "-o", "n"], tmp_path) == \
        ["notes.txt"]


def test_zsh_and_fish_scripts(capsys):
    assert cli.main(["completion", "zsh"]) == 0
    zsh = capsys.readouterr().out
    assert "bashcompinit" in zsh and "complete -F _nhoa_gen nhoa-gen" in zsh
    assert cli.main(["completion", "fish"]) == 0
    fish = capsys.readouterr().out
    assert "complete -c nhoa-gen -n __fish_use_subcommand -f -a check" in fish
    assert "-l backend -x -a 'c casadi reference'" in fish
    for shell, flag in (("zsh", "-n"), ("fish", "--no-execute")):
        if shutil.which(shell):         # a syntax check where the shell is installed
            text = zsh if shell == "zsh" else fish
            proc = subprocess.run([shell, flag], input=text, capture_output=True, text=True)
            assert proc.returncode == 0, proc.stderr
