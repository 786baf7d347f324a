"""The safe step in the generated C (issue 14, section 1) against the reference's rule, and the
plain controller kept bit for bit with ``safeguard = "off"``.

The decisions are compared as the design file's section 6 says: the C's ``<name>_safe_step`` is
driven along its own trajectories and, at every interval, the reference's ``safe_step`` is called
from the C's state x_j and (lambda_j, streak_j); decision, attempts, the new lambda and streak and
the end state must agree. An interval where some attempt of the reference lies within 1e-9
(relative) of a threshold is a tie: it is counted apart and not held to equality.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import generator
from generator.checks import diagnose, reference
from generator.checks.reference import Reference, SafeState
from generator.runtime import bindings
from generator.spec.reader import Safeguard
from generator.tools.sweep import sample_starts

from conftest import EXAMPLES

DATA = Path(__file__).resolve().parent / "data" / "plain_trajectories.json"
KINDS = {0: "accepted", 1: "descent", 2: "held"}
TIE = 1e-9


def _package(name: str, coefficients: str = "inverse", **guard: Any) -> tuple[Any, Any, Any]:
    spec = generator.load_spec(EXAMPLES / f"{name}.toml")
    spec = dataclasses.replace(spec, coefficients=coefficients,
                               safeguard=dataclasses.replace(spec.safeguard, **guard))
    design = generator.design(spec)
    return design, bindings.build(design), spec


@pytest.mark.parametrize("name", ["rigid_body", "rolling_disc"])
def test_off_keeps_the_plain_trajectories_bit_for_bit(name):
    """Rows every 100 intervals of main's <name>_simulate from x0 before the safe step existed
    (tests/data/plain_trajectories.json): the same bits, status and intervals with "off"."""
    old = json.loads(DATA.read_text())[name]
    _, ctl, spec = _package(name, mode="off")
    rows, clearance, done, status = ctl.run(spec.x0, 4000)
    assert (status, done) == (old["status"], old["completed"])
    assert clearance.hex() == float.fromhex(old["min_clearance"]).hex()
    for j, row in old["rows"].items():
        assert [v.hex() for v in rows[int(j)]] == [float.fromhex(v).hex() for v in row], j


def test_the_plain_step_is_unchanged_in_a_safeguarded_package():
    """<name>_step is the paper's interval whatever the safeguard: 100 steps from x0 give main's
    row 100 bit for bit."""
    old = json.loads(DATA.read_text())["rigid_body"]
    _, ctl, spec = _package("rigid_body")
    assert spec.safeguard.mode == "eps"
    x = np.array(spec.x0, float)
    for _ in range(100):
        x = ctl.step(x)
    assert [v.hex() for v in x] == [float.fromhex(v).hex() for v in old["rows"]["100"]]


class _Slack:
    """Records the smallest relative slack of the reference's attempts to their thresholds."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.least = math.inf
        original = reference.safe_attempt

        def recorded(ref: Reference, x: Any, epsilon: float, gamma: float, margin: float,
                     coefficients: str = "inverse") -> tuple[bool, np.ndarray]:
            ok, end = original(ref, x, epsilon, gamma, margin, coefficients)
            _, least = ref.interval(x, epsilon, gamma, coefficients)
            c0, p0 = ref.clearance(x), ref.potential(x)
            slacks = [abs(least) / c0, abs(least - margin * c0) / c0]
            if least > 0:                    # P is defined at the end
                p1 = ref.potential(end)
                slacks.append(abs(p1 - p0 - reference.P_ROUNDOFF * abs(p0)) / abs(p0))
            self.least = min(self.least, *(s for s in slacks if math.isfinite(s)))
            return ok, end

        monkeypatch.setattr(reference, "safe_attempt", recorded)


