"""What the built objects and images contain: section sizes, the static stack depth and the
symbols (from the target's size and nm, and GCC's -fstack-usage and call-graph files)."""
from __future__ import annotations

import re
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .base import Target, TargetBuildError

#: Symbols the library objects must not use: allocation and stdio.
FORBIDDEN = {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "sprintf", "snprintf",
             "vprintf", "vfprintf", "vsprintf", "vsnprintf", "puts", "fputs", "putchar", "fputc",
             "putc", "fwrite", "fread", "fopen", "fclose", "fflush", "getchar", "fgets", "scanf",
             "fscanf", "sscanf", "perror", "_write", "_read", "_sbrk", "sbrk", "exit", "abort",
             "__assert_func", "_impure_ptr", "stdout", "stderr"}


def section_sizes(target: Target, obj: Path) -> dict[str, int]:
    """``<prefix>size -A``: {section: bytes}."""
    out = subprocess.run([target.tool("size"), "-A", str(obj)], capture_output=True,
                         text=True, check=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


@dataclass(frozen=True)
class LibrarySizes:
    """The controller's own bytes, from its objects' sections."""

    functions: dict[str, int]       # flash bytes per function (-ffunction-sections)
    text: int                       # .text and .rodata
    data: int
    bss: int


def library_sizes(target: Target, objects: Sequence[Path]) -> LibrarySizes:
    """Sum the library objects' sections: per function, code and constants, .data, .bss."""
    functions: dict[str, int] = {}
    text = data = bss = 0
    for obj in objects:
        for sec, size in section_sizes(target, obj).items():
            if sec.startswith(".text.") and size:
                functions[sec[len(".text."):]] = size
            if sec.startswith((".text", ".rodata")):
                text += size
            elif sec.startswith(".data"):
                data += size
            elif sec.startswith(".bss"):
                bss += size
    return LibrarySizes(dict(sorted(functions.items())), text, data, bss)


def berkeley_sizes(target: Target, elf: Path) -> tuple[int, int, int]:
    """``<prefix>size`` (Berkeley format): text, data, bss of an image."""
    out = subprocess.run([target.tool("size"), "-B", str(elf)], capture_output=True, text=True,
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


def symbols(target: Target, objects: Sequence[Path]) -> tuple[list[str], list[str]]:
    """``<prefix>nm`` of the library objects: (defined global symbols, undefined ones)."""
    defined, undefined = set(), set()
    for obj in objects:
        out = subprocess.run([target.tool("nm"), str(obj)], capture_output=True, text=True,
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

