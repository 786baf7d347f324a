"""System specs: the TOML format, its dataclasses, and validation with field paths in errors.

A :class:`Spec` is the validated text of a spec file: names, expression strings (checked
against the whitelist of :mod:`generator.expressions`), index sets and numbers. It holds no
symbolic objects, so both the CasADi design and the sympy reference start from it.
"""
from __future__ import annotations

import hashlib
import math
import tomllib
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import AbstractSet as Set, Any, Mapping

from . import expressions, potentials, suggest
from .expressions import ExpressionError
from .potentials import Potential

MAX_STATES = 32
MAX_INPUTS = 32
MAX_OBSTACLES = 256
MAX_SUBSTEPS = 100_000
MAX_DURATION = 1e7
MAX_INTERVALS = 10_000_000       # duration / epsilon: a trajectory must fit in memory
EPSILON_RANGE = (1e-6, 1e3)
MAX_GAMMA = 1e6
MAX_SPEC_BYTES = 1_000_000       # a spec file is text written by hand
MAX_PARAMETERS = 256
MAX_NAME = 40                    # <name>_ prefixes every C symbol: keep them short and portable
C_KEYWORDS = frozenset("""auto break case char const continue default do double else enum extern
    float for goto if inline int long register restrict return short signed sizeof static struct
    switch typedef union unsigned void volatile while _Alignas _Alignof _Atomic _Bool _Complex
    _Generic _Imaginary _Noreturn _Static_assert _Thread_local""".split())
C_HEADERS = frozenset("""assert complex ctype errno fenv float inttypes iso646 limits locale math
    setjmp signal stdalign stdarg stdatomic stdbool stddef stdint stdio stdlib stdnoreturn string
    tgmath threads time uchar wchar wctype""".split())   # C99/C11 <name.h>: the package's <name>.h
                                                         # would shadow it (the build has -I .)
# Headers that glibc, newlib, gcc and Python.h include as <name.h> from the top of an include
# directory (read off `gcc -H` on Python.h and the C headers the package uses, and off
# arm-none-eabi-gcc's newlib), plus a few common POSIX ones: shadowed the same way.
SYSTEM_HEADERS = frozenset("""alloca dirent dlfcn endian fcntl features malloc newlib poll
    pthread sched semaphore strings syslimits termios unistd Python""".split())
# <NAME>_OK, <NAME>_EPSILON, <NAME>_H, ...: the package's macros and enum constants are the
# upper-case name and a suffix. Upper-case names whose macros the system headers already define
# (read off `gcc -dM -E` of Python.h and the C headers the package uses, and off newlib's):
# <unistd.h>'s F_OK R_OK W_OK X_OK, <float.h>'s DBL/FLT/LDBL_EPSILON, and Python's namespace
# (Python.h reserves the prefix Py: PYMACCONFIG_H, PYCTYPE_H, PY_RELEASE_LEVEL_GAMMA, ...; and
# pyconfig.h defines HAVE_<X>_H).
MACRO_CLASHES = frozenset({"F", "R", "W", "X", "DBL", "FLT", "LDBL"})
MACRO_CLASH_PREFIXES = ("PY", "HAVE_")


SAFEGUARDS = ("eps", "gain", "off")
NEAR_BOUNDARY = ("s1", "hold")
COEFFICIENTS = ("inverse", "transpose")
MAX_FLOOR = 60                   # lambda_max 2^-60: far below any sampling rate a device has
MAX_REGROWTH = 1_000_000


@dataclass(frozen=True)
class Safeguard:
    """The safe step's settings (``[control]``; issue 14, section 1).

    ``mode``: ``eps`` shrinks lambda = eps gamma through eps (shorter intervals), ``gain``
    through gamma (same interval), ``off`` is the paper's plain controller. ``floor``: lambda
    stops at ``eps gamma 2^-floor``; at the floor an unsafe interval is not applied (the state
    holds). ``regrowth``: lambda doubles after that many accepted intervals in a row, never above
    eps gamma. ``margin``: every substep's clearance must stay at least that fraction of the
    start's. ``u_max``: every |u_i| at most u_max (inf: none), by lengthening a shortened
    interval at the same lambda, then halving its gain.
    ``near_boundary``: at the floor, ``s1`` tries a first-order descent along the S1 fields (no
    oscillation) before holding; ``hold`` holds at once.
    """

    mode: str = "eps"
    floor: int = 10
    regrowth: int = 4
    margin: float = 0.0
    u_max: float = math.inf
    near_boundary: str = "s1"


MAX_WAYPOINTS = 64
MAX_STALL_WINDOW = 1_000_000


@dataclass(frozen=True)
class Waypoints:
    """Escape waypoints and the rule that switches between them (``[navigation]``; issue 14,
    section 2).

    A run heads for the target. When it stalls (P, with the current goal as its target, fell by
    less than ``stall_decrease`` times its value over the last ``stall_window`` sampling
    intervals of the spec's eps, counted as time: the safe step's shorter intervals count for
    the time they take) away from the target, it follows the chain: each waypoint in turn
    becomes the goal, until the state is within ``tolerance`` (Euclidean, in state units) of
    it or stalls again, then the target. ``points``: the chain (empty: none); ``auto``: the
    chains ``diagnose`` computes instead, the one of the spurious minimum nearest the stalled
    state.
    """

    points: tuple[tuple[float, ...], ...] = ()
    auto: bool = False
    tolerance: float = 0.1
    stall_window: int = 50
    stall_decrease: float = 1e-3

    @property
    def any(self) -> bool:
        """Waypoints are given (a chain, or ``"auto"``)."""
        return self.auto or bool(self.points)


