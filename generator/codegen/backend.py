"""What a code generation backend is: its templates, the files it renders, the printer of its
kernels and what building the package produces. C is the first (and so far only) backend;
:func:`generator.codegen.package.render` takes everything backend-specific from here."""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import jinja2

from . import escape
from .printer import PRECISIONS, Kernel, Precision, print_kernel

Printer = Callable[[str, ca.Function, list[str], list[str], Precision], Kernel]


@dataclass(frozen=True)
class Backend:
    """One target language of the generated package."""

    name: str
    templates: str                          # its directory under templates/
    files: Mapping[str, str]                # output file ("{p}" is the spec's name) -> template
    library: tuple[str, ...]                # the controller's own sources, as in ``files``
    host_library: tuple[str, ...]           # the host build's (the simulator in lanes)
    build_products: tuple[str, ...]         # what the package's own build writes beside it
    #                                         (a name ending in / is a whole directory)
    precisions: Mapping[str, Precision]     # the number types it prints
    printer: Printer                        # an SX Function as a kernel in this language

    def template_dir(self) -> Path:
        """``templates/<name>/`` of an installed nhoa-gen's package data, else of the checkout."""
        here = Path(__file__).resolve().parents[1]
        installed = here / "templates"
        return (installed if installed.is_dir() else here.parent / "templates") / self.templates

    def environment(self, precision: str) -> jinja2.Environment:
        """The templates, strict (an undefined name is an error), trailing newlines kept, with
        the precision's literal filter ``lit`` and the escaping filters of spec text (a spec
        text printed without one is an error)."""
        env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(self.template_dir())),
                                 undefined=jinja2.StrictUndefined, autoescape=False,
                                 keep_trailing_newline=True, finalize=escape.refuse_raw_spec_text)
        env.filters.update(escape.FILTERS)
        env.filters["lit"] = self.precisions[precision].literal
        return env

    def names(self, pattern: tuple[str, ...] | Mapping[str, str], p: str) -> list[str]:
        """File names of a pattern list for the spec's name ``p``."""
        return [name.format(p=p) for name in pattern]


C = Backend(
    name="c", templates="c",
    files={
        "{p}.h": "header.h.j2",
        "{p}.c": "controller.c.j2",
        "{p}_controls.h": "controls.h.j2",
        "{p}_sim.c": "sim.c.j2",
        "{p}_lanes.c": "lanes.c.j2",
        "main_{p}.c": "main.c.j2",
        "fuzz_{p}.c": "fuzz.c.j2",
        "Makefile": "Makefile.j2",
        "CMakeLists.txt": "CMakeLists.txt.j2",
        "README.md": "README.md.j2",
    },
    library=("{p}.c", "{p}_sim.c"),
    host_library=("{p}.c", "{p}_lanes.c"),     # {p}_lanes.c includes {p}_sim.c
    build_products=("{p}.o", "{p}_sim.o", "{p}_lanes.o", "lib{p}.a", "main_{p}",  # make's
                    "fuzz_{p}_coefficients", "fuzz_{p}_step", "fuzz_{p}_safe_step",
                    "fuzz_{p}_lanes", "build/"),    # build/: a CMake binary directory
    precisions=PRECISIONS, printer=print_kernel)
