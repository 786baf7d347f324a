"""The on-target harness: its sources rendered from the target's templates and the cases,
and the lines it prints decoded back into exact numbers."""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from ..codegen.backend import C
from ..symbolic.designer import Design
from .base import Target
from .cases import Cases
from .literals import c_hex, from_hex, rounded

STACK_BYTES = 65536                  # the harness's stack region (painted around the steps)
STACK_MARGIN = 64                    # bytes below sp left unpainted (the harness's own use)
FAULT_EXIT = 250                     # exit code of the fault handler
LINE_BYTES = 512


def render_target(design: Design, target: Target, precision: str, cases: Cases,
                  manifest: dict[str, Any]) -> dict[str, str]:
    """The harness, the start-up code, the linker script and the size images (templates of the
    C backend)."""
    env = C.environment(precision)
    prec = C.precisions[precision]
    p = design.name

    def hexes(values: Iterable[float]) -> list[str]:
        return [c_hex(float(v), precision) for v in values]

    context = {
        "m": manifest, "p": p, "P": p.upper(), "real": prec.ctype, "lit": prec.literal,
        "precision": precision, "bits": 32 if precision == "float" else 64,
        "target": target, "memory": target.memory, "fault_exit": FAULT_EXIT,
        "stack_bytes": STACK_BYTES, "stack_margin": STACK_MARGIN, "line_bytes": LINE_BYTES,
        "cases": [{"x": hexes(x), "a": hexes(a)} for x, a in zip(cases.states, cases.held)],
        "taus": hexes(cases.taus),
        "near": [hexes(x) for x in cases.near],
        "probes": [{"label": pr["label"], "call": pr["call"],
                    "x": hexes(rounded(pr.get("x", []), precision)),
                    "a": hexes(rounded(pr.get("a", []), precision)),
                    "goal": hexes(rounded(pr.get("goal", []), precision)),
                    "tau": c_hex(float(rounded([pr.get("tau", 0.0)], precision)[0]), precision)}
                   for pr in cases.probes],
    }
    files = {
        "startup.c": env.get_template(target.startup).render(context),
        "link.ld": env.get_template(target.linker).render(context),
        "harness.c": env.get_template("target/harness.c.j2").render(context),
        "image_full.c": env.get_template("target/image.c.j2").render(context, full=True),
        "image_realtime.c": env.get_template("target/image.c.j2").render(context, full=False),
    }
    return files


def parse_output(text: str, precision: str) -> dict[str, Any]:
    """The harness's lines, decoded: {"coefficients": {case: (status, a)}, ...}."""
    out: dict[str, Any] = {"coefficients": {}, "control": {}, "potential": {}, "step": {},
                           "safe": {}, "safe_control": {}, "probe": {}, "end": False,
                           "header": None}

    def vals(items: list[str]) -> list[float]:
        return [from_hex(h, precision) for h in items]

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
        if kind == "coefficients":
            out["coefficients"][int(rest[0])] = (int(rest[1]), vals(rest[2:]))
        elif kind == "control":
            out["control"][(int(rest[0]), int(rest[1]))] = (int(rest[2]), vals(rest[3:]))
        elif kind == "potential":
            out["potential"][int(rest[0])] = (int(rest[1]), vals(rest[2:]))
        elif kind == "step":
            out["step"][int(rest[0])] = (int(rest[1]), vals(rest[2:-1]), int(rest[-1]))
        elif kind == "safe":     # case status kind attempts level streak x... depth
            out["safe"][int(rest[0])] = (tuple(int(v) for v in rest[1:6]), vals(rest[6:-1]),
                                         int(rest[-1]))
        elif kind == "safe_control":     # case status u...
            out["safe_control"][int(rest[0])] = (int(rest[1]), vals(rest[2:]))
        elif kind == "probe":
            out["probe"][int(rest[0])] = int(rest[1])
    return out
