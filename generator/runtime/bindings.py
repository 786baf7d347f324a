"""Build a generated package with cffi (API mode) and wrap it as a :class:`Controller`.

Builds are cached in ``$NHOA_GEN_CACHE`` (default ``~/.cache/nhoa-gen``), one directory per
key: the package's content hash and the interpreter's ABI (:func:`abi_tag`). An entry is used
only if it and its files are owned by the current user and not writable by group or others (else
:class:`CacheError`, one line) and its extension module has the SHA-256 recorded when it was
built (else it is rebuilt). Builds of one key are serialised by a file lock (``fcntl.flock`` on
``.<key>.lock``); the C is compiled by explicit compiler commands, without changing the working
directory, so builds on several threads at once are safe. Least recently used entries are
evicted beyond ``$NHOA_GEN_CACHE_MAX_MB`` (default 200). cffi releases the GIL during C calls.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib.util
import json
import math
import os
import platform
import re
import shlex
import shutil
import stat
import subprocess
import sys
import sysconfig
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator

import cffi
import numpy as np

from ..codegen import package as codegen
from ..codegen.api import C_API, Api
from ..codegen.backend import C
from ..output import OutputError, json_text
from ..symbolic.designer import Design

if TYPE_CHECKING:
    from ..pipeline import Simulation

#: ``{code: text}``, as ``<name>_status_string`` returns it; the codes by name below
STATUS = C_API.texts()
OK, NONFINITE_INPUT, OUTSIDE_FREE_SPACE, SINGULAR, TAU_OUT_OF_RANGE, STEP_LEFT_FREE_SPACE, \
    NONFINITE_RESULT, BAD_ARGUMENT, NO_SAFE_STEP, WORK_BUDGET = (
        C_API.status(name).value for name in (
            "OK", "NONFINITE_INPUT", "OUTSIDE_FREE_SPACE", "SINGULAR", "TAU_OUT_OF_RANGE",
            "STEP_LEFT_FREE_SPACE", "NONFINITE_RESULT", "BAD_ARGUMENT", "NO_SAFE_STEP",
            "WORK_BUDGET"))
#: the C codes of the safe step's settings (``<name>_batch_params``)
SAFEGUARD_CODES = {"off": 0, "eps": 1, "gain": 2}
COEFFICIENT_CODES = {"inverse": 0, "transpose": 1}
RULE_CODES = {**COEFFICIENT_CODES, "s1": 2}
NEAR_BOUNDARY_CODES = {"hold": 0, "s1": 1}
#: the default work budget of a safeguarded batch trajectory, in RK4 substeps per interval of
#: the horizon (the safe step's mean is 1-2 intervals of SUBSTEPS each)
BUDGET_PER_INTERVAL = 64
CFLAGS = ["-std=c99", "-O2"]
#: the lanes' translation unit (``<name>_lanes.c``, which includes ``<name>_sim.c``): loops
#: vectorized (-O3, the optional ``omp simd`` marks), no contraction into FMAs (bit for bit the
#: scalar batch's, which it holds in the same unit)
LANE_CFLAGS = ["-O3", "-ffp-contract=off", "-fopenmp-simd"]
#: ``$NHOA_GEN_ARCH``: the instruction set of the host build; ``portable`` (the default: the
#: compiler's baseline, SSE2 on x86-64) or ``native`` (-march=native: AVX-512 where the machine
#: has it; the build then runs only on machines like this one, so the cache key names the CPU)
ARCHES = {"portable": [], "native": ["-march=native", "-ffp-contract=off"]}


def arch() -> str:
    """The instruction set of the host build (``$NHOA_GEN_ARCH``, default portable)."""
    name = os.environ.get("NHOA_GEN_ARCH", "").strip() or "portable"
    if name not in ARCHES:
        raise BuildError(f"NHOA_GEN_ARCH must be one of {', '.join(ARCHES)}, got {name!r}")
    return name


def _cpu() -> str:
    """What identifies this machine's instruction set: the CPU flags the kernel reports."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return platform.processor() or platform.machine()
    return next((line for line in text.splitlines() if line.startswith(("flags", "Features"))),
                platform.machine())


class BuildError(RuntimeError):
    """The C compiler or cffi could not build a package: one line (the CLI's exit code 1; for
    a compiler, its first error line)."""