def interval_count(duration: float, epsilon: float) -> int:
    """Sampling intervals simulated for ``duration``: the nearest whole number, at least one."""
    return max(1, round(duration / epsilon))


TIME_ROUNDOFF = 1e-12    # relative: a run within this of its duration has reached it


def horizon(duration: float, epsilon: float) -> float:
    """``duration`` in intervals of ``epsilon``, less TIME_ROUNDOFF: a run whose time, counted
    in intervals of eps (:func:`share`), reaches it has run its duration. Counted so, the time
    of the safe step's intervals (eps 2^-k) sums exactly while it stays below 2^(53 - k)
    intervals, where a sum of an eps such as 0.2 drifts below the duration (ten of it make
    1.9999999999999998, and an eleventh would run)."""
    return duration / epsilon * (1 - TIME_ROUNDOFF)


def share(interval: float, epsilon: float) -> float:
    """A safe step's interval eps 2^-k in intervals of eps: 2^-k exactly (the nearest power of
    two: a float package reports its interval to float precision)."""
    return 2.0 ** round(math.log2(interval / epsilon))


def duration_error(duration: float, shortest: float, longest: float | None = None) -> str | None:
    """Why ``duration`` cannot be simulated at every eps in [shortest, longest], or None: it
    must be finite, at most MAX_DURATION and MAX_INTERVALS intervals of ``shortest``, and (when
    ``longest`` is given) at least ``longest``, one interval."""
    low = 0.0 if longest is None else longest
    if math.isfinite(duration) and low <= duration <= MAX_DURATION \
            and duration / shortest <= MAX_INTERVALS:
        return None
    if longest is None:
        return (f"{duration:g} is too long: at most {MAX_DURATION:g} and {MAX_INTERVALS} "
                f"intervals of eps = {shortest:g}")
    return (f"must be between eps = {longest:g} and {MAX_DURATION:g} (at most {MAX_INTERVALS} "
            f"intervals of eps = {shortest:g}), got {duration:g}")


class SpecError(Exception):
    """Bad input in a spec file: names the file, the field and what is wrong, on one line."""

    def __init__(self, path: str, field: str, message: str) -> None:
        self.path, self.field, self.message = path, field, message
        text = f"{path}: {field}: {message}" if field else f"{path}: {message}"
        super().__init__(one_line(text))


def _canonical(value: Any) -> Any:
    """``value`` as plain JSON data in an order that does not depend on the run (sets sorted)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (set, frozenset)):
        return sorted(_canonical(v) for v in value)
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return value


def one_line(text: str) -> str:
    """``text`` with every non-printable character (newlines, U+2028, ...) escaped."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode() for c in text)


@dataclass(frozen=True)
class Spec:
    """A validated spec. Index sets are 1-based, as in the paper and the file."""

    path: str
    sha256: str
    name: str
    description: str
    parameters: dict[str, float]
    states: tuple[str, ...]
    fields: tuple[tuple[str, ...], ...]          # m fields, n expressions each
    given: frozenset[str]                        # which of "S1", "S2", "S3" the file lists
    S1: tuple[int, ...]
    S2: tuple[tuple[int, int], ...]
    S3: tuple[tuple[int, int, int], ...]
    K2: tuple[int | None, ...]                   # per S2 entry; None: choose automatically
    K3: tuple[tuple[int, int] | None, ...]       # per S3 entry: (K1, K2)
    target: tuple[float, ...]
    workspace: str                               # beta_0(x) >= 0 inside the workspace
    obstacles: tuple[str, ...]                   # beta_j(x) > 0 outside obstacle j
    kappa: float
    potential: Potential                         # its kind (generator.spec.potentials), values
    bounds: tuple[tuple[float, float], ...] | None
    epsilon: float
    gamma: float
    substeps: int
    x0: tuple[float, ...]
    duration: float
    coefficients: str = "inverse"                # a = -gamma F^-1 grad P, or F^T: "transpose"
    safeguard: Safeguard = Safeguard()
    waypoints: Waypoints = Waypoints()
    read_as: str = ""                            # content_sha256 as read from the file

    @property
    def content_sha256(self) -> str:
        """The sha256 of the spec's canonical content: every field but the file's name and
        hash, as sorted, compact JSON."""
        from ..output import json_text

        content = {f.name: _canonical(getattr(self, f.name)) for f in dataclasses.fields(self)
                   if f.name not in ("path", "sha256", "read_as")}
        return hashlib.sha256(json_text(content, indent=None, sort_keys=True).encode()).hexdigest()

    @property
    def source_sha256(self) -> str:
        """What a design is built from: the file's sha256 while the spec is as read, else (a
        spec changed with ``dataclasses.replace``) the sha256 of its canonical content."""
        content = self.content_sha256
        return self.sha256 if content == self.read_as else content

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.fields)

    def intervals(self, duration: float | None = None) -> int:
        """Sampling intervals simulated for ``duration`` (default: the spec's): the nearest
        whole number, at least one."""
        return interval_count(self.duration if duration is None else duration, self.epsilon)

    @property
    def has_brackets(self) -> bool:
        """All of S1, S2 and S3 are given (none is left to the automatic choice)."""
        return self.given == {"S1", "S2", "S3"}

    @property
    def betas(self) -> tuple[str, ...]:
        """beta_0 (workspace) followed by the obstacles' beta_j."""
        return (self.workspace, *self.obstacles)


