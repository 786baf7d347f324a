"""The escape waypoints of ``[navigation]`` (issue 14, section 2): defaults, values read, one-line
errors naming the field, nothing written."""
from __future__ import annotations

import math

import pytest

import cli
import generator
from conftest import EXAMPLES
from generator.spec.reader import Waypoints

BASE = (EXAMPLES / "rolling_disc.toml").read_text()
KAPPA = "kappa = 2 "


def _spec(tmp_path, keys: str):
    path = tmp_path / "s.toml"
    assert KAPPA in BASE
    path.write_text(BASE.replace(KAPPA, keys + "\n" + KAPPA, 1))
    return path


def test_defaults_when_the_keys_are_absent():
    w = generator.load_spec(EXAMPLES / "rolling_disc.toml").waypoints
    assert w == Waypoints(points=(), auto=False, tolerance=0.1, stall_window=50,
                          stall_decrease=1e-3)
    assert not w.any


def test_a_chain_and_the_rule_are_read(tmp_path):
    path = _spec(tmp_path, 'waypoints = [[0.3, 1.3, 0, "pi/4"], [1.2, 2.6, 0, "pi/4"]]\n'
                           "waypoint_tolerance = 0.05\nstall_window = 20\nstall_decrease = 1e-4")
    w = generator.load_spec(path).waypoints
    assert w.points == ((0.3, 1.3, 0.0, math.pi / 4), (1.2, 2.6, 0.0, math.pi / 4))
    assert (w.auto, w.tolerance, w.stall_window, w.stall_decrease) == (False, 0.05, 20, 1e-4)
    assert w.any


def test_auto_is_read(tmp_path):
    w = generator.load_spec(_spec(tmp_path, 'waypoints = "auto"')).waypoints
    assert w.auto and w.points == () and w.any


# (id, keys added to [navigation], what the one-line message must name)
BAD = [
    ("string", 'waypoints = "near"', 'navigation.waypoints: must be an array of states or "auto", got \'near\''),
    ("bool", "waypoints = true", "navigation.waypoints: must be an array, got a boolean"),
    ("empty", "waypoints = []", "navigation.waypoints: is empty"),
    ("short", "waypoints = [[1.2, 2.6, 0]]", "navigation.waypoints[0]: must have 4 entries, has 3"),
    ("not-a-vector", "waypoints = [1.2, 2.6, 0, 0.7]", "navigation.waypoints[0]: must be an array"),
    ("bad-entry", 'waypoints = [[1.2, 2.6, 0, "x1"]]', "navigation.waypoints[0][3]"),
    ("in-obstacle", "waypoints = [[1.2, 2.6, 0, 0.7], [1.5, -1.0, 0, 0.7]]", "navigation.waypoints[1]"),
    ("outside-workspace", "waypoints = [[9, 9, 0, 0]]", "navigation.waypoints[0]"),
    ("tolerance-zero", "waypoint_tolerance = 0", "navigation.waypoint_tolerance: must be positive, got 0"),
    ("tolerance-nan", "waypoint_tolerance = nan", "navigation.waypoint_tolerance: must be finite"),
    ("window-zero", "stall_window = 0", "navigation.stall_window: must be between 1 and 1000000, got 0"),
    ("window-float", "stall_window = 2.5", "navigation.stall_window: must be an integer"),
    ("decrease-one", "stall_decrease = 1", "navigation.stall_decrease: must be in [0, 1), got 1"),
    ("decrease-negative", "stall_decrease = -1e-3", "navigation.stall_decrease: must be in [0, 1)"),
    ("unknown-key", "waypoint = [[1.2, 2.6, 0, 0.7]]", "navigation.waypoint: unknown key"),
    # a custom potential does not move with the target: no waypoints (issue 14, section 2)
    ("custom-potential", 'waypoints = "auto"\npotential = "x1 * x1 + x2 * x2"',
     "navigation.waypoints: need a potential that moves with the target"),
    ("custom-potential-chain", 'waypoints = [[1.2, 2.6, 0, 0.7]]\npotential = "x1 * x1"',
     "navigation.waypoints: need a potential that moves with the target"),
]


@pytest.mark.parametrize("case, keys, message", BAD, ids=[b[0] for b in BAD])
def test_bad_setting_exits_2_with_one_line_naming_the_field(tmp_path, capsys, case, keys, message):
    path = _spec(tmp_path, keys)
    before = sorted(tmp_path.iterdir())
    code = cli.main(["generate", str(path), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and message in lines[0], lines[0]
    assert sorted(tmp_path.iterdir()) == before