class ControllerError(RuntimeError):
    """A generated C function returned a non-zero status."""

    def __init__(self, function: str, status: int) -> None:
        self.function, self.status = function, status
        super().__init__(f"{function}: status {status} ({STATUS.get(status, 'unknown')})")


CACHE_MAX_MB = 200        # default size cap of the build cache ($NHOA_GEN_CACHE_MAX_MB)
MARKER = "built"          # an entry's record: key, module file name, its size and SHA-256
MARKER_MAX_BYTES = 4096
# What nhoa-gen puts in the cache: entries (<name>-<precision>-<hash>[-<abi tag>]) and the
# temporary directories of builds (.<key>.<8 random characters>, tempfile.mkdtemp); nothing else
# in the directory is listed, cleaned or evicted.
_KEY = r"[A-Za-z_][A-Za-z0-9_]*-(?:double|float)-[0-9a-f]{16}(?:-[A-Za-z0-9_]+)*"
ENTRY_NAME = re.compile(_KEY)
TEMPORARY_NAME = re.compile(rf"\.({_KEY})\.[a-z0-9_]{{8}}")


class CacheError(OutputError):
    """A build cache entry that must not be used (not ours, or writable by others), or a bad
    cache setting: one line (the command line reports it as an unusable output place, exit 2)."""