def _compare(design: Any, ctl: Any, guard: Safeguard, coefficients: str, starts: np.ndarray,
             intervals: int, monkeypatch: pytest.MonkeyPatch, target: Any = None
             ) -> tuple[int, int, dict[str, int]]:
    """(equal, ties, decisions) over ``intervals`` safe steps from each start, towards
    ``target`` (None: the spec's; else the C's runtime target against the reference built for
    it)."""
    ref = Reference(design if target is None else diagnose.with_target(design, target))
    lam_max = design.epsilon * design.gamma
    slack = _Slack(monkeypatch)
    equal = ties = 0
    kinds = {k: 0 for k in KINDS.values()}
    for x in starts:
        level = streak = 0
        for _ in range(intervals):
            slack.least = math.inf
            ours, new_level, new_streak, status, report = ctl.safe_step(x, level, streak,
                                                                        target=target)
            theirs = reference.safe_step(ref, x, SafeState(lam_max * 2.0 ** -level, streak),
                                         guard, coefficients)
            same = (KINDS[report["kind"]] == theirs.decision
                    and report["attempts"] == theirs.attempts
                    and lam_max * 2.0 ** -new_level == theirs.state.lam
                    and new_streak == theirs.state.streak
                    and np.allclose(ours, theirs.x, rtol=1e-9, atol=1e-12))
            if slack.least < TIE:
                ties += 1
            else:
                assert same, (x, level, streak, report, theirs)
                equal += 1
            kinds[KINDS[report["kind"]]] += 1
            assert status == (bindings.NO_SAFE_STEP if report["kind"] == 2 else bindings.OK)
            if status != bindings.OK:
                break
            x, level, streak = ours, new_level, new_streak
    return equal, ties, kinds


# (system, coefficients, settings, starts, intervals per start): 1000+ intervals in all, with
# rejections, descents, u_max lengthening and halving, both modes and both coefficient rules.
CASES = [
    ("rigid_body", "inverse", {}, 30, 20),
    ("rigid_body", "transpose", {}, 15, 20),
    ("rigid_body", "inverse", {"u_max": 20.0, "near_boundary": "hold"}, 15, 20),
    ("rigid_body", "transpose", {"mode": "gain", "u_max": 10.0}, 10, 20),
    ("rolling_disc", "inverse", {"floor": 6, "regrowth": 2}, 10, 20),
]


@pytest.mark.parametrize("name, coefficients, settings, count, intervals", CASES)
def test_the_c_decides_as_the_reference(name, coefficients, settings, count, intervals,
                                        monkeypatch, record_property):
    design, ctl, spec = _package(name, coefficients, **settings)
    starts = sample_starts(design, count, seed=5)
    equal, ties, kinds = _compare(design, ctl, spec.safeguard, coefficients, starts, intervals,
                                  monkeypatch)
    record_property("intervals", {"equal": equal, "ties": ties, **kinds})
    assert ties <= equal // 100            # ties are rare, not the rule
    assert equal >= 0.9 * count * min(intervals, 5)
    if name == "rigid_body" and not settings:
        assert kinds["descent"] > 0          # the S1 descent is exercised


def test_the_transpose_coefficients_in_every_backend():
    """coefficients = "transpose": the C's a(x) and plain interval equal the reference's
    -gamma F^T grad P and its interval, and the CasADi stepper's; the inverse differs."""
    from generator.tools.simulate import CasadiStepper

    design, ctl, _ = _package("rigid_body", "transpose")
    ref = Reference(design)
    stepper = CasadiStepper(design)
    compared = 0
    for x in sample_starts(design, 12, seed=2):
        a = ctl.coefficients(x)
        expected = -design.gamma * ref.fmatrix(x).T @ ref.grad_P(x)
        assert np.allclose(a, expected, rtol=1e-12, atol=1e-14)
        assert not np.allclose(a, ref.coefficients(x, rule="inverse"), rtol=1e-6)
        assert np.allclose(ctl.coefficients_rule(x, "transpose")[0], a, rtol=0, atol=0)
        y, least = ref.step_with_clearance(x)
        if least < 1e-3:                     # the plain interval leaves (or nearly)
            continue
        assert np.allclose(ctl.step(x), y, rtol=1e-10, atol=1e-12)
        assert np.allclose(stepper.step(x), y, rtol=1e-10, atol=1e-12)
        compared += 1
    assert compared >= 3


# Another target (issue 14, section 2): the C's runtime target against the reference rebuilt for
# it. The disc's target is the escape waypoint of the issue; the rigid body's a free point.
TARGET_CASES = [("rigid_body", (1.0, -1.0, 0.5), 20, 20),
                ("rolling_disc", (1.2, 2.6, 0.0, math.pi / 4), 12, 20)]


@pytest.mark.parametrize("name, target, count, intervals", TARGET_CASES)
def test_the_c_decides_as_the_reference_for_another_target(name, target, count, intervals,
                                                           monkeypatch, record_property):
    design, ctl, spec = _package(name)
    starts = sample_starts(design, count, seed=8)
    equal, ties, kinds = _compare(design, ctl, spec.safeguard, spec.coefficients, starts,
                                  intervals, monkeypatch, target=target)
    record_property("intervals", {"equal": equal, "ties": ties, **kinds})
    assert ties <= max(1, equal // 100)
    assert equal >= 0.9 * count * min(intervals, 5)
    assert kinds["accepted"] > 0
