"""``report.html`` of ``nhoa-gen run``: one self-contained page (nothing loaded from a network)
with report.md's text and tables, the figure, and a 3D view of the trajectory and the obstacles
that the mouse (or a finger) rotates, drawn on a canvas by a few lines of inline JavaScript.

The page is built from report.md, which nhoa-gen writes itself: headings, list items, tables,
paragraphs and code spans; every text is HTML-escaped (spec text arrives Markdown-escaped and is
unescaped first), and the view's data is JSON inside a ``<script type="application/json">``
with every ``<`` escaped, so nothing a spec says can run in the page.
"""
from __future__ import annotations

import base64
import html
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..checks.diagnose import CriticalPoint
from ..output import json_text
from ..symbolic.designer import Design
from . import report
from .simulate import Trajectory

MAX_TRAJECTORY_POINTS = 4000    # the view draws at most this many samples of x(t_j)
SURFACE_POINTS = 1500           # points drawn on each obstacle's surface


def page(d: Design, traj: Trajectory, markdown: str, figure_png: bytes,
         states: Sequence[int] | None = None,
         critical_points: Sequence[CriticalPoint] = (), plain: Trajectory | None = None) -> str:
    """The whole page as text; ``plain``: the paper's plain controller, drawn beside the run."""
    view = view_data(d, traj, states, critical_points, plain)
    data = json_text(view, indent=None).replace("<", "\\u003c")
    image = base64.b64encode(figure_png).decode("ascii")
    title = html.escape(f"{d.name}: nhoa-gen report")
    return (_HEAD.replace("%CSP%", _CSP).replace("%TITLE%", title)
            + _body(markdown)
            + '<h2>3D view</h2>\n<p>Drag to rotate. Blue: x(t_j); small black square: x0; '
              'red: the target; magenta: critical points of P other than the target; large '
              'black square: where a failed run stopped; orange: the paper\'s plain controller '
              '(safeguard off) from the same x0, and a red square where it left the free '
              'space; dots: the obstacles\' surfaces (sliced through the target in the other '
              'states).</p>\n'
            + '<canvas id="view3d" width="640" height="560" data-yaw="0" data-pitch="0">'
              '</canvas>\n'
            + '<h2>Figure</h2>\n'
            + f'<img alt="the run\'s figure" src="data:image/png;base64,{image}">\n'
            + f'<script type="application/json" id="view-data">{data}</script>\n'
            + f"<script>{_VIEWER}</script>\n</body>\n</html>\n")


