"""The generated C package: strict compilation, the example binary against the reference,
determinism, float purity, library hygiene (symbols, state, stdio), the committed packages,
the banner and manifest, the writer's refusal to clobber, and the CMake build."""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import casadi
import numpy as np
import pytest

import generator
from conftest import EXAMPLES, ROOT
from generator import output
from generator.codegen import package as codegen
from generator.checks.reference import Reference

NAMES = ("rigid_body", "rolling_disc")
PRECISIONS = ("double", "float")
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion",
          "-Wdouble-promotion", "-Wshadow", "-Werror"]
COMPILERS = [cc for cc in ("gcc", "clang") if shutil.which(cc)]
INTERVALS = 100
#: relative agreement of main's final x with the reference after INTERVALS intervals
MAIN_TOL = {"double": 1e-8, "float": 1e-3}


def sources(name: str) -> list[str]:
    return [f"{name}.c", f"{name}_sim.c", f"main_{name}.c"]


@pytest.fixture(scope="module")
def rendered(designs):
    """{(name, precision): files}, rendered once."""
    return {(n, p): codegen.render(designs[n], p) for n in NAMES for p in PRECISIONS}


@pytest.fixture(scope="module")
def packages(rendered, tmp_path_factory):
    """{(name, precision): package dir} written once per module."""
    root = tmp_path_factory.mktemp("packages")
    return {key: output.write(files, root / f"{key[0]}-{key[1]}")
            for key, files in rendered.items()}


def strip_code(text: str) -> str:
    """C code without comments, string literals and preprocessor lines."""
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"//[^\n]*", " ", text)
    text = re.sub(r'"(?:\\.|[^"\\])*"', '""', text)
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))


# -- 1. strict compilation ------------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("cc", COMPILERS)
def test_compiles_without_a_single_warning(packages, name, precision, cc, tmp_path):
    pkg = packages[(name, precision)]
    fuzz = f"fuzz_{name}.c"   # both harnesses of the fuzz target (its own test: test_fuzz.py)
    for src, extra in [*((s, []) for s in sources(name)), (fuzz, []),
                       (fuzz, [f"-D{name.upper()}_FUZZ_STEP"])]:
        proc = subprocess.run([cc, *STRICT, *extra, "-c", src, "-o", str(tmp_path / (src + ".o"))],
                              cwd=pkg, capture_output=True, text=True)
        assert proc.returncode == 0 and proc.stderr == "", \
            f"{cc} {' '.join(STRICT + extra)} -c {src} ({precision}):\n{proc.stderr}"


# -- 2. the Makefile and the example binary --------------------------------------------------------
def final_x(stdout: str) -> np.ndarray:
    lines = [line for line in stdout.splitlines() if line.startswith("x =")]
    assert len(lines) == 1, stdout
    return np.array([float(v) for v in lines[0][3:].split()])


