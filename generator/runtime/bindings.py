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
from ..symbolic.designer import Design

STATUS = {
    0: "ok", 1: "non-finite input", 2: "state outside the free space",
    3: "F(x) is singular or ill-conditioned", 4: "tau outside [0, eps)",
    5: "an RK4 substep left the free space", 6: "a computed value is not finite",
    7: "NULL pointer or negative count",
}
OK, NONFINITE_INPUT, OUTSIDE_FREE_SPACE, SINGULAR, TAU_OUT_OF_RANGE = 0, 1, 2, 3, 4
STEP_LEFT_FREE_SPACE, NONFINITE_RESULT, BAD_ARGUMENT = 5, 6, 7
CFLAGS = ["-std=c99", "-O2"]


class ControllerError(RuntimeError):
    """A generated C function returned a non-zero status."""

    def __init__(self, function: str, status: int) -> None:
        self.function, self.status = function, status
        super().__init__(f"{function}: status {status} ({STATUS.get(status, 'unknown')})")


def cache_dir() -> Path:
    root = os.environ.get("NHOA_GEN_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "nhoa-gen"


def cdef(name: str, real: str, n: int) -> str:
    """The C declarations cffi needs (the header's API, without its macros)."""
    p = name
    return f"""
typedef {real} {p}_real;
const char *{p}_status_string(int status);
int {p}_coefficients(const {p}_real *x, {p}_real *a);
int {p}_control({p}_real tau, const {p}_real *a, {p}_real *u);
int {p}_potential(const {p}_real *x, {p}_real *P, {p}_real *clearance);
int {p}_step({p}_real *x, {p}_real *min_clearance);
int {p}_simulate({p}_real *x, long intervals, {p}_real *trajectory, {p}_real *min_clearance,
                 long *completed);
typedef struct {{
    {p}_real epsilon; {p}_real gamma; int substeps; {p}_real target[{n}]; {p}_real tolerance;
}} {p}_batch_params;
typedef struct {{
    int status; long completed; long first_within; {p}_real x[{n}]; {p}_real distance;
    {p}_real min_clearance; {p}_real max_control;
}} {p}_outcome;
int {p}_simulate_batch(const {p}_real *starts, long count, long intervals,
                       const {p}_batch_params *params, {p}_outcome *outcomes);
"""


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
        ffi.compile(tmpdir=str(work / "build"), verbose=False)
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
        done = self.ffi.new("long *")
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
        out = self.ffi.new(f"{self.name}_outcome[]", max(count, 1))
        self._check("simulate_batch", getattr(self.lib, f"{self.name}_simulate_batch")(
            self._buf(xs.ravel()), count, intervals, params, out))
        size = self.ffi.sizeof(f"{self.name}_outcome")
        long_t = np.int64 if self.ffi.sizeof("long") == 8 else np.int32
        fields = {"status": (np.intc, 1), "completed": (long_t, 1), "first_within": (long_t, 1),
                  "x": (self.dtype, self.n), "distance": (self.dtype, 1),
                  "min_clearance": (self.dtype, 1), "max_control": (self.dtype, 1)}
        dtype = np.dtype({"names": list(fields),
                          "formats": [(t, k) if k > 1 else t for t, k in fields.values()],
                          "offsets": [self.ffi.offsetof(f"{self.name}_outcome", f) for f in fields],
                          "itemsize": size})
        rows = np.frombuffer(self.ffi.buffer(out, size * count), dtype=dtype, count=count)
        return {f: np.array(rows[f]) for f in fields}
