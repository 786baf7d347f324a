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
    assert "cli.py" in names and "generator/checks/reference.py" in names
    (entry,) = [n for n in names if n.endswith("entry_points.txt")]
    assert "nhoa-gen = cli:entry" in zipfile.ZipFile(wheel).read(entry).decode()
