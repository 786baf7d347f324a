"""Outputs never clobber what is not ours (issue 13, items 3, 8-12, 14, 15): device nodes,
FIFOs and stdout are written into, markers are read only as small regular files and trusted only
when valid, a blocked name is refused before anything is written, the directory swap is one
atomic exchange, odd paths give one line, and every JSON output parses with a strict parser."""
from __future__ import annotations

import errno
import json
import math
import os
import signal
import stat
import subprocess
import sys
import threading
import tomllib
from pathlib import Path

import pytest

import cli
from conftest import EXAMPLES, ROOT, missing_tool
from generator import output
from generator.output import OutputError

RIGID = str(EXAMPLES / "rigid_body.toml")
SIM = ["simulate", RIGID, "--duration", "5"]


def _strict(text: str) -> object:
    """``json.loads`` that refuses NaN, Infinity and -Infinity."""
    def refuse(name: str) -> None:
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def _tree(root: Path) -> dict[str, bytes | str]:
    out: dict[str, bytes | str] = {}
    for dirpath, dirs, files in os.walk(root):
        for name in (*dirs, *files):
            p = Path(dirpath) / name
            key = p.relative_to(root).as_posix()
            mode = p.lstat().st_mode          # never read a FIFO or a device
            out[key] = (f"-> {os.readlink(p)}" if stat.S_ISLNK(mode) else "dir" if
                        stat.S_ISDIR(mode) else p.read_bytes() if stat.S_ISREG(mode) else
                        f"special {stat.S_IFMT(mode):o}")
    return out


# -- item 3: devices, FIFOs and stdout are written into, not replaced ----------------------------
def _device(path: Path, minor: int) -> Path:
    """A private character device, /dev/null (1, 3) or /dev/zero (1, 5): needs CAP_MKNOD."""
    try:
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, minor))
    except PermissionError:
        missing_tool("mknod of a character device needs root (CAP_MKNOD)")
    return path


def _null_node(path: Path) -> Path:
    return _device(path, 3)


@pytest.mark.parametrize("via_link", [False, True], ids=["node", "link-to-node"])
def test_simulate_writes_into_a_character_device(tmp_path, capsys, via_link):
    node = _null_node(tmp_path / "null")
    target = tmp_path / "link" if via_link else node
    if via_link:
        target.symlink_to(node)
    assert cli.main([*SIM, "-o", str(target)]) == 0
    assert stat.S_ISCHR(node.lstat().st_mode)                # still the device node
    assert target.is_symlink() == via_link
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({"null", target.name})


def _read_fifo(path: Path, into: list[bytes]) -> threading.Thread:
    def read() -> None:
        with open(path, "rb") as f:
            into.append(f.read())
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    return reader


