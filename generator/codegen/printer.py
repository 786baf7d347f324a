"""C kernels from CasADi SX Functions: a printer over the SX instruction list.

CasADi's own code generator writes double literals and double math calls even with
``casadi_real=float``; this printer knows the target precision, so ``float`` kernels are single
precision throughout (``2.5f``, ``sinf``, ``sqrtf``), small constant powers become products and
divisions by a power of two multiplications by its reciprocal (the same correctly rounded result).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import casadi as ca


@dataclass(frozen=True)
class Precision:
    """One C target precision: the real type, literal suffix and math-function suffix."""

    name: str          # "double" or "float"
    ctype: str
    suffix: str        # "" or "f", for literals and <math.h> functions
    digits: int        # significant digits that round-trip
    pivot_tol: float   # LU pivots below this (relative to max |F_ij|) count as singular

    def literal(self, value: float) -> str:
        """A C literal of ``value`` in this precision (round-trips exactly)."""
        if not math.isfinite(value):
            raise ValueError(f"non-finite constant {value!r} in a kernel")
        text = repr(float(value)) if self.name == "double" else f"{value:.{self.digits}g}"
        if "e" not in text and "." not in text:
            text += ".0"
        return text + self.suffix

    def fn(self, name: str) -> str:
        """The <math.h> function of this precision: ``sin`` or ``sinf``."""
        return name + self.suffix


DOUBLE = Precision("double", "double", "", 17, 1e-12)
FLOAT = Precision("float", "float", "f", 9, 1e-6)
PRECISIONS = {"double": DOUBLE, "float": FLOAT}


@dataclass(frozen=True)
class Kernel:
    """The body of one generated C function: statements over a work array ``w``."""

    name: str
    lines: tuple[str, ...]
    work: int          # size of the work array
    ops: int           # arithmetic operations (the lower bound on the work)
    inputs: tuple[tuple[str, int], ...] = ()    # (C array name, length) of each input
    outputs: tuple[tuple[str, int], ...] = ()   # and of each output
    locals: tuple[str, ...] = ()   # lane form: the scalar work slots a lane declares
    trig: bool = False             # lane form: calls lane_sin/lane_cos (libm's where ``exact``)


_UNARY = {
    ca.OP_EXP: "exp", ca.OP_LOG: "log", ca.OP_SQRT: "sqrt", ca.OP_SIN: "sin", ca.OP_COS: "cos",
    ca.OP_TAN: "tan", ca.OP_ASIN: "asin", ca.OP_ACOS: "acos", ca.OP_ATAN: "atan",
    ca.OP_SINH: "sinh", ca.OP_COSH: "cosh", ca.OP_TANH: "tanh", ca.OP_FABS: "fabs",
}
_BINARY_FN = {ca.OP_POW: "pow", ca.OP_ATAN2: "atan2", ca.OP_FMIN: "fmin", ca.OP_FMAX: "fmax"}
_INFIX = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/"}


def print_kernel(name: str, fun: ca.Function, inputs: list[str], outputs: list[str],
                 prec: Precision) -> Kernel:
    """Print ``fun`` (SX, dense outputs) as statements reading ``inputs`` and writing ``outputs``.

    ``inputs[i]``/``outputs[i]`` are the C array names of the Function's i-th input/output.
    """
    if not fun.is_a("SXFunction"):
        raise TypeError(f"kernel {name}: expected an SX Function")
    lines: list[str] = []
    consts: dict[int, float] = {}          # work slots currently holding a known constant
    ops = 0
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        args = fun.instruction_input(k)
        out = fun.instruction_output(k)
        w = [_operand(i, consts, prec) for i in args]
        if op == ca.OP_INPUT:
            lines.append(f"w[{out[0]}] = {inputs[args[0]]}[{args[1]}];")
            consts.pop(out[0], None)
            continue
        if op == ca.OP_OUTPUT:
            lines.append(f"{outputs[out[0]]}[{out[1]}] = {w[0]};")
            continue
        if op == ca.OP_CONST:       # constants are written into the expressions that use them
            consts[out[0]] = float(fun.instruction_constant(k))
            continue
        expr = _expression(op, w, args, consts, prec, name)
        ops += 1
        consts.pop(out[0], None)
        lines.append(f"w[{out[0]}] = {expr};")
    unread = [f"(void){arg};" for arg in inputs if not any(f"= {arg}[" in s for s in lines)]
    work = fun.sz_w() if any("w[" in line for line in lines) else 0
    return Kernel(name=name, lines=tuple(unread + lines), work=work, ops=ops,
                  inputs=tuple((a, fun.numel_in(i)) for i, a in enumerate(inputs)),
                  outputs=tuple((a, fun.numel_out(i)) for i, a in enumerate(outputs)))


def _operand(slot: int, consts: dict[int, float], prec: Precision) -> str:
    """A work slot, or the literal it holds."""
    if slot not in consts:
        return f"w[{slot}]"
    return _operand_literal(consts[slot], prec)


def _expression(op: int, w: list[str], args: list[int], consts: dict[int, float],
                prec: Precision, name: str) -> str:
    if op == ca.OP_DIV:
        inverse = _power_of_two_reciprocal(consts.get(args[1]), prec)
        if inverse is not None:     # x / 2^k is x * 2^-k exactly, without a division
            return f"{w[0]} * {_operand_literal(inverse, prec)}"
    if op in _INFIX:
        return f"{w[0]} {_INFIX[op]} {w[1]}"
    if op == ca.OP_NEG:
        return f"-{w[0]}"
    if op == ca.OP_SQ:
        return f"{w[0]} * {w[0]}"
    if op == ca.OP_TWICE:
        return f"{w[0]} + {w[0]}"
    if op == ca.OP_INV:
        return f"{prec.literal(1.0)} / {w[0]}"
    if op == ca.OP_SIGN:
        one, zero = prec.literal(1.0), prec.literal(0.0)
        return f"({w[0]} > {zero} ? {one} : ({w[0]} < {zero} ? -{one} : {zero}))"
    if op in _UNARY:
        return f"{prec.fn(_UNARY[op])}({w[0]})"
    if op == ca.OP_CONSTPOW:
        return _constpow(w[0], consts.get(args[1]), w[1], prec)
    if op in _BINARY_FN:
        return f"{prec.fn(_BINARY_FN[op])}({w[0]}, {w[1]})"
    raise NotImplementedError(f"kernel {name}: CasADi operation {op} has no C translation")


def _power_of_two_reciprocal(value: float | None, prec: Precision) -> float | None:
    """``1 / value`` if ``value`` is a power of two whose reciprocal is a normal number of the
    precision (so that multiplying by it rounds exactly as dividing by ``value``), else None."""
    if value is None or not math.isfinite(value) or value == 0.0:
        return None
    mantissa, exponent = math.frexp(abs(value))
    limit = 1021 if prec.name == "double" else 125
    if mantissa != 0.5 or not -limit <= exponent - 1 <= limit:
        return None
    return 1.0 / value


def _operand_literal(value: float, prec: Precision) -> str:
    """The literal of ``value`` as an operand: parenthesized when negative."""
    text = prec.literal(value)
    return f"({text})" if text.startswith("-") else text


def _constpow(base: str, exponent: float | None, exponent_slot: str, prec: Precision) -> str:
    """``base ** exponent`` for a constant exponent: products for small integers."""
    if exponent is not None and exponent == int(exponent) and 1 <= exponent <= 4:
        return " * ".join([base] * int(exponent))
    if exponent == -1:
        return f"{prec.literal(1.0)} / {base}"
    if exponent == 0.5:
        return f"{prec.fn('sqrt')}({base})"
    return f"{prec.fn('pow')}({base}, {exponent_slot})"


#: a scalar kernel's sin/cos statement (``w2 = cos(w1);``, ``sinf`` in float)
_TRIG = re.compile(r"^(\w+) = ((sin|cos)f?)\(([^()]+)\);$")


def lane_kernel(kernel: Kernel) -> Kernel:
    """``kernel`` (a scalar kernel of :func:`print_kernel`) in structure-of-arrays form: the
    same statements, in the same order, over every lane ``l`` of ``name[i][l]`` arrays, the work
    slots ``w[k]`` as scalars ``wk`` local to a lane (so a compiler keeps them in vector
    registers). Each lane computes exactly what the scalar kernel computes from its row, except
    that ``sin``/``cos`` become ``exact ? sin(w) : lane_sin(w)`` (``templates/c/_sincos.j2``),
    the first of an argument after a statement that counts it into ``far`` when it is outside
    lane_sin's range."""
    names = [name for name, _ in kernel.inputs + kernel.outputs]
    arrays = re.compile(rf"\b({'|'.join(map(re.escape, names))})\[(\d+)\]")
    slots = re.compile(r"\bw\[(\d+)\]")
    lines = []
    flagged: set[str] = set()     # arguments counted into far since they were last assigned
    for line in kernel.lines:
        line = slots.sub(r"w\1", arrays.sub(r"\1[\2][l]", line))
        trig = _TRIG.match(line)
        if trig:
            out, libm, name, arg = trig.groups()
            if arg not in flagged:       # once for the sin and the cos of one argument
                lines.append(f"far += lane_far({arg});")
                flagged.add(arg)
            line = f"{out} = exact ? {libm}({arg}) : lane_{name}({arg});"
        flagged.discard(line.split(" = ", 1)[0])
        lines.append(line)
    used = sorted({int(k) for line in lines for k in re.findall(r"\bw(\d+)\b", line)})
    return Kernel(name=kernel.name, lines=tuple(lines), work=len(used), ops=kernel.ops,
                  inputs=kernel.inputs, outputs=kernel.outputs,
                  locals=tuple(f"w{k}" for k in used),
                  trig=any(line.startswith("far += ") for line in lines))
