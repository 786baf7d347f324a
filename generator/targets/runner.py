"""Embedded targets: the generated package cross-compiled for Cortex-M and run under QEMU.

``target_test(design, "cortex-m4f")`` renders the package and a test harness
(``templates/target/*.j2``), builds both with ``arm-none-eabi-gcc`` for QEMU's MPS2 board of
the target, runs the harness under ``qemu-system-arm`` with semihosting, reads back the exact
bits of every result, and compares them with the host build in the same precision and with the
sympy/numpy reference. It also reports what the controller costs: flash per function and for a
whole image (libm, libgcc and libc included), .data and .bss, and the stack depth of
``<name>_step``, statically from ``-fstack-usage`` and measured on the target.

Everything happens in a temporary directory; nothing is written elsewhere.
"""
from __future__ import annotations

import json
import math
import re
import shutil
import struct
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import jinja2
import numpy as np

from ..codegen import package as codegen
from ..codegen.backend import C
from ..codegen.printer import PRECISIONS
from ..symbolic.designer import Design, free_samples, sampling_box


@dataclass(frozen=True)
class Target:
    """One embedded target: compiler flags and the QEMU board that runs it."""

    name: str
    cflags: tuple[str, ...]
    machine: str
    precision: str          # the default precision: what the hardware computes natively
    fpu: bool               # the start-up code must enable the FPU
    description: str


TARGETS = {
    "cortex-m4f": Target("cortex-m4f", ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16",
                                        "-mfloat-abi=hard"),
                         "mps2-an386", "float", True,
                         "Cortex-M4 with the single-precision FPv4-SP FPU, hard-float ABI"),
    "cortex-m3": Target("cortex-m3", ("-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft"),
                        "mps2-an385", "double", False,
                        "Cortex-M3 without FPU, soft-float ABI"),
}

#: The compile flags of every object that is compared. -std=c99 already implies
#: -ffp-contract=off; it is given explicitly because with fused multiply-adds (the M4F has
#: them, and GCC fuses under gnu99) the target's results differ from the host's.
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-ffunction-sections", "-fdata-sections")
#: The library must compile as cleanly for the target as for the host.
WARNINGS = ("-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wdouble-promotion", "-Wshadow")
#: The library objects also report their stack frames and their call graph.
STACK_FLAGS = ("-fstack-usage", "-fcallgraph-info=su")
LDFLAGS = ("-nostartfiles", "--specs=nano.specs", "-Wl,--gc-sections")
LIBS = ("-lm",)          # libc (newlib-nano) and libgcc come with the driver

TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "qemu-system-arm")
PACKAGES = "gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
INSTALL_HINT = f"apt-get install -y --no-install-recommends {PACKAGES}"

FLASH_KIB, RAM_KIB = 4096, 4096     # MPS2 boards: 4 MiB of code at 0x0, RAM at 0x20000000
STACK_BYTES = 65536                  # the harness's stack region (painted around _step)
STACK_MARGIN = 64                    # bytes below sp left unpainted (the harness's own use)
FAULT_EXIT = 250                     # exit code of the fault handler
QEMU_TIMEOUT = 30.0                  # s; the harness runs in well under a second
LINE_BYTES = 512

CASES = 8               # free-space states evaluated on the target
CANDIDATES = 400        # random free-space states drawn to find them
SEED = 23
#: A state is used only if its reference interval keeps min_j beta_j above this, so that
#: rounding cannot decide whether the target's interval leaves the free space.
CLEARANCE_MARGIN = 1e-3
#: tau / eps of the controls evaluated at each state (and the largest tau below eps).
TAU_FRACTIONS = (0.0, 1 / 7, 0.25, 1 / 3, 0.5, 0.77)

#: Machine epsilon (1 ULP at 1.0) of each precision.
UNIT = {"double": 2.0 ** -52, "float": 2.0 ** -23}