@pytest.mark.parametrize("via_link", [False, True], ids=["fifo", "link-to-fifo"])
def test_simulate_writes_into_a_fifo(tmp_path, capsys, via_link):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    target = tmp_path / "link" if via_link else fifo
    if via_link:
        target.symlink_to(fifo)
    got: list[bytes] = []
    reader = _read_fifo(fifo, got)
    code = cli.main([*SIM, "-o", str(target)])
    if reader.is_alive():             # today's code replaced the FIFO: release the reader
        with open(fifo, "wb"):
            pass
    reader.join(10)
    assert code == 0
    assert stat.S_ISFIFO(fifo.lstat().st_mode)
    assert got and got[0].startswith(b"t,x1,x2,x3,distance,P,min_beta,boundary_distance\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({"pipe", target.name})


def test_simulate_dash_writes_the_csv_to_stdout(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main([*SIM, "-o", "-"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("t,x1,x2,x3,distance,P,min_beta,boundary_distance\n")
    assert all(len(line.split(",")) == 8 for line in out.splitlines())   # only the CSV
    assert "rigid_body:" in err                                          # the summary
    assert list(tmp_path.iterdir()) == []


def test_simulate_dash_and_json_both_on_stdout_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main([*SIM, "-o", "-", "--json"]) == 2
    assert list(tmp_path.iterdir()) == []
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "-o -" in err[0] and "--json" in err[0]


def test_a_socket_is_neither_written_nor_replaced(tmp_path, capsys):
    import socket
    path = tmp_path / "sock"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(path))
        assert cli.main([*SIM, "-o", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a regular file" in err[0]
    assert stat.S_ISSOCK(path.lstat().st_mode)


# -- item 8: markers are read as small regular files, validated --------------------------------
@pytest.fixture
def previous(tmp_path, capsys):
    out = tmp_path / "pkg"
    assert cli.main(["generate", RIGID, "-o", str(out)]) == 0
    capsys.readouterr()
    return out


def _set_marker(pkg: Path, change) -> None:
    marker = json.loads((pkg / "manifest.json").read_text())
    change(marker)
    (pkg / "manifest.json").write_text(json.dumps(marker))


@pytest.mark.parametrize("change", [
    lambda m: m.update(files=5),
    lambda m: m.update(files=["rigid_body.c", 5]),
    lambda m: m.update(files="rigid_body.c"),
    lambda m: m.update(build_products={"a": 1}),
    lambda m: m.update(nhoa_gen=None),
    lambda m: m.pop("files"),
], ids=["files-int", "files-item-int", "files-str", "products-dict", "version-null", "no-files"])
def test_an_invalid_marker_is_not_ours(previous, tmp_path, capsys, change):
    """The user's file next to an invalid marker stays: one line, exit 2, nothing written."""
    _set_marker(previous, change)
    (previous / "notes.txt").write_text("mine")
    before = _tree(tmp_path)
    assert cli.main(["generate", RIGID, "-o", str(previous)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0], err
    assert _tree(tmp_path) == before


def _ours_elsewhere(previous: Path, tmp_path: Path) -> Path:
    """The package's marker moved next to it, so a link can point at a valid one."""
    real = tmp_path / "real-manifest.json"
    os.replace(previous / "manifest.json", real)
    return real


@pytest.mark.parametrize("kind", ["link-to-marker", "fifo", "oversized", "link-to-device"])
def test_a_marker_must_be_a_small_regular_file(previous, tmp_path, capsys, kind):
    """A link (even to a valid marker) is not followed, a FIFO is not opened for a blocking
    read, a device is not read, and a marker beyond the size limit is not read whole."""
    marker = previous / "manifest.json"
    if kind == "link-to-marker":
        marker.symlink_to(_ours_elsewhere(previous, tmp_path))
    elif kind == "fifo":
        marker.unlink()
        os.mkfifo(marker)
    elif kind == "oversized":
        text = marker.read_text()
        marker.write_text(text[:-2] + " " * output.MAX_MARKER_BYTES + text[-2:])
    else:                             # a private /dev/zero: read until MemoryError before
        marker.unlink()
        marker.symlink_to(_device(tmp_path / "zero", 5))
    before = _tree(tmp_path)
    result: list[object] = []

    def check() -> None:
        try:
            result.append(output.check_writable(previous, force=False))
        except OutputError as exc:
            result.append(exc)
    worker = threading.Thread(target=check, daemon=True)
    worker.start()
    worker.join(30)
    if worker.is_alive():             # blocked on the FIFO: release it, then fail
        with open(marker, "wb"):
            pass
        worker.join(10)
        pytest.fail("check_writable blocked on a FIFO marker")
    assert len(result) == 1 and isinstance(result[0], OutputError), result
    assert "not written by nhoa-gen" in str(result[0])
    assert _tree(tmp_path) == before


# -- item 9: every target name is checked before anything is written ---------------------------
@pytest.mark.parametrize("blocked", ["dir-named-file", "file-named-dir", "fifo", "link"])
def test_force_refuses_a_blocked_name_before_writing_anything(tmp_path, blocked):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    if blocked == "dir-named-file":
        (out / "z.txt").mkdir()
        name = "z.txt"
    elif blocked == "file-named-dir":
        (out / "c").write_text("a file called c")
        name = "c/x.c"
    elif blocked == "fifo":
        os.mkfifo(out / "z.txt")
        name = "z.txt"
    else:
        (out / "z.txt").symlink_to(out / "notes.txt")
        name = "z.txt"
    before = _tree(tmp_path)
    with pytest.raises(OutputError, match="refusing to write"):
        output.write({"a.txt": "new", "b/c.txt": "new", name: "new"}, out, force=True)
    assert _tree(tmp_path) == before


def test_generate_force_over_a_directory_named_makefile_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    (out / "Makefile").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    before = _tree(tmp_path)
    assert cli.main(["generate", RIGID, "-o", str(out), "--force"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Makefile" in err[0] and "is a directory" in err[0], err
    assert _tree(tmp_path) == before


# -- item 10: the swap is one exchange; a leftover .old.* is recovered --------------------------
def test_the_output_directory_exists_at_every_rename_of_the_swap(previous, tmp_path,
                                                                 monkeypatch):
    """A kill at any moment leaves an output directory: none of the swap's steps leaves the
    path missing (with renameat2(RENAME_EXCHANGE) there is no such moment)."""
    if output._RENAMEAT2 is None:
        pytest.skip("no renameat2 in this libc")
    missing = []
    real = os.replace

    def replace(src, dst):
        real(src, dst)
        if not previous.is_dir():
            missing.append((src, dst))
    monkeypatch.setattr(os, "replace", replace)
    output.write({"manifest.json": json.dumps({"nhoa_gen": "x", "files": ["manifest.json"]})},
                 previous)
    assert missing == []
    assert sorted(p.name for p in previous.iterdir()) == ["manifest.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pkg"]


def test_a_leftover_old_directory_is_put_back(previous, tmp_path, capsys):
    """SIGKILL between the fallback's two renames: the output is only under .pkg.old.*/previous.
    The next run puts it back before judging it (here: the user's file in it blocks a
    replacement without --force, so it was recovered, not ignored)."""
    (previous / "notes.txt").write_text("mine")
    old = tmp_path / ".pkg.old.k1ll3d_1"
    old.mkdir()
    os.replace(previous, old / "previous")
    snapshot = _tree(old / "previous")
    assert cli.main(["generate", RIGID, "-o", str(previous)]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pkg"]
    assert _tree(previous) == snapshot


def test_sigterm_stops_like_ctrl_c(tmp_path):
    """SIGTERM during a simulation: exit 143 (128 + 15), one line, no file left."""
    from test_interrupt import _interrupt_when_simulating, _last_line
    out = tmp_path / "traj.csv"
    code, err = _interrupt_when_simulating(
        ["simulate", str(EXAMPLES / "rolling_disc.toml"), "--duration", "1000000", "-o", str(out)],
        sig=signal.SIGTERM)
    assert code == 143, err
    assert "Traceback" not in err and err.count("nhoa-gen:") == 1, err
    assert _last_line(err) == "nhoa-gen: terminated"
    assert list(tmp_path.iterdir()) == []


# -- items 11, 12: odd paths give one line naming the user's path ------------------------------
@pytest.mark.parametrize("command", ["simulate", "generate", "run", "sweep"])
def test_a_symlink_loop_as_output_is_one_line_exit_2(tmp_path, capsys, command):
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    argv = {"simulate": [*SIM, "-o", str(loop / "t.csv")],
            "generate": ["generate", RIGID, "-o", str(loop)],
            "run": ["run", RIGID, "-o", str(loop / "out")],
            "sweep": ["sweep", RIGID, "--samples", "1", "-o", str(loop / "r.csv")]}[command]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a loop of symbolic links" in err[0], err
    if command in ("simulate", "sweep"):            # a file option: named
        assert f": -o: {loop}/" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["loop"]


@pytest.mark.parametrize("failure", ["write", "rename"])
def test_an_os_error_names_the_users_path_on_one_line(tmp_path, monkeypatch, capsys, failure):
    where = tmp_path / "two\nlines"
    where.mkdir()
    out = where / "t.csv"
    if failure == "write":            # the disk fills up while the temporary file is written
        real = os.fdopen

        class Full:
            def __init__(self, fd, mode):
                self.file = real(fd, mode)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.file.close()

            def write(self, data):
                raise OSError(errno.ENOSPC, "No space left on device")
        monkeypatch.setattr(os, "fdopen", Full)
    else:                             # the rename fails as the kernel reports it: both names
        def replace(src, dst):
            raise OSError(errno.EIO, "Input/output error", str(src), None, str(dst))
        monkeypatch.setattr(os, "replace", replace)
    assert cli.main([*SIM, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "two\\nlines/t.csv" in err and ".t.csv." not in err, err
    assert list(where.iterdir()) == []


# -- item 14: every JSON output parses strictly -------------------------------------------------
def test_the_json_helper_writes_null_and_says_why():
    text = output.json_text({"a": math.nan, "b": [1.0, math.inf], "c": {"d": -math.inf},
                             "e": 2.5, "f": (1, 2)})
    data = _strict(text)
    assert data == {"a": None, "b": [1.0, None], "c": {"d": None}, "e": 2.5, "f": [1, 2],
                    "non_finite": {"a": "nan", "b[1]": "inf", "c.d": "-inf"}}
    assert _strict(output.json_text({"e": 2.5})) == {"e": 2.5}       # no note when none


def _far_spec(tmp_path: Path) -> Path:
    """gamma = 1e6: every state leaves the free space within one interval."""
    spec = tmp_path / "far.toml"
    spec.write_text((EXAMPLES / "rigid_body.toml").read_text()
                    .replace("gamma = 0.5", "gamma = 1e6").replace("duration = 2000",
                                                                  "duration = 5"))
    return spec


def test_verify_json_is_strict_when_no_state_stays(tmp_path, capsys):
    assert cli.main(["verify", str(_far_spec(tmp_path)), "--json"]) == 1
    data = _strict(capsys.readouterr().out)
    assert data["checks"]["equivalence"]["max_rel_err"] is None
    assert data["checks"]["equivalence"]["states"] == 0
    assert "checks.equivalence.max_rel_err" in data["non_finite"]


def test_run_json_and_simulate_json_are_strict(tmp_path, capsys):
    spec = _far_spec(tmp_path)
    assert cli.main(["run", str(spec), "-o", str(tmp_path / "out")]) == 1
    _strict((tmp_path / "out" / "run.json").read_text())
    capsys.readouterr()
    cli.main(["simulate", str(spec), "--json"])
    _strict(capsys.readouterr().out)


def test_no_json_is_written_but_through_the_helper():
    """One helper for all JSON output: no other json.dump(s) in the product's code."""
    offenders = []
    for path in [ROOT / "cli.py", *sorted((ROOT / "generator").rglob("*.py"))]:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if ("json.dump" in line and path.name != "output.py") or "allow_nan=True" in line:
                offenders.append(f"{path.relative_to(ROOT)}:{n}")
    assert offenders == []


# -- item 15: a late Ctrl-C cannot kill the console entry point --------------------------------
def _entry_point() -> str:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["project"]["scripts"]["nhoa-gen"]


def test_a_ctrl_c_as_the_entry_point_returns_changes_nothing(tmp_path):
    """The console script does ``sys.exit(entry())``: a SIGINT just before sys.exit runs (here
    raised from a wrapped sys.exit) must not kill the process; the check's exit code stands."""
    module, func = _entry_point().split(":")
    script = (f"import signal, sys; sys.argv = ['nhoa-gen', 'check', {RIGID!r}]\n"
              f"real = sys.exit\n"
              f"def late(code=None):\n"
              f"    signal.raise_signal(signal.SIGINT)\n"
              f"    real(code)\n"
              f"sys.exit = late\n"
              f"from {module} import {func}\n"
              f"sys.exit({func}())\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "rigid_body: n = 3" in proc.stdout


def test_an_os_error_in_a_package_names_the_users_path(tmp_path, monkeypatch, capsys):
    """The disk fills while the temporary directory is written: the message names
    <outdir>/<file>, escaped to one line, not the temporary directory."""
    out = tmp_path / "new\nline"
    real = Path.write_bytes

    def full(self, data):
        if self.name == "rigid_body.c":
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real(self, data)
    monkeypatch.setattr(Path, "write_bytes", full)
    assert cli.main(["generate", RIGID, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "new\\nline/rigid_body.c: No space left on device" in err, err
    assert list(tmp_path.iterdir()) == []
