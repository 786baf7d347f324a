"""Issue 15: "clearance" is min_j beta_j (not a distance) and is named so (``min_beta``); beside
it a first-order distance to the nearest boundary, min_j beta_j / |grad beta_j|, checked against
the exact distance to a circle."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

import cli
import generator
from generator.tools.simulate import boundary_distance

DISC = """
name = "disc"
[system]
states = ["x1", "x2"]
fields = [["1", "0"], ["0", "1"]]
[brackets]
S1 = [1, 2]
S2 = []
S3 = []
[navigation]
target = [-1.5, -1]
workspace = "9 - x1**2 - x2**2"
obstacles = ["(x1 - 1)**2 + (x2 - 1)**2 - 0.09"]
kappa = 2
[control]
epsilon = 0.1
gamma = 20
substeps = 20
[simulation]
x0 = [1.2, 1.6]
duration = 40
"""
CENTRE, R, BIG = np.array([1.0, 1.0]), 0.3, 3.0


@pytest.fixture(scope="module")
def disc(tmp_path_factory):
    path = tmp_path_factory.mktemp("disc") / "disc.toml"
    path.write_text(DISC)
    return path


def test_the_estimate_near_a_circle_is_first_order_in_the_gap(disc):
    """beta = |x - c|^2 - r^2 at gap s = |x - c| - r: beta / |grad beta| = s (s + 2r) / (2 (s +
    r)) = s - s^2 / (2 (s + r)): the exact distance s to first order."""
    d = generator.design(generator.load_spec(disc))
    angles = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    for s in (1e-1, 1e-2, 1e-3, 1e-4):
        pts = CENTRE + (R + s) * np.column_stack([np.cos(angles), np.sin(angles)])
        est = boundary_distance(d, pts)
        assert np.allclose(est, s - s ** 2 / (2 * (s + R)), rtol=1e-12, atol=0)
        assert np.all(np.abs(est - s) <= s ** 2 / (2 * R))
    # the nearest boundary: the workspace circle of radius 3 where it is nearer than the disc
    far = np.array([[-2.9, 0.0], [0.0, -2.5]])
    rho = np.linalg.norm(far, axis=1)
    assert np.allclose(boundary_distance(d, far), (BIG ** 2 - rho ** 2) / (2 * rho), rtol=1e-12)


def test_simulate_and_run_name_min_beta_and_the_distance(disc, tmp_path, capsys):
    out = tmp_path / "traj.csv"
    assert cli.main(["simulate", str(disc), "--json", "-o", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert "min_clearance" not in result and result["min_beta"] > 0
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0])[-3:] == ["P", "min_beta", "boundary_distance"]
    x = np.array([[float(r["x1"]), float(r["x2"])] for r in rows])
    d, rho = np.linalg.norm(x - CENTRE, axis=1), np.linalg.norm(x, axis=1)
    closed = np.minimum((d ** 2 - R ** 2) / (2 * d), (BIG ** 2 - rho ** 2) / (2 * rho))
    estimate = np.array([float(r["boundary_distance"]) for r in rows])
    assert np.allclose(estimate, closed, rtol=1e-12, atol=0)
    # first order: off the exact distance by gap^2 / (2 d) (disc, below) or gap^2 / (2 rho)
    # (the workspace circle, seen from inside: above)
    gap = np.minimum(d - R, BIG - rho)
    assert np.all(np.abs(estimate - gap) <= gap ** 2 / (2 * np.minimum(d, rho)) + 1e-12)
    assert math.isclose(result["min_boundary_distance"], estimate.min(), rel_tol=1e-12)
    assert result["min_beta"] <= min(float(r["min_beta"]) for r in rows)

    run = tmp_path / "run"
    assert cli.main(["run", str(disc), "-o", str(run)]) == 0
    text = capsys.readouterr().out
    assert "clearance" not in text and "min_j beta_j" in text
    assert "distance to the nearest boundary" in text
    summary = json.loads((run / "run.json").read_text())
    assert "min_clearance" not in json.dumps(summary)
    for part in (summary["result"], summary["plain"]):
        assert part["min_beta"] > 0 and part["min_boundary_distance"] > 0
    assert summary["verify"]["checks"]["monotone"]["min_beta"] > 0
    report = (run / "report.md").read_text()
    assert "clearance" not in report and "min_j beta_j" in report
    assert f"{summary['result']['min_boundary_distance']:.4g}" in report
