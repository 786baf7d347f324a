"""The installed package carries its templates and console script (not only a checkout)."""
from __future__ import annotations

import subprocess
import sys
import zipfile

from conftest import ROOT


def test_wheel_contains_templates_cli_and_entry_point(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                           "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("nhoa_gen-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for template in ["header.h.j2", "controller.c.j2", "sim.c.j2", "main.c.j2", "Makefile.j2",
                     "CMakeLists.txt.j2", "README.md.j2", "_macros.j2"]:
        assert f"generator/templates/c/{template}" in names
    for template in ["startup.c.j2", "link.ld.j2", "harness.c.j2", "image.c.j2"]:
        assert f"generator/templates/c/target/{template}" in names
    assert "generator/checks/reference.py" in names
    assert "generator/cli.py" in names and "generator/__main__.py" in names
    assert "cli.py" not in names                # no top-level module to collide with others'
    (entry,) = [n for n in names if n.endswith("entry_points.txt")]
    assert "nhoa-gen = generator.cli:entry" in zipfile.ZipFile(wheel).read(entry).decode()
    (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    metadata = zipfile.ZipFile(wheel).read(meta).decode()
    assert "License-Expression: MIT" in metadata and "License-File: LICENSE" in metadata
    assert any(n.endswith("licenses/LICENSE") for n in names)
    assert "Classifier: Programming Language :: C" in metadata
    requires = [line for line in metadata.splitlines() if line.startswith("Requires-Dist: casadi")]
    assert requires and "==" not in requires[0], requires   # a range: installs beside acados


def test_the_exact_casadi_pin_lives_in_the_test_constraints():
    """The goldens are rendered with one CasADi; CI installs it through the constraints file."""
    pins = (ROOT / "tests" / "constraints.txt").read_text()
    import casadi
    assert f"casadi=={casadi.__version__}" in pins.splitlines()
    assert "-c tests/constraints.txt" in (ROOT / ".ci" / "run").read_text()


def test_python_m_generator_and_the_cli_script_run_the_command_line():
    for argv in (["-m", "generator", "--version"], ["cli.py", "--version"]):
        proc = subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True)
        assert proc.returncode == 0 and proc.stdout.startswith("nhoa-gen "), (argv, proc.stderr)
    import cli
    import generator.cli
    assert cli is generator.cli                   # one module: monkeypatching cli works