@pytest.fixture(scope="module")
def reference_finals(designs):
    return {n: Reference(designs[n]).simulate(designs[n].spec.x0, INTERVALS)[-1] for n in NAMES}


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", NAMES)
def test_makefile_build_and_main_match_the_reference(rendered, reference_finals, name,
                                                     precision, tmp_path):
    pkg = output.write(rendered[(name, precision)], tmp_path / "pkg")
    make = subprocess.run(["make", "-s"], cwd=pkg, capture_output=True, text=True)
    assert make.returncode == 0, make.stdout + make.stderr
    assert (pkg / f"lib{name}.a").is_file() and (pkg / f"main_{name}").is_file()
    run = subprocess.run([f"./main_{name}", str(INTERVALS)], cwd=pkg, capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert f"{INTERVALS} of {INTERVALS} intervals: ok" in run.stdout
    x, expected = final_x(run.stdout), reference_finals[name]
    err = float(np.max(np.abs(x - expected)) / np.max(np.abs(expected)))
    assert err <= MAIN_TOL[precision], (name, precision, err, x, expected)


# -- 3. determinism --------------------------------------------------------------------------------
def test_render_is_deterministic_in_process(designs, rendered):
    for (n, p), files in rendered.items():
        assert codegen.render(designs[n], p) == files, (n, p)
        assert set(files) == {f"{n}.h", f"{n}_controls.h", f"{n}.c", f"{n}_sim.c", f"{n}_lanes.c",
                              f"main_{n}.c", f"fuzz_{n}.c", "Makefile", "CMakeLists.txt",
                              "README.md", "manifest.json"}


WRITE_ALL = """
import sys
from pathlib import Path
import generator
from generator import output
from generator.codegen import package as codegen
out = Path(sys.argv[1])
for name in {names!r}:
    d = generator.design(generator.load_spec(Path({examples!r}) / (name + ".toml")))
    for p in {precisions!r}:
        output.write(codegen.render(d, p), out / (name + "-" + p))
"""


def read_tree(root: Path) -> dict[str, bytes]:
    return {str(f.relative_to(root)): f.read_bytes()
            for f in sorted(root.rglob("*")) if f.is_file()}


def test_render_is_deterministic_across_hash_seeds(rendered, tmp_path):
    script = WRITE_ALL.format(names=NAMES, examples=str(EXAMPLES), precisions=PRECISIONS)
    procs = {}
    for seed in ("1", "2"):
        env = dict(os.environ, PYTHONHASHSEED=seed,
                   PYTHONPATH=os.pathsep.join(
                       filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
        procs[seed] = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / seed)],
                                       cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True)
    for seed, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, f"PYTHONHASHSEED={seed}:\n{out}{err}"
    one, two = read_tree(tmp_path / "1"), read_tree(tmp_path / "2")
    assert len(one) == 4 * 11        # 4 packages of 11 files
    assert sorted(one) == sorted(two)
    differ = [f for f in one if one[f] != two[f]]
    assert not differ, f"files differ between PYTHONHASHSEED=1 and 2: {differ}"
    here = {f"{n}-{p}/{f}": text.encode() for (n, p), files in rendered.items()
            for f, text in files.items()}
    assert one == here, [f for f in here if one.get(f) != here[f]]


# -- 4. float purity -------------------------------------------------------------------------------
DOUBLE_MATH = re.compile(r"\b(sin|cos|tan|sqrt|cbrt|exp|log|pow|fabs|fmin|fmax|atan2|asin|acos|"
                         r"atan|sinh|cosh|tanh)\(")
# A floating literal (1.5, 1., .5, 1e-06, 2.5e+3), not part of an identifier or array index,
# and not followed by the f suffix.
UNSUFFIXED = re.compile(r"(?<![\w.])(?:\d+\.\d*|\.\d+|\d+(?=[eE]))(?:[eE][+-]?\d+)?(?![\w.])")
DEFINE_LITERAL = re.compile(r"^#define\s+\w+\s+([-+0-9.eE]+f?)\b", re.M)


@pytest.mark.parametrize("name", NAMES)
def test_float_package_is_single_precision_throughout(rendered, name):
    files = rendered[(name, "float")]
    for src in (f"{name}.c", f"{name}_sim.c"):
        code = strip_code(files[src])
        assert not DOUBLE_MATH.findall(code), (src, sorted(set(DOUBLE_MATH.findall(code))))
        assert not UNSUFFIXED.findall(code), (src, UNSUFFIXED.findall(code)[:10])
    assert re.search(r"\b(sinf|cosf|sqrtf)\(", strip_code(files[f"{name}.c"]))
    assert re.search(r"\d\.\d*f\b", strip_code(files[f"{name}_sim.c"]))
    header_literals = [v for v in DEFINE_LITERAL.findall(files[f"{name}.h"])
                       if "." in v or "e" in v]
    assert header_literals and all(v.endswith("f") for v in header_literals), header_literals
    # the same regexes do find the double package's double literals and calls
    double = strip_code(rendered[(name, "double")][f"{name}.c"])
    assert UNSUFFIXED.search(double) and DOUBLE_MATH.search(double)


@pytest.mark.skipif(os.uname().machine not in ("x86_64", "amd64"), reason="x86-64 assembly")
@pytest.mark.parametrize("name", NAMES)
def test_float_package_assembly_has_no_double_conversions(packages, name):
    for src in (f"{name}.c", f"{name}_sim.c"):
        asm = subprocess.run(["gcc", "-std=c99", "-O2", "-S", "-o", "-", src],
                             cwd=packages[(name, "float")], capture_output=True, text=True,
                             check=True).stdout
        assert not re.search(r"cvtss2sd|cvtsd2ss", asm), src
        calls = set(re.findall(r"call\s+(\w+)", asm))
        doubles = {c for c in calls if c in {"sin", "cos", "sincos", "sqrt", "cbrt", "pow", "exp",
                                             "log", "fabs", "fmax", "fmin", "atan2", "tan"}}
        assert not doubles, (src, doubles)


