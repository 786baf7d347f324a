"""The C API table (generator/codegen/api.py): every artefact that names a status code or an
entry point follows a change of the table, and a C++ program links against the header."""
from __future__ import annotations

import dataclasses
import shutil
import subprocess
from pathlib import Path

import cffi
import numpy as np
import pytest

from generator.codegen import package as codegen
from generator.codegen.api import C_API, Api, Code, Status
from generator.codegen.backend import C
from generator.runtime import bindings

WATCHDOG = Status("WATCHDOG", 10, "the watchdog fired", "the test's new code")


def changed_api() -> Api:
    """C_API with a new status returned by coefficients and a renamed text."""
    statuses = tuple(dataclasses.replace(s, text="F(x) cannot be inverted")
                     if s.name == "SINGULAR" else s for s in C_API.statuses) + (WATCHDOG,)
    entries = tuple(dataclasses.replace(e, codes=e.codes + (Code("WATCHDOG", "late"),))
                    if e.name == "coefficients" else e for e in C_API.entries)
    return dataclasses.replace(C_API, statuses=statuses, entries=entries)


@pytest.fixture(scope="module")
def changed(rolling_disc):
    return codegen.render(rolling_disc, "double", api=changed_api())


def test_the_python_mapping_is_the_table():
    assert bindings.STATUS == {s.value: s.text for s in C_API.statuses}
    assert (bindings.OK, bindings.SINGULAR, bindings.BAD_ARGUMENT) == (0, 3, 7)
    assert changed_api().texts()[10] == "the watchdog fired"
    assert changed_api().texts()[3] == "F(x) cannot be inverted"


def test_every_artefact_follows_the_table(changed, rolling_disc):
    header, source = changed["rolling_disc.h"], changed["rolling_disc.c"]
    readme, fuzz = changed["README.md"], changed["fuzz_rolling_disc.c"]
    assert "ROLLING_DISC_WATCHDOG = 10" in header
    assert "Returns OK, NONFINITE_INPUT (x or target), OUTSIDE_FREE_SPACE, SINGULAR, " \
           "NONFINITE_RESULT (F,\n * grad P or a), BAD_ARGUMENT, WATCHDOG (late)." in header
    assert 'case ROLLING_DISC_WATCHDOG:\n        return "the watchdog fired";' in source
    assert 'return "F(x) cannot be inverted";' in source
    assert "F(x) is singular" not in source
    assert "| 10 | `ROLLING_DISC_WATCHDOG` | the test's new code | the watchdog fired |" in readme
    assert "| `rolling_disc_coefficients` | 0, 1 (x or target), 2, 3, 6 (F, grad P or a), 7, 10 " \
        "(late) |" \
        in readme
    assert "|| status == ROLLING_DISC_WATCHDOG);" in fuzz      # the coefficients check only
    assert fuzz.count("ROLLING_DISC_WATCHDOG") == 1
    cdef = bindings.cdef("rolling_disc", "double", rolling_disc.n, changed_api())
    assert "ROLLING_DISC_WATCHDOG = 10" in cdef
    unchanged = codegen.render(rolling_disc, "double")
    assert "WATCHDOG" not in "".join(unchanged.values())


def test_the_changed_table_compiles_and_agrees_with_c(changed, rolling_disc, tmp_path):
    """cffi checks the cdef's enum values against the header; status_string gives the table's
    texts, the new one included."""
    for name, text in changed.items():
        (tmp_path / name).write_text(text)
    ffi = cffi.FFI()
    ffi.cdef(bindings.cdef("rolling_disc", "double", rolling_disc.n, changed_api()))
    ffi.set_source("_nhoa_api_test", '#include "rolling_disc.h"',
                   sources=[str(tmp_path / f) for f in C.names(C.host_library, "rolling_disc")],
                   include_dirs=[str(tmp_path)], extra_compile_args=bindings.CFLAGS,
                   libraries=["m"])
    built = Path(ffi.compile(tmpdir=str(tmp_path / "build"), verbose=False))
    import importlib.util
    spec = importlib.util.spec_from_file_location("_nhoa_api_test", built)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    texts = {code: module.ffi.string(module.lib.rolling_disc_status_string(code)).decode()
             for code in range(-1, 12)}
    assert {c: t for c, t in texts.items() if c in changed_api().texts()} == changed_api().texts()
    assert texts[-1] == texts[11] == "unknown status"
    assert module.lib.ROLLING_DISC_WATCHDOG == 10


