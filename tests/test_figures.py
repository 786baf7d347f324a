"""The figures of run and sweep: matplotlib's object API (the user's backend stays set), equal
axes, the projection (chosen, or the plane the obstacles live in), the critical points of P and
the point where a run stopped, the obstacles in the sweep's plot, and run's GIF."""
from __future__ import annotations

import io
import json
import re
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import cli
import generator
from conftest import EXAMPLES, ROOT
from generator.checks.diagnose import CriticalPoint
from generator.checks.reference import Reference
from generator.tools import report, sweep
from generator.tools.simulate import Trajectory

UNICYCLE = ROOT / "tests" / "data" / "unicycle.toml"


def trajectory(d, intervals: int = 30, status: str = "ok") -> Trajectory:
    x = Reference(d).simulate(d.spec.x0, intervals)
    return Trajectory(backend="reference", t=d.epsilon * np.arange(len(x)), x=x,
                      min_clearance=1.0, intervals=intervals, requested=intervals,
                      status=status, wall_s=0.0)


@pytest.fixture(scope="module")
def unicycle():
    return generator.design(generator.load_spec(UNICYCLE))


def labels(ax) -> dict[str, object]:
    return {line.get_label(): line for line in ax.get_legend().get_lines()} | \
        {h.get_label(): h for h in ax.get_lines()}


def test_figures_leave_the_users_backend_and_pyplot_alone(tmp_path):
    script = f"""
import sys, matplotlib
matplotlib.use("svg")
sys.path.insert(0, {str(ROOT / 'tests')!r})
import generator
from generator.tools import report
from test_figures import trajectory
d = generator.design(generator.load_spec({str(EXAMPLES / 'rigid_body.toml')!r}))
traj = trajectory(d, 5)
assert report.figure_png(d, traj)[:8] == b"\\x89PNG\\r\\n\\x1a\\n"
assert report.animation_gif(d, traj, frames=3)[:4] == b"GIF8"
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
assert "matplotlib.pyplot" not in sys.modules
"""
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    for path in (ROOT / "generator").rglob("*.py"):     # sweep's figure too
        assert not re.search(r"matplotlib\.pyplot|import pyplot|matplotlib\.use\(",
                             path.read_text()), path


def test_three_states_are_drawn_in_a_cube(rigid_body):
    ax = report.figure(rigid_body, trajectory(rigid_body)).axes[0]
    assert ax.name == "3d"
    spans = [np.diff(lim)[0] for lim in (ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d())]
    assert np.allclose(spans, spans[0], rtol=1e-9), spans
    assert np.allclose(ax.get_box_aspect(), ax.get_box_aspect()[0]), ax.get_box_aspect()


def test_a_planar_system_is_drawn_in_its_plane_with_equal_axes(unicycle):
    assert report.plot_states(unicycle) == (0, 1)       # the obstacles depend on x, y only
    ax = report.figure(unicycle, trajectory(unicycle)).axes[0]
    assert ax.name != "3d" and ax.get_aspect() == 1.0
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x", "y")
    legend = labels(ax)
    assert {"workspace", "obstacle 1", "obstacle 2"} <= set(legend)


def test_the_projection_can_be_chosen(unicycle, rigid_body):
    assert report.state_indices(["y", "theta"], unicycle.spec.states) == (1, 2)
    ax = report.figure(unicycle, trajectory(unicycle), (0, 1, 2)).axes[0]
    assert ax.name == "3d" and ax.get_zlabel() == "theta"
    ax = report.figure(rigid_body, trajectory(rigid_body), (0, 2)).axes[0]
    assert ax.name != "3d" and (ax.get_xlabel(), ax.get_ylabel()) == ("x1", "x3")
    for bad in (["x"], ["x", "x"], ["x", "z"], ["x", "y", "theta", "x"]):
        with pytest.raises(ValueError, match="two or three distinct of x, y, theta"):
            report.state_indices(bad, unicycle.spec.states)


def test_critical_points_and_the_stop_are_marked(unicycle):
    saddle, minimum = (0.25, -0.5, 0.0), (2.0, -2.0, 0.0)
    cps = [CriticalPoint(saddle, "saddle", 1.0, (-1.0, 1.0, 1.0), False),
           CriticalPoint(minimum, "minimum", 0.5, (1.0, 1.0, 1.0), False),
           CriticalPoint(tuple(unicycle.spec.target), "minimum", 0.0, (1.0, 1.0, 1.0), True)]
    traj = trajectory(unicycle, 20, status="left the free space in interval 20 (clearance -1)")
    legend = labels(report.figure(unicycle, traj, critical_points=cps).axes[0])
    assert np.allclose(np.ravel(legend["saddle of P (1)"].get_data()), saddle[:2])
    assert np.allclose(np.ravel(legend["spurious minimum of P (1)"].get_data()), minimum[:2])
    assert np.allclose(np.ravel(legend["where the run stopped"].get_data()), traj.x[-1, :2])
    ok = labels(report.figure(unicycle, trajectory(unicycle, 20)).axes[0])
    assert "where the run stopped" not in ok and not any("of P" in k for k in ok)


def test_the_sweeps_plot_draws_the_obstacles_with_equal_axes(unicycle):
    starts = np.array([[-2.0, -0.5, 0.0], [2.0, 1.0, 0.0]])
    point = sweep.Point(unicycle.epsilon, unicycle.gamma, unicycle.substeps)
    run = sweep.Sweep(design=unicycle, starts=starts, points=[point], duration=10.0,
                      tolerance=1e-3, seed=0, jobs=[])
    rec = {"epsilon": np.full(2, point.epsilon), "gamma": np.full(2, point.gamma),
           "substeps": np.full(2, point.substeps), "outcome": np.array(["reached", "timeout"]),
           "status": np.zeros(2), "start_x": starts[:, 0], "start_y": starts[:, 1]}
    ax = sweep.figure(run, rec, (0, 1)).axes[0]
    legend = {t.get_text() for t in ax.get_legend().get_texts()}
    assert {"workspace", "obstacles", "reached (1)", "timeout (1)"} <= legend
    assert len(ax.collections) >= 3 + 2                # 3 contour sets and 2 scatters
    assert ax.get_aspect() == 1.0


def test_the_animation_is_a_gif_of_the_trajectory(unicycle):
    traj = trajectory(unicycle, 30)
    gif = Image.open(io.BytesIO(report.animation_gif(unicycle, traj, frames=7)))
    assert gif.format == "GIF" and gif.n_frames == 7
    first, last = np.asarray(gif.convert("RGB")), None
    gif.seek(6)
    last = np.asarray(gif.convert("RGB"))
    assert np.any(first != last)                      # the drawn trajectory grows


def test_run_plot_states_and_animate(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", str(UNICYCLE), "-o", str(out), "--plot-states", "x,y",
                     "--animate"]) == 0
    capsys.readouterr()
    assert (out / "trajectory.gif").read_bytes()[:4] == b"GIF8"
    assert "trajectory.gif" in json.loads((out / "run.json").read_text())["files"]
    assert "`trajectory.gif`" in (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and 'id="view3d"' in page


def test_run_refuses_bad_plot_states_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", str(UNICYCLE), "-o", str(out), "--plot-states", "x,q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--plot-states" in err[0] and "x, y, theta" in err[0], err
    assert not out.exists()