# -- the spec format: every section and key, once --------------------------------------------
# The reader accepts exactly these keys (plus the [navigation] keys of the potential kinds,
# generator/spec/potentials.py); generator/spec/schema.py writes the JSON Schema from them.
KAPPA_DEFAULT = 2
MAX_K = 10_000                    # a bracket frequency K
SUBSTEPS_DEFAULT = 100
IDENTIFIER = "^[A-Za-z_][A-Za-z0-9_]*$"
_POSITIVE: dict[str, Any] = {"type": "number", "exclusiveMinimum": 0}
_CONSTANT: dict[str, Any] = {"type": ["number", "string"],
                             "description": "a number or a constant expression such as \"pi/4\""}
_EXPRESSION: dict[str, Any] = {"type": "string",
                               "description": "an expression in the states and parameters"}
_INDEX: dict[str, Any] = {"type": "integer", "minimum": 1, "description": "a 1-based input"}
_K: dict[str, Any] = {"type": "integer", "minimum": 1, "maximum": MAX_K}


def _array(items: dict[str, Any], size: int | None = None, **more: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": items}
    if size is not None:
        out |= {"minItems": size, "maxItems": size}
    return out | more


def _entry(key: str, size: int, K: dict[str, Any]) -> dict[str, Any]:
    """A bracket entry: ``[j1, j2]`` or ``{ pair = [j1, j2], K = 1 }`` (triples alike; a pair's
    inputs differ)."""
    indices = _array(_INDEX, size, **({"uniqueItems": True} if size == 2 else {}))
    return {"oneOf": [indices, {"type": "object", "properties": {key: indices, "K": K},
                                "required": [key], "additionalProperties": False}]}


@dataclass(frozen=True)
class Key:
    """One key of the spec format: its name, the JSON Schema of its value, what it means."""

    name: str
    schema: dict[str, Any]
    help: str
    required: bool = False
    default: Any = None


@dataclass(frozen=True)
class Section:
    """A table of the spec (``""``: the top level) and its keys; ``free``: any identifier is a
    key, its value of that schema (``[parameters]``)."""

    name: str
    help: str
    keys: tuple[Key, ...] = ()
    required: bool = False
    free: dict[str, Any] | None = None


_SAFE, _WAY = Safeguard(), Waypoints()
SECTIONS: tuple[Section, ...] = (
    Section("", "the top level", (
        Key("name", {"type": "string", "pattern": IDENTIFIER, "maxLength": MAX_NAME},
            "the model name: a C identifier that prefixes every symbol and names the files",
            required=True),
        Key("description", {"type": "string"}, "one line on the system", default=""),
    ), required=True),
    Section("parameters", "named constants, usable in every expression and constant",
            free=_CONSTANT),
    Section("system", "eq. Sigma: x' = sum_k u_k f_k(x)", (
        Key("states", _array({"type": "string", "pattern": IDENTIFIER}, minItems=2,
                             maxItems=MAX_STATES, uniqueItems=True),
            "the state names, x1 .. xn", required=True),
        Key("fields", _array(_array(_EXPRESSION), minItems=1, maxItems=MAX_INPUTS),
            "the vector fields f_1 .. f_m, one array of n expressions per input", required=True),
    ), required=True),
    Section("brackets", "the index sets of eq. fmatrix (left out: chosen automatically)", (
        Key("S1", _array(_INDEX, uniqueItems=True), "the inputs used directly"),
        Key("S2", _array(_entry("pair", 2, _K)),
            "first-order brackets [f_j1, f_j2], each optionally with its frequency K"),
        Key("S3", _array(_entry("triple", 3, _array(_K, 2, uniqueItems=True))),
            "second-order brackets [[f_l1, f_l2], f_l3], each optionally with K = [K1, K2]"),
    )),
    Section("navigation", "the target, the free space and the potential P (eq. p_nav)", (
        Key("target", _array(_CONSTANT), "the target state x*", required=True),
        Key("workspace", _EXPRESSION, "beta_0(x), positive inside the workspace",
            required=True),
        Key("obstacles", _array(_EXPRESSION, maxItems=MAX_OBSTACLES),
            "beta_j(x), positive outside obstacle j", default=[]),
        Key("kappa", _POSITIVE, "the exponent of eq. p_nav", default=KAPPA_DEFAULT),
        Key("bounds", _array(_array(_CONSTANT, 2)),
            "a box [[lo, hi], ...] (one row per state) for sampling the free space"),
        Key("waypoints", {"oneOf": [{"const": "auto"},
                                    _array(_array(_CONSTANT), minItems=1,
                                           maxItems=MAX_WAYPOINTS)]},
            "escape waypoints (states in the free space), or \"auto\": diagnose's chains"),
        Key("waypoint_tolerance", _POSITIVE, "a waypoint is reached within this distance",
            default=_WAY.tolerance),
        Key("stall_window", {"type": "integer", "minimum": 1, "maximum": MAX_STALL_WINDOW},
            "sampling intervals over which a stall is judged", default=_WAY.stall_window),
        Key("stall_decrease", {"type": "number", "minimum": 0, "exclusiveMaximum": 1},
            "a stall: P fell by less than this fraction over the window",
            default=_WAY.stall_decrease),
    ), required=True),
    Section("control", "the controller of eqs. a, cont, phi and the safe step", (
        Key("epsilon", {"type": "number", "minimum": EPSILON_RANGE[0],
                        "maximum": EPSILON_RANGE[1]}, "the sampling interval eps",
            required=True),
        Key("gamma", {"type": "number", "exclusiveMinimum": 0, "maximum": MAX_GAMMA},
            "the gain gamma", required=True),
        Key("substeps", {"type": "integer", "minimum": 1, "maximum": MAX_SUBSTEPS},
            "RK4 substeps per sampling interval", default=SUBSTEPS_DEFAULT),
        Key("coefficients", {"enum": list(COEFFICIENTS)},
            "a = -gamma F^-1 grad P (inverse) or -gamma F^T grad P (transpose)",
            default=COEFFICIENTS[0]),
        Key("safeguard", {"enum": list(SAFEGUARDS)},
            "the safe step: shrink lambda through eps or gamma, or off (the paper's plain "
            "controller)", default=_SAFE.mode),
        Key("floor", {"type": "integer", "minimum": 0, "maximum": MAX_FLOOR},
            "lambda stops at eps gamma 2^-floor", default=_SAFE.floor),
        Key("regrowth", {"type": "integer", "minimum": 1, "maximum": MAX_REGROWTH},
            "lambda doubles after that many accepted intervals", default=_SAFE.regrowth),
        Key("margin", {"type": "number", "minimum": 0, "exclusiveMaximum": 1},
            "every substep's clearance stays at least this fraction of the start's",
            default=_SAFE.margin),
        Key("u_max", _POSITIVE, "every |u_i| at most u_max (left out: no limit)"),
        Key("near_boundary", {"enum": list(NEAR_BOUNDARY)},
            "at the floor: try a first-order S1 descent (s1) or hold", default=_SAFE.near_boundary),
    ), required=True),
    Section("simulation", "the closed-loop run", (
        Key("x0", _array(_CONSTANT), "the initial state", required=True),
        Key("duration", {"type": "number", "exclusiveMinimum": 0, "maximum": MAX_DURATION},
            "the simulated time (left out: 100 eps)"),
    ), required=True),
)
_SECTION = {s.name: s for s in SECTIONS}


def keys_of(section: str) -> frozenset[str]:
    """The keys a section accepts: the table's, and for ``navigation`` every key some potential
    kind reads (asked at call time: a kind may be registered later)."""
    if section == "":
        return frozenset(k.name for k in SECTIONS[0].keys) | {s.name for s in SECTIONS[1:]}
    own = frozenset(k.name for k in _SECTION[section].keys)
    return own | potentials.keys() if section == "navigation" else own


def load_spec(path: str | Path) -> Spec:
    """Read and validate a spec file; raises :class:`SpecError` on any problem."""
    path_str = _source_name(str(path), Path(path).name, "the file name", "rename the file")
    try:
        with open(path, "rb") as file:
            raw = file.read(MAX_SPEC_BYTES + 1)
    except OSError as exc:
        raise SpecError(path_str, "", f"cannot read: {exc.strerror or exc}") from None
    return _from_bytes(raw, path_str)


def loads(text: str, name: str = "<string>") -> Spec:
    """Validate a spec given as TOML text; errors name ``name`` as the file."""
    name = _source_name(name, name, "the name", "choose another")
    if not isinstance(text, str):
        raise SpecError(name, "", f"must be TOML text (a str), got {_kind(text)}")
    try:
        raw = text.encode("utf-8")
    except UnicodeEncodeError:          # a lone surrogate
        raise SpecError(name, "", "not UTF-8 text") from None
    return _from_bytes(raw, name)


def spec_from_dict(doc: Mapping[str, Any], name: str = "<dict>") -> Spec:
    """Validate a spec given as the document a TOML file would parse to (tables as mappings,
    arrays as lists or tuples; NumPy arrays and scalars are read as their values); errors name
    ``name`` as the file. The spec's sha256 is that of its canonical content."""
    name = _source_name(name, name, "the name", "choose another")
    try:
        plain = _plain(doc, "", name)
    except RecursionError:           # a mapping that contains itself, or nested thousands deep
        raise SpecError(name, "", "nested too deeply") from None
    if not isinstance(plain, dict):
        raise SpecError(name, "", f"must be a table (a dict), got {_kind(plain)}")
    spec = _Reader(name).spec(plain, "")
    content = spec.content_sha256
    return dataclasses.replace(spec, sha256=content, read_as=content)


def _source_name(name: str, shown: str, what: str, fix: str) -> str:
    """``name`` (a spec's file name or pseudo file name), printed into every generated file's
    banner: its ``shown`` part printable, else a SpecError."""
    if not isinstance(name, str):
        raise TypeError(f"name must be a str, got {type(name).__name__}")
    if not shown.isprintable():
        raise SpecError(name, "", f"{what} has a non-printable character (a line break, a "
                                  f"control or format character); {fix}")
    return name


def _plain(value: Any, field: str, name: str) -> Any:
    """A mapping document as TOML data: mappings as dicts with string keys, strings that UTF-8
    can hold, tuples and NumPy arrays as lists, NumPy scalars as Python numbers; anything else
    as it is (the reader says what it expected)."""
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            path = f"{field}.{key}" if field else str(key)
            if not isinstance(key, str):
                raise SpecError(name, path, f"keys must be strings, got {_kind(key)}")
            _plain(key, path, name)
            out[key] = _plain(item, path, name)
        return out
    if isinstance(value, str):           # what a file holds is UTF-8: so must this be
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise SpecError(name, field, "not UTF-8 text (a lone surrogate)") from None
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(item, f"{field}[{i}]", name) for i, item in enumerate(value)]
    if type(value).__module__ == "numpy" and hasattr(value, "tolist"):   # ndarray, np.float64
        return _plain(value.tolist(), field, name)
    return value