# -- tolerances -----------------------------------------------------------------------------------
# Errors are relative to the largest component: max_i |t_i - h_i| / max_i |h_i| (for the
# clearance, which is a difference of O(1) terms, |t - h| / max(1, |h|)).
#
# Against the host build in the same precision. Host and target run the same C with IEEE 754
# binary32/binary64 arithmetic, round to nearest, no contraction (-ffp-contract=off on both;
# x86-64 SSE has no excess precision; libgcc's soft-float routines round correctly), and sqrt
# is correctly rounded in both libms. What differs is the libm: newlib's sin/cos/cbrt and
# glibc's each stay within about 1 ULP of the exact value, so they can disagree by 1-2 ULP. A
# single call (coefficients, control, potential) combines a handful of them (the S3 term
# c cos1 sin2 with c ~ cbrt(a): three; F of the rolling disc: cos and sin of x3, then an LU of
# condition ~2.6), so it differs by a few ULP of its terms. HOST_ULP = 16 ULP of the largest
# component allows for that and for the partial cancellation of terms in a sum u_k.
# (Measured: 0 for coefficients and potential where no libm call but sqrt is involved, at most
# 2 ULP for the controls.)
HOST_ULP = 16
# One interval is SUBSTEPS RK4 steps of 4 stages, each evaluating the controls: with
# SUBSTEPS = 100 up to ~1200 libm calls, each a possible 1-2 ULP difference in a control value.
# Independent differences add up like a random walk, sqrt(1200) ~ 35 ULP in the controls, and
# enter x through eps |f(x)| times the control error, which is at most of the size of x here:
# about 35 ULP relative, 2e-6 in float and 4e-15 in double. HOST_INTERVAL is 5 times that
# estimate in float (1e-5, an order below the reference bound 1e-4) and 50 times in double
# (2e-13, almost three orders below 1e-10). (Measured: about 4e-7 and 2e-15.)
HOST_INTERVAL = {"float": 1e-5, "double": 2e-13}
# Against the sympy/numpy reference (double, evaluated at exactly the target's inputs): the
# bounds of tests/test_bindings.py. Double: coefficients and controls 1e-12, an interval
# 1e-10. Float: 1e-4 for everything, the float interval bound justified there (random walk of
# ~1.6e4 float roundings per interval ~ 8e-6, times ~10); a single call is far inside it.
REFERENCE_SINGLE = {"double": 1e-12, "float": 1e-4}
REFERENCE_INTERVAL = {"double": 1e-10, "float": 1e-4}

QUANTITIES = ("coefficients", "control", "potential", "step", "step_clearance")
SINGLE = ("coefficients", "control", "potential")

#: Symbols the library objects must not use: allocation and stdio.
FORBIDDEN = {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "sprintf", "snprintf",
             "vprintf", "vfprintf", "vsprintf", "vsnprintf", "puts", "fputs", "putchar", "fputc",
             "putc", "fwrite", "fread", "fopen", "fclose", "fflush", "getchar", "fgets", "scanf",
             "fscanf", "sscanf", "perror", "_write", "_read", "_sbrk", "sbrk", "exit", "abort",
             "__assert_func", "_impure_ptr", "stdout", "stderr"}


class ToolchainError(RuntimeError):
    """The cross toolchain or QEMU is not installed."""


class TargetError(RuntimeError):
    """target-test could not get as far as comparing numbers (no usable states)."""


def bounds(precision: str) -> dict[str, dict[str, float]]:
    """The tolerance of each quantity, against the host build and against the reference."""
    single = HOST_ULP * UNIT[precision]
    return {
        "host": {q: single if q in SINGLE else HOST_INTERVAL[precision] for q in QUANTITIES},
        "reference": {q: REFERENCE_SINGLE[precision] if q in SINGLE
                      else REFERENCE_INTERVAL[precision] for q in QUANTITIES},
    }


def missing_tools() -> list[str]:
    """The tools (and newlib) that target-test needs and cannot find."""
    missing = [t for t in TOOLS if shutil.which(t) is None]
    gcc = shutil.which("arm-none-eabi-gcc")
    if gcc:
        found = subprocess.run([gcc, "-print-file-name=nano.specs"], capture_output=True,
                               text=True).stdout.strip()
        if not Path(found).is_file():
            missing.append("newlib (nano.specs)")
    return missing


def require_toolchain() -> None:
    missing = missing_tools()
    if missing:
        raise ToolchainError(f"missing {', '.join(missing)}; install with: {INSTALL_HINT}")