# -- 5. library hygiene ----------------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("opt", ["-O0", "-O2"])
def test_symbols_are_prefixed_and_there_is_no_mutable_state(packages, name, precision, opt,
                                                             tmp_path):
    pkg = packages[(name, precision)]
    for src in (f"{name}.c", f"{name}_sim.c"):
        obj = tmp_path / (src + ".o")
        subprocess.run(["gcc", "-std=c99", opt, "-c", src, "-o", str(obj)], cwd=pkg, check=True)
        table = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
        symbols = [line.split()[-2:] for line in table.splitlines() if len(line.split()) >= 2]
        defined_global = [s for t, s in symbols if t in "TDBRCGSV"]
        assert defined_global, table
        assert all(s.startswith(f"{name}_") for s in defined_global), (src, defined_global)
        mutable = [(t, s) for t, s in symbols if t in "dDbBCgGsS"]
        assert not mutable, f"{src}: global or static mutable data: {mutable}"
        exported = subprocess.run(["nm", "-g", "--defined-only", str(obj)], capture_output=True,
                                  text=True, check=True).stdout
        names = [line.split()[-1] for line in exported.splitlines() if line.strip()]
        assert names and all(s.startswith(f"{name}_") for s in names), (src, names)


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", NAMES)
def test_library_sources_do_no_io_and_no_allocation(rendered, name, precision):
    files = rendered[(name, precision)]
    for src in (f"{name}.h", f"{name}.c", f"{name}_sim.c"):
        text = files[src]
        assert "#include <stdio.h>" not in text, src
        code = strip_code(text)
        for bad in (r"\bprintf\b", r"\bfprintf\b", r"\bputs\b", r"\bmalloc\b", r"\bcalloc\b",
                    r"\brealloc\b", r"\bfree\s*\("):
            assert not re.search(bad, code), (src, bad)


# -- 6. the committed packages ---------------------------------------------------------------------
#: generated/<golden>: (example, precision); chained_form's sets and frequencies are chosen
#: automatically
GOLDENS = {"rigid_body": ("rigid_body", "double"), "rolling_disc": ("rolling_disc", "double"),
           "rigid_body_float": ("rigid_body", "float"), "chained_form": ("chained_form", "double")}


@pytest.mark.parametrize("golden", GOLDENS)
def test_committed_package_is_up_to_date(rendered, golden):
    name, precision = GOLDENS[golden]
    committed = ROOT / "generated" / golden
    flag = "" if precision == "double" else f" --precision {precision}"
    hint = (f"run `python cli.py generate examples/{name}.toml{flag} -o generated/{golden} "
            f"--force` and commit generated/{golden}")
    assert committed.is_dir(), f"{committed} is missing: {hint}"
    files = rendered.get((name, precision)) or codegen.render(
        generator.design(generator.load_spec(EXAMPLES / f"{name}.toml")), precision)
    fresh = {f: text.encode() for f, text in files.items()}
    on_disk = read_tree(committed)
    missing = sorted(set(fresh) - set(on_disk))
    extra = sorted(set(on_disk) - set(fresh))
    stale = sorted(f for f in fresh if f in on_disk and on_disk[f] != fresh[f])
    assert not (missing or extra or stale), \
        f"generated/{golden} differs from a fresh render (missing {missing}, extra {extra}, " \
        f"different {stale}): {hint}"


