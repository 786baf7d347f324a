"""Safe output: generate and run write a temporary directory next to the target and move it
into place whole; a failure midway leaves the previous directory as it was; nothing outside
the output directory is ever deleted, and inside it only what our own marker lists."""
from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

import cli
from conftest import EXAMPLES, missing_tool
from generator import output
from generator.codegen import package as codegen
from generator.output import OutputError

RIGID = str(EXAMPLES / "rigid_body.toml")


def _tree(root: Path) -> dict[str, bytes | str]:
    """Every entry under ``root``: file bytes, ``"dir"``, or ``"-> target"`` for a link."""
    out: dict[str, bytes | str] = {}
    for dirpath, dirs, files in os.walk(root):
        for name in (*dirs, *files):
            p = Path(dirpath) / name
            key = p.relative_to(root).as_posix()
            out[key] = (f"-> {os.readlink(p)}" if p.is_symlink() else
                        "dir" if p.is_dir() else p.read_bytes())
    return out


@pytest.fixture
def previous(tmp_path, capsys):
    """A package generated earlier, and a snapshot of the whole tmp_path."""
    out = tmp_path / "pkg"
    assert cli.main(["generate", RIGID, "-o", str(out)]) == 0
    capsys.readouterr()
    return out


def test_regeneration_replaces_our_own_directory_whole(previous, tmp_path, capsys):
    (previous / "main_rigid_body").write_bytes(b"\x7fELF stale build product")  # listed: ours
    assert cli.main(["generate", RIGID, "-o", str(previous), "--precision", "float"]) == 0
    assert "typedef float rigid_body_real;" in (previous / "rigid_body.h").read_text()
    assert not (previous / "main_rigid_body").exists()
    manifest = json.loads((previous / "manifest.json").read_text())
    assert sorted(p.name for p in previous.iterdir()) == manifest["files"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pkg"]      # no temporary left


@pytest.mark.parametrize("stage", ["render", "write"])
def test_a_failure_midway_leaves_the_previous_directory_intact(previous, tmp_path, monkeypatch,
                                                                stage):
    before = _tree(tmp_path)
    if stage == "render":             # a template error
        def broken(*args, **kwargs):
            raise RuntimeError("template exploded")
        monkeypatch.setattr(codegen, "render", broken)
    else:                             # the disk fails after three files of the new package
        written = []
        real = Path.write_bytes

        def flaky(self, data):
            if len(written) == 3:
                raise OSError(28, "No space left on device", str(self))
            written.append(self)
            return real(self, data)
        monkeypatch.setattr(Path, "write_bytes", flaky)
    argv = ["generate", RIGID, "-o", str(previous), "--precision", "float"]
    if stage == "render":             # a bug, not bad input: it propagates
        with pytest.raises(RuntimeError, match="template exploded"):
            cli.main(argv)
    else:                             # "cannot write ...: No space left on device"
        assert cli.main(argv) == 2
    assert _tree(tmp_path) == before             # the previous package, and no temporaries


def test_an_interrupt_while_writing_leaves_the_previous_directory_intact(previous, tmp_path,
                                                                         monkeypatch, capsys):
    before = _tree(tmp_path)
    real = Path.write_bytes
    calls = []

    def interrupted(self, data):
        calls.append(self)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(self, data)
    monkeypatch.setattr(Path, "write_bytes", interrupted)
    assert cli.main(["generate", RIGID, "-o", str(previous)]) == 130
    assert capsys.readouterr().err.strip() == "nhoa-gen: interrupted"
    assert _tree(tmp_path) == before


def test_a_failed_swap_puts_the_previous_directory_back(previous, tmp_path, monkeypatch):
    """The two renames used where there is no atomic exchange (renameat2)."""
    monkeypatch.setattr(output, "_RENAMEAT2", None)
    before = _tree(tmp_path)
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:                      # moving the new package into place
            raise OSError(5, "Input/output error", str(dst))
        return real(src, dst)
    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OSError):
        output.write({"a.txt": "new"}, previous)
    assert len(calls) == 3                       # aside, into place (failed), back
    assert _tree(tmp_path) == before


