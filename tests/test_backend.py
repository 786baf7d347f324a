"""render() takes everything backend-specific from its Backend: the files and their templates,
the printer of the kernels and the build products."""
from __future__ import annotations

import dataclasses
import json
from typing import Any

from generator.codegen import render
from generator.codegen.backend import C
from generator.codegen.printer import print_kernel


def test_render_takes_files_printer_and_products_from_the_backend(rigid_body):
    printed: list[str] = []

    def printer(name: str, *args: Any) -> Any:
        printed.append(name)
        return print_kernel(name, *args)

    header_only = dataclasses.replace(C, files={"only_{p}.h": "header.h.j2"},
                                      build_products=("lib{p}.a",), printer=printer)
    files = render(rigid_body, "double", backend=header_only)
    assert sorted(files) == ["manifest.json", "only_rigid_body.h"]
    assert files["only_rigid_body.h"] == render(rigid_body, "double")["rigid_body.h"]
    manifest = json.loads(files["manifest.json"])
    assert manifest["files"] == ["manifest.json", "only_rigid_body.h"]
    assert manifest["build_products"] == ["librigid_body.a"]
    assert sorted(printed) == ["betas", "descent", "dynamics", "fmatrix", "grad_P", "potential"]


def test_the_c_backend_lists_what_its_makefile_builds(rigid_body):
    """Every file product is a Makefile target; the one directory, build/, is CMake's."""
    files = render(rigid_body, "double")
    makefile = files["Makefile"]
    assert sorted(files) == sorted([*C.names(C.files, "rigid_body"), "manifest.json"])
    products = C.names(C.build_products, "rigid_body")
    for product in products:
        assert product.endswith("/") or product in makefile, product
    assert [p for p in products if p.endswith("/")] == ["build/"]
    assert "cmake -S . -B build" in files["CMakeLists.txt"]


def test_every_file_make_clean_removes_is_a_build_product(rigid_body):
    """What the generated Makefile builds (its ``clean`` rule) is a declared build product, so
    regenerating over a built package is not refused as foreign files."""
    files = render(rigid_body)
    clean = next(line for line in files["Makefile"].splitlines() if line.startswith("\trm -f "))
    removed = set(clean.split()[2:]) - {"$(LIB)"}
    products = set(C.names(C.build_products, "rigid_body"))
    assert removed <= products, removed - products
