"""The cross toolchain: is it installed, compile the library and link the images."""
from __future__ import annotations

import shutil
import subprocess
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ..codegen import package as codegen
from ..codegen.backend import C
from ..symbolic.designer import Design
from .base import Target, TargetBuildError, ToolchainError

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


def missing_tools(targets: Sequence[Target]) -> list[str]:
    """The tools (and newlib) that target-test needs for ``targets`` and cannot find."""
    missing: list[str] = []
    for target in targets:
        missing += [t for t in target.tools if shutil.which(t) is None and t not in missing]
        gcc = shutil.which(target.tool("gcc"))
        if gcc:
            found = subprocess.run([gcc, "-print-file-name=nano.specs"], capture_output=True,
                                   text=True, check=False).stdout.strip()
            if not Path(found).is_file() and "newlib (nano.specs)" not in missing:
                missing.append("newlib (nano.specs)")
    return missing


def require_toolchain(target: Target) -> None:
    missing = missing_tools([target])
    if missing:
        raise ToolchainError(f"missing {', '.join(missing)}; install with: {target.install_hint}")


def run(cmd: list[str], cwd: Path, what: str, timeout: float = 120.0) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          check=False)
    if proc.returncode != 0:
        raise TargetBuildError(f"{what} failed ({' '.join(cmd)}):\n{proc.stdout}{proc.stderr}")
    return proc.stderr



@dataclass
class Build:
    work: Path
    objects: list[Path]          # the library objects
    images: dict[str, Path]      # harness, full, realtime
    warnings: str


def build(design: Design, target: Target, precision: str, files: dict[str, str],
          work: Path) -> Build:
    """Compile the library (strict warnings, stack usage) and link the three images."""
    gcc = shutil.which(target.tool("gcc")) or target.tool("gcc")
    for name, text in files.items():
        (work / name).write_text(text)
    p = design.name
    base = [gcc, *target.cflags, *CFLAGS]
    lib_sources = C.names(C.library, p)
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
        warnings = list(pool.map(lambda job: run(job[0], work, job[1]), jobs))
    objects = [work / (src[:-2] + ".o") for src in lib_sources]
    images = {}
    for image, main in (("harness", "harness.o"), ("full", "image_full.o"),
                        ("realtime", "image_realtime.o")):
        elf = work / f"{image}.elf"
        run([gcc, *target.cflags, *LDFLAGS, "-T", "link.ld", f"-Wl,-Map={image}.map",
             "startup.o", main, *(o.name for o in objects), *LIBS, "-o", elf.name], work,
            f"linking {image}.elf")
        images[image] = elf
    lib_warnings = "".join(warnings[:len(lib_sources)])
    return Build(work, objects, images, lib_warnings)


def compile_library(design: Design, target: Target, precision: str, work: Path,
                    extra: Sequence[str] = ()) -> list[Path]:
    """Only the library objects, for the target (used by the symbol check)."""
    require_toolchain(target)
    gcc = shutil.which(target.tool("gcc")) or target.tool("gcc")
    files = codegen.render(design, precision)
    for name, text in files.items():
        (work / name).write_text(text)
    objects = []
    for src in C.names(C.library, design.name):
        obj = work / (src[:-2] + ".o")
        run([gcc, *target.cflags, *CFLAGS, *extra, "-c", src, "-o", obj.name], work,
            f"compiling {src}")
        objects.append(obj)
    return objects