# -- results --------------------------------------------------------------------------------------
@dataclass
class TargetResult:
    """What target-test found: the comparison, the sizes and the stack."""

    name: str
    target: str
    machine: str
    precision: str
    cases: int
    errors: dict[str, dict[str, float]]      # {"host"|"reference": {quantity: max rel error}}
    bounds: dict[str, dict[str, float]]
    failures: list[str]
    functions: dict[str, int]                # flash bytes of the controller's functions
    text_bytes: int                          # the controller's .text and .rodata
    lib_data_bytes: int                      # the controller's own .data and .bss (0)
    lib_bss_bytes: int
    data_bytes: int                          # .data and .bss of the whole image
    bss_bytes: int
    image_text_bytes: int                    # the whole image (full library)
    realtime_text_bytes: int                 # an image with coefficients/control/potential only
    stack_bytes: int                         # static stack depth of <name>_step
    stack_measured_bytes: int                # measured on the target, libm/libgcc included
    stack_external: list[str]                # what the static figure does not cover
    imports: list[str]                       # undefined symbols of the library objects
    wall_s: float
    probes: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failures

    @property
    def max_rel_err(self) -> float:
        """The largest relative error against the host build in the same precision."""
        return max(self.errors["host"].values())

    def to_json(self) -> dict[str, Any]:
        return {
            "target": self.target, "precision": self.precision, "ok": self.ok,
            "cases": self.cases, "max_rel_err": self.max_rel_err,
            "text_bytes": self.text_bytes, "data_bytes": self.data_bytes,
            "bss_bytes": self.bss_bytes, "stack_bytes": self.stack_bytes,
            "image_text_bytes": self.image_text_bytes,
            "name": self.name, "machine": self.machine, "errors": self.errors,
            "bounds": self.bounds, "failures": self.failures, "functions": self.functions,
            "lib_data_bytes": self.lib_data_bytes, "lib_bss_bytes": self.lib_bss_bytes,
            "realtime_text_bytes": self.realtime_text_bytes,
            "stack_measured_bytes": self.stack_measured_bytes,
            "stack_external": self.stack_external, "imports": self.imports,
            "probes": self.probes, "wall_s": self.wall_s,
        }

    def summary(self) -> list[str]:
        p, unit = self.precision, UNIT[self.precision]
        single = max(self.errors["host"][q] for q in SINGLE)
        head = (f"{self.name} on {self.target} ({self.machine}, {p}): "
                f"{'ok' if self.ok else 'FAILED'}, {self.cases} states, max relative error "
                f"{self.max_rel_err:.3g} against the host {p} build (single calls: "
                f"{single / unit:.1f} ULP)")
        lines = [head]
        for side, what in (("host", f"host {p} build"), ("reference", "reference (double)")):
            parts = [f"{q} {self.errors[side][q]:.3g} (<= {self.bounds[side][q]:.3g})"
                     for q in QUANTITIES]
            lines.append(f"  vs the {what}: " + ", ".join(parts))
        lines.append(f"  {len(self.probes)} status probes: " + ", ".join(
            f"{pr['label']} -> {pr['target']}" for pr in self.probes))
        top = sorted(self.functions.items(), key=lambda kv: -kv[1])
        lines.append(f"  flash: controller {self.text_bytes} B (" +
                     ", ".join(f"{f} {b}" for f, b in top) + ")")
        lines.append(f"  flash: whole image {self.image_text_bytes} B with libm, libgcc and "
                     f"libc ({self.realtime_text_bytes} B without the simulator _step/_simulate)")
        lines.append(f"  RAM: .data {self.data_bytes} B, .bss {self.bss_bytes} B (the "
                     f"controller's own: {self.lib_data_bytes} and {self.lib_bss_bytes}); stack of "
                     f"{self.name}_step {self.stack_bytes} B static (-fstack-usage), "
                     f"{self.stack_measured_bytes} B measured with libm and libgcc")
        lines.append(f"  library imports: {', '.join(self.imports)}")
        for f in self.failures:
            lines.append(f"  FAIL {f}")
        lines.append(f"  took {self.wall_s:.1f} s")
        return lines


# -- literals -------------------------------------------------------------------------------------
def c_hex(value: float, precision: str) -> str:
    """``value`` as an exact C99 literal of the precision: a hex float, or NAN/INFINITY."""
    if math.isnan(value):
        return "(real)NAN"
    if math.isinf(value):
        return "(real)INFINITY" if value > 0 else "-(real)INFINITY"
    if precision == "float":
        rounded = float(np.float32(value))
        if rounded != value:
            raise ValueError(f"{value!r} is not a float")
        return rounded.hex() + "f"
    return float(value).hex()


def from_hex(text: str, precision: str) -> float:
    bits = int(text, 16)
    if precision == "float":
        return struct.unpack("<f", struct.pack("<I", bits))[0]
    return struct.unpack("<d", struct.pack("<Q", bits))[0]


def rounded(values: Any, precision: str) -> np.ndarray:
    """``values`` rounded to the precision, as float64 (exact)."""
    dtype = np.float32 if precision == "float" else np.float64
    return np.asarray(values, dtype=dtype).astype(np.float64)


