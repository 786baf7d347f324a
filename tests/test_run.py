"""nhoa-gen run, the main job: every output file, with content that says what happened."""
from __future__ import annotations

import csv
import json

import cli
from conftest import EXAMPLES


def test_run_writes_package_trajectory_report_and_figure(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", str(EXAMPLES / "chained_form.toml"), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "report:" in text
    for name in ["chained_form.h", "chained_form.c", "chained_form_sim.c", "main_chained_form.c",
                 "Makefile", "CMakeLists.txt", "README.md", "manifest.json"]:
        assert (out / "c" / name).is_file()
    summary = json.loads((out / "run.json").read_text())
    assert summary["verify"]["ok"] is True
    result = summary["result"]
    assert result["status"] == "ok" and result["final_distance"] < 1e-3
    assert result["min_clearance"] > 0
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert len(rows) == result["intervals"] + 1
    assert abs(float(rows[-1]["distance"]) - result["final_distance"]) < 1e-12
    report = (out / "report.md").read_text()
    assert "The target was reached" in report
    assert report.count("| pass |") == 6
    assert "critical point" in report
    png = (out / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_run_refuses_a_foreign_directory_before_any_work(tmp_path, capsys):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    assert cli.main(["run", str(EXAMPLES / "chained_form.toml"), "-o", str(foreign)]) == 2
    err = capsys.readouterr()
    assert "--force" in err.err and err.out == ""
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]


def test_diagnose_json_names_the_planted_critical_points(capsys):
    from conftest import ROOT

    assert cli.main(["diagnose", str(ROOT / "tests" / "data" / "planted.toml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ["critical_points", "flow", "kappa", "effort", "eps"]:
        assert key in out
    kinds = sorted(c["kind"] for c in out["critical_points"])
    assert kinds == ["minimum", "minimum", "saddle"]        # target, spurious minimum, saddle
    assert out["kappa"] is None                             # a custom potential has no kappa
