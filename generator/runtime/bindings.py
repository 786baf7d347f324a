"""Build a generated package through cffi (API mode) and wrap it as a :class:`Controller`.

Builds are cached in ``$NHOA_GEN_CACHE`` (default ``~/.cache/nhoa-gen``), keyed by the
package's content hash, so a design is compiled once. cffi releases the GIL during C calls.
"""
from __future__ import annotations

import importlib.util
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import cffi
import numpy as np

from ..codegen import package as codegen
from ..codegen.api import C_API, Api
from ..symbolic.designer import Design

#: ``{code: text}``, as ``<name>_status_string`` returns it; the codes by name below
STATUS = C_API.texts()
OK, NONFINITE_INPUT, OUTSIDE_FREE_SPACE, SINGULAR, TAU_OUT_OF_RANGE, STEP_LEFT_FREE_SPACE, \
    NONFINITE_RESULT, BAD_ARGUMENT = (C_API.status(name).value for name in (
        "OK", "NONFINITE_INPUT", "OUTSIDE_FREE_SPACE", "SINGULAR", "TAU_OUT_OF_RANGE",
        "STEP_LEFT_FREE_SPACE", "NONFINITE_RESULT", "BAD_ARGUMENT"))
CFLAGS = ["-std=c99", "-O2"]


class BuildError(RuntimeError):
    """The C compiler or cffi could not build a package: one line (the CLI's exit code 1)."""


class ControllerError(RuntimeError):
    """A generated C function returned a non-zero status."""

    def __init__(self, function: str, status: int) -> None:
        self.function, self.status = function, status
        super().__init__(f"{function}: status {status} ({STATUS.get(status, 'unknown')})")


def cache_dir() -> Path:
    root = os.environ.get("NHOA_GEN_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "nhoa-gen"


def cdef(name: str, real: str, n: int, api: Api = C_API) -> str:
    """The C declarations cffi needs (the header's API, without its macros)."""
    return api.cdef(name, real, n)


def build(design: Design, precision: str = "double") -> "Controller":
    """Generate, compile (or reuse the cached build) and load the C controller of a design."""
    return build_package(codegen.render(design, precision))


def build_package(files: dict[str, str]) -> "Controller":
    """Compile (or reuse the cached build of) a rendered package, ``{file name: text}``."""
    meta = json.loads(files["manifest.json"])
    name, precision = meta["name"], meta["precision"]
    key = f"{name}-{precision}-{meta['package_sha256'][:16]}"
    target = cache_dir() / key
    if not (target / "built").is_file():
        _compile(files, name, precision, key, target, meta["n"])
    module = _load(target, _module_name(key))
    return Controller(module.ffi, module.lib, meta, target / "package")


def _module_name(key: str) -> str:
    return "_nhoa_" + key.replace("-", "_")


def _compile(files: dict[str, str], name: str, precision: str, key: str, target: Path,
             n: int) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=target.parent))
    try:
        package = work / "package"
        package.mkdir()
        for fname, text in files.items():
            (package / fname).write_text(text)
        ffi = cffi.FFI()
        ffi.cdef(cdef(name, "double" if precision == "double" else "float", n))
        ffi.set_source(_module_name(key), f'#include "{name}.h"',
                       sources=[str(package / f"{name}.c"), str(package / f"{name}_sim.c")],
                       include_dirs=[str(package)], extra_compile_args=CFLAGS,
                       libraries=["m"])
        try:
            ffi.compile(tmpdir=str(work / "build"), verbose=False)
        except (cffi.VerificationError, cffi.CDefError) as exc:
            message = " ".join(str(exc).split())
            raise BuildError(f"cannot build the {name} package ({precision}): {message}") from None
        (work / "built").write_text(key + "\n")
        try:
            os.replace(work, target)
        except OSError:            # another process finished the same build first
            if not (target / "built").is_file():
                raise
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)


def _load(target: Path, module_name: str) -> Any:
    candidates = sorted((target / "build").glob(module_name + "*.so")) + \
        sorted((target / "build").glob(module_name + "*.pyd"))
    if not candidates:
        raise RuntimeError(f"the build in {target} has no extension module")
    spec = importlib.util.spec_from_file_location(module_name, candidates[0])
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