def rel_err(got: Any, expected: Any) -> float:
    got, expected = np.asarray(got, float), np.asarray(expected, float)
    if not np.all(np.isfinite(got)):
        return math.inf
    scale = float(np.max(np.abs(expected)))
    diff = float(np.max(np.abs(got - expected)))
    return diff / scale if scale > 0 else diff


def clearance_err(got: float, expected: float) -> float:
    if not math.isfinite(got):
        return math.inf
    return abs(got - expected) / max(1.0, abs(expected))


# -- the cases ------------------------------------------------------------------------------------
@dataclass
class Cases:
    """The inputs fed to the target, with the host build's and the reference's results."""

    states: np.ndarray          # (N, n), exact in the precision
    held: np.ndarray            # (N, n): the host build's a(x), fed to _control
    taus: np.ndarray            # (T,)
    host: dict[str, list[Any]]
    reference: dict[str, list[Any]]
    probes: list[dict[str, Any]]


def select_cases(design: Design, precision: str, host: Any, ref: Any,
                 count: int = CASES) -> Cases:
    """``count`` free-space states whose reference interval stays in the free space with a
    margin, the control times, the status probes, and what host and reference compute there."""
    from ..runtime.bindings import ControllerError

    spec = design.spec
    box = sampling_box(spec, design.symbolic)
    # rows 0 and 1 are x0 and the target (grad P = 0 at the target): random states only
    candidates = free_samples(spec, design.symbolic, box, CANDIDATES, seed=SEED)[2:]
    states, steps = [], []
    for x in candidates:
        x = rounded(x, precision)
        y, least = ref.step_with_clearance(x)
        if not least > CLEARANCE_MARGIN:
            continue
        try:
            host.step(x)
        except ControllerError:
            continue
        states.append(x)
        steps.append((y, least))
        if len(states) == count:
            break
    if len(states) < count:
        raise TargetError(f"{design.name}: only {len(states)} of {count} random free-space "
                          f"states stay in the free space for one interval")
    eps = design.epsilon
    dtype = np.float32 if precision == "float" else np.float64
    eps_c = dtype(eps)
    last = np.nextafter(eps_c, dtype(0))      # the largest tau the C accepts
    taus = rounded([*(f * eps for f in TAU_FRACTIONS), float(last)], precision)

    hst: dict[str, list[Any]] = {q: [] for q in ("coefficients", "control", "potential", "step")}
    refr: dict[str, list[Any]] = {q: [] for q in ("coefficients", "control", "potential", "step")}
    held = []
    for x, (y, least) in zip(states, steps):
        a = host.coefficients(x)
        held.append(a)
        hst["coefficients"].append(a)
        hst["control"].append([host.control(t, a) for t in taus])
        hst["potential"].append(host.potential(x))
        hst["step"].append(host.step_with_clearance(x))
        refr["coefficients"].append(ref.coefficients(x))
        refr["control"].append([ref.control(t, a) for t in taus])
        refr["potential"].append((ref.potential(x), ref.clearance(x)))
        refr["step"].append((y, least))
    return Cases(np.array(states), np.array(held), taus, hst, refr,
                 probes(design, precision, host, states[0], held[0], float(eps_c)))


def probes(design: Design, precision: str, host: Any, x: np.ndarray, a: np.ndarray,
           eps: float) -> list[dict[str, Any]]:
    """Status probes: bad inputs whose status the target must report as the host does."""
    from ..runtime.bindings import ControllerError

    n = design.n
    nan = [math.nan] + list(x[1:])
    inf_a = [math.inf] + list(a[1:])
    out: list[dict[str, Any]] = [
        {"label": "coefficients(NaN x)", "call": "coefficients", "x": nan},
        {"label": "control(tau = NaN)", "call": "control", "tau": math.nan, "a": list(a)},
        {"label": "control(tau = eps)", "call": "control", "tau": eps, "a": list(a)},
        {"label": "control(tau < 0)", "call": "control", "tau": -eps / 4, "a": list(a)},
        {"label": "control(a = Inf)", "call": "control", "tau": 0.0, "a": inf_a},
    ]
    outside = outside_state(design, precision)
    if outside is not None:
        out += [{"label": f"{call}(x outside)", "call": call, "x": list(outside)}
                for call in ("coefficients", "potential", "step")]
    for probe in out:
        try:
            if probe["call"] == "control":
                host.control(rounded([probe["tau"]], precision)[0], probe["a"])
            elif probe["call"] == "coefficients":
                host.coefficients(probe["x"])
            elif probe["call"] == "potential":
                host.potential(probe["x"])
            else:
                host.step(probe["x"])
            probe["host"] = 0
        except ControllerError as exc:
            probe["host"] = exc.status
        assert len(probe.get("x", x)) == n
    return out


