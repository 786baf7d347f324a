"""Output files and directories, written atomically: never half-written, never clobbering.

``write`` puts a set of files into a directory (a temporary directory exchanged with the old
one); ``write_file`` writes one file (a temporary name renamed into place; a device, a FIFO or
``-`` is written into). Both keep the umask's modes. ``json_text`` is the one way JSON is
written: strict, with null for a non-finite number. Used for the C package, the run directory
and the CLI's CSV/JSON/PNG outputs.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import glob
import json
import math
import os
import shutil
import stat
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np

MAX_MARKER_BYTES = 1 << 20      # a marker (manifest.json, run.json) is read only up to this


class OutputError(Exception):
    """The output directory cannot be written as asked."""


def write(files: Mapping[str, str | bytes], outdir: Path, force: bool = False,
          marker: str = "manifest.json") -> Path:
    """Write ``files`` (names may have sub-directories) into ``outdir``, never half-written.

    A new ``outdir``, or one that holds a valid ``marker`` of ours (see :func:`_marker`) and
    nothing it does not list, is replaced as a whole: the files go to a temporary directory
    that is exchanged with it (see :func:`_swap`).
    Into any other existing directory nhoa-gen writes only with ``force``, file by file,
    deleting nothing; every name is checked before the first is written. An OSError names
    the user's path, never a temporary one.
    """
    outdir = resolve(outdir)
    for name in files:
        _check_name(name)
    foreign = check_writable(outdir, force, marker)
    if foreign:
        for name in files:
            _check_target(outdir, name)
        for name, data in files.items():
            _replace_file(outdir / name, data)
        return outdir
    with _naming(outdir):
        outdir.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.", dir=outdir.parent))
    try:
        with _naming(outdir):
            os.chmod(tmp, 0o777 & ~_umask())       # mkdtemp makes it 0700
        for name, data in files.items():
            with _naming(outdir / name):
                (tmp / name).parent.mkdir(parents=True, exist_ok=True)
                (tmp / name).write_bytes(data if isinstance(data, bytes) else data.encode())
        with _naming(outdir):
            if outdir.exists():
                _swap(tmp, outdir)
            else:
                os.replace(tmp, outdir)
    finally:
        if tmp.exists():                # the new files after a failure, or the old ones
            shutil.rmtree(tmp)
    return outdir


def resolve(path: Path) -> Path:
    """``path.resolve()``; a loop of symbolic links is an :class:`OutputError` (one line)."""
    try:
        return path.resolve()
    except (RuntimeError, OSError):     # RuntimeError up to Python 3.12, OSError (ELOOP) later
        raise OutputError(f"{path}: a loop of symbolic links") from None


def _swap(new: Path, outdir: Path) -> None:
    """Replace ``outdir`` by ``new``: one atomic exchange where the OS has it (``new`` then
    holds the previous directory, which the caller deletes). Elsewhere two renames: the
    previous one aside, ``new`` into place, the previous one put back if that fails (a kill
    between the two leaves it under ``.<name>.old.*``, which :func:`check_writable` recovers)."""
    if _exchange(new, outdir):
        return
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


AT_FDCWD, RENAME_EXCHANGE = -100, 2             # <fcntl.h>, <linux/fs.h>


def _load_renameat2() -> Callable[..., int] | None:
    """glibc's ``renameat2`` (Linux 3.15, glibc 2.28), or None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        function = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                         ctypes.c_uint]
    function.restype = ctypes.c_int
    return function


_RENAMEAT2 = _load_renameat2()


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically; False where the OS or the file system cannot."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):   # e.g. a file system without it
        return False
    raise OSError(code, os.strerror(code), str(b))


def _recover(outdir: Path) -> None:
    """Put back a missing ``outdir`` that a kill between the fallback swap's two renames left
    as the only ``.<name>.old.*/previous`` next to it."""
    if os.path.lexists(outdir) or not outdir.parent.is_dir():
        return
    left = glob.glob(os.path.join(glob.escape(str(outdir.parent)),
                                  f".{glob.escape(outdir.name)}.old.*", "previous"))
    if len(left) != 1 or os.path.islink(left[0]) or not os.path.isdir(left[0]):
        return
    with _naming(outdir):
        os.rename(left[0], outdir)
    with contextlib.suppress(OSError):
        os.rmdir(os.path.dirname(left[0]))


@contextlib.contextmanager
def _naming(path: Path) -> Iterator[None]:
    """An OSError within names ``path`` (the user's) instead of a temporary name."""
    try:
        yield
    except OSError as exc:
        if exc.filename == str(path) and exc.filename2 is None:
            raise
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None


def _plain(name: str) -> bool:
    """A relative file name that stays inside its directory."""
    parts = Path(name).parts
    return bool(parts) and not Path(name).is_absolute() \
        and not any(p in ("..", ".") for p in parts) and "\\" not in name and "\0" not in name


def _check_name(name: str) -> None:
    """A package file name is a relative path that stays inside the output directory."""
    if not _plain(name):
        raise OutputError(f"refusing to write {name!r}: not a plain relative file name")


