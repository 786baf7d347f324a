"""The generated C package from a separate CMake project, as README.md's "Using the package from
CMake" shows it: add_subdirectory (only the library joins the parent's build), cmake --install and
find_package from another project, each program run and checked against the sympy reference; a
CMake build/ directory inside the package does not block regeneration."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import EXAMPLES, ROOT
from generator import output
from generator.checks.reference import Reference

pytestmark = pytest.mark.skipif(not shutil.which("cmake"), reason="cmake not installed")

NAME = "rigid_body"
SPEC = EXAMPLES / f"{NAME}.toml"
INTERVALS = 40
TOL = 1e-8          # relative, the C against the reference after INTERVALS intervals (double)
APP_C = f"""#include <stdio.h>
#include "{NAME}.h"

int main(void)
{{
    {NAME}_real x[{NAME.upper()}_NX] = {{0.0, 0.0, -3.0}};   /* the spec's x0 */
    {NAME}_real least;
    {NAME}_count done;
    {NAME}_status status = {NAME}_simulate(x, {NAME}_target, {INTERVALS}, NULL, &least,
                                           &done);
    printf("%d %.17g %.17g %.17g\\n", (int)status, x[0], x[1], x[2]);
    return status == {NAME.upper()}_OK ? 0 : 1;
}}
"""


def readme_cmake_blocks() -> list[str]:
    """The two ```cmake blocks of README.md's section on CMake: add_subdirectory, find_package."""
    text = (ROOT / "README.md").read_text()
    section = text.split("### Using the package from CMake", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```cmake\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 2, blocks
    return blocks


def cmake(*args: str, cwd: Path | None = None) -> str:
    proc = subprocess.run(["cmake", *args], capture_output=True, text=True, cwd=cwd, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


def generate(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), "generate", str(SPEC), "-o",
                           str(out), *extra], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)


@pytest.fixture(scope="module")
def package(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pkg") / NAME
    proc = generate(out)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def expected() -> np.ndarray:
    import generator
    design = generator.design(generator.load_spec(SPEC))
    return Reference(design).simulate([0, 0, -3], INTERVALS)[-1]


def run_app(binary: Path, expected: np.ndarray) -> None:
    proc = subprocess.run([str(binary)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    status, *x = proc.stdout.split()
    err = float(np.linalg.norm(np.array(x, float) - expected) / np.linalg.norm(expected))
    assert status == "0" and err <= TOL, (proc.stdout, expected, err)


def app_project(root: Path, cmakelists: str) -> Path:
    root.mkdir(parents=True)
    (root / "CMakeLists.txt").write_text(cmakelists)
    (root / "app.c").write_text(APP_C)
    return root


def test_add_subdirectory_links_the_alias_and_leaves_the_example_out(package, expected, tmp_path):
    source = app_project(tmp_path / "app", readme_cmake_blocks()[0])
    shutil.copytree(package, source / NAME)
    build = tmp_path / "build"
    cmake("-S", str(source), "-B", str(build))
    cmake("--build", str(build))
    run_app(build / "app", expected)
    built = {p.name for p in build.rglob("*") if p.is_file()}
    assert f"lib{NAME}.a" in built and f"main_{NAME}" not in built, sorted(built)
    # the example is not even a target of the parent's build
    targets = cmake("--build", str(build), "--target", "help")
    assert f"main_{NAME}" not in targets and "app" in targets
    assert not (build / "cmake_install.cmake").read_text().count(f"lib{NAME}.a")


def test_the_package_alone_builds_the_example(package, tmp_path):
    build = tmp_path / "build"
    cmake("-S", str(package), "-B", str(build))
    cmake("--build", str(build))
    run = subprocess.run([str(build / f"main_{NAME}"), "10"], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0 and "10 of 10 intervals: ok" in run.stdout, run.stdout


def test_install_and_find_package_from_another_project(package, expected, tmp_path):
    build, prefix = tmp_path / "pkg-build", tmp_path / "prefix"
    cmake("-S", str(package), "-B", str(build))
    cmake("--build", str(build))
    cmake("--install", str(build), "--prefix", str(prefix))
    installed = {p.relative_to(prefix).as_posix() for p in prefix.rglob("*") if p.is_file()}
    assert f"include/{NAME}.h" in installed, installed
    assert any(re.fullmatch(rf"lib(64)?/lib{NAME}\.a", p) for p in installed), installed
    assert any(re.fullmatch(rf"lib(64)?/cmake/{NAME}/{NAME}Config\.cmake", p)
               for p in installed), installed
    assert f"include/{NAME}_controls.h" not in installed           # internal
    source = app_project(tmp_path / "app", readme_cmake_blocks()[1])
    app_build = tmp_path / "app-build"
    cmake("-S", str(source), "-B", str(app_build), f"-DCMAKE_PREFIX_PATH={prefix}")
    cmake("--build", str(app_build))
    run_app(app_build / "app", expected)


def test_a_cmake_build_directory_inside_the_package_does_not_block_regeneration(package, tmp_path):
    pkg = tmp_path / NAME
    shutil.copytree(package, pkg)
    cmake("-S", str(pkg), "-B", str(pkg / "build"))
    cmake("--build", str(pkg / "build"))
    assert (pkg / "build" / f"main_{NAME}").is_file()
    proc = generate(pkg)                                         # no --force
    assert proc.returncode == 0, proc.stderr
    assert not (pkg / "build").exists()                          # replaced with the package
    assert json.loads((pkg / "manifest.json").read_text())["build_products"].count("build/") == 1
    (pkg / "notes.txt").write_text("mine")                       # a file of the user's still blocks
    proc = generate(pkg)
    assert proc.returncode != 0 and "notes.txt" in proc.stderr, proc.stderr


def test_a_directory_build_product_covers_everything_under_it(tmp_path):
    """output.check_writable: a build product ending in / is a directory of build products."""
    marker = {"nhoa_gen": "0", "files": ["a.c", "manifest.json"], "build_products": ["build/"]}
    out = tmp_path / "pkg"
    output.write({"a.c": "", "manifest.json": json.dumps(marker)}, out)
    (out / "build" / "CMakeFiles" / "deep").mkdir(parents=True)
    (out / "build" / "CMakeFiles" / "deep" / "x.o").write_text("")
    assert output.check_writable(out, force=False) is False
    (out / "buildx").write_text("")                              # not under build/
    with pytest.raises(output.OutputError, match="buildx"):
        output.check_writable(out, force=False)
