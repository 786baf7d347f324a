"""Issue 14, section 2 (design side): diagnose's minima re-seeded from closed-loop runs, the escape
chains through the saddles, the [navigation] waypoints of the spec and the waypoint runner.

Expected values come from the issue (the disc's minima at kappa 6, found and checked by hand:
every Hessian eigenvalue positive) and from the hand-placed escape chain that worked there."""
from __future__ import annotations

import json

import numpy as np
import pytest

from generator.checks import diagnose as dg

# the disc at kappa 6: true minima that Newton from a space-filling sample alone does not find
KAPPA6_MINIMA = [(0.180, 1.062, 0.0, 0.704), (0.348, 2.298, 0.0, 0.592)]


def _near(points, x, tol):
    return [c for c in points if np.linalg.norm(np.array(c.x) - np.array(x)) <= tol]


@pytest.fixture(scope="module")
def disc6(rolling_disc):
    return dg.with_kappa(rolling_disc, 6)


def test_kappa6_minima_found(disc6):
    cps = dg.critical_points(disc6)
    for x in KAPPA6_MINIMA:
        hits = _near(cps, x, 2e-3)
        assert len(hits) == 1, (x, [(c.kind, c.x) for c in cps])
        assert hits[0].kind == "minimum" and not hits[0].is_target
        assert all(v > 0 for v in hits[0].eigenvalues)


def test_kappa_scan_reports_kappa6_minima(rolling_disc):
    row, = dg.kappa_scan(rolling_disc, kappas=(6,))
    found = [m["x"] for m in row["spurious_minima"]]
    for x in KAPPA6_MINIMA:
        assert any(np.linalg.norm(np.array(f) - np.array(x)) <= 2e-3 for f in found), found


# -- escape chains --------------------------------------------------------------------------------
# the hand-placed chain that took the disc (with the safe step) from 27 % to 99.9 %
HAND_LAST = (1.2, 2.6)