def outside_state(design: Design, precision: str) -> np.ndarray | None:
    """A state of the sampling box that is clearly outside the free space, if there is one."""
    box = sampling_box(design.spec, design.symbolic)
    rng = np.random.default_rng(SEED)
    points = rounded(box[:, 0] + (box[:, 1] - box[:, 0]) * rng.random((2000, design.n)),
                     precision)
    for x in points:
        if design.clearance(x) < -0.01:
            return x
    return None


# -- the build ------------------------------------------------------------------------------------
def environment() -> jinja2.Environment:
    """The templates, with codegen's settings: StrictUndefined, trailing newlines kept."""
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(C.template_dir())),
                              undefined=jinja2.StrictUndefined, autoescape=False,
                              keep_trailing_newline=True)


def render_target(design: Design, target: Target, precision: str, cases: Cases,
                  manifest: dict[str, Any]) -> dict[str, str]:
    """The harness, the start-up code, the linker script and the size images."""
    env = environment()
    prec = PRECISIONS[precision]
    env.filters["lit"] = prec.literal
    p = design.name

    def hexes(values: Sequence[float]) -> list[str]:
        return [c_hex(float(v), precision) for v in values]

    context = {
        "m": manifest, "p": p, "P": p.upper(), "real": prec.ctype, "lit": prec.literal,
        "precision": precision, "bits": 32 if precision == "float" else 64,
        "target": target, "fault_exit": FAULT_EXIT, "flash_kib": FLASH_KIB, "ram_kib": RAM_KIB,
        "stack_bytes": STACK_BYTES, "stack_margin": STACK_MARGIN, "line_bytes": LINE_BYTES,
        "cases": [{"x": hexes(x), "a": hexes(a)} for x, a in zip(cases.states, cases.held)],
        "taus": hexes(cases.taus),
        "probes": [{"label": pr["label"], "call": pr["call"],
                    "x": hexes(rounded(pr.get("x", []), precision)),
                    "a": hexes(rounded(pr.get("a", []), precision)),
                    "tau": c_hex(float(rounded([pr.get("tau", 0.0)], precision)[0]), precision)}
                   for pr in cases.probes],
    }
    files = {
        "startup.c": env.get_template("target/startup.c.j2").render(context),
        "link.ld": env.get_template("target/link.ld.j2").render(context),
        "harness.c": env.get_template("target/harness.c.j2").render(context),
        "image_full.c": env.get_template("target/image.c.j2").render(context, full=True),
        "image_realtime.c": env.get_template("target/image.c.j2").render(context, full=False),
    }
    return files


def _run(cmd: list[str], cwd: Path, what: str, timeout: float = 120.0) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise TargetBuildError(f"{what} failed ({' '.join(cmd)}):\n{proc.stdout}{proc.stderr}")
    return proc.stderr


class TargetBuildError(RuntimeError):
    """The cross build failed: the generated C does not build for the target."""


@dataclass
class Build:
    work: Path
    objects: list[Path]          # the library objects
    images: dict[str, Path]      # harness, full, realtime
    warnings: str


def build(design: Design, target: Target, precision: str, files: dict[str, str],
          work: Path) -> Build:
    """Compile the library (strict warnings, stack usage) and link the three images."""
    gcc = shutil.which("arm-none-eabi-gcc") or "arm-none-eabi-gcc"
    for name, text in files.items():
        (work / name).write_text(text)
    p = design.name
    base = [gcc, *target.cflags, *CFLAGS]
    lib_sources = [f"{p}.c", f"{p}_sim.c"]
    jobs: list[tuple[list[str], str]] = [
        ([*base, *WARNINGS, *STACK_FLAGS, "-c", src, "-o", src[:-2] + ".o"], f"compiling {src}")
        for src in lib_sources]
    # GCC would turn the start-up's copy and clear loops into memcpy/memset calls, which the
    # size report would then charge to the image.
    jobs += [([*base, "-Wall", "-Wextra", "-Werror",
               *(["-fno-tree-loop-distribute-patterns"] if src == "startup.c" else []),
               "-c", src, "-o", src[:-2] + ".o"], f"compiling {src}")
             for src in ("startup.c", "harness.c", "image_full.c", "image_realtime.c")]
    with ThreadPoolExecutor(max_workers=4) as pool:
        warnings = list(pool.map(lambda job: _run(job[0], work, job[1]), jobs))
    objects = [work / (src[:-2] + ".o") for src in lib_sources]
    images = {}
    for image, main in (("harness", "harness.o"), ("full", "image_full.o"),
                        ("realtime", "image_realtime.o")):
        elf = work / f"{image}.elf"
        _run([gcc, *target.cflags, *LDFLAGS, "-T", "link.ld", f"-Wl,-Map={image}.map",
              "startup.o", main, *(o.name for o in objects), *LIBS, "-o", elf.name], work,
             f"linking {image}.elf")
        images[image] = elf
    lib_warnings = "".join(warnings[:len(lib_sources)])
    return Build(work, objects, images, lib_warnings)