@pytest.fixture(scope="module")
def package(tmp_path_factory, rolling_disc):
    out = tmp_path_factory.mktemp("pkg")
    for name, text in codegen.render(rolling_disc, "double").items():
        (out / name).write_text(text)
    return out


@pytest.mark.skipif(not shutil.which("g++"), reason="g++ not installed")
def test_a_cpp_program_links_against_the_package(package, rolling_disc):
    (package / "use.cpp").write_text(
        '#include <cstdio>\n#include "rolling_disc.h"\n'
        "int main()\n{\n    rolling_disc_real x[ROLLING_DISC_NX] = {0}, clearance;\n"
        "    rolling_disc_status s = rolling_disc_step(x, rolling_disc_target, &clearance);\n"
        '    std::printf("%s %s\\n", rolling_disc_status_string(s), ROLLING_DISC_SPEC_SHA256);\n'
        "    return s == ROLLING_DISC_OK ? 0 : 1;\n}\n")
    objects = []
    for src in ("rolling_disc.c", "rolling_disc_sim.c"):
        obj = package / (src + ".o")
        subprocess.run(["gcc", "-std=c99", "-O2", "-c", str(package / src), "-o", str(obj)],
                       check=True)
        objects.append(str(obj))
    proc = subprocess.run(["g++", "-std=c++11", "-Wall", "-Wextra", "-Werror",
                           str(package / "use.cpp"), *objects, "-lm", "-o",
                           str(package / "use")], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run([str(package / "use")], capture_output=True, text=True, check=False)
    assert run.stdout.split()[-1] == rolling_disc.spec.sha256


@pytest.mark.parametrize("flag", ["-ffast-math", "-ffinite-math-only"])
def test_fast_math_is_refused(package, flag):
    proc = subprocess.run(["gcc", "-std=c99", flag, "-c", str(package / "rolling_disc.c"),
                           "-o", str(package / "fast.o")],
                          capture_output=True, text=True, check=False)
    assert proc.returncode != 0
    assert "#error" in proc.stderr and "-ffast-math" in proc.stderr
    ok = subprocess.run(["gcc", "-std=c99", "-c", str(package / "rolling_disc.c"),
                         "-o", str(package / "ok.o")], capture_output=True, text=True, check=False)
    assert ok.returncode == 0, ok.stderr


@pytest.fixture(scope="module")
def disc(rolling_disc):
    return bindings.build(rolling_disc)


def with_clearance(ctl, x, sentinel=12345.0):
    xs = np.array(x, dtype=ctl.dtype)
    a = np.full(ctl.n, sentinel, ctl.dtype)
    c = ctl.ffi.new("rolling_disc_real *", sentinel)
    status = ctl.lib.rolling_disc_coefficients_with_clearance(
        ctl.ffi.from_buffer("rolling_disc_real[]", xs), ctl.lib.rolling_disc_target,
        ctl.ffi.from_buffer("rolling_disc_real[]", a), c)
    return status, a, float(c[0])


def test_coefficients_with_clearance_is_coefficients_and_the_potentials_clearance(disc):
    """Bit for bit what the two separate calls give, at a free state (rolling_disc x0 and one
    more); nothing written where coefficients fails."""
    for x in ([-1.0, -1.5, 0.1, 0.2], list(disc.manifest["x0"])):
        status, a, clearance = with_clearance(disc, x)
        assert status == bindings.OK
        assert np.array_equal(a, disc.coefficients(x)) and clearance == disc.potential(x)[1]
        assert clearance > 0
    status, a, clearance = with_clearance(disc, [10.0, 10.0, 0.0, 0.0])   # outside beta_0
    assert status == bindings.OUTSIDE_FREE_SPACE
    assert np.all(a == 12345.0) and clearance == 12345.0
    status, a, clearance = with_clearance(disc, [np.nan, 0.0, 0.0, 0.0])
    assert status == bindings.NONFINITE_INPUT and clearance == 12345.0
    xs = np.zeros(4)
    assert disc.lib.rolling_disc_coefficients_with_clearance(
        disc.ffi.from_buffer("rolling_disc_real[]", xs), disc.lib.rolling_disc_target,
        disc.ffi.from_buffer("rolling_disc_real[]", xs), disc.ffi.NULL) == bindings.BAD_ARGUMENT