def _reference_flow(design, target, start, t_end, h=0.25):
    """x' = -gamma grad P(x) of the sympy reference with another target, fixed-step RK4:
    independent of diagnose's CasADi evaluation and adaptive integrator."""
    from generator.checks.reference import Reference

    ref = Reference(dg.with_target(design, target))
    g = design.gamma
    x = np.array(start, float)
    for _ in range(int(round(t_end / h))):
        k1 = -g * ref.grad_P(x)
        k2 = -g * ref.grad_P(x + h / 2 * k1)
        k3 = -g * ref.grad_P(x + h / 2 * k2)
        k4 = -g * ref.grad_P(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if ref.clearance(x) <= 0:
            break
    return x


@pytest.fixture(scope="module")
def disc_escapes(rolling_disc):
    cps = dg.critical_points(rolling_disc)
    return cps, dg.escape_chains(rolling_disc, cps)


def test_every_spurious_minimum_of_the_disc_has_a_checked_chain(disc_escapes):
    cps, escapes = disc_escapes
    minima = [c for c in cps if c.kind == "minimum" and not c.is_target]
    assert len(minima) == 2
    assert sorted(e.minimum for e in escapes) == sorted(c.x for c in minima)
    for e in escapes:
        assert e.ok and e.waypoints, e.describe()
        # each waypoint lies past a saddle, next to it; the chain ends near the (1.2, 2.6)
        for leg in e.legs[:-1]:
            assert np.linalg.norm(np.array(leg.waypoint) - np.array(leg.saddle)) < 1.0
        assert np.linalg.norm(np.array(e.waypoints[-1][:2]) - HAND_LAST) < 0.5


def test_escape_near_picks_the_minimum_a_run_ended_at(disc_escapes):
    _, escapes = disc_escapes
    for e in escapes:
        assert dg.escape_near(escapes, np.array(e.minimum) + 0.01, 0.05) is e
    assert dg.escape_near(escapes, (2.5, 1.5, 0.0, 0.78), 0.05) is None


def test_chain_legs_hold_in_the_reference_flow(rolling_disc, disc_escapes):
    """Every leg, replayed in the sympy reference's flow: it ends at its waypoint (the minimum
    of P with that target), and the waypoint's own flow towards the real target does not fall
    back into the minimum the chain escapes."""
    _, escapes = disc_escapes
    for e in escapes:
        for leg in e.legs:
            end = _reference_flow(rolling_disc, leg.waypoint, leg.start, 1.5 * leg.time + 50)
            assert np.linalg.norm(end - np.array(leg.waypoint)) < 1e-2, (e.describe(), end)
        back = _reference_flow(rolling_disc, rolling_disc.spec.target, e.waypoints[0], 300)
        assert np.linalg.norm(back - np.array(e.minimum)) > 0.5


def test_diagnosis_reports_escapes(rolling_disc, disc_escapes):
    _, escapes = disc_escapes
    d = dg.diagnose(rolling_disc, kappas=(), grid=(0.75,), duration=30)
    lines = [line for line in d.summary() if line.startswith("escape from")]
    assert len(lines) == 2 and all("reaches every waypoint and then the target" in line and
                                   line.endswith("from 4 of 4 starts next to the minimum)")
                                   for line in lines), lines
    js = json.loads(json.dumps(d.to_json()))["escapes"]
    assert [j["ok"] for j in js] == [True, True]
    assert [j["trials"] for j in js] == [{"reached": 4, "runs": 4}] * 2
    assert sorted(map(tuple, (j["waypoints"][0] for j in js))) == \
        sorted(e.waypoints[0] for e in escapes)


# -- the waypoint runner --------------------------------------------------------------------------
from generator.spec.reader import Waypoints  # noqa: E402
from generator.tools import waypoints as wp  # noqa: E402


class Trap:
    """A toy stepper in the plane: each interval moves a tenth of the way to the target, except
    towards the final target from inside the trap x1 < 0, where it does not move at all."""

    def __init__(self, final, wall=None, dt=1.0):
        self.final, self.wall, self.dt, self.calls = np.array(final), wall, dt, []

    def step_towards(self, x, target):
        t = np.array(target, float)
        self.calls.append(tuple(target))
        stuck = np.allclose(t, self.final) and x[0] < 0
        y = x if stuck else x + 0.1 * (t - x)
        free = self.wall is None or y[1] < self.wall
        return wp.Step(x=y, time=self.dt, held=False, P=float(np.sum((y - t) ** 2)), free=free)


RULE = Waypoints(tolerance=0.05, stall_window=5, stall_decrease=1e-3)


def test_a_stalled_run_follows_the_chain_then_reaches_the_target():
    chain = wp.Chains(fixed=((1.0, 2.0), (3.0, 3.0)))
    o = wp.follow(Trap((4.0, 0.0)), (-1.0, 0.0), (4.0, 0.0), chain, RULE, 1.0, 1000, 1e-3)
    assert o.outcome == "reached" and o.escapes == 1
    assert o.goals == [(4.0, 0.0), (1.0, 2.0), (3.0, 3.0), (4.0, 0.0)]
    assert np.allclose(o.first_stall, (-1.0, 0.0)) and o.first_stall_time == RULE.stall_window + 1


def test_without_a_chain_a_stalled_run_stops_and_escapes_are_bounded():
    o = wp.follow(Trap((4.0, 0.0)), (-1.0, 0.0), (4.0, 0.0), wp.Chains(), RULE, 1.0, 1000, 1e-3)
    assert (o.outcome, o.escapes, o.intervals) == ("stalled", 0, RULE.stall_window + 1)
    back = wp.Chains(fixed=((-2.0, 0.0),))      # leads back into the trap every time
    o = wp.follow(Trap((4.0, 0.0)), (-1.0, 0.0), (4.0, 0.0), back, RULE, 1.0, 10_000, 1e-3,
                  max_escapes=3)
    assert (o.outcome, o.escapes) == ("stalled", 3)


def test_the_stall_window_is_time_not_intervals():
    """Intervals a tenth as long (a safe step's shortened ones) stall after the same time."""
    o = wp.follow(Trap((4.0, 0.0), dt=0.125), (-1.0, 0.0), (4.0, 0.0), wp.Chains(), RULE, 1.0,
                  1000, 1e-3)
    assert o.outcome == "stalled" and o.intervals == 8 * RULE.stall_window + 1


def test_leaving_the_free_space_and_timeout_are_told_apart():
    o = wp.follow(Trap((4.0, 0.0), wall=1.5), (1.0, 0.0), (4.0, 0.0),
                  wp.Chains(fixed=((1.0, 2.0),)), RULE, 1.0, 1000, 1e-3)
    assert o.outcome == "reached"               # no stall: the chain is never used
    o = wp.follow(Trap((4.0, 0.0), wall=1.5), (-1.0, 0.0), (4.0, 0.0),
                  wp.Chains(fixed=((1.0, 2.0),)), RULE, 1.0, 1000, 1e-3)
    assert o.outcome == "left the free space"
    o = wp.follow(Trap((4.0, 0.0)), (1.0, 0.0), (4.0, 0.0), wp.Chains(), RULE, 1.0, 5, 1e-3)
    assert (o.outcome, o.intervals) == ("timeout", 5)


def test_the_disc_escapes_its_spurious_minima_with_the_safe_step(rolling_disc, disc_escapes):
    """From each spurious minimum (a state where the safe step stalls), the auto chain takes the
    reference's safe step to the target within the disc's protocol time, in the free space."""
    _, escapes = disc_escapes
    chains = wp.Chains(by_minimum=tuple((e.minimum, e.waypoints) for e in escapes))
    stepper = wp.ReferenceStepper(rolling_disc)
    target = rolling_disc.spec.target
    rule = rolling_disc.spec.waypoints
    for e in escapes:
        start = np.array(e.minimum) + 1e-3
        stepper.reset()
        eps = rolling_disc.epsilon
        stuck = wp.follow(stepper, start, target, wp.Chains(), rule, eps, 300, 0.05)
        assert stuck.outcome == "stalled"
        assert np.linalg.norm(stuck.x - np.array(e.minimum)) < 0.05
        stepper.reset()
        o = wp.follow(stepper, start, target, chains, rule, eps, 300, 0.05)
        assert o.outcome == "reached" and o.escapes == 1, (o.outcome, o.x)
        assert o.goals == [tuple(target), *e.waypoints, tuple(target)]


def test_the_hand_placed_chain_checked_like_the_computed_ones(rolling_disc, disc_escapes):
    """The issue's hand-placed chain (0.3, 1.3) -> (0.5, 2.3) -> (1.2, 2.6), x3 = 0, x4 = pi/4,
    that worked from both minima in the closed loop. From (-0.46, -0.16) every leg arrives; from
    (-0.84, 1.63) the first leg stalls short of (0.3, 1.3) (checked in the reference's flow: a
    minimum of P with that target), and the chain goes on from there to the target. A chain
    whose waypoint lies in the minimum's own basin does not lead to the target."""
    _, escapes = disc_escapes
    q = np.pi / 4
    hand = [(0.3, 1.3, 0.0, q), (0.5, 2.3, 0.0, q), (1.2, 2.6, 0.0, q)]
    by_x1 = sorted(escapes, key=lambda e: e.minimum[0])
    upper, lower = by_x1[0], by_x1[1]            # (-0.84, 1.63) and (-0.46, -0.16)
    checked = dg.check_chain(rolling_disc, lower.minimum, hand)
    assert checked.ok, checked.describe()
    assert [leg.waypoint for leg in checked.legs] == [*hand, rolling_disc.spec.target]
    checked = dg.check_chain(rolling_disc, upper.minimum, hand)
    assert [leg.reaches for leg in checked.legs] == [False, True, True, True]
    stall = checked.legs[0].end
    assert np.linalg.norm(np.array(stall) - hand[0]) > 0.3
    end = _reference_flow(rolling_disc, hand[0], upper.minimum, 1.5 * checked.legs[0].time + 50)
    assert np.linalg.norm(end - np.array(stall)) < 1e-2
    assert "misses the waypoint" in checked.describe()
    for e in escapes:
        back = dg.check_chain(rolling_disc, e.minimum, [np.array(e.minimum) + 0.05])
        assert back.legs[0].reaches and not back.legs[1].reaches and not back.ok


def test_diagnose_checks_the_spec_waypoints(tmp_path):
    import generator
    from conftest import EXAMPLES

    text = (EXAMPLES / "rolling_disc.toml").read_text().replace(
        "kappa = 2 ", 'waypoints = [[0.3, 1.3, 0, "pi/4"], [0.5, 2.3, 0, "pi/4"], '
                      '[1.2, 2.6, 0, "pi/4"]]\nkappa = 2 ', 1)
    path = tmp_path / "disc.toml"
    path.write_text(text)
    d = generator.design(generator.load_spec(path))
    diag = dg.diagnose(d, kappas=(), grid=(0.75,), duration=30, trials=0)
    lines = [line for line in diag.summary() if line.startswith("navigation.waypoints: ")]
    assert len(lines) == 2
    js = diag.to_json()["given_chain"]
    assert sorted(len(j["legs"]) for j in js) == [4, 4]
    assert sorted(j["ok"] for j in js) == [False, True]      # see the hand-placed chain's test
    assert all(j["trials"] is None for j in diag.to_json()["escapes"])
