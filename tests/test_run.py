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
    assert result["min_beta"] > 0 and result["min_boundary_distance"] > 0
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert len(rows) == result["intervals"] + 1
    assert abs(float(rows[-1]["distance"]) - result["final_distance"]) < 1e-12
    report = (out / "report.md").read_text()
    assert "The target was reached" in report
    assert report.count("| pass |") == 7                  # verify's six and "reaches"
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


def _stuck_spec(tmp_path):
    """The planted double well at eps 0.05: every check of verify but the new one passes, and
    the run from x0 ends at the spurious minimum (1, 1/4, 0), 3.09 from the target (-2, 1, 0)."""
    from conftest import ROOT

    spec = tmp_path / "stuck.toml"
    spec.write_text((ROOT / "tests" / "data" / "planted.toml").read_text()
                    .replace("epsilon = 0.2", "epsilon = 0.05").replace("duration = 40",
                                                                          "duration = 100"))
    return spec


def test_run_that_ends_at_a_spurious_minimum_exits_1_and_says_where(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", str(_stuck_spec(tmp_path)), "-o", str(out)]) == 1
    text = capsys.readouterr().out
    assert "spurious minimum at [1, 0.25, 0]" in text        # the planted point, closed form
    assert "try" in text                                      # and what to do about it
    result = json.loads((out / "run.json").read_text())["result"]
    assert result["outcome"] == "spurious minimum" and result["reached"] is False
    assert abs(result["final_distance"] - 3.0923) < 1e-3      # |(1, 1/4, 0) - (-2, 1, 0)|
    report = (out / "report.md").read_text()
    assert "The target was NOT reached" in report and "spurious minimum" in report


def test_verify_checks_that_the_run_from_x0_reaches_the_target(tmp_path, capsys):
    assert cli.main(["verify", str(_stuck_spec(tmp_path)), "--json"]) == 1
    checks = json.loads(capsys.readouterr().out)["checks"]
    assert not checks["reaches"]["ok"]
    assert all(c["ok"] for name, c in checks.items() if name != "reaches")
    assert abs(checks["reaches"]["final_distance"] - 3.0923) < 1e-3


def test_outcome_names_each_way_a_run_can_end():
    """Synthetic trajectories on the planted double well, whose critical points are known in
    closed form: each ending gets its kind, and only reaching the target counts as reached."""
    import dataclasses

    import numpy as np

    import generator
    from conftest import ROOT
    from generator.checks.diagnose import CriticalPoint
    from generator.pipeline import outcome
    from generator.tools.simulate import Trajectory

    d = generator.design(generator.load_spec(ROOT / "tests" / "data" / "planted.toml"))
    minimum = CriticalPoint((1.0, 0.25, 0.0), "minimum", 27 / 32, (1.0, 2.0, 1.0), False)

    def traj(points, status="ok"):
        x = np.array(points, dtype=float)
        return Trajectory("c", 0.2 * np.arange(len(x)), x, 1.0, len(x) - 1, len(x) - 1, status,
                          0.0)

    target, start = np.array(d.spec.target), np.array(d.spec.x0)
    towards = [target + (0, 0, z) for z in np.linspace(1, 0.5, 20)]  # P = z^2/2 falls
    assert outcome(d, traj([start, target])).kind == "reached"
    assert outcome(d, traj([start, (1, 0.25, 0)]), [minimum]).kind == "spurious minimum"
    assert outcome(d, traj([start] + [(0.5, 0.5, 0)] * 8)).kind == "stalled"   # grad P != 0
    assert outcome(d, traj(towards)).kind == "timeout"                       # P still falls
    left = outcome(d, traj([start], "left the free space in interval 0 (clearance -2.75)"))
    assert left.kind == "left the free space" and "interval 0" in left.message
    assert not any(outcome(d, t, [minimum]).reached for t in
                   [traj([start, (1, 0.25, 0)]), traj(towards)])
    assert dataclasses.asdict(outcome(d, traj([start, target])))["final_distance"] == 0.0


def test_left_at_names_the_interval_and_the_last_state_inside():
    import numpy as np

    from generator.pipeline import left_at
    from generator.tools.simulate import Trajectory

    x = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]])
    left = Trajectory("c", 0.5 * np.arange(3), x, -0.01, 2, 10,
                      "left the free space in interval 2 (clearance -0.01)", 0.0)
    assert left_at(left) == {"interval": 2, "t": 1.0, "x": [0.2, 0.0]}
    inside = Trajectory("c", 0.5 * np.arange(3), x, 0.3, 2, 2, "ok", 0.0)
    assert left_at(inside) is None
