"""The waypoint runner's switching rule on a held state: a held safe step leaves the state and
the safe step's state as they were, so repeating it holds again; the runner switches at once
instead of calling it again until the stall window of time has passed (2^FLOOR calls)."""
from __future__ import annotations

import numpy as np

from generator.spec.reader import Waypoints
from generator.tools.waypoints import Chains, Step, follow


class Holding:
    """A stepper that holds everywhere but near (1, 1): it counts its calls and moves only
    from the waypoint leg's end."""

    def __init__(self) -> None:
        self.calls = 0

    def step_towards(self, x, target):
        self.calls += 1
        if tuple(target) == (1.0, 1.0):               # the waypoint: one step gets there
            return Step(x=np.array([1.0, 1.0]), time=0.5, held=False, P=0.0)
        if np.allclose(x, [1.0, 1.0]):                # from there, straight to the target
            return Step(x=np.array(target, dtype=float), time=0.5, held=False, P=0.0)
        return Step(x=np.array(x, dtype=float), time=0.5 * 2.0 ** -10, held=True, P=0.3,
                    status=8)


def test_a_held_state_switches_to_the_chain_at_once():
    stepper = Holding()
    rule = Waypoints(points=((1.0, 1.0),), stall_window=50)
    out = follow(stepper, [0.0, 0.0], (2.0, 2.0), Chains(fixed=rule.points), rule,
                 epsilon=0.5, duration=100.0, tolerance=1e-3)
    assert out.outcome == "reached" and out.escapes == 1
    assert stepper.calls == 3, stepper.calls       # held, to the waypoint, to the target


def test_a_held_state_with_no_chain_is_stalled_at_once():
    stepper = Holding()
    rule = Waypoints(stall_window=50)
    out = follow(stepper, [0.0, 0.0], (2.0, 2.0), Chains(), rule,
                 epsilon=0.5, duration=100.0, tolerance=1e-3)
    assert out.outcome == "stalled" and stepper.calls == 1