def cache_dir() -> Path:
    root = os.environ.get("NHOA_GEN_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "nhoa-gen"


def cache_max_bytes() -> int:
    """The size cap: ``$NHOA_GEN_CACHE_MAX_MB`` megabytes (default CACHE_MAX_MB; 0: no cap)."""
    text = os.environ.get("NHOA_GEN_CACHE_MAX_MB", "")
    try:
        mb = float(text) if text.strip() else float(CACHE_MAX_MB)
    except ValueError:
        raise CacheError(f"NHOA_GEN_CACHE_MAX_MB must be a number of megabytes, got {text!r}")
    if not mb >= 0 or mb == float("inf"):
        raise CacheError(f"NHOA_GEN_CACHE_MAX_MB must be >= 0 and finite, got {text!r}")
    return int(mb * 1024 * 1024)


def abi_tag() -> str:
    """What an extension module depends on besides the package: the interpreter's cache tag and
    a digest of its extension suffix, the cffi version and the compile flags."""
    ext = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    host = arch()
    cpu = _cpu() if ARCHES[host] else ""
    digest = hashlib.sha256(f"{ext}|{cffi.__version__}|{CFLAGS}|{LANE_CFLAGS}|{host}|{cpu}"
                            .encode()).hexdigest()[:8]
    return f"{sys.implementation.cache_tag}-{digest}"


def cdef(name: str, real: str, n: int, api: Api = C_API) -> str:
    """The C declarations cffi needs (the header's API, without its macros)."""
    return api.cdef(name, real, n)


def build(design: Design, precision: str = "double") -> "Controller":
    """Generate, compile (or reuse the cached build) and load the C controller of a design."""
    return build_package(codegen.render(design, precision), design)


def build_package(files: dict[str, str], design: Design | None = None) -> "Controller":
    """Compile (or reuse the cached build of) a rendered package, ``{file name: text}``;
    ``design``, the one it was rendered from, is what :meth:`Controller.simulate` needs."""
    meta = json.loads(files["manifest.json"])
    name, precision = meta["name"], meta["precision"]
    key = f"{name}-{precision}-{meta['package_sha256'][:16]}-{abi_tag()}"
    root = cache_dir()
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    target = root / key
    with _locked(root, key):
        _clean_temporary(root, key)
        module_file = _verified(target, key)
        if module_file is None:
            if target.exists() or target.is_symlink():
                _remove(target)
            _compile(files, name, precision, key, target, meta["n"])
            module_file = _verified(target, key)
            if module_file is None:
                raise BuildError(f"the build of {key} in {root} failed its own check")
        os.utime(target / MARKER)                     # last use, for the eviction
        module = _load(module_file, _module_name(key))
    evict(keep=key)
    return Controller(module.ffi, module.lib, meta, target / "package", design)


def _module_name(key: str) -> str:
    return "_nhoa_" + key.replace("-", "_")


# -- the cache: locks, checks, cleaning ---------------------------------------------------------
@contextlib.contextmanager
def _locked(root: Path, key: str, block: bool = True) -> Iterator[bool]:
    """Hold the lock of ``key`` (``root/.<key>.lock``, fcntl.flock: it excludes other processes
    and other threads alike). Yields whether it was taken (always, when ``block``)."""
    try:
        fd = os.open(root / f".{key}.lock", os.O_RDONLY | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    except OSError as exc:
        raise CacheError(f"cannot open the lock of {key} in {root}: {exc.strerror}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        os.close(fd)                                  # releases the lock


def _check_owned(path: Path, what: str) -> os.stat_result:
    """lstat ``path``; CacheError unless it is ours and not writable by group or others."""
    st = os.lstat(path)
    if st.st_uid != os.geteuid():
        raise CacheError(f"build cache {what} {path} belongs to uid {st.st_uid}, not to you "
                         f"(uid {os.geteuid()}): refusing to load it (remove it or set "
                         f"NHOA_GEN_CACHE)")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise CacheError(f"build cache {what} {path} is writable by group or others (mode "
                         f"{stat.S_IMODE(st.st_mode):o}): refusing to load it (remove it)")
    return st


def _verified(target: Path, key: str) -> Path | None:
    """The extension module of the entry ``target`` if the entry is sound; None if it is missing
    or broken (no marker, a different key, a missing, truncated or altered module): rebuild.
    CacheError if it is not ours or writable by others."""
    try:
        st = _check_owned(target, "entry")
    except FileNotFoundError:
        return None
    if not stat.S_ISDIR(st.st_mode):
        return None
    try:
        marker = target / MARKER
        mst = _check_owned(marker, "file")
        if not stat.S_ISREG(mst.st_mode) or mst.st_size > MARKER_MAX_BYTES:
            return None
        record = json.loads(marker.read_text())
        module = target / "build" / str(record["module"])
        if record["key"] != key or module.parent != target / "build" or "/" in record["module"]:
            return None
        _check_owned(module.parent, "directory")
        sst = _check_owned(module, "file")
        if not stat.S_ISREG(sst.st_mode) or sst.st_size != record["size"]:
            return None
        if _sha256(module) != record["sha256"]:
            return None
    except (FileNotFoundError, NotADirectoryError, ValueError, KeyError, TypeError):
        return None
    return module


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _remove(path: Path) -> None:
    if path.is_symlink() or not path.is_dir():
        path.unlink()
    else:
        shutil.rmtree(path)


def _clean_temporary(root: Path, key: str) -> None:
    """Remove the temporary build directories (``.<key>.<random>``) that a killed build left:
    those of ``key`` (whose lock the caller holds) and those whose key's lock is free."""
    for path in root.iterdir():
        match = TEMPORARY_NAME.fullmatch(path.name)
        if not match:
            continue
        owner = match.group(1)
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            continue
        if st.st_uid != os.geteuid() or not stat.S_ISDIR(st.st_mode):
            continue
        if owner == key:
            shutil.rmtree(path, ignore_errors=True)
            continue
        with _locked(root, owner, block=False) as free:
            if free:
                shutil.rmtree(path, ignore_errors=True)


@dataclass(frozen=True)
class CacheEntry:
    key: str
    bytes: int
    last_used: float        # the marker's mtime (touched on every use)


def entries(root: Path | None = None) -> list[CacheEntry]:
    """The current user's entries of the cache, least recently used first."""
    root = cache_dir() if root is None else root
    found = []
    if not root.is_dir():
        return []
    for path in root.iterdir():
        if not ENTRY_NAME.fullmatch(path.name):
            continue
        try:
            st = os.lstat(path)
            if st.st_uid != os.geteuid() or not stat.S_ISDIR(st.st_mode):
                continue
            size = sum(f.lstat().st_size for f in path.rglob("*") if not f.is_symlink()
                       and f.is_file())
            marker = path / MARKER
            used = marker.lstat().st_mtime if marker.is_file() else st.st_mtime
        except OSError:
            continue
        found.append(CacheEntry(path.name, size, used))
    return sorted(found, key=lambda e: (e.last_used, e.key))


def evict(keep: str | None = None, limit: int | None = None) -> list[str]:
    """Remove least recently used entries until the cache is within ``limit`` bytes (default
    :func:`cache_max_bytes`; 0: no cap); never ``keep`` or an entry being built or loaded.
    Returns the removed keys."""
    root = cache_dir()
    limit = cache_max_bytes() if limit is None else limit
    current = entries(root)
    total = sum(e.bytes for e in current)
    removed = []
    for entry in current:
        if limit == 0 or total <= limit:
            break
        if entry.key == keep:
            continue
        with _locked(root, entry.key, block=False) as free:
            if free:
                shutil.rmtree(root / entry.key, ignore_errors=True)
                total -= entry.bytes
                removed.append(entry.key)
    return removed


def clear() -> list[str]:
    """Remove every entry of the current user (and killed builds' leftovers) not in use."""
    root = cache_dir()
    removed = []
    for entry in entries(root):
        with _locked(root, entry.key, block=False) as free:
            if free:
                shutil.rmtree(root / entry.key, ignore_errors=True)
                removed.append(entry.key)
    if root.is_dir():
        for path in root.iterdir():
            match = TEMPORARY_NAME.fullmatch(path.name)
            if match:
                with _locked(root, match.group(1), block=False) as free:
                    st = os.lstat(path)
                    if free and stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid():
                        shutil.rmtree(path, ignore_errors=True)
    return removed


# -- compiling ------------------------------------------------------------------------------------
def _compile(files: dict[str, str], name: str, precision: str, key: str, target: Path,
             n: int) -> None:
    """Write the package, let cffi emit its C wrapper, compile and link it with explicit paths
    (no chdir), record the module's hash and rename the whole directory into place."""
    work = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=target.parent))
    try:
        package, build = work / "package", work / "build"
        package.mkdir()
        build.mkdir()
        for fname, text in files.items():
            (package / fname).write_text(text)
        module_name = _module_name(key)
        ffi = cffi.FFI()
        try:
            ffi.cdef(cdef(name, "double" if precision == "double" else "float", n))
            ffi.set_source(module_name, f'#include "{name}.h"', compiler_verbose=False)
            wrapper = build / f"{module_name}.c"
            ffi.emit_c_code(str(wrapper))
            sources = [wrapper, *(package / f for f in C.names(C.host_library, name))]
            module = build / (module_name + (sysconfig.get_config_var("EXT_SUFFIX") or ".so"))
            objects = _objects(sources, package, build, name)
            _link(objects, module)
        except (cffi.VerificationError, cffi.CDefError, BuildError) as exc:
            message = " ".join(str(exc).split())
            raise BuildError(f"cannot build the {name} package ({precision}): {message}") from None
        for obj in objects:                       # only the module is needed from here on
            obj.unlink()
        record = {"key": key, "module": module.name, "size": module.stat().st_size,
                  "sha256": _sha256(module)}
        (work / MARKER).write_text(json_text(record, indent=None) + "\n")
        for path in work.rglob("*"):              # whatever the umask: writable by us only
            path.chmod(0o755 if path.is_dir() or path == module else 0o644)
        work.chmod(0o755)
        try:
            os.replace(work, target)
        except OSError:            # another process finished the same build first
            if _verified(target, key) is None:
                raise
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)


