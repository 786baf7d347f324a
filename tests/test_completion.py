"""``nhoa-gen completion bash|zsh|fish``: scripts written from the argparse parser; bash runs
the bash one and completes subcommands, options, choices and spec files."""
from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

import cli
from conftest import ROOT, missing_tool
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
    (["--vers"], ["--version"]),
    (["--ver"], ["--verbose", "--version"]),
    (["sweep", "a.toml", "--qu"], ["--quiet"]),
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


def test_zsh_completes_through_bashcompinit(tmp_path, capsys):
    """zsh runs the bash function as bashcompinit does (emulate sh: arrays from 0)."""
    if shutil.which("zsh") is None:
        missing_tool("zsh is not installed (apt-get install zsh)")
    assert cli.main(["completion", "zsh"]) == 0
    script = tmp_path / "nhoa-gen.zsh"
    script.write_text(capsys.readouterr().out)
    (tmp_path / "a.toml").write_text("")
    program = (f"source {script}\nemulate -L sh\nsetopt kshglob noshglob braceexpand\n"
               "COMP_WORDS=(nhoa-gen simulate a.toml --backend ''); COMP_CWORD=4; _nhoa_gen\n"
               'printf "%s\\n" "${COMPREPLY[@]}"\n'
               "COMP_WORDS=(nhoa-gen check ''); COMP_CWORD=2; _nhoa_gen\n"
               'printf "%s\\n" "${COMPREPLY[@]}"\n')
    proc = subprocess.run(["zsh", "-f", "-c", program], cwd=tmp_path, capture_output=True,
                          text=True, env={"HOME": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["c", "casadi", "reference", "a.toml"]


def test_fish_completes(tmp_path, capsys):
    if shutil.which("fish") is None:
        missing_tool("fish is not installed (apt-get install fish)")
    assert cli.main(["completion", "fish"]) == 0
    script = tmp_path / "nhoa-gen.fish"
    script.write_text(capsys.readouterr().out)
    program = (f"source {script}; complete -C 'nhoa-gen sim'; "
               "complete -C 'nhoa-gen simulate a.toml --backend '; complete -C 'nhoa-gen cache '")
    proc = subprocess.run(["fish", "--no-config", "-c", program], cwd=tmp_path,
                          capture_output=True, text=True, env={"HOME": str(tmp_path),
                                                               "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    offered = [line.split("\t")[0] for line in proc.stdout.splitlines()]
    assert offered == ["simulate", "c", "casadi", "reference", "clear", "info"]