def view_data(d: Design, traj: Trajectory, states: Sequence[int] | None = None,
              critical_points: Sequence[CriticalPoint] = (), plain: Trajectory | None = None
              ) -> dict[str, Any]:
    """What the 3D view draws, on three states: ``states`` if three, else the figure's default
    if three, else the first three (a zero third coordinate for n = 2); ``plain`` and
    ``plain_left``: the plain controller's trajectory and its last state inside (or None)."""
    from ..pipeline import left_at

    chosen = tuple(report.plot_states(d) if states is None else states)
    axes = list(chosen if len(chosen) == 3 else range(min(d.n, 3)))

    def coords(x: np.ndarray) -> list[list[float]]:
        x = np.atleast_2d(x)
        out = x[:, axes]
        if len(axes) < 3:
            out = np.hstack([out, np.zeros((len(x), 3 - len(axes)))])
        return [[float(v) for v in row] for row in out]

    def thinned(x: np.ndarray) -> list[list[float]]:
        step = max(1, -(-len(x) // MAX_TRAJECTORY_POINTS))
        return coords(x[np.unique(np.r_[np.arange(0, len(x), step), len(x) - 1])])

    left = None if plain is None else left_at(plain)
    surfaces = report.obstacle_surfaces(d, axes, draws=SURFACE_POINTS) if len(axes) == 3 else []
    names = [d.spec.states[i] for i in axes] + [""] * (3 - len(axes))
    return {"axes": names, "trajectory": thinned(traj.x), "x0": coords(traj.x[0])[0],
            "plain": None if plain is None else thinned(plain.x),
            "plain_left": None if left is None else coords(np.array(left["x"]))[0],
            "target": coords(np.array(d.spec.target, dtype=float))[0],
            "obstacles": [coords(p) for p in surfaces],
            "critical_points": [{"kind": c.kind, "x": coords(np.array(c.x))[0]}
                                for c in critical_points if not c.is_target],
            "stopped": None if traj.ok else coords(traj.x[-1])[0]}


def _inline(text: str) -> str:
    """One line of report.md as HTML: code spans, Markdown escapes undone, all escaped."""
    out = []
    for i, part in enumerate(re.split(r"(`[^`]*`)", text)):
        if i % 2:
            out.append(f"<code>{html.escape(part[1:-1])}</code>")
        else:
            out.append(html.escape(re.sub(r"\\(.)", r"\1", part)))
    return "".join(out)


def _body(markdown: str) -> str:
    """report.md's headings, lists, tables and paragraphs as HTML."""
    out: list[str] = []
    lines = markdown.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            level = min(len(line) - len(line.lstrip("#")), 3)
            out.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("<ul>\n" + "\n".join(items) + "\n</ul>")
            continue
        elif line.startswith("| "):
            rows: list[str] = []
            while i < len(lines) and lines[i].startswith("|"):
                if not re.fullmatch(r"\|(-+\|)+", lines[i]):
                    cells = lines[i].strip()[2:-2].split(" | ")
                    tag = "th" if not rows else "td"
                    rows.append("<tr>" + "".join(f"<{tag}>{_inline(c)}</{tag}>"
                                                 for c in cells) + "</tr>")
                i += 1
            out.append("<table>\n" + "\n".join(rows) + "\n</table>")
            continue
        elif line.strip():
            out.append(f"<p>{_inline(line)}</p>")
        i += 1
    return "\n".join(out) + "\n"


# nothing loads from anywhere: the figure is a data: URI, the style and the script are inline
_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"
_HEAD = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="%CSP%">
<title>%TITLE%</title>
<style>
body { font-family: sans-serif; max-width: 60em; margin: 1em auto; padding: 0 1em; }
table { border-collapse: collapse; } td, th { border: 1px solid #bbb; padding: 2px 6px; }
canvas { border: 1px solid #bbb; touch-action: none; cursor: grab; } img { max-width: 100%; }
</style>
</head>
<body>
"""

# The view: an orthographic projection of the trajectory, the obstacles' surface points, x0,
# the target and the critical points, rotated by yaw (about the third axis) and pitch, in a
# cube around everything drawn (equal axes).
_VIEWER = r"""
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("view-data").textContent);
  var canvas = document.getElementById("view3d");
  var ctx = canvas.getContext("2d");
  var all = data.trajectory.concat([data.target, data.x0], data.plain || []);
  data.obstacles.forEach(function (pts) { all = all.concat(pts); });
  var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  all.forEach(function (p) {
    for (var k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], p[k]); hi[k] = Math.max(hi[k], p[k]); }
  });
  var centre = [0, 1, 2].map(function (k) { return (lo[k] + hi[k]) / 2; });
  var half = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-9) / 2;
  var yaw = 0.6, pitch = 0.35, colours = ["#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"];
  function project(p) {
    var x = (p[0] - centre[0]) / half, y = (p[1] - centre[1]) / half, z = (p[2] - centre[2]) / half;
    var x1 = Math.cos(yaw) * x - Math.sin(yaw) * y, y1 = Math.sin(yaw) * x + Math.cos(yaw) * y;
    var up = Math.cos(pitch) * z + Math.sin(pitch) * y1, scale = 0.28 * canvas.width;
    return [canvas.width / 2 + scale * x1, canvas.height / 2 - scale * up];
  }
  function marker(p, colour, size) {
    var q = project(p);
    ctx.fillStyle = colour;
    ctx.fillRect(q[0] - size / 2, q[1] - size / 2, size, size);
  }
  function draw() {
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    var corner = [centre[0] - half, centre[1] - half, centre[2] - half];
    [0, 1, 2].forEach(function (k) {            // the three axes from the cube's corner
      var end = corner.slice(); end[k] += 2 * half;
      var a = project(corner), b = project(end);
      ctx.strokeStyle = "#888"; ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
      ctx.stroke(); ctx.fillStyle = "#444"; ctx.fillText(data.axes[k], b[0] + 4, b[1]);
    });
    data.obstacles.forEach(function (pts, j) {
      ctx.globalAlpha = 0.35;
      pts.forEach(function (p) { marker(p, colours[j % colours.length], 2); });
      ctx.globalAlpha = 1;
    });
    ctx.strokeStyle = "#1f77b4"; ctx.beginPath();
    data.trajectory.forEach(function (p, i) {
      var q = project(p);
      if (i === 0) { ctx.moveTo(q[0], q[1]); } else { ctx.lineTo(q[0], q[1]); }
    });
    ctx.stroke();
    if (data.plain) {                           // the paper's plain controller, dashed
      ctx.strokeStyle = "#ff8c00"; ctx.setLineDash([4, 3]); ctx.beginPath();
      data.plain.forEach(function (p, i) {
        var q = project(p);
        if (i === 0) { ctx.moveTo(q[0], q[1]); } else { ctx.lineTo(q[0], q[1]); }
      });
      ctx.stroke(); ctx.setLineDash([]);
    }
    if (data.plain_left) { marker(data.plain_left, "#f00", 9); }
    marker(data.x0, "#000", 7);
    marker(data.target, "#e00", 9);
    data.critical_points.forEach(function (c) { marker(c.x, "#f0f", 7); });
    if (data.stopped) { marker(data.stopped, "#000", 11); }
    canvas.dataset.yaw = yaw.toFixed(4);
    canvas.dataset.pitch = pitch.toFixed(4);
  }
  var last = null;
  canvas.addEventListener("pointerdown", function (e) {
    last = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", function (e) {
    if (!last) { return; }
    yaw += 0.01 * (e.clientX - last[0]);
    pitch = Math.max(-1.5, Math.min(1.5, pitch + 0.01 * (e.clientY - last[1])));
    last = [e.clientX, e.clientY];
    draw();
  });
  canvas.addEventListener("pointerup", function () { last = null; });
  draw();
})();
"""