class Controller:
    """The compiled controller, with the same methods as :class:`generator.reference.Reference`."""

    backend = "c"

    def __init__(self, ffi: Any, lib: Any, manifest: dict[str, Any], package: Path) -> None:
        self.ffi, self.lib, self.manifest, self.package = ffi, lib, manifest, package
        self.name = manifest["name"]
        self.n, self.m = manifest["n"], manifest["m"]
        self.epsilon = manifest["epsilon"]
        self.dtype = np.float64 if manifest["precision"] == "double" else np.float32
        self._ctype = f"{self.name}_real[]"
        self._fn = {f: getattr(lib, f"{self.name}_{f}") for f in
                    ("coefficients", "control", "potential", "step", "simulate")}

    def _vector(self, values: Any, size: int, what: str) -> np.ndarray:
        arr = np.array(values, dtype=self.dtype).ravel()
        if arr.shape != (size,):
            raise ValueError(f"{what} must have {size} entries, got {arr.size}")
        return arr

    def _buf(self, arr: np.ndarray) -> Any:
        return self.ffi.from_buffer(self._ctype, arr)

    def _check(self, function: str, status: int) -> None:
        if status != OK:
            raise ControllerError(f"{self.name}_{function}", status)

    def coefficients(self, x: Any) -> np.ndarray:
        xs, a = self._vector(x, self.n, "x"), np.zeros(self.n, self.dtype)
        self._check("coefficients", self._fn["coefficients"](self._buf(xs), self._buf(a)))
        return a.astype(float)

    def control(self, tau: float, a: Any) -> np.ndarray:
        arr, u = self._vector(a, self.n, "a"), np.zeros(self.m, self.dtype)
        self._check("control", self._fn["control"](float(tau), self._buf(arr), self._buf(u)))
        return u.astype(float)

    def potential(self, x: Any) -> tuple[float, float]:
        """``(P(x), min_j beta_j(x))``."""
        xs = self._vector(x, self.n, "x")
        P, c = self.ffi.new(f"{self.name}_real *"), self.ffi.new(f"{self.name}_real *")
        self._check("potential", self._fn["potential"](self._buf(xs), P, c))
        return float(P[0]), float(c[0])

    def step_with_clearance(self, x: Any) -> tuple[np.ndarray, float]:
        xs = self._vector(x, self.n, "x").copy()
        c = self.ffi.new(f"{self.name}_real *")
        self._check("step", self._fn["step"](self._buf(xs), c))
        return xs.astype(float), float(c[0])

    def step(self, x: Any) -> np.ndarray:
        return self.step_with_clearance(x)[0]

    def run(self, x0: Any, intervals: int) -> tuple[np.ndarray, float, int, int]:
        """``<name>_simulate``: (trajectory rows completed + 1, min clearance, completed, status)."""
        if intervals < 0:
            raise ValueError("intervals must be >= 0")
        xs = self._vector(x0, self.n, "x0").copy()
        traj = np.zeros((intervals + 1, self.n), self.dtype)
        c = self.ffi.new(f"{self.name}_real *")
        done = self.ffi.new(f"{self.name}_count *")
        status = self._fn["simulate"](self._buf(xs), intervals, self._buf(traj.ravel()), c, done)
        return traj[: done[0] + 1].astype(float), float(c[0]), int(done[0]), int(status)

    def simulate(self, x0: Any, intervals: int) -> np.ndarray:
        """``(intervals + 1, n)`` samples x(t_j); raises :class:`ControllerError` on failure."""
        traj, _, _, status = self.run(x0, intervals)
        self._check("simulate", status)
        return traj

    def simulate_batch(self, starts: Any, intervals: int, epsilon: float | None = None,
                       gamma: float | None = None, substeps: int | None = None,
                       target: Any = None, tolerance: float = 0.0) -> dict[str, np.ndarray]:
        """``<name>_simulate_batch`` over the rows of ``starts`` (defaults: the package's eps,
        gamma, substeps and target). Returns arrays keyed by the fields of ``<name>_outcome``."""
        xs = np.ascontiguousarray(np.asarray(starts, dtype=self.dtype).reshape(-1, self.n))
        count = len(xs)
        params = self.ffi.new(f"{self.name}_batch_params *")
        params.epsilon = self.epsilon if epsilon is None else epsilon
        params.gamma = self.manifest["gamma"] if gamma is None else gamma
        params.substeps = self.manifest["substeps"] if substeps is None else substeps
        params.target = list(self.manifest["target"] if target is None else target)
        params.tolerance = tolerance
        out = self.ffi.new(f"{self.name}_outcome[]", max(count, 1))
        self._check("simulate_batch", getattr(self.lib, f"{self.name}_simulate_batch")(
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
