"""The report shows the paper's plain controller beside the safeguarded run: both trajectories in
the figure and in report.html's 3D view, where the plain one left the free space and at which
interval (as run.json's ``plain.left`` says)."""
from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

import generator
from generator import pipeline
from generator.tools import html, report
from test_figures import UNICYCLE, labels, trajectory
from test_report_browser import browser  # noqa: F401  (the chromium fixture)
from test_report_html import NODE_HARNESS


@pytest.fixture(scope="module")
def unicycle():
    return generator.design(generator.load_spec(UNICYCLE))


@pytest.fixture(scope="module")
def runs(unicycle):
    safe = trajectory(unicycle, 30)
    plain = trajectory(unicycle, 12, status="left the free space in interval 12 (clearance -1)")
    plain = type(plain)(**{**plain.__dict__, "x": plain.x + np.array([0.0, 0.3, 0.0])})
    return safe, plain


def test_the_figure_draws_both_trajectories_and_where_the_plain_one_left(unicycle, runs):
    safe, plain = runs
    fig = report.figure(unicycle, safe, plain=plain)
    legend = labels(fig.axes[0])
    assert np.allclose(np.column_stack(legend["x(t_j)"].get_data()), safe.x[:, :2])
    line = legend["the paper's plain controller (safeguard off)"]
    assert np.allclose(np.column_stack(line.get_data()), plain.x[:, :2])
    left = legend["where the plain controller left the free space (interval 12)"]
    assert np.allclose(np.ravel(left.get_data()), plain.x[12, :2])   # the last state inside
    assert pipeline.left_at(plain)["x"] == list(plain.x[12])
    distances = fig.axes[1].get_lines()                 # |x(t) - x*| of both runs
    assert len(distances) == 2
    target = np.array(unicycle.spec.target)
    assert np.allclose(distances[1].get_ydata(), np.linalg.norm(plain.x - target, axis=1))
    alone = labels(report.figure(unicycle, safe).axes[0])
    assert not any("plain" in k for k in alone) and len(report.figure(
        unicycle, safe).axes[1].get_lines()) == 1


def test_the_3d_view_has_the_plain_trajectory_and_where_it_left(unicycle, runs):
    safe, plain = runs
    text = html.page(unicycle, safe, "# r\n", report.figure_png(unicycle, safe), plain=plain)
    raw = re.search(r'<script type="application/json" id="view-data">(.*?)</script>', text,
                    flags=re.S).group(1)
    data = json.loads(raw)
    assert np.allclose(data["trajectory"], safe.x) and np.allclose(data["plain"], plain.x)
    assert np.allclose(data["plain_left"], plain.x[12])
    assert "data.plain" in text and "plain controller" in text    # drawn, and the legend
    none = html.view_data(unicycle, safe)
    assert none["plain"] is None and none["plain_left"] is None


RED = """() => {
  const c = document.getElementById("view3d");
  const px = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 0; i < px.length; i += 4) {
    if (px[i] === 255 && px[i + 1] === 0 && px[i + 2] === 0 && px[i + 3] === 255) { n += 1; }
  }
  return n;
}"""


def test_chromium_draws_the_plain_trajectory_without_errors(browser, tmp_path, unicycle,  # noqa: F811
                                                            runs):
    """In a real browser: no console error, and the plain controller's part of the view (the
    dashed line, then the red square where it left: #f00, drawn after the line) is painted only
    when it is given."""
    safe, plain = runs
    counts = []
    for name, other in (("alone", None), ("both", plain)):
        path = tmp_path / f"{name}.html"
        path.write_text(html.page(unicycle, safe, "# r\n", report.figure_png(unicycle, safe),
                                  plain=other))
        page = browser.new_page()
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(path.as_uri())
        page.wait_for_load_state("load")
        counts.append(page.evaluate(RED))
        assert errors == [], errors
    assert counts[0] == 0 and counts[1] >= 49, counts     # a 9 x 9 square, maybe cut


@pytest.mark.skipif(not shutil.which("node"), reason="node not installed")
def test_the_viewer_strokes_the_plain_trajectory(tmp_path, unicycle, runs):
    """Under node's stub canvas (tests/test_report_html.py): the plain controller adds one
    lineTo per segment of its trajectory to each drawing (the first and the one after a drag)."""
    safe, plain = runs
    calls = []
    for name, other in (("alone", None), ("both", plain)):
        page = tmp_path / f"{name}.html"
        page.write_text(html.page(unicycle, safe, "# r\n", b"", plain=other))
        (tmp_path / "harness.js").write_text(NODE_HARNESS)
        proc = subprocess.run(["node", str(tmp_path / "harness.js"), str(page)],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0 and not proc.stderr, proc.stderr
        calls.append(json.loads(proc.stdout)["calls"]["lineTo"])
    assert calls[1] - calls[0] == 2 * (len(plain.x) - 1), calls