# -- sizes, stack and symbols ---------------------------------------------------------------------
def section_sizes(obj: Path) -> dict[str, int]:
    """``arm-none-eabi-size -A``: {section: bytes}."""
    out = subprocess.run(["arm-none-eabi-size", "-A", str(obj)], capture_output=True,
                         text=True, check=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


def berkeley_sizes(elf: Path) -> tuple[int, int, int]:
    """``arm-none-eabi-size`` (Berkeley format): text, data, bss of an image."""
    out = subprocess.run(["arm-none-eabi-size", "-B", str(elf)], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    text, data, bss = (int(v) for v in out[1].split()[:3])
    return text, data, bss


def stack_depth(objects: Sequence[Path], root: str) -> tuple[int, list[str]]:
    """The static stack depth of ``root``: its frame (``-fstack-usage``) plus the deepest chain
    of callees in the library's call graph (``-fcallgraph-info=su``). Returns the depth and the
    callees outside the library (libm, libgcc), whose stack it does not include."""
    frames: dict[str, int] = {}          # call-graph title ("f", or "file.c:f" if static) -> bytes
    calls: dict[str, set[str]] = {}
    for obj in objects:
        su = obj.with_suffix(".su")
        for line in su.read_text().splitlines():
            where, _, kind = line.split("\t")
            if kind != "static":
                raise TargetBuildError(f"{su.name}: {where} has a {kind} stack frame")
        ci = obj.with_suffix(".ci").read_text()
        for title, size in re.findall(r'node: \{ title: "([^"]+)" label: "[^"]*\\n(\d+) bytes ',
                                      ci):
            frames[title] = int(size)
        for src, dst in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci):
            calls.setdefault(src, set()).add(dst)
    external: set[str] = set()

    def depth(fn: str, seen: tuple[str, ...]) -> int:
        if fn in seen:
            raise TargetBuildError(f"recursion through {fn}: no static stack bound")
        if fn not in frames:
            external.add(fn)
            return 0
        return frames[fn] + max((depth(c, seen + (fn,)) for c in calls.get(fn, ())), default=0)

    if root not in frames:
        raise TargetBuildError(f"no stack usage reported for {root}")
    return depth(root, ()), sorted(external)


def symbols(objects: Sequence[Path]) -> tuple[list[str], list[str]]:
    """``arm-none-eabi-nm`` of the library objects: (defined global symbols, undefined ones)."""
    defined, undefined = set(), set()
    for obj in objects:
        out = subprocess.run(["arm-none-eabi-nm", str(obj)], capture_output=True, text=True,
                             check=True).stdout
        for line in out.splitlines():
            parts = line.split()
            if len(parts) == 2 and parts[0] == "U":
                undefined.add(parts[1])
            elif len(parts) == 3 and parts[1] in "TDBRCGSV":
                defined.add(parts[2])
    return sorted(defined), sorted(undefined - defined)


def symbol_problems(name: str, defined: Sequence[str], undefined: Sequence[str],
                    mutable: Sequence[str] = ()) -> list[str]:
    problems = [f"exported symbol {s} lacks the prefix {name}_" for s in defined
                if not s.startswith(f"{name}_")]
    problems += [f"the library uses {s}" for s in undefined
                 if s in FORBIDDEN or "printf" in s or s.startswith("__sf")]
    return problems


# -- running --------------------------------------------------------------------------------------
def run_qemu(target: Target, elf: Path, timeout: float = QEMU_TIMEOUT) -> tuple[int, str]:
    """Run an image under qemu-system-arm with semihosting: (exit code, console output)."""
    cmd = ["qemu-system-arm", "-M", target.machine, "-nographic", "-monitor", "none",
           "-serial", "none", "-semihosting-config", "enable=on,target=native",
           "-kernel", str(elf)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        err = exc.stderr or b""
        out = err.decode(errors="replace") if isinstance(err, bytes) else err
        return -1, out + f"\n(timed out after {timeout:g} s)"
    # semihosting's SYS_WRITE0 goes to QEMU's stderr
    return proc.returncode, proc.stderr + proc.stdout


def parse_output(text: str, precision: str) -> dict[str, Any]:
    """The harness's lines, decoded: {"coefficients": {case: (status, a)}, ...}."""
    out: dict[str, Any] = {"coefficients": {}, "control": {}, "potential": {}, "step": {},
                           "probe": {}, "end": False, "header": None}
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        kind, rest = parts[0], parts[1:]
        if kind == "nhoa-target":
            if rest == ["end"]:
                out["end"] = True
            elif len(rest) >= 2 and rest[0] != "fault":
                out["header"] = rest
            continue
        vals = lambda items: [from_hex(h, precision) for h in items]  # noqa: E731
        if kind == "coefficients":
            out["coefficients"][int(rest[0])] = (int(rest[1]), vals(rest[2:]))
        elif kind == "control":
            out["control"][(int(rest[0]), int(rest[1]))] = (int(rest[2]), vals(rest[3:]))
        elif kind == "potential":
            out["potential"][int(rest[0])] = (int(rest[1]), vals(rest[2:]))
        elif kind == "step":
            out["step"][int(rest[0])] = (int(rest[1]), vals(rest[2:-1]), int(rest[-1]))
        elif kind == "probe":
            out["probe"][int(rest[0])] = int(rest[1])
    return out


def compare(cases: Cases, got: dict[str, Any], precision: str
            ) -> tuple[dict[str, dict[str, float]], list[str], int]:
    """Errors per quantity against host and reference, failures, and the measured stack."""
    errors = {side: {q: 0.0 for q in QUANTITIES} for side in ("host", "reference")}
    failures: list[str] = []
    stack = 0

    def record(side: str, quantity: str, err: float) -> None:
        errors[side][quantity] = max(errors[side][quantity], err)

    for c in range(len(cases.states)):
        where = f"state {c}"
        if c not in got["coefficients"] or c not in got["step"] or c not in got["potential"]:
            failures.append(f"{where}: the target printed no result")
            continue
        status, a = got["coefficients"][c]
        if status != 0:
            failures.append(f"{where}: coefficients returned status {status} on the target")
        else:
            for side, src in (("host", cases.host), ("reference", cases.reference)):
                record(side, "coefficients", rel_err(a, src["coefficients"][c]))
        for k in range(len(cases.taus)):
            status, u = got["control"].get((c, k), (None, []))
            if status != 0:
                failures.append(f"{where}: control(tau[{k}]) returned status {status}")
                continue
            for side, src in (("host", cases.host), ("reference", cases.reference)):
                record(side, "control", rel_err(u, src["control"][c][k]))
        status, (P, clearance) = got["potential"][c]
        if status != 0:
            failures.append(f"{where}: potential returned status {status}")
        else:
            for side, src in (("host", cases.host), ("reference", cases.reference)):
                record(side, "potential", rel_err([P, clearance], src["potential"][c]))
        status, values, depth = got["step"][c]
        stack = max(stack, depth)
        if status != 0:
            failures.append(f"{where}: step returned status {status} on the target")
            continue
        for side, src in (("host", cases.host), ("reference", cases.reference)):
            y, least = src["step"][c]
            record(side, "step", rel_err(values[:-1], y))
            record(side, "step_clearance", clearance_err(values[-1], least))
    for i, probe in enumerate(cases.probes):
        status = got["probe"].get(i)
        probe["target"] = status
        if status != probe["host"]:
            failures.append(f"probe {probe['label']}: status {status} on the target, "
                            f"{probe['host']} on the host")
    lim = bounds(precision)
    for side in errors:
        for q, err in errors[side].items():
            if not err <= lim[side][q]:
                failures.append(f"{q}: relative error {err:.3g} against the "
                                f"{'host build' if side == 'host' else 'reference'} exceeds "
                                f"{lim[side][q]:.3g}")
    return errors, failures, stack


# -- the job --------------------------------------------------------------------------------------
def target_test(design: Design, target: str, precision: str | None = None,
                keep: Path | None = None,
                host: Any = None, reference: Any = None) -> TargetResult:
    """Cross-build the package for ``target``, run it under QEMU and compare with the host.

    ``keep``: copy the build directory there (for inspection). ``host``/``reference``: an
    already built controller and reference, to save their construction.
    """
    import generator
    from ..checks.reference import Reference

    require_toolchain()
    if target not in TARGETS:
        raise ValueError(f"unknown target {target!r}: one of {', '.join(TARGETS)}")
    tgt = TARGETS[target]
    precision = precision or tgt.precision
    start = time.perf_counter()
    package = codegen.render(design, precision)
    manifest = json.loads(package["manifest.json"])
    host = host if host is not None else generator.build(design, precision)
    ref = reference if reference is not None else Reference(design)
    cases = select_cases(design, precision, host, ref)
    files = dict(package)
    files.update(render_target(design, tgt, precision, cases, manifest))
    with tempfile.TemporaryDirectory(prefix=f"nhoa-target-{design.name}-") as tmp:
        work = Path(tmp)
        try:
            built = build(design, tgt, precision, files, work)
            code, output = run_qemu(tgt, built.images["harness"])
            failures: list[str] = []
            if built.warnings.strip():
                failures.append(f"the library compiles with warnings for {target}:\n"
                                f"{built.warnings.strip()}")
            if code != 0:
                what = ("faulted" if code == FAULT_EXIT else "timed out" if code == -1
                        else f"exited with {code}")
                failures.append(f"the harness {what} under qemu-system-arm -M {tgt.machine}: "
                                f"{output.strip()[-2000:]}")
            got = parse_output(output, precision)
            if not got["end"] and code == 0:
                failures.append("the harness did not finish its output")
            errors, cmp_failures, measured = compare(cases, got, precision)
            failures += cmp_failures
            functions: dict[str, int] = {}
            text = lib_data = lib_bss = 0
            for obj in built.objects:
                for sec, size in section_sizes(obj).items():
                    if sec.startswith(".text.") and size:
                        functions[sec[len(".text."):]] = size
                    if sec.startswith((".text", ".rodata")):
                        text += size
                    elif sec.startswith(".data"):
                        lib_data += size
                    elif sec.startswith(".bss"):
                        lib_bss += size
            image_text, data, bss = berkeley_sizes(built.images["full"])
            realtime_text = berkeley_sizes(built.images["realtime"])[0]
            stack, external = stack_depth(built.objects, f"{design.name}_step")
            defined, undefined = symbols(built.objects)
            failures += symbol_problems(design.name, defined, undefined)
        finally:
            if keep is not None:
                shutil.copytree(work, keep, dirs_exist_ok=True)
    probe_report = [{"label": pr["label"], "host": pr["host"], "target": pr.get("target")}
                    for pr in cases.probes]
    return TargetResult(
        name=design.name, target=target, machine=tgt.machine, precision=precision,
        cases=len(cases.states), errors=errors, bounds=bounds(precision), failures=failures,
        functions=dict(sorted(functions.items())), text_bytes=text, lib_data_bytes=lib_data,
        lib_bss_bytes=lib_bss, data_bytes=data, bss_bytes=bss, image_text_bytes=image_text,
        realtime_text_bytes=realtime_text, stack_bytes=stack, stack_measured_bytes=measured,
        stack_external=external, imports=undefined, wall_s=time.perf_counter() - start,
        probes=probe_report)


def compile_library(design: Design, target: str, precision: str, work: Path,
                    extra: Sequence[str] = ()) -> list[Path]:
    """Only the library objects, for the target (used by the symbol check)."""
    require_toolchain()
    tgt = TARGETS[target]
    gcc = shutil.which("arm-none-eabi-gcc") or "arm-none-eabi-gcc"
    files = codegen.render(design, precision)
    for name, text in files.items():
        (work / name).write_text(text)
    objects = []
    for src in (f"{design.name}.c", f"{design.name}_sim.c"):
        obj = work / (src[:-2] + ".o")
        _run([gcc, *tgt.cflags, *CFLAGS, *extra, "-c", src, "-o", obj.name], work,
             f"compiling {src}")
        objects.append(obj)
    return objects


__all__ = ["TARGETS", "Target", "TargetResult", "ToolchainError", "TargetError",
           "TargetBuildError", "target_test", "missing_tools", "bounds", "compile_library",
           "symbols", "symbol_problems"]
