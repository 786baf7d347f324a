"""Output files and directories, written atomically: never half-written, never clobbering.

``write`` puts a set of files into a directory (a temporary directory moved into place);
``write_file`` writes one file (a temporary name renamed into place). Both keep the umask's
modes. Used for the C package, the run directory and the CLI's CSV/JSON/PNG outputs.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
from pathlib import Path
from typing import Any


class OutputError(Exception):
    """The output directory cannot be written as asked."""


def write(files: dict[str, str | bytes], outdir: Path, force: bool = False,
          marker: str = "manifest.json") -> Path:
    """Write ``files`` (names may have sub-directories) into ``outdir``, never half-written.

    A new ``outdir``, or one that holds our ``marker`` file (a JSON object with ``nhoa_gen``),
    is replaced as a whole: the files go to a temporary directory that is moved into place.
    Into any other existing directory nhoa-gen writes only with ``force``, file by file,
    deleting nothing.
    """
    outdir = outdir.resolve()
    for name in files:
        _check_name(name)
    foreign = check_writable(outdir, force, marker)
    if foreign:
        for name in files:
            _check_inside(outdir, name)
        for name, data in files.items():
            write_file(outdir / name, data)
        return outdir
    outdir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.", dir=outdir.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())           # mkdtemp makes it 0700
        for name, data in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_bytes(data if isinstance(data, bytes) else data.encode())
        if outdir.exists():
            _swap(tmp, outdir)
        else:
            os.replace(tmp, outdir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return outdir


def _swap(new: Path, outdir: Path) -> None:
    """Replace ``outdir`` by ``new``; the previous one is deleted only once ``new`` is in
    place, and put back if that fails."""
    old = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.old.", dir=outdir.parent))
    previous = old / "previous"
    os.replace(outdir, previous)
    try:
        os.replace(new, outdir)
    except BaseException:
        os.replace(previous, outdir)
        old.rmdir()
        raise
    shutil.rmtree(old)


def _check_name(name: str) -> None:
    """A package file name is a relative path that stays inside the output directory."""
    parts = Path(name).parts
    if not parts or Path(name).is_absolute() or any(p in ("..", ".") for p in parts) \
            or "\\" in name or "\0" in name:
        raise OutputError(f"refusing to write {name!r}: not a plain relative file name")


def _check_inside(outdir: Path, name: str) -> None:
    """Writing into an existing ``outdir`` follows its links: refuse a ``name`` whose directory
    resolves outside (``c/x.c`` where ``outdir/c`` links elsewhere)."""
    parent = (outdir / name).parent.resolve()
    if not parent.is_relative_to(outdir):
        raise OutputError(f"refusing to write {name!r}: {(outdir / name).parent} leads to "
                          f"{parent}, outside {outdir}")


def check_writable(outdir: Path, force: bool, marker: str = "manifest.json") -> bool:
    """Raise :class:`OutputError` unless ``write`` may replace ``outdir``; True when ``force``
    lets it write into a directory it may not replace (file by file, deleting nothing).

    It may replace a directory that is new, empty, or holds its ``marker`` (a JSON object with
    ``nhoa_gen``) and no file beyond the marker's ``files`` and ``build_products`` lists.
    """
    outdir = outdir.resolve()
    if outdir.exists() and not outdir.is_dir():
        raise OutputError(f"{outdir} exists and is not a directory")
    if not outdir.is_dir() or not any(outdir.iterdir()):
        return False
    content = _marker(outdir / marker)
    if content is None:
        problem = f"exists and was not written by nhoa-gen (no {marker} of ours)"
    else:
        present = _entries(outdir)
        known = set(content.get("files", present)) | set(content.get("build_products", ()))
        known |= {parent.as_posix() for name in known for parent in Path(name).parents}
        extra = sorted(present - known)
        if not extra:
            return False
        problem = (f"holds files nhoa-gen did not write ({', '.join(extra[:3])}"
                   f"{', ...' if len(extra) > 3 else ''})")
    if not force:
        raise OutputError(f"{outdir} {problem}; use --force to write into it (deletes nothing)")
    return True


def _entries(outdir: Path) -> set[str]:
    """Everything under ``outdir`` as relative names: files, directories and symbolic links
    (not followed), i.e. everything replacing the directory would delete."""
    out = set()
    for root, dirs, names in os.walk(outdir):        # does not descend into linked directories
        for name in (*dirs, *names):
            out.add((Path(root) / name).relative_to(outdir).as_posix())
    return out


def write_file(path: Path, data: str | bytes) -> None:
    """Write ``path`` whole: to a temporary name in its directory, renamed into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as out:
            os.fchmod(fd, 0o666 & ~_umask())       # mkstemp makes it 0600
            out.write(data if isinstance(data, bytes) else data.encode())
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _umask() -> int:
    """The process umask, read without changing it where Linux shows it (/proc/self/status);
    elsewhere set to 077 for an instant (a file created meanwhile is at worst too private)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:                   # two threads at once could otherwise keep 077 for good
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


_UMASK_LOCK = threading.Lock()


def _marker(marker: Path) -> dict[str, Any] | None:
    """The marker file's content if it is one of ours, else None."""
    try:
        content = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    return content if isinstance(content, dict) and "nhoa_gen" in content else None