# -- 7. banner and manifest ------------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", NAMES)
def test_banner_and_manifest(designs, rendered, name, precision):
    d, files = designs[name], rendered[(name, precision)]
    spec_path = EXAMPLES / f"{name}.toml"
    sha = hashlib.sha256(spec_path.read_bytes()).hexdigest()
    assert d.spec.sha256 == sha
    for f, comment in [(f"{name}.h", "//"), (f"{name}.c", "//"), (f"{name}_sim.c", "//"),
                       (f"main_{name}.c", "//"), ("Makefile", "#"), ("CMakeLists.txt", "#")]:
        head = "\n".join(files[f].splitlines()[:6])
        assert head.startswith(f"{comment} Generated by nhoa-gen"), (f, head)
        assert f"nhoa-gen {generator.__version__}" in head, (f, head)
        assert f"CasADi {casadi.__version__}" in head, (f, head)
        assert f"Spec: {name}.toml (sha256 {sha})" in head, (f, head)
        assert f"{precision} precision" in head, (f, head)
    assert sha in files["README.md"] and f"{name}.toml" in files["README.md"]

    m = json.loads(files["manifest.json"])
    assert m["name"] == name and m["precision"] == precision
    assert m["spec_file"] == f"{name}.toml" and m["spec_sha256"] == sha
    assert m["tool"] == {"nhoa_gen": generator.__version__, "casadi": casadi.__version__}
    c = d.columns
    assert m["S1"] == list(c.S1)
    assert m["S2"] == [list(p) for p in c.S2] and m["S3"] == [list(t) for t in c.S3]
    assert m["K2"] == list(c.K2) and m["K3"] == [list(k) for k in c.K3]
    assert m["epsilon"] == d.epsilon and m["gamma"] == d.gamma and m["substeps"] == d.substeps
    assert m["n"] == d.n and m["m"] == d.m
    assert re.fullmatch(r"[0-9a-f]{64}", m["package_sha256"])
    other = json.loads(rendered[(name, "double" if precision == "float" else "float")]
                       ["manifest.json"])
    assert other["package_sha256"] != m["package_sha256"]


# -- 8. the writer ---------------------------------------------------------------------------------
def test_write_refuses_a_foreign_directory_and_leaves_it_alone(rendered, tmp_path):
    files = rendered[("rigid_body", "double")]
    target = tmp_path / "mine"
    target.mkdir()
    (target / "notes.txt").write_text("precious\n")
    (target / "sub").mkdir()
    (target / "sub" / "data.bin").write_bytes(b"\x00\x01")
    before = read_tree(target)
    with pytest.raises(output.OutputError):
        output.write(files, target)
    assert read_tree(target) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"], "temporary directory left"

    # a manifest.json that is not ours does not count either
    (target / "manifest.json").write_text('{"name": "something else"}\n')
    before = read_tree(target)
    with pytest.raises(output.OutputError):
        output.write(files, target)
    assert read_tree(target) == before

    # a regular file in the way
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(output.OutputError):
        output.write(files, blocker)
    assert blocker.read_text() == "x"

    # force writes the package into it file by file and deletes nothing of the owner's
    (target / "manifest.json").unlink()
    before = read_tree(target)
    assert output.write(files, target, force=True) == target.resolve()
    assert read_tree(target) == {**before, **{f: t.encode() for f, t in files.items()}}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "mine"], "temporary left"


def test_write_replaces_its_own_output_without_force(rendered, tmp_path):
    target = tmp_path / "pkg"
    output.write(rendered[("rolling_disc", "double")], target)
    (target / "rolling_disc.o").write_text("build product of the Makefile")
    new = rendered[("rolling_disc", "float")]
    output.write(new, target)
    assert read_tree(target) == {f: t.encode() for f, t in new.items()}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pkg"], "temporary directory left"
    # a file the user added is not ours to delete
    (target / "app.c").write_text("user code")
    with pytest.raises(output.OutputError, match="app.c"):
        output.write(new, target)
    assert (target / "app.c").read_text() == "user code"
    (target / "app.c").unlink()
    # an empty existing directory is fine too
    empty = tmp_path / "empty"
    empty.mkdir()
    output.write(new, empty)
    assert read_tree(empty) == read_tree(target)


# -- 9. CMake --------------------------------------------------------------------------------------
@pytest.mark.skipif(not shutil.which("cmake"), reason="cmake not installed")
@pytest.mark.parametrize("name", NAMES)
def test_cmake_build(packages, name, tmp_path):
    pkg, build = packages[(name, "double")], tmp_path / "build"
    for cmd in (["cmake", "-S", str(pkg), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"],
                ["cmake", "--build", str(build)]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    run = subprocess.run([str(build / f"main_{name}"), "10"], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "10 of 10 intervals: ok" in run.stdout