def _objects(sources: list[Path], package: Path, build: Path, name: str) -> list[Path]:
    cc = shlex.split(sysconfig.get_config_var("CC") or "cc")
    shared = shlex.split(sysconfig.get_config_var("CCSHARED") or "-fPIC")
    include = ["-I", sysconfig.get_paths()["include"], "-I", str(package)]
    lanes = [*LANE_CFLAGS, f"-D{name.upper()}_OMP_SIMD"]
    objects = []
    for src in sources:
        obj = build / (src.stem + ".o")
        flags = [*CFLAGS, *ARCHES[arch()], *(lanes if src.name == f"{name}_lanes.c" else [])]
        _run([*cc, *flags, *shared, *include, "-c", str(src), "-o", str(obj)], src.name)
        objects.append(obj)
    return objects


def _link(objects: list[Path], module: Path) -> None:
    ldshared = shlex.split(sysconfig.get_config_var("LDSHARED") or "cc -shared")
    _run([*ldshared, *map(str, objects), "-lm", "-o", str(module)], module.name)


def _run(command: list[str], what: str) -> None:
    """Run a compiler command; BuildError with the compiler's first error line on failure."""
    try:
        done = subprocess.run(command, capture_output=True, text=True, errors="replace")
    except OSError as exc:
        raise BuildError(f"cannot run the C compiler {command[0]!r}: {exc.strerror}") from None
    if done.returncode != 0:
        lines = [ln.strip() for ln in done.stderr.splitlines() if ln.strip()]
        first = next((ln for ln in lines if "error" in ln.lower()), lines[0] if lines else "")
        work = Path(command[-1]).parent.parent           # paths relative to the package
        first = first.replace(f"{work}{os.sep}", "")
        raise BuildError(f"compiling {what} failed (exit {done.returncode}): {first}")


