"""target-test: the generated package cross-compiled for an embedded target and run in its
emulator.

``target_test(design, "cortex-m4f")`` renders the package and a test harness
(:mod:`generator.targets.harness`), builds both with the target's toolchain
(:mod:`.toolchain`), runs the harness on the target's emulated board with semihosting
(:mod:`.qemu`), reads back the exact bits of every result, and compares them with the host
build in the same precision and with the sympy/numpy reference (:mod:`.compare`, bounds in
:mod:`.tolerances`). It also reports what the controller costs (:mod:`.elf`): flash per function
and for a whole image (libm, libgcc and libc included), .data and .bss, and the stack depth of
``<name>_step``, statically from ``-fstack-usage`` and measured on the target.

Everything happens in a temporary directory; nothing is written elsewhere.
"""
from __future__ import annotations

import json
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..codegen import package as codegen
from ..symbolic.designer import Design
from .cases import select_cases
from .compare import compare, compare_safe
from .elf import berkeley_sizes, library_sizes, stack_depth, symbol_problems, symbols
from .harness import FAULT_EXIT, parse_output, render_target
from .qemu import run_emulator
from .table import lookup
from .tolerances import QUANTITIES, SINGLE, UNIT, bounds
from .toolchain import build, require_toolchain


#: the static functions of <name>_sim.c only the safe step uses (their flash is reported with it)
SAFE_HELPERS = ("safe_step", "attempt", "descend", "scaled_constants", "peak_control")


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
    safe_steps: int = 0                      # <name>_safe_step calls compared with the host
    safe_rel_err: float = 0.0                # their end states against the host build
    safe_stack_bytes: int = 0                # static stack depth of <name>_safe_step
    safe_stack_measured_bytes: int = 0       # measured on the target, libm/libgcc included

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
            "safe_steps": self.safe_steps, "safe_rel_err": self.safe_rel_err,
            "safe_stack_bytes": self.safe_stack_bytes,
            "safe_stack_measured_bytes": self.safe_stack_measured_bytes,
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
        own = sum(self.functions.get(f, 0) for f in (f"{self.name}_safe_step", *SAFE_HELPERS))
        lines.append(f"  {self.name}_safe_step: {self.safe_steps} calls as on the host (end "
                     f"states within {self.safe_rel_err:.3g}), flash {own} B with its own "
                     f"helpers (+ the integrator and coefficients it shares), stack "
                     f"{self.safe_stack_bytes} B static, {self.safe_stack_measured_bytes} B "
                     f"measured")
        lines.append(f"  library imports: {', '.join(self.imports)}")
        for f in self.failures:
            lines.append(f"  FAIL {f}")
        lines.append(f"  took {self.wall_s:.1f} s")
        return lines


def target_test(design: Design, target: str, precision: str | None = None,
                keep: Path | None = None,
                host: Any = None, reference: Any = None) -> TargetResult:
    """Cross-build the package for ``target``, run it under QEMU and compare with the host.

    ``keep``: copy the build directory there (for inspection). ``host``/``reference``: an
    already built controller and reference, to save their construction.
    """
    import generator

    from ..checks.reference import Reference

    tgt = lookup(target)
    require_toolchain(tgt)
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
            code, output = run_emulator(tgt, built.images["harness"])
            failures: list[str] = []
            if built.warnings.strip():
                failures.append(f"the library compiles with warnings for {target}:\n"
                                f"{built.warnings.strip()}")
            if code != 0:
                what = ("faulted" if code == FAULT_EXIT else "timed out" if code == -1
                        else f"exited with {code}")
                failures.append(f"the harness {what} under {tgt.emulator} -M {tgt.machine}: "
                                f"{output.strip()[-2000:]}")
            got = parse_output(output, precision)
            if not got["end"] and code == 0:
                failures.append("the harness did not finish its output")
            errors, cmp_failures, measured = compare(cases, got, precision)
            safe_err, safe_failures, safe_measured = compare_safe(cases, got, precision)
            failures += cmp_failures + safe_failures
            lib = library_sizes(tgt, built.objects)
            image_text, data, bss = berkeley_sizes(tgt, built.images["full"])
            realtime_text = berkeley_sizes(tgt, built.images["realtime"])[0]
            stack, external = stack_depth(built.objects, f"{design.name}_step")
            safe_stack, safe_external = stack_depth(built.objects, f"{design.name}_safe_step")
            defined, undefined = symbols(tgt, built.objects)
            failures += symbol_problems(design.name, defined, undefined)
        finally:
            if keep is not None:
                shutil.copytree(work, keep, dirs_exist_ok=True)
    probe_report = [{"label": pr["label"], "host": pr["host"], "target": pr.get("target")}
                    for pr in cases.probes]
    return TargetResult(
        name=design.name, target=target, machine=tgt.machine, precision=precision,
        cases=len(cases.states), errors=errors, bounds=bounds(precision), failures=failures,
        functions=lib.functions, text_bytes=lib.text, lib_data_bytes=lib.data,
        lib_bss_bytes=lib.bss, data_bytes=data, bss_bytes=bss, image_text_bytes=image_text,
        realtime_text_bytes=realtime_text, stack_bytes=stack, stack_measured_bytes=measured,
        stack_external=sorted({*external, *safe_external}), imports=undefined,
        wall_s=time.perf_counter() - start, probes=probe_report,
        safe_steps=len(cases.host["safe"]), safe_rel_err=safe_err, safe_stack_bytes=safe_stack,
        safe_stack_measured_bytes=safe_measured)