def test_a_foreign_directory_is_refused_and_with_force_nothing_is_deleted(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    (mine / "rigid_body.c").write_text("/* my own edits */\n")
    assert cli.main(["generate", RIGID, "-o", str(mine)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not written by nhoa-gen" in err[0] and RIGID in err[0]
    assert _tree(mine) == {"notes.txt": b"keep", "rigid_body.c": b"/* my own edits */\n"}
    assert cli.main(["generate", RIGID, "-o", str(mine), "--force"]) == 0
    assert (mine / "notes.txt").read_text() == "keep"          # kept
    assert "rigid_body_coefficients" in (mine / "rigid_body.c").read_text()   # ours, written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


@pytest.mark.parametrize("extra", ["file", "empty-dir", "link-to-file", "link-to-dir"])
def test_anything_our_manifest_does_not_list_blocks_replacement(previous, tmp_path, capsys,
                                                                extra):
    """Replacing the directory would delete it: a file, an empty directory or a symbolic
    link the user added. The target of a link is outside and never touched."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("outside")
    added = previous / "added"
    if extra == "file":
        added.write_text("mine")
    elif extra == "empty-dir":
        added.mkdir()
    elif extra == "link-to-file":
        added.symlink_to(outside / "precious.txt")
    else:
        added.symlink_to(outside, target_is_directory=True)
    before = _tree(tmp_path)
    assert cli.main(["generate", RIGID, "-o", str(previous)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "added" in err[0] and "--force" in err[0]
    assert _tree(tmp_path) == before


def test_a_link_to_outside_survives_force_and_its_target_too(previous, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("outside")
    (previous / "added").symlink_to(outside, target_is_directory=True)
    assert cli.main(["generate", RIGID, "-o", str(previous), "--force"]) == 0
    assert (previous / "added").is_symlink()
    assert _tree(outside) == {"precious.txt": b"outside"}


@pytest.mark.parametrize("link", ["c", "c/d"])
def test_force_does_not_write_through_a_linked_directory(tmp_path, link):
    """With --force the files are written one by one into the existing directory: a name
    whose directory is a link to elsewhere (or under one) is refused before anything is written."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "x.c").write_text("theirs")
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "c").symlink_to(outside, target_is_directory=True)
    before = _tree(tmp_path)
    name = f"{link}/x.c"
    with pytest.raises(OutputError, match=f"refusing to write '{name}': .* outside "):
        output.write({"ok.c": "x", name: "y"}, out, force=True)
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("fuzz_dir", ["corpus", "."])
def test_make_clean_deletes_no_fuzz_dir_but_the_default(previous, tmp_path, fuzz_dir):
    """The generated Makefile's clean removes the build products and fuzz-out, never the
    FUZZ_DIR a user points at their corpus (elsewhere, or the package itself)."""
    if not shutil.which("make"):
        missing_tool("make is not installed")
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "seed").write_bytes(b"my corpus")
    products = [name for name in json.loads((previous / "manifest.json").read_text())
                ["build_products"] if not name.endswith("/")]     # build/ is CMake's, not make's
    for name in products:
        (previous / name).write_bytes(b"built")
    (previous / "fuzz-out" / "step").mkdir(parents=True)
    (previous / "fuzz-out" / "step" / "crash-1").write_bytes(b"found")
    sources = {k: v for k, v in _tree(previous).items()
               if k not in products and not k.startswith("fuzz-out")}
    where = str(corpus) if fuzz_dir == "corpus" else fuzz_dir
    run = subprocess.run(["make", "clean", f"FUZZ_DIR={where}"], cwd=previous,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    assert _tree(corpus) == {"seed": b"my corpus"}
    assert _tree(previous) == sources                 # products and fuzz-out gone, sources kept


@pytest.fixture(params=[0o022, 0o077], ids=["umask022", "umask077"])
def mask(request):
    """The process umask for the test (restored after): outputs get the modes it implies."""
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def _modes(root: Path) -> dict[str, int]:
    return {p.relative_to(root).as_posix(): stat.S_IMODE(p.stat().st_mode)
            for p in [root, *root.rglob("*")]}


def test_outputs_get_the_modes_of_the_umask(tmp_path, mask, capsys):
    """Not mkdtemp's 0700 and mkstemp's 0600: directories 0777 & ~umask, files 0666 & ~umask,
    for a new package, a --force write into a foreign directory and a single file."""
    d, f = 0o777 & ~mask, 0o666 & ~mask
    out = tmp_path / "pkg"
    assert cli.main(["generate", RIGID, "-o", str(out)]) == 0
    modes = _modes(out)
    assert modes.pop(".") == d and modes and set(modes.values()) == {f}, modes
    output.write({"a.c": "x", "c/b.c": "y"}, tmp_path / "new")
    assert _modes(tmp_path / "new") == {".": d, "a.c": f, "c": d, "c/b.c": f}
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    output.write({"a.c": "x", "c/b.c": "y"}, foreign, force=True)
    assert _modes(foreign) == {".": d, "notes.txt": f, "a.c": f, "c": d, "c/b.c": f}
    assert cli.main(["simulate", RIGID, "--duration", "5", "-o", str(tmp_path / "t.csv")]) == 0
    assert stat.S_IMODE((tmp_path / "t.csv").stat().st_mode) == f


def test_the_umask_is_read_without_proc_too(mask, monkeypatch):
    """Where /proc/self/status is missing the umask is set and restored: same value, kept."""
    assert output._umask() == mask

    def no_proc(*args, **kwargs):
        raise FileNotFoundError("/proc/self/status")
    monkeypatch.setattr(output, "open", no_proc, raising=False)
    assert output._umask() == mask
    assert os.umask(mask) == mask                     # left as it was


@pytest.mark.parametrize("name", ["../escape.c", "/tmp/abs.c", "a/../../b.c", "", "."])
def test_file_names_cannot_leave_the_output_directory(tmp_path, name):
    with pytest.raises(OutputError, match="not a plain relative file name"):
        output.write({"ok.c": "x", name: "y"}, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_an_output_path_that_is_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "pkg"
    target.write_text("a file")
    assert cli.main(["generate", RIGID, "-o", str(target)]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err
    assert target.read_text() == "a file"


def test_simulate_csv_is_renamed_into_place_whole(tmp_path, monkeypatch, capsys):
    """An interrupt while the CSV is being written leaves neither it nor a temporary."""
    out = tmp_path / "traj.csv"
    real = os.fdopen

    class Interrupting:
        def __init__(self, fd, mode):
            self.file = real(fd, mode)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.file.close()

        def write(self, data):
            self.file.write(data[: len(data) // 2])
            raise KeyboardInterrupt
    monkeypatch.setattr(os, "fdopen", Interrupting)
    assert cli.main(["simulate", RIGID, "--duration", "5", "-o", str(out)]) == 130
    assert capsys.readouterr().err.strip() == "nhoa-gen: interrupted"
    assert list(tmp_path.iterdir()) == []