def _load(module_file: Path, module_name: str) -> Any:
    spec = importlib.util.spec_from_file_location(module_name, module_file)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Controller:
    """The compiled controller: the point methods of
    :class:`generator.checks.reference.Reference` (coefficients, control, potential, step),
    the C entry points as they are (``run``, ``safe_step``, ``simulate_batch``) and
    :meth:`simulate`, the Python API's result object (needs the design it was built from)."""

    backend = "c"

    def __init__(self, ffi: Any, lib: Any, manifest: dict[str, Any], package: Path,
                 design: Design | None = None) -> None:
        self.ffi, self.lib, self.manifest, self.package = ffi, lib, manifest, package
        self.design = design
        self.name = manifest["name"]
        self.n, self.m = manifest["n"], manifest["m"]
        self.epsilon = manifest["epsilon"]
        self.dtype = np.float64 if manifest["precision"] == "double" else np.float32
        self._ctype = f"{self.name}_real[]"
        self._fn = {f: getattr(lib, f"{self.name}_{f}") for f in
                    ("coefficients", "control", "potential", "step", "simulate")}

    def _real(self, values: Any, what: str) -> np.ndarray:
        """``values`` as an array of the package's real type; complex input is refused (a cast
        would drop the imaginary part with only a warning)."""
        arr = np.asarray(values)
        if np.iscomplexobj(arr):
            raise ValueError(f"{what} must be real, got complex values")
        return np.array(arr, dtype=self.dtype)

    def _vector(self, values: Any, size: int, what: str) -> np.ndarray:
        arr = self._real(values, what).ravel()
        if arr.shape != (size,):
            raise ValueError(f"{what} must have {size} entries, got {arr.size}")
        return arr

    def _buf(self, arr: np.ndarray) -> Any:
        return self.ffi.from_buffer(self._ctype, arr)

    def _check(self, function: str, status: int) -> None:
        if status != OK:
            raise ControllerError(f"{self.name}_{function}", status)

    def _target(self, target: Any) -> Any:
        """The C target argument: ``target``, or the spec's (``<name>_target``) when None."""
        if target is None:
            return getattr(self.lib, f"{self.name}_target")
        return self._buf(self._vector(target, self.n, "target"))

    def coefficients(self, x: Any, target: Any = None) -> np.ndarray:
        """``a(x)`` with P's target ``target`` (None: the spec's)."""
        xs, a = self._vector(x, self.n, "x"), np.zeros(self.n, self.dtype)
        self._check("coefficients", self._fn["coefficients"](self._buf(xs), self._target(target),
                                                             self._buf(a)))
        return a.astype(float)

    def control(self, tau: float, a: Any) -> np.ndarray:
        arr, u = self._vector(a, self.n, "a"), np.zeros(self.m, self.dtype)
        self._check("control", self._fn["control"](float(tau), self._buf(arr), self._buf(u)))
        return u.astype(float)

    def control_interval(self, tau: float, eps: float, a: Any) -> np.ndarray:
        """``<name>_control_interval``: the controls of an interval of length eps at tau."""
        arr, u = self._vector(a, self.n, "a"), np.zeros(self.m, self.dtype)
        fn = getattr(self.lib, f"{self.name}_control_interval")
        self._check("control_interval", fn(float(tau), float(eps), self._buf(arr), self._buf(u)))
        return u.astype(float)

    def coefficients_rule(self, x: Any, rule: str, target: Any = None
                          ) -> tuple[np.ndarray, float]:
        """``<name>_coefficients_rule``: (a, clearance) with rule ``inverse``, ``transpose`` or
        ``s1`` (target None: the spec's)."""
        xs, a = self._vector(x, self.n, "x"), np.zeros(self.n, self.dtype)
        c = self.ffi.new(f"{self.name}_real *")
        fn = getattr(self.lib, f"{self.name}_coefficients_rule")
        self._check("coefficients_rule", fn(self._buf(xs), self._target(target), RULE_CODES[rule],
                                            self._buf(a), c))
        return a.astype(float), float(c[0])

    def safe_step(self, x: Any, level: int = 0, streak: int = 0, target: Any = None
                  ) -> tuple[np.ndarray, int, int, int, dict[str, Any]]:
        """``<name>_safe_step`` from x towards ``target`` (None: the spec's) and the state
        (level, streak): (x after it, level, streak, status, the report's fields). x, the state
        and the report are unchanged unless the status is OK or NO_SAFE_STEP."""
        xs = self._vector(x, self.n, "x").copy()
        goal = self._target(target)
        state = self.ffi.new(f"{self.name}_safe_state *")
        state.level, state.streak = level, streak
        report = self.ffi.new(f"{self.name}_safe_report *")
        status = int(getattr(self.lib, f"{self.name}_safe_step")(self._buf(xs), goal, state,
                                                                 report))
        fields = next(s for s in C_API.structs if s.name == "safe_report").fields
        out = {f.name: (np.array(list(getattr(report, f.name)), dtype=float) if f.length
                        else getattr(report, f.name)) for f in fields}
        return xs.astype(float), int(state.level), int(state.streak), status, out

    def potential(self, x: Any, target: Any = None) -> tuple[float, float]:
        """``(P(x), min_j beta_j(x))``, P with the target ``target`` (None: the spec's)."""
        status, P, c = self.potential_status(x, target)
        self._check("potential", status)
        return P, c

    def potential_status(self, x: Any, target: Any = None) -> tuple[int, float, float]:
        """``<name>_potential`` without raising: ``(status, P, min_j beta_j)``, each value NaN
        where the C wrote none (OUTSIDE_FREE_SPACE writes the clearance, not P)."""
        xs = self._vector(x, self.n, "x")
        P, c = self.ffi.new(f"{self.name}_real *"), self.ffi.new(f"{self.name}_real *")
        P[0] = c[0] = math.nan
        status = int(self._fn["potential"](self._buf(xs), self._target(target), P, c))
        return status, (float(P[0]) if status in (OK, NONFINITE_RESULT) else math.nan), float(c[0])

    def step_with_clearance(self, x: Any, target: Any = None) -> tuple[np.ndarray, float]:
        xs = self._vector(x, self.n, "x").copy()
        c = self.ffi.new(f"{self.name}_real *")
        self._check("step", self._fn["step"](self._buf(xs), self._target(target), c))
        return xs.astype(float), float(c[0])

    def step(self, x: Any, target: Any = None) -> np.ndarray:
        return self.step_with_clearance(x, target)[0]

    def run(self, x0: Any, intervals: int, target: Any = None
            ) -> tuple[np.ndarray, float, int, int]:
        """``<name>_simulate`` towards ``target`` (None: the spec's): (trajectory rows
        completed + 1, min clearance, completed, status)."""
        if intervals < 0:
            raise ValueError("intervals must be >= 0")
        xs = self._vector(x0, self.n, "x0").copy()
        goal = self._target(target)
        traj = np.zeros((intervals + 1, self.n), self.dtype)
        c = self.ffi.new(f"{self.name}_real *")
        done = self.ffi.new(f"{self.name}_count *")
        status = self._fn["simulate"](self._buf(xs), goal, intervals, self._buf(traj.ravel()), c,
                                      done)
        return traj[: done[0] + 1].astype(float), float(c[0]), int(done[0]), int(status)

    def simulate(self, x0: Any = None, *, duration: float | None = None,
                 intervals: int | None = None,
                 progress: Callable[[int, int], None] | None = None) -> "Simulation":
        """The closed loop from ``x0`` (default: the spec's) for ``duration`` (default: the
        spec's) or a number of ``intervals`` of eps, as ``nhoa-gen simulate`` runs it (the
        safe step when the spec's safeguard is on, else ``<name>_simulate``): a
        :class:`generator.pipeline.Simulation` (``.t``, ``.x``, ``.P``, ``.min_beta``,
        ``.status``, ``.reached``, ``.plot()``). A run that stops early says so in its status;
        bad arguments raise ValueError."""
        from ..pipeline import Simulation
        from ..spec.reader import duration_error, interval_count
        from ..tools.simulate import simulate_compiled

        d = self.design
        if d is None:
            raise ValueError("this Controller was built from package files, not from a design: "
                             "simulate needs generator.build(design)")
        if duration is not None and intervals is not None:
            raise ValueError("give duration or intervals, not both")
        if intervals is None:
            length = d.spec.duration if duration is None else float(duration)
            problem = duration_error(length, d.epsilon) if length > 0 else \
                f"must be positive, got {length:g}"
            if problem:
                raise ValueError(f"duration: {problem}")
            intervals = interval_count(length, d.epsilon)
        elif isinstance(intervals, bool) or not isinstance(intervals, int) or intervals < 0:
            raise ValueError(f"intervals must be an integer >= 0, got {intervals!r}")
        start = self._vector(d.spec.x0 if x0 is None else x0, self.n, "x0").astype(float)
        traj = simulate_compiled(d, self, start, intervals, progress=progress)
        return Simulation(d, traj, self.backend)

    def simulate_batch(self, starts: Any, intervals: int, epsilon: float | None = None,
                       gamma: float | None = None, substeps: int | None = None,
                       target: Any = None, tolerance: float = 0.0,
                       safeguard: str | None = None, coefficients: str | None = None,
                       floor: int | None = None, regrowth: int | None = None,
                       margin: float | None = None, u_max: float | None = None,
                       near_boundary: str | None = None, budget: int | None = None,
                       lanes: bool = False) -> dict[str, np.ndarray]:
        """``<name>_simulate_batch`` (``lanes``: ``<name>_simulate_lanes``, the same outcomes
        computed in SIMD lanes: bit for bit, or within sin/cos roundoff where the manifest's
        ``lanes_bit_for_bit`` is false) over the rows of ``starts`` (defaults: the package's eps,
        gamma, substeps, target and safe-step settings; u_max None or inf: no bound; budget:
        BUDGET_PER_INTERVAL x substeps per interval of the horizon, at most 2^31 - 1). Returns
        arrays keyed by the fields of ``<name>_outcome``."""
        xs = np.ascontiguousarray(self._real(starts, "starts"))
        if xs.ndim == 1 and xs.size in (0, self.n):      # no start, or a single one
            xs = xs.reshape(-1, self.n)
        if xs.ndim != 2 or xs.shape[1] != self.n:
            raise ValueError(f"starts must have {self.n} columns (one start per row), "
                             f"got shape {xs.shape}")
        goal = self._vector(self.manifest["target"] if target is None else target, self.n,
                            "target")
        count = len(xs)
        params = self.ffi.new(f"{self.name}_batch_params *")
        params.epsilon = self.epsilon if epsilon is None else epsilon
        params.gamma = self.manifest["gamma"] if gamma is None else gamma
        params.substeps = self.manifest["substeps"] if substeps is None else substeps
        params.target = goal.tolist()
        params.tolerance = tolerance
        guard = self.manifest["safeguard"]
        params.safeguard = SAFEGUARD_CODES[guard["mode"] if safeguard is None else safeguard]
        params.coefficients = COEFFICIENT_CODES[
            self.manifest["coefficients"] if coefficients is None else coefficients]
        params.floor = guard["floor"] if floor is None else floor
        params.regrowth = guard["regrowth"] if regrowth is None else regrowth
        params.margin = guard["margin"] if margin is None else margin
        bound = guard["u_max"] if u_max is None else u_max
        params.u_max = 0.0 if bound is None or math.isinf(bound) else bound
        params.near_boundary = NEAR_BOUNDARY_CODES[
            guard["near_boundary"] if near_boundary is None else near_boundary]
        params.budget = (min(2 ** 31 - 1, max(1, intervals) * params.substeps
                             * BUDGET_PER_INTERVAL) if budget is None else budget)
        out = self.ffi.new(f"{self.name}_outcome[]", max(count, 1))
        entry = "simulate_lanes" if lanes else "simulate_batch"
        self._check(entry, getattr(self.lib, f"{self.name}_{entry}")(
            self._buf(xs.ravel()), count, intervals, params, out))
        size = self.ffi.sizeof(f"{self.name}_outcome")
        ctypes = {"{p}_real": self.dtype, "{p}_count": np.int32, "int32_t": np.int32}
        fields = {f.name: (ctypes[f.ctype], self.n if f.length else 1)
                  for f in next(s for s in C_API.structs if s.name == "outcome").fields}
        dtype = np.dtype({"names": list(fields),
                          "formats": [(t, k) if k > 1 else t for t, k in fields.values()],
                          "offsets": [self.ffi.offsetof(f"{self.name}_outcome", f) for f in fields],
                          "itemsize": size})
        rows = np.frombuffer(self.ffi.buffer(out, size * count), dtype=dtype, count=count)
        return {f: np.array(rows[f]) for f in fields}
