"""report.html in a real headless browser (Debian's chromium driven by playwright, both
installed by .ci/run): the page loads with no console error and no network request, the 3D view
renders, and dragging rotates it."""
from __future__ import annotations

import importlib.util
import shutil

import pytest

from conftest import missing_tool
from generator.checks.diagnose import critical_points
from generator.tools import html, report
from test_figures import trajectory

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PAINTED = """() => {
  const c = document.getElementById("view3d");
  const px = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 3; i < px.length; i += 4) { if (px[i] > 0) { n += 1; } }
  return [n, c.toDataURL(), c.dataset.yaw];
}"""


@pytest.fixture(scope="module")
def browser():
    if importlib.util.find_spec("playwright") is None or CHROMIUM is None:
        missing_tool("playwright or chromium is not installed (.ci/run installs both)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield chromium
        chromium.close()


def test_report_html_loads_renders_and_rotates(browser, tmp_path, rigid_body):
    traj = trajectory(rigid_body, 40, status="left the free space in interval 40 (test)")
    md = report.markdown(rigid_body, type("C", (), {"checks": []})(), traj,
                         type("D", (), {"summary": lambda self: ["a line"]})(), {}, [])
    path = tmp_path / "report.html"
    path.write_text(html.page(rigid_body, traj, md, report.figure_png(rigid_body, traj), None,
                              critical_points(rigid_body, samples=60)))
    page = browser.new_page()
    errors: list[str] = []
    requests: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda r: requests.append(r.url))
    page.goto(path.as_uri())
    page.wait_for_load_state("load")
    painted, before, yaw = page.evaluate(PAINTED)
    assert errors == [] and requests == [path.as_uri()], (errors, requests)
    assert painted > 2000, painted                          # the view drew something
    assert page.evaluate("document.querySelector('img').naturalWidth") > 500   # the figure
    page.locator("#view3d").scroll_into_view_if_needed()
    box = page.locator("#view3d").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 80, y + 20, steps=4)
    page.mouse.up()
    _, after, yaw_after = page.evaluate(PAINTED)
    assert float(yaw_after) == pytest.approx(float(yaw) + 0.8, abs=1e-3)
    assert after != before and errors == [], errors