def _check_target(outdir: Path, name: str) -> None:
    """``name`` can be written into the existing ``outdir``: inside it, its directories are
    directories (or missing), and it is a regular file or missing."""
    _check_inside(outdir, name)
    path = outdir
    for part in Path(name).parts[:-1]:
        path = path / part
        if os.path.lexists(path) and not path.is_dir():
            raise OutputError(f"refusing to write {name!r}: {path} is not a directory")
    path = outdir / name
    if os.path.lexists(path) and not stat.S_ISREG(os.lstat(path).st_mode):
        raise OutputError(f"refusing to write {name!r}: {path} is {_kind(os.lstat(path).st_mode)}")


def _kind(mode: int) -> str:
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISLNK, "a symbolic link"),
             (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    return next((what for test, what in kinds if test(mode)), "not a regular file")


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

    It may replace a directory that is new, empty, or holds a valid ``marker`` of ours (see
    :func:`_marker`) and no file beyond the marker's ``files`` and ``build_products`` lists (a
    build product ending in ``/`` is a directory: everything under it is a build product).
    First puts back an ``outdir`` that a killed swap left aside (see :func:`_swap`).
    """
    outdir = resolve(outdir)
    _recover(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise OutputError(f"{outdir} exists and is not a directory")
    if not outdir.is_dir() or not any(outdir.iterdir()):
        return False
    content = _marker(outdir / marker)
    if content is None:
        problem = f"exists and was not written by nhoa-gen (no {marker} of ours)"
    else:
        present = _entries(outdir)
        products = content.get("build_products", [])
        trees = tuple(name for name in products if name.endswith("/"))   # whole directories
        known = set(content["files"]) | {name.rstrip("/") for name in products}
        known |= {parent.as_posix() for name in known for parent in Path(name).parents}
        extra = sorted(name for name in present - known if not name.startswith(trees))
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


def write_file(path: Path | str, data: str | bytes) -> None:
    """Write one output file as a shell's redirection would, but never half-written: ``-`` is
    stdout; a character device or a FIFO (or a link to one) is written into; a regular file or
    a missing name is written whole (see :func:`_replace_file`); anything else is refused."""
    raw = data if isinstance(data, bytes) else data.encode()
    if str(path) == "-":
        sys.stdout.flush()
        sys.stdout.buffer.write(raw)
        sys.stdout.buffer.flush()
        return
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        mode = stat.S_IFREG
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    if stat.S_ISREG(mode):
        _replace_file(path, raw)
    elif stat.S_ISCHR(mode) or stat.S_ISFIFO(mode):
        with _naming(path):
            fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)     # no O_CREAT: it exists
            try:
                view = memoryview(raw)
                while view:
                    view = view[os.write(fd, view):]
            finally:
                os.close(fd)
    else:
        raise OutputError(f"{path} is {_kind(mode)}, not a regular file, a character device "
                          f"or a FIFO")


def _replace_file(path: Path, data: str | bytes) -> None:
    """Write ``path`` whole: to a temporary name in its directory, renamed into place."""
    with _naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as out:
                os.fchmod(fd, 0o666 & ~_umask())   # mkstemp makes it 0600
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
    """The marker file's content if it is one of ours, else None. Ours: a regular file (a link
    is not followed, a FIFO or a device not read) of at most :data:`MAX_MARKER_BYTES`, holding
    a JSON object with a string ``nhoa_gen``, a ``files`` list and optionally a
    ``build_products`` list of plain relative names."""
    try:
        fd = os.open(marker, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        data = b""
        while len(data) <= MAX_MARKER_BYTES:
            chunk = os.read(fd, MAX_MARKER_BYTES + 1 - len(data))
            if not chunk:
                break
            data += chunk
    except OSError:
        return None
    finally:
        os.close(fd)
    if len(data) > MAX_MARKER_BYTES:
        return None
    try:
        content = json.loads(data)
    except (ValueError, RecursionError):            # UnicodeDecodeError is a ValueError
        return None
    ours = (isinstance(content, dict) and isinstance(content.get("nhoa_gen"), str)
            and _names(content.get("files")) and _names(content.get("build_products", [])))
    return content if ours else None


def _names(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(n, str) and _plain(n) for n in value)


def json_text(value: Any, indent: int | None = 2, sort_keys: bool = False) -> str:
    """``value`` as strict JSON, the one way nhoa-gen writes JSON: a non-finite number (NaN,
    +-inf: no state to measure on, an overflow) becomes null, and the top-level object then
    gains ``non_finite``, mapping where each was (``checks.order.slope``, ``final_x[1]``) to
    what it was (``nan``, ``inf``, ``-inf``). numpy values become Python ones; anything else
    JSON has no type for becomes its ``str``."""
    notes: dict[str, str] = {}
    clean = _finite(value, "", notes)
    if notes and isinstance(clean, dict):
        clean["non_finite"] = notes
    return json.dumps(clean, indent=indent, sort_keys=sort_keys, allow_nan=False)


def _finite(value: Any, where: str, notes: dict[str, str]) -> Any:
    if isinstance(value, dict):
        return {k: _finite(v, f"{where}.{k}" if where else str(k), notes)
                for k, v in value.items()}
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [_finite(v, f"{where}[{i}]", notes) for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        notes[where] = repr(value)
        return None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)