def _from_bytes(raw: bytes, path_str: str) -> Spec:
    """A spec file's bytes, parsed and validated; errors name ``path_str``."""
    if len(raw) > MAX_SPEC_BYTES:
        raise SpecError(path_str, "", f"larger than {MAX_SPEC_BYTES} bytes")
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise SpecError(path_str, "", "not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(path_str, "", f"invalid TOML: {exc}") from None
    except ValueError as exc:        # an integer of more than 4300 digits
        raise SpecError(path_str, "", f"invalid TOML: {exc}") from None
    except RecursionError:           # arrays or tables nested thousands deep
        raise SpecError(path_str, "", "invalid TOML: nested too deeply") from None
    spec = _Reader(path_str).spec(doc, hashlib.sha256(raw).hexdigest())
    return dataclasses.replace(spec, read_as=spec.content_sha256)


class _Reader:
    """Validation helpers that know the file name, so every error names file and field."""

    def __init__(self, path: str) -> None:
        self.path = path

    def fail(self, field: str, message: str) -> SpecError:
        return SpecError(self.path, field, message)

    # -- the document ---------------------------------------------------------------------
    def spec(self, doc: dict[str, Any], sha256: str) -> Spec:
        self.known_keys(doc, keys_of(""), "")
        for section in SECTIONS[1:]:
            if section.name in doc and section.free is None:
                self.known_keys(self.table(doc, section.name, required=False),
                                keys_of(section.name), section.name + ".")
        name = self.c_name(self.require(doc, "name", "name"), "name")
        description = doc.get("description", "")
        if not isinstance(description, str):
            raise self.fail("description", "must be a string")
        parameters = self.parameters(self.table(doc, "parameters", required=False))

        system = self.table(doc, "system")
        states = self.states(system)
        n = len(states)
        names = set(states) | set(parameters)
        clash = set(states) & set(parameters)
        if clash:
            raise self.fail("parameters", f"{sorted(clash)[0]!r} is also a state name")
        fields = self.fields(system, n, names)
        m = len(fields)
        brackets = self.table(doc, "brackets", required=False)
        S1, S2, K2, S3, K3 = self.brackets(brackets, m, n)

        nav = self.table(doc, "navigation")
        target = self.vector(self.require(nav, "target", "navigation.target"),
                             "navigation.target", n, parameters)
        workspace = self.expression(self.require(nav, "workspace", "navigation.workspace"),
                                    "navigation.workspace", names)
        obstacles = self.obstacles(nav, names)
        kappa = self.positive(nav.get("kappa", KAPPA_DEFAULT), "navigation.kappa")
        potential = potentials.read(self, nav, names)
        bounds = self.bounds(nav, n, parameters) if "bounds" in nav else None

        control = self.table(doc, "control")
        epsilon = self.positive(self.require(control, "epsilon", "control.epsilon"),
                                "control.epsilon")
        if not EPSILON_RANGE[0] <= epsilon <= EPSILON_RANGE[1]:
            raise self.fail("control.epsilon", f"{epsilon:g} is outside [{EPSILON_RANGE[0]:g}, "
                                               f"{EPSILON_RANGE[1]:g}]")
        gamma = self.positive(self.require(control, "gamma", "control.gamma"), "control.gamma")
        if gamma > MAX_GAMMA:
            raise self.fail("control.gamma", f"{gamma:g} exceeds the limit {MAX_GAMMA:g}")
        substeps = self.integer(control.get("substeps", SUBSTEPS_DEFAULT), "control.substeps", 1,
                                MAX_SUBSTEPS)
        coefficients = self.choice(control.get("coefficients", "inverse"), "control.coefficients",
                                   COEFFICIENTS)
        safeguard = self.safeguard(control)

        sim = self.table(doc, "simulation")
        x0 = self.vector(self.require(sim, "x0", "simulation.x0"), "simulation.x0", n,
                         parameters)
        duration = self.positive(sim.get("duration", 100 * epsilon), "simulation.duration")
        problem = duration_error(duration, epsilon)
        if problem:
            raise self.fail("simulation.duration", problem)

        betas = (workspace, *obstacles)
        self.inside(x0, "simulation.x0", states, parameters, betas)
        self.inside(target, "navigation.target", states, parameters, betas)
        if bounds is not None:
            for field, point in (("simulation.x0", x0), ("navigation.target", target)):
                if any(not lo <= v <= hi for v, (lo, hi) in zip(point, bounds)):
                    raise self.fail("navigation.bounds", f"do not contain {field} = {list(point)}")
        waypoints = self.waypoints(nav, states, parameters, betas, bounds)
        if waypoints.any and not potential.entry.moves_with_target:
            raise self.fail("navigation.waypoints", "need a potential that moves with the "
                                                    "target; the custom navigation.potential "
                                                    "does not depend on it")
        return Spec(
            path=self.path, sha256=sha256, name=name, description=description,
            parameters=parameters, states=states, fields=fields,
            given=frozenset(k for k in ("S1", "S2", "S3") if k in (brackets or {})),
            S1=S1, S2=S2, S3=S3, K2=K2, K3=K3,
            target=target, workspace=workspace, obstacles=obstacles, kappa=kappa,
            potential=potential, bounds=bounds, epsilon=epsilon, gamma=gamma,
            substeps=substeps, x0=x0, duration=duration, coefficients=coefficients,
            safeguard=safeguard, waypoints=waypoints)

    # -- structure --------------------------------------------------------------------------
    def known_keys(self, table: dict[str, Any], allowed: Set[str], prefix: str) -> None:
        """Every key of ``table`` is ``allowed``; else an error naming the closest allowed key
        of this table, or the section that has this key."""
        for key in table:
            if key in allowed:
                continue
            elsewhere = [s.name for s in SECTIONS[1:] if s.free is None and
                         key in keys_of(s.name)] if prefix[:-1] in _SECTION else []
            match = suggest.closest(key, allowed)
            if elsewhere:
                raise self.fail(prefix + key, f"unknown key (did you mean {elsewhere[0]}.{key}?)")
            if match is not None:
                raise self.fail(prefix + key, f"unknown key (did you mean {prefix}{match}?)")
            raise self.fail(prefix + key, f"unknown key (expected one of {sorted(allowed)})")

    def require(self, table: dict[str, Any], key: str, field: str) -> Any:
        if key not in table:
            raise self.fail(field, "missing")
        return table[key]

    def table(self, doc: dict[str, Any], key: str, required: bool = True) -> Any:
        if key not in doc:
            if required:
                raise self.fail(key, "missing table")
            return None
        if not isinstance(doc[key], dict):
            raise self.fail(key, "must be a table")
        return doc[key]

    def array(self, value: Any, field: str, length: int | None = None) -> list[Any]:
        if not isinstance(value, list):
            raise self.fail(field, f"must be an array, got {_kind(value)}")
        if length is not None and len(value) != length:
            raise self.fail(field, f"must have {length} entries, has {len(value)}")
        return value

    # -- scalars ----------------------------------------------------------------------------
    def identifier(self, value: Any, field: str) -> str:
        if not isinstance(value, str) or not value.isidentifier() or not value.isascii():
            raise self.fail(field, f"{value!r} is not a C identifier")
        if value.startswith("__"):
            raise self.fail(field, f"{value!r} may not start with '__'")
        return value

    def c_name(self, value: Any, field: str) -> str:
        """The model name: a C identifier that prefixes every symbol and names the files."""
        self.identifier(value, field)
        if value.startswith("_"):
            raise self.fail(field, f"{value!r} may not start with '_' (reserved in C)")
        if value in C_KEYWORDS:
            raise self.fail(field, f"{value!r} is a C keyword")
        if value in C_HEADERS or value in SYSTEM_HEADERS:
            kind = "C standard" if value in C_HEADERS else "system"
            raise self.fail(field, f"{value!r} names a {kind} header ({value}.h would "
                                   f"shadow <{value}.h>)")
        upper = value.upper()
        if upper in MACRO_CLASHES or upper.startswith(MACRO_CLASH_PREFIXES):
            raise self.fail(field, f"{value!r} clashes with system macros: the package "
                                   f"defines {upper}_OK, {upper}_EPSILON, {upper}_H, ..., and "
                                   f"<unistd.h> (F/R/W/X_OK), <float.h> (DBL/FLT/LDBL_EPSILON) "
                                   f"or Python.h (PY*, HAVE_*) define such names")
        if len(value) > MAX_NAME:
            raise self.fail(field, f"is {len(value)} characters long (limit {MAX_NAME})")
        return value

    def number(self, value: Any, field: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(field, f"must be a number, got {_kind(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise self.fail(field, f"must be a finite double, got an integer of "
                                   f"{value.bit_length()} bits") from None
        if not math.isfinite(value):
            raise self.fail(field, f"must be finite, got {value}")
        return float(value)

    def positive(self, value: Any, field: str) -> float:
        number = self.number(value, field)
        if number <= 0:
            raise self.fail(field, f"must be positive, got {number:g}")
        return number

    def choice(self, value: Any, field: str, allowed: tuple[str, ...]) -> str:
        if not isinstance(value, str) or value not in allowed:
            shown = repr(value) if isinstance(value, str) else _kind(value)
            raise self.fail(field, f"must be one of {', '.join(map(repr, allowed))}, got {shown}")
        return value

    def integer(self, value: Any, field: str, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(field, f"must be an integer, got {_kind(value)}")
        if not lo <= value <= hi:
            raise self.fail(field, f"must be between {lo} and {hi}, got {value}")
        return value

    def constant(self, value: Any, field: str, parameters: dict[str, float]) -> float:
        """A number, or a constant expression string such as ``"pi/4"``."""
        if isinstance(value, str):
            try:
                expr = expressions.parse(value)
            except ExpressionError as exc:
                raise self.fail(field, str(exc)) from None
            self.names_known(expr, field, set(parameters))
            try:
                return expressions.evaluate_float(expr, parameters)
            except ExpressionError as exc:
                raise self.fail(field, str(exc)) from None
        return self.number(value, field)

    def vector(self, value: Any, field: str, n: int, parameters: dict[str, float]
               ) -> tuple[float, ...]:
        items = self.array(value, field, n)
        return tuple(self.constant(v, f"{field}[{i}]", parameters) for i, v in enumerate(items))

    def expression(self, value: Any, field: str, names: set[str]) -> str:
        try:
            expr = expressions.parse(value)
        except ExpressionError as exc:
            raise self.fail(field, str(exc)) from None
        self.names_known(expr, field, names)
        return value

    def names_known(self, expr: expressions.Expression, field: str, names: set[str]) -> None:
        """Every name in ``expr`` is one of ``names`` or a constant; else an error with the
        closest of them."""
        valid = names | set(expressions.CONSTANTS)
        unknown = sorted(expr.names - valid)
        if unknown:
            raise self.fail(field, f"unknown name {unknown[0]!r}{suggest.hint(unknown[0], valid)}")

    # -- sections ---------------------------------------------------------------------------
    def safeguard(self, control: dict[str, Any]) -> Safeguard:
        """The safe step's keys of ``[control]``, defaults from :class:`Safeguard`."""
        d = Safeguard()
        mode = self.choice(control.get("safeguard", d.mode), "control.safeguard", SAFEGUARDS)
        floor = self.integer(control.get("floor", d.floor), "control.floor", 0, MAX_FLOOR)
        regrowth = self.integer(control.get("regrowth", d.regrowth), "control.regrowth", 1,
                                MAX_REGROWTH)
        margin = self.number(control.get("margin", d.margin), "control.margin")
        if not 0.0 <= margin < 1.0:
            raise self.fail("control.margin", f"must be in [0, 1), got {margin:g}")
        u_max = d.u_max
        if "u_max" in control:
            u_max = self.positive(control["u_max"], "control.u_max")
        near = self.choice(control.get("near_boundary", d.near_boundary), "control.near_boundary",
                           NEAR_BOUNDARY)
        return Safeguard(mode=mode, floor=floor, regrowth=regrowth, margin=margin, u_max=u_max,
                         near_boundary=near)

    def waypoints(self, nav: dict[str, Any], states: tuple[str, ...],
                  parameters: dict[str, float], betas: tuple[str, ...],
                  bounds: tuple[tuple[float, float], ...] | None) -> Waypoints:
        """``navigation.waypoints`` (an array of states inside the free space, or ``"auto"``)
        and the switching rule's keys, defaults from :class:`Waypoints`."""
        d = Waypoints()
        value = nav.get("waypoints", [])
        auto = value == "auto"
        points: list[tuple[float, ...]] = []
        if not auto:
            if isinstance(value, str):
                raise self.fail("navigation.waypoints", f"must be an array of states or "
                                                        f"\"auto\", got {value!r}")
            items = self.array(value, "navigation.waypoints")
            if "waypoints" in nav and not items:
                raise self.fail("navigation.waypoints", "is empty: list at least one state, "
                                                        "write \"auto\", or leave the key out")
            if len(items) > MAX_WAYPOINTS:
                raise self.fail("navigation.waypoints", f"more than {MAX_WAYPOINTS} waypoints")
            for i, item in enumerate(items):
                field = f"navigation.waypoints[{i}]"
                point = self.vector(item, field, len(states), parameters)
                self.inside(point, field, states, parameters, betas)
                if bounds is not None and any(not lo <= v <= hi
                                              for v, (lo, hi) in zip(point, bounds)):
                    raise self.fail(field, f"{list(point)} is outside navigation.bounds")
                points.append(point)
        tolerance = self.positive(nav.get("waypoint_tolerance", d.tolerance),
                                  "navigation.waypoint_tolerance")
        window = self.integer(nav.get("stall_window", d.stall_window), "navigation.stall_window",
                              1, MAX_STALL_WINDOW)
        decrease = self.number(nav.get("stall_decrease", d.stall_decrease),
                               "navigation.stall_decrease")
        if not 0.0 <= decrease < 1.0:
            raise self.fail("navigation.stall_decrease", f"must be in [0, 1), got {decrease:g}")
        return Waypoints(points=tuple(points), auto=auto, tolerance=tolerance,
                         stall_window=window, stall_decrease=decrease)

    def parameters(self, table: dict[str, Any] | None) -> dict[str, float]:
        values: dict[str, float] = {}
        if len(table or {}) > MAX_PARAMETERS:
            raise self.fail("parameters", f"more than {MAX_PARAMETERS} parameters")
        for key, value in (table or {}).items():
            field = f"parameters.{key}"
            self.name_ok(key, field)
            values[key] = self.constant(value, field, values)
        return values

    def name_ok(self, name: Any, field: str) -> None:
        self.identifier(name, field)
        if name in expressions.RESERVED:
            raise self.fail(field, f"{name!r} is reserved (a function or constant name)")

    def states(self, system: dict[str, Any]) -> tuple[str, ...]:
        states = self.array(self.require(system, "states", "system.states"), "system.states")
        if not 2 <= len(states) <= MAX_STATES:
            raise self.fail("system.states",
                            f"must list 2 to {MAX_STATES} states, has {len(states)}")
        for i, name in enumerate(states):
            self.name_ok(name, f"system.states[{i}]")
            if name in states[:i]:
                raise self.fail(f"system.states[{i}]", f"duplicate state name {name!r}")
        return tuple(states)

    def fields(self, system: dict[str, Any], n: int, names: set[str]
               ) -> tuple[tuple[str, ...], ...]:
        fields = self.array(self.require(system, "fields", "system.fields"), "system.fields")
        if not 1 <= len(fields) <= min(n, MAX_INPUTS):
            raise self.fail("system.fields", f"must list 1 to {min(n, MAX_INPUTS)} vector fields "
                                             f"(one per input), has {len(fields)}")
        out = []
        for i, field in enumerate(fields):
            path = f"system.fields[{i}]"
            items = self.array(field, path, n)
            out.append(tuple(self.expression(e, f"{path}[{k}]", names)
                             for k, e in enumerate(items)))
        return tuple(out)

    def index(self, value: Any, field: str, m: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(field, f"must be an input index (integer), got {_kind(value)}")
        if not 1 <= value <= m:
            raise self.fail(field, f"input index {value} out of range 1..{m}")
        return value

    def brackets(self, table: dict[str, Any] | None, m: int, n: int) -> tuple[Any, ...]:
        if table is None:
            return (), (), (), (), ()
        S1 = tuple(self.index(v, f"brackets.S1[{i}]", m)
                   for i, v in enumerate(self.array(table.get("S1", []), "brackets.S1")))
        if len(set(S1)) != len(S1):
            raise self.fail("brackets.S1", "lists an input twice")
        S2, K2 = [], []
        for i, entry in enumerate(self.array(table.get("S2", []), "brackets.S2")):
            pair, K = self.entry(entry, f"brackets.S2[{i}]", "pair", 2, m)
            if pair[0] == pair[1]:
                raise self.fail(f"brackets.S2[{i}]",
                                f"[f{pair[0]}, f{pair[1]}] is identically zero")
            S2.append(pair)
            K2.append(None if K is None else self.integer(K, f"brackets.S2[{i}].K", 1, MAX_K))
        S3, K3 = [], []
        for i, entry in enumerate(self.array(table.get("S3", []), "brackets.S3")):
            triple, K = self.entry(entry, f"brackets.S3[{i}]", "triple", 3, m)
            if triple[0] == triple[1]:
                raise self.fail(f"brackets.S3[{i}]", "[[f_l1, f_l2], f_l3] with l1 = l2 is zero")
            S3.append(triple)
            K3.append(None if K is None else self.k_pair(K, f"brackets.S3[{i}].K"))
        for what, items in (("S2", S2), ("S3", S3)):
            if len(set(items)) != len(items):
                raise self.fail(f"brackets.{what}", "lists a bracket twice")
        total = len(S1) + len(S2) + len(S3)
        if total > n or (total != n and {"S1", "S2", "S3"} <= set(table)):
            raise self.fail("brackets",
                            f"|S1|+|S2|+|S3| = {total} but the system has n = {n} states")
        return S1, tuple(S2), tuple(K2), tuple(S3), tuple(K3)

    def entry(self, entry: Any, field: str, key: str, size: int, m: int
              ) -> tuple[tuple[int, ...], Any]:
        """``[j1, j2]`` or ``{ pair = [j1, j2], K = 1 }`` (and the same for triples)."""
        K = None
        if isinstance(entry, dict):
            self.known_keys(entry, {key, "K"}, field + ".")
            K = entry.get("K")
            entry = self.require(entry, key, f"{field}.{key}")
            field = f"{field}.{key}"
        items = self.array(entry, field, size)
        return tuple(self.index(v, f"{field}[{i}]", m) for i, v in enumerate(items)), K

    def k_pair(self, value: Any, field: str) -> tuple[int, int]:
        K1, K2 = (self.integer(v, f"{field}[{i}]", 1, MAX_K)
                  for i, v in enumerate(self.array(value, field, 2)))
        if K1 == K2:
            raise self.fail(field, "K1 and K2 must differ (the amplitude has K2^2 - K1^2)")
        return K1, K2

    def obstacles(self, nav: dict[str, Any], names: set[str]) -> tuple[str, ...]:
        items = self.array(nav.get("obstacles", []), "navigation.obstacles")
        if len(items) > MAX_OBSTACLES:
            raise self.fail("navigation.obstacles", f"more than {MAX_OBSTACLES} obstacles")
        return tuple(self.expression(e, f"navigation.obstacles[{i}]", names)
                     for i, e in enumerate(items))

    def bounds(self, nav: dict[str, Any], n: int, parameters: dict[str, float]
               ) -> tuple[tuple[float, float], ...]:
        out = []
        for i, row in enumerate(self.array(nav["bounds"], "navigation.bounds", n)):
            lo, hi = self.vector(row, f"navigation.bounds[{i}]", 2, parameters)
            if not lo < hi:
                raise self.fail(f"navigation.bounds[{i}]",
                                f"lower bound {lo:g} is not below {hi:g}")
            out.append((lo, hi))
        return tuple(out)

    def inside(self, point: tuple[float, ...], field: str, states: tuple[str, ...],
               parameters: dict[str, float], betas: tuple[str, ...]) -> None:
        try:
            problem = outside_free_space(point, states, parameters, betas)
        except ExpressionError as exc:
            raise self.fail(field, str(exc)) from None
        if problem:
            raise self.fail(field, problem)


def validate_name(name: str) -> str | None:
    """Why ``name`` cannot be a model name (spec key ``name``), or None."""
    try:
        _Reader("").c_name(name, "")
    except SpecError as exc:
        return exc.message
    return None


def outside_free_space(point: tuple[float, ...], states: tuple[str, ...],
                       parameters: dict[str, float], betas: tuple[str, ...]) -> str | None:
    """Why ``point`` is not in the interior of the free space (some beta_j <= 0), or None."""
    env = dict(parameters) | dict(zip(states, point))
    for j, text in enumerate(betas):
        value = expressions.evaluate_float(expressions.parse(text), env)
        if value <= 0:
            where = "outside the workspace" if j == 0 else f"inside obstacle {j}"
            return f"{list(point)} is {where} (beta_{j} = {value:.6g} <= 0)"
    return None


def _kind(value: Any) -> str:
    names: dict[type, str] = {str: "a string", bool: "a boolean", int: "an integer",
                              float: "a number", list: "an array", dict: "a table"}
    return names.get(type(value), type(value).__name__)

