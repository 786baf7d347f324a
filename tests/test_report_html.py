"""report.html: one self-contained page (no network), report.md's tables, the figure, and the
3D view's data and script. The script also runs under node against a stub canvas (a drag
rotates the view); tests/test_report_browser.py loads the page in chromium."""
from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest

import generator
from generator.checks.diagnose import CriticalPoint
from generator.tools import html, report
from test_figures import UNICYCLE, trajectory

HOSTILE = 'two discs </script><script>alert(1)</script> <img src=x onerror=alert(2)> & `x`'


@pytest.fixture(scope="module")
def unicycle():
    return generator.design(generator.load_spec(UNICYCLE))


@pytest.fixture(scope="module")
def page(unicycle) -> tuple[str, object]:
    traj = trajectory(unicycle, 25, status="left the free space in interval 25 (clearance -1)")
    cps = [CriticalPoint((0.25, -0.5, 0.0), "saddle", 1.0, (-1.0, 1.0, 1.0), False)]
    d = replace(unicycle, spec=replace(unicycle.spec, description=HOSTILE))
    text = report.markdown(d, type("C", (), {"checks": []})(), traj,
                           type("D", (), {"summary": lambda self: ["a line"]})(), {}, [])
    png = report.figure_png(unicycle, traj)
    return html.page(d, traj, text, png, None, cps), traj


def test_the_page_is_self_contained(page):
    text, _ = page
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", text)
    assert "@import" not in text and "url(" not in text
    assert "default-src 'none'" in text                 # the CSP refuses any load
    png = re.search(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert png and base64.b64decode(png.group(1))[:8] == b"\x89PNG\r\n\x1a\n"


def test_spec_text_cannot_run_in_the_page(page):
    text, _ = page
    assert "<script>alert" not in text and "<img src=x" not in text
    assert "two discs &lt;/script&gt;&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert text.count("<script") == 2                   # the data and the viewer


def test_the_view_data_is_the_trajectory(page):
    text, traj = page
    raw = re.search(r'<script type="application/json" id="view-data">(.*?)</script>', text,
                    flags=re.S).group(1)
    data = json.loads(raw)
    assert data["axes"] == ["x", "y", "theta"]
    assert np.allclose(data["trajectory"], traj.x) and np.allclose(data["x0"], traj.x[0])
    assert np.allclose(data["stopped"], traj.x[-1])
    assert data["critical_points"] == [{"kind": "saddle", "x": [0.25, -0.5, 0.0]}]
    assert len(data["obstacles"]) == 2 and all(len(p) > 100 for p in data["obstacles"])


def test_the_tables_are_html_tables(unicycle):
    md = "# t\n\n| check | result |\n|---|---|\n| rank | pass \\| `a|b` |\n\n- one\n- two\n"
    body = html._body(md)
    assert "<table>\n<tr><th>check</th><th>result</th></tr>\n<tr><td>rank</td>" in body
    assert "<td>pass | <code>a|b</code></td>" in body
    assert "<ul>\n<li>one</li>\n<li>two</li>\n</ul>" in body


NODE_HARNESS = r"""
const fs = require("fs");
const page = fs.readFileSync(process.argv[2], "utf8");
const data = page.match(/<script type="application\/json" id="view-data">([\s\S]*?)<\/script>/)[1];
const script = page.match(/<script>([\s\S]*?)<\/script>/)[1];
const calls = {fillRect: 0, lineTo: 0};
const listeners = {};
const ctx = new Proxy({}, {get: (t, k) => k in t ? t[k] :
  (...a) => { if (k in calls) { calls[k] += 1; } }, set: (t, k, v) => { t[k] = v; return true; }});
const canvas = {width: 640, height: 560, dataset: {}, getContext: () => ctx,
  setPointerCapture: () => {}, addEventListener: (k, f) => { listeners[k] = f; }};
global.document = {getElementById: (id) => id === "view-data" ? {textContent: data} : canvas};
eval(script);
const before = canvas.dataset.yaw;
listeners.pointerdown({clientX: 100, clientY: 100, pointerId: 1});
listeners.pointermove({clientX: 160, clientY: 110});
listeners.pointerup({});
console.log(JSON.stringify({calls, before, after: canvas.dataset.yaw}));
"""


@pytest.mark.skipif(not shutil.which("node"), reason="node not installed")
def test_the_viewer_draws_and_a_drag_rotates_it(page, tmp_path):
    text, traj = page
    (tmp_path / "report.html").write_text(text)
    (tmp_path / "harness.js").write_text(NODE_HARNESS)
    proc = subprocess.run(["node", str(tmp_path / "harness.js"), str(tmp_path / "report.html")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    out = json.loads(proc.stdout)
    assert out["calls"]["lineTo"] >= 2 * (len(traj.x) - 1)      # the trajectory, drawn twice
    assert out["calls"]["fillRect"] > 200                       # obstacles and markers
    assert float(out["after"]) == pytest.approx(float(out["before"]) + 0.6)
