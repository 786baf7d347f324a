"""The C API of a generated package as one table: status codes, public types, entry points.

Everything that names a status code or an entry point renders from :data:`C_API`: the header's
enum, types and prototypes, ``<name>_status_string``, the package README's tables, the fuzz
harness's allowed codes, the cffi declarations and the Python status mapping of
:mod:`generator.runtime.bindings`. C types are written with ``{p}`` for the package name.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

#: the package's array lengths, by the suffix of their macro (``<NAME>_NX``)
LENGTHS = ("NX", "NU")


@dataclass(frozen=True)
class Status:
    """A status code: ``<NAME>_<name> = value``, ``text`` is what ``<name>_status_string``
    returns, ``meaning`` says when it is returned."""

    name: str
    value: int
    text: str
    meaning: str


@dataclass(frozen=True)
class Param:
    """An argument or a struct field. ``length`` is ``""`` (a value), ``"*"`` (a pointer) or the
    macro suffix of an array length (``"NX"``)."""

    name: str
    ctype: str
    meaning: str
    length: str = ""

    def declare(self, p: str, sizes: dict[str, str]) -> str:
        """``ctype name``, ``ctype *name`` or ``ctype name[size]`` with ``sizes[length]``
        (an array argument of the cffi declarations is a pointer: pass ``{}``)."""
        ctype = self.ctype.format(p=p)
        if self.length == "*" or (self.length and self.length not in sizes):
            return f"{ctype} *{self.name}"
        if self.length:
            return f"{ctype} {self.name}[{sizes[self.length]}]"
        return f"{ctype} {self.name}"


@dataclass(frozen=True)
class Code:
    """A status an entry point can return, and what it means for the outputs (may be empty)."""

    status: str
    note: str = ""


@dataclass(frozen=True)
class Entry:
    """An entry point ``<name>_<name>``."""

    name: str
    summary: str
    params: tuple[Param, ...]
    codes: tuple[Code, ...]
    on_failure: str = ""
    returns: str = "{p}_status"

    def prototype(self, p: str, sizes: dict[str, str], width: int = 100) -> str:
        """The declaration, without the final ``;``, wrapped after a comma at ``width``."""
        returns = self.returns.format(p=p)
        head = f"{returns}{'' if returns.endswith('*') else ' '}{p}_{self.name}("
        args = [param.declare(p, sizes) for param in self.params]
        lines, line = [], head
        for i, arg in enumerate(args):
            piece = arg + (", " if i < len(args) - 1 else ")")
            if len(line) + len(piece.rstrip()) > width and line != head:
                lines.append(line.rstrip())
                line = " " * len(head)
            line += piece
        return "\n".join([*lines, line])


@dataclass(frozen=True)
class Struct:
    """A public struct ``typedef struct { ... } <name>_<name>;``."""

    name: str
    summary: str
    fields: tuple[Param, ...]


@dataclass(frozen=True)
class Api:
    """The whole C API."""

    statuses: tuple[Status, ...]
    count_ctype: str
    structs: tuple[Struct, ...]
    entries: tuple[Entry, ...]

    def status(self, name: str) -> Status:
        return next(s for s in self.statuses if s.name == name)

    def entry(self, name: str) -> Entry:
        return next(e for e in self.entries if e.name == name)

    def texts(self) -> dict[int, str]:
        """The Python status mapping: ``{value: text}``."""
        return {s.value: s.text for s in self.statuses}

    def returned(self, entry: str, without: tuple[str, ...] = ()) -> list[Status]:
        """The statuses ``entry`` can return, by value, except those named in ``without``."""
        names = {c.status for c in self.entry(entry).codes} - set(without)
        return sorted((self.status(n) for n in names), key=lambda s: s.value)

    def codes(self, entry: str, by_name: bool = False) -> str:
        """The list of what ``entry`` returns, ``0, 1 (x), 2, ...`` (the README's) or
        ``OK, NONFINITE_INPUT (x), ...`` (the header's)."""
        notes = {c.status: c.note for c in self.entry(entry).codes}
        labels = [(s.name if by_name else str(s.value), notes[s.name])
                  for s in self.returned(entry)]
        return ", ".join(f"{label} ({note})" if note else label for label, note in labels)

    def cdef(self, p: str, real: str, n: int) -> str:
        """The declarations cffi needs: the header's types and prototypes, without its macros
        (array arguments as pointers, array fields of length NX as ``[n]``)."""
        enum = ",\n".join(f"    {p.upper()}_{s.name} = {s.value}" for s in self.statuses)
        out = [f"typedef {real} {p}_real;", f"typedef {self.count_ctype} {p}_count;",
               f"typedef enum {{\n{enum}\n}} {p}_status;"]
        for struct in self.structs:
            fields = "".join(f"    {f.declare(p, {'NX': str(n)})};\n" for f in struct.fields)
            out.append(f"typedef struct {{\n{fields}}} {p}_{struct.name};")
        out.append(f"extern const {p}_real {p}_target[{n}];")   # the spec's target
        out += [e.prototype(p, {}) + ";" for e in self.entries]
        return "\n".join(out) + "\n"


_X = Param("x", "const {p}_real", "the state", "NX")
#: P's target x*, right after x in every entry whose result depends on P (issue 14)
_TARGET = Param("target", "const {p}_real", "the target x* of P ({p}_target is the spec's; a "
                "custom potential does not depend on it)", "NX")
_COEFFICIENT_CODES = (
    Code("OK"), Code("BAD_ARGUMENT"), Code("NONFINITE_INPUT", "x or target"),
    Code("OUTSIDE_FREE_SPACE"),
    Code("SINGULAR"), Code("NONFINITE_RESULT", "F, grad P or a"),
)

_BATCH = Entry("simulate_batch", "`count` trajectories of `intervals` intervals from the rows "
              "of starts (count * NX values), each as {p}_simulate with the constants of "
              "params, up to the time intervals * eps (safe step: its intervals may be shorter; "
              "the trajectory also stops at NO_SAFE_STEP and before the budget could run "
              "out). With eps, gamma and substeps equal to EPSILON, GAMMA and SUBSTEPS, "
              "outcomes[t] holds bit for bit what {p}_simulate gives from row t. OK says that "
              "the arguments were valid; each outcome carries its own status (a failed one may "
              "hold NaN).",
              (Param("starts", "const {p}_real", "count rows of NX states", "*"),
               Param("count", "{p}_count", "trajectories, >= 0"),
               Param("intervals", "{p}_count", "intervals per trajectory, >= 0"),
               Param("params", "const {p}_batch_params", "the runtime constants", "*"),
               Param("outcomes", "{p}_outcome", "out: count outcomes", "*")),
              (Code("OK"), Code("NONFINITE_INPUT", "a non-finite target"),
               Code("BAD_ARGUMENT", "NULL pointer, count or intervals < 0, eps or gamma not "
                    "positive and finite, tolerance negative or not finite, substeps not a "
                    "divisor of SUBSTEPS, a target outside the free space or where P is not "
                    "finite, a safeguard setting out of its range")),
              "1, 7: no outcome written; 0: each outcome's `status` is what `{p}_simulate` "
              "returns from that start (a non-finite start: 1 with a NaN `min_clearance`), or "
              "8 (held), 9 (the budget)")

C_API = Api(
    statuses=(
        Status("OK", 0, "ok", "success"),
        Status("NONFINITE_INPUT", 1, "non-finite input", "NaN or Inf in x, the target, a or tau"),
        Status("OUTSIDE_FREE_SPACE", 2, "state outside the free space", "some beta_j(x) <= 0"),
        Status("SINGULAR", 3, "F(x) is singular or ill-conditioned",
               "F(x) singular or ill-conditioned (LU pivot)"),
        Status("TAU_OUT_OF_RANGE", 4, "tau outside [0, eps]", "tau outside [0, eps]"),
        Status("STEP_LEFT_FREE_SPACE", 5, "an RK4 substep left the free space",
               "an RK4 substep state has some beta_j <= 0"),
        Status("NONFINITE_RESULT", 6, "a computed value is not finite",
               "F, grad P, a or an RK4 substep came out NaN or Inf"),
        Status("BAD_ARGUMENT", 7, "NULL pointer or negative count",
               "NULL pointer, negative count or invalid batch parameter"),
        Status("NO_SAFE_STEP", 8, "no safe step at the floor: state held",
               "no predicted interval is safe down to the floor lambda: x unchanged"),
        Status("WORK_BUDGET", 9, "the work budget ran out",
               "the next interval could exceed the trajectory's budget of RK4 substeps"),
    ),
    count_ctype="int32_t",
    structs=(
        Struct("batch_params", "The runtime constants of {p}_simulate_batch.", (
            Param("epsilon", "{p}_real", "sampling interval eps > 0"),
            Param("gamma", "{p}_real", "gain gamma > 0 of eq. (a)"),
            Param("substeps", "{p}_count", "RK4 steps per interval, a divisor of SUBSTEPS"),
            Param("target", "{p}_real", "x*: the target of P and of tolerance", "NX"),
            Param("tolerance", "{p}_real", "reached: |x(t_j) - x*| < tolerance"),
            Param("safeguard", "int32_t", "0 off (the plain step; the fields below are not "
                  "read), 1 eps, 2 gain: how the safe step shrinks lambda = eps gamma"),
            Param("coefficients", "int32_t", "0 inverse (eq. a), 1 transpose: a = -gamma F^T "
                  "grad P"),
            Param("floor", "{p}_count", "lambda >= eps gamma 2^-floor, 0 .. 60"),
            Param("regrowth", "{p}_count", "lambda doubles after that many accepted intervals "
                  "in a row, >= 1"),
            Param("margin", "{p}_real", "every substep clearance >= margin times the start's, "
                  "in [0, 1)"),
            Param("u_max", "{p}_real", "|u_i| <= u_max at every stage time; 0: no bound"),
            Param("near_boundary", "int32_t", "at the floor: 1 the S1 descent, 0 hold"),
            Param("budget", "{p}_count", "RK4 substeps per trajectory (safe step), >= 1"),
        )),
        Struct("outcome", "The outcome of one trajectory of {p}_simulate_batch.", (
            Param("status", "int32_t", "a {p}_status, as {p}_simulate returns it"),
            Param("completed", "{p}_count", "intervals completed"),
            Param("first_within", "{p}_count",
                  "the first j with |x(t_j) - x*| < tolerance, -1 if none"),
            Param("x", "{p}_real", "the final state (the start of a failing interval)", "NX"),
            Param("distance", "{p}_real", "|x - x*| at the final state"),
            Param("min_clearance", "{p}_real", "as {p}_simulate's (NaN for a non-finite start)"),
            Param("max_control", "{p}_real",
                  "max |u_i| over the inputs and the RK4 stage times tau = s h / 2, "
                  "s = 0 .. 2 substeps, of every interval started (up to the failing substep; "
                  "safe step: of every interval applied)"),
            Param("time", "{p}_real", "the time reached: eps times the intervals applied, "
                  "each counted as its eps / eps = 2^-k (a sum exact below 2^(53 - k) "
                  "intervals, 2^(24 - k) in float)"),
            Param("time_within", "{p}_real",
                  "the time of the first_within-th interval end, -1 if none"),
            Param("attempts", "{p}_count", "intervals integrated (safe step: predictions)"),
            Param("substeps", "{p}_count", "RK4 substeps computed"),
            Param("min_epsilon", "{p}_real", "the shortest applied interval's eps"),
        )),
        Struct("safe_state", "Caller-owned state of {p}_safe_step, one per controlled system; "
               "all zero is the start: lambda = EPSILON GAMMA, no streak.", (
            Param("level", "{p}_count", "lambda = EPSILON GAMMA 2^-level, 0 .. FLOOR"),
            Param("streak", "{p}_count", "accepted intervals in a row at this lambda, "
                  "0 .. REGROWTH - 1"),
        )),
        Struct("safe_report", "What one {p}_safe_step did.", (
            Param("kind", "int32_t", "0 oscillating interval, 1 S1 descent, 2 held"),
            Param("epsilon", "{p}_real", "the applied interval's eps (the last tried if held)"),
            Param("gamma", "{p}_real", "its gain, after u_max"),
            Param("a", "{p}_real", "its coefficients (gain applied)", "NX"),
            Param("attempts", "{p}_count", "intervals predicted, 0 .. 2 (FLOOR + 1)"),
            Param("doublings", "{p}_count", "u_max: intervals lengthened at the same lambda"),
            Param("halvings", "{p}_count", "u_max: gains halved"),
            Param("substeps", "{p}_count", "RK4 substeps computed"),
            Param("min_clearance", "{p}_real", "min_j beta_j over the applied interval"),
            Param("max_control", "{p}_real", "max |u_i| at its stage times"),
        )),
    ),
    entries=(
        Entry("status_string", "A short English description of a status code (\"unknown "
              "status\" for any other value).",
              (Param("status", "int", "a {p}_status, or any other value (an outcome's int32_t)"),),
              (), returns="const char *"),
        Entry("coefficients", "a = -gamma F(x)^-1 grad P(x) (eq. a), by LU with partial "
              "pivoting, P with the target x* = target; call it once per sampling interval with "
              "the measured state (a new target needs no other call).",
              (_X, _TARGET, Param("a", "{p}_real", "out: the coefficients a(x)", "NX")),
              _COEFFICIENT_CODES, "`a` unchanged"),
        Entry("coefficients_with_clearance", "As {p}_coefficients, and the clearance "
              "min_j beta_j(x) of {p}_potential from the same evaluation of the betas.",
              (_X, _TARGET, Param("a", "{p}_real", "out: the coefficients a(x)", "NX"),
               Param("clearance", "{p}_real", "out: min_j beta_j(x)", "*")),
              _COEFFICIENT_CODES, "`a` and `*clearance` unchanged"),
        Entry("coefficients_rule", "As {p}_coefficients_with_clearance with the coefficient "
              "rule: 0 inverse a = -gamma F^-1 grad P (eq. a), 1 transpose a = -gamma F^T grad P "
              "(averaged motion -gamma F F^T grad P: a descent of P, no LU), 2 s1: the "
              "transpose's S1 entries, the others 0 (first-order descent along the S1 fields, no "
              "oscillation).",
              (_X, _TARGET, Param("rule", "int", "0 inverse, 1 transpose, 2 s1"),
               Param("a", "{p}_real", "out: the coefficients a(x)", "NX"),
               Param("clearance", "{p}_real", "out: min_j beta_j(x)", "*")),
              (*_COEFFICIENT_CODES[:2], Code("BAD_ARGUMENT", "NULL, rule not 0, 1 or 2"),
               *_COEFFICIENT_CODES[2:4], Code("SINGULAR", "rule 0 only"),
               _COEFFICIENT_CODES[5]), "`a` and `*clearance` unchanged"),
        Entry("control", "The controls u^eps(tau, a) of eqs. (cont)/(phi) at tau = t - t_j in "
              "[0, eps], the closed interval (an RK4 model of the plant evaluates its last stage "
              "at tau = eps, where u equals u at tau = 0); call it at every actuator tick. "
              "NONFINITE_RESULT is not returned: for "
              "a finite a, u_k sums a_k and a few amplitudes of eq. phi times sqrt|a| or "
              "cbrt(a), all far below overflow.",
              (Param("tau", "{p}_real", "time since t_j"),
               Param("a", "const {p}_real", "from {p}_coefficients", "NX"),
               Param("u", "{p}_real", "out: the controls", "NU")),
              (Code("OK"), Code("BAD_ARGUMENT"), Code("NONFINITE_INPUT", "tau or a"),
               Code("TAU_OUT_OF_RANGE")), "`u` unchanged"),
        Entry("control_interval", "The controls of eqs. (cont)/(phi) of an interval of length "
              "eps (w = 2 pi / eps, the amplitudes at eps) at tau in [0, eps]: those of a "
              "{p}_safe_step report (report.epsilon, report.a), whose intervals may be shorter "
              "than EPSILON; at eps = EPSILON they are {p}_control's up to round-off.",
              (Param("tau", "{p}_real", "time since t_j"),
               Param("eps", "{p}_real", "the interval's length, > 0"),
               Param("a", "const {p}_real", "the interval's coefficients", "NX"),
               Param("u", "{p}_real", "out: the controls", "NU")),
              (Code("OK"), Code("BAD_ARGUMENT", "NULL, eps <= 0"),
               Code("NONFINITE_INPUT", "tau, eps or a"), Code("TAU_OUT_OF_RANGE", "outside "
                    "[0, eps]"), Code("NONFINITE_RESULT", "amplitudes overflow at a tiny eps")),
              "`u` unchanged"),
        Entry("potential", "The potential P(x) with the target x* = target and the clearance "
              "min_j beta_j(x) (positive in the free space).",
              (_X, _TARGET, Param("P", "{p}_real", "out: P(x)", "*"),
               Param("clearance", "{p}_real", "out: min_j beta_j(x)", "*")),
              (Code("OK"), Code("BAD_ARGUMENT"), Code("NONFINITE_INPUT", "x or target"),
               Code("OUTSIDE_FREE_SPACE"), Code("NONFINITE_RESULT", "P or the clearance")),
              "1, 7: nothing written; 2: `*clearance` set (<= 0, or NaN where a beta_j is NaN), "
              "`*P` undefined; 6: both set, `*clearance` > 0"),
        Entry("step", "One pi_eps interval towards target: a = a(x), then SUBSTEPS RK4 steps "
              "over [0, eps). "
              "On success x holds x(t_j + eps) and *min_clearance is min_j beta_j over the start "
              "and every substep state.",
              (Param("x", "{p}_real", "in: x(t_j), out: x(t_j + eps)", "NX"), _TARGET,
               Param("min_clearance", "{p}_real", "out: the smallest clearance", "*")),
              (*_COEFFICIENT_CODES[:5], Code("STEP_LEFT_FREE_SPACE"),
               Code("NONFINITE_RESULT", "F, grad P or a at x, or an RK4 substep")),
              "`x` unchanged; `*min_clearance` unchanged, except 5: the clearance of the "
              "substep that left (<= 0 or NaN)"),
        Entry("safe_step", "The safe step of one sampling interval from x towards target "
              "(issue 14; a new target needs no new state): predict "
              "the interval with the model, apply it only if every RK4 substep stays in the free "
              "space (clearance > 0 and >= MARGIN times x's) and P does not grow; else retry with "
              "lambda = eps gamma halved (SAFEGUARD: 1 shorter eps, 2 smaller gamma), down to "
              "EPSILON GAMMA 2^-FLOOR; after REGROWTH accepted intervals in a row lambda doubles "
              "again. At the floor, with NEAR_BOUNDARY, the S1 descent is tried before holding. "
              "U_MAX (if not 0) bounds every |u_i|. Coefficients as COEFFICIENTS. At most "
              "2 (FLOOR + 1) SUBSTEPS RK4 substeps.",
              (Param("x", "{p}_real", "in: x(t_j), out: x(t_j + report->epsilon)", "NX"),
               _TARGET, Param("state", "{p}_safe_state", "in/out: lambda and streak", "*"),
               Param("report", "{p}_safe_report", "out: what the step did", "*")),
              (Code("OK", "x advanced"), Code("NONFINITE_INPUT", "x or target"),
               Code("OUTSIDE_FREE_SPACE"), Code("SINGULAR"),
               Code("NONFINITE_RESULT", "F, grad P, a or P at x"),
               Code("BAD_ARGUMENT", "NULL; level outside 0 .. FLOOR, streak outside "
                    "0 .. REGROWTH - 1"),
               Code("NO_SAFE_STEP", "x unchanged, the state at the floor")),
              "`x` unchanged; `*state` and `*report` unchanged, except 8: the state at the "
              "floor, the report of the attempts (kind 2)"),
        Entry("simulate", "`intervals` steps (safe steps, not time: the batch has a time "
              "horizon) from x towards target. trajectory (may be NULL) "
              "receives "
              "(intervals + 1) * NX values, row j = x(t_j). Each step is {p}_step (SAFEGUARD 0) or "
              "{p}_safe_step from the zero state (its intervals may be shorter than eps). Stops "
              "at the first failing interval and returns its status (the codes of {p}_potential "
              "at x, then those of {p}_step or {p}_safe_step).",
              (Param("x", "{p}_real", "in: x(0), out: the last state reached", "NX"), _TARGET,
               Param("intervals", "{p}_count", "intervals to simulate, >= 0"),
               Param("trajectory", "{p}_real", "out: the rows x(t_j), or NULL", "*"),
               Param("min_clearance", "{p}_real", "out: the smallest clearance", "*"),
               Param("completed", "{p}_count", "out: intervals completed, or NULL", "*")),
              (Code("OK"), Code("BAD_ARGUMENT", "NULL x, target or min_clearance, intervals < 0"),
               Code("NONFINITE_INPUT", "x or target"), Code("OUTSIDE_FREE_SPACE"), Code("SINGULAR"),
               Code("STEP_LEFT_FREE_SPACE", "SAFEGUARD 0"), Code("NONFINITE_RESULT"),
               Code("NO_SAFE_STEP", "SAFEGUARD 1, 2")),
              "`x` at the start of the failing interval, `*completed` (if not NULL) the "
              "intervals done (0 when x itself is rejected), rows written for x and the "
              "completed intervals only; `*min_clearance` over those and, for 5, the substep "
              "that left (2 at x: the clearance of x; not written for 1, 6 at x, or 7)"),
        _BATCH,
        replace(_BATCH, name="simulate_lanes", summary="As {p}_simulate_batch, with the "
                "same arguments and the same outcomes (bit for bit where no field takes sin or "
                "cos of the state, else within their roundoff), LANES trajectories at a "
                "time in structure-of-arrays form (vectorized on the host; a lane that finishes "
                "takes the next start). Defined in {p}_lanes.c, the host build's simulator."),
    ),
)
