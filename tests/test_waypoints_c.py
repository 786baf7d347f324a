"""Waypoints at C speed (issue 14, section 2): the switching rule of ``tools/waypoints.py`` over
the generated C's safe step with its runtime target (``CompiledStepper``), checked against the
same rule over the sympy reference's safe step rebuilt per target (``ReferenceStepper``) on the
same runs, and the batch runner that ``run`` and ``sweep`` use."""
from __future__ import annotations

import dataclasses
import gc
import math
import weakref

import numpy as np
import pytest

from generator.runtime import bindings
from generator.spec.reader import Waypoints
from generator.tools import waypoints as wp
from generator.tools.sweep import sample_starts

Q = math.pi / 4
HAND = ((0.3, 1.3, 0.0, Q), (0.5, 2.3, 0.0, Q), (1.2, 2.6, 0.0, Q))   # the chain
T = 300.0                                                             # the disc's protocol


@pytest.fixture(scope="module")
def disc(rolling_disc):
    return rolling_disc, bindings.build(rolling_disc)


@pytest.fixture(scope="module")
def stalling(disc):
    """Starts from which the C safe step alone stalls away from the target (without a chain)."""
    design, ctl = disc
    stepper = wp.CompiledStepper(ctl)
    rule, target = design.spec.waypoints, design.spec.target
    found = []
    for x0 in sample_starts(design, 40, seed=1):
        stepper.reset()
        o = wp.follow(stepper, x0, target, wp.Chains(), rule, design.epsilon, T, 0.05)
        if o.outcome == "stalled":
            found.append(x0)
    assert len(found) >= 10           # most of the disc's starts stall (issue 14: 72.6 %)
    return found


def test_the_c_stepper_follows_the_chain_as_the_reference_does(disc, stalling):
    """Same starts, same rule, same chain: the same outcome, goals in the same order, the same
    number of intervals and escapes, and end states that agree to round-off."""
    design, ctl = disc
    rule, target = design.spec.waypoints, design.spec.target
    chains = wp.Chains(fixed=HAND)
    ours, theirs = wp.CompiledStepper(ctl), wp.ReferenceStepper(design)
    reached = 0
    for x0 in stalling[:3]:
        ours.reset()
        theirs.reset()
        a = wp.follow(ours, x0, target, chains, rule, design.epsilon, T, 0.05)
        b = wp.follow(theirs, x0, target, chains, rule, design.epsilon, T, 0.05)
        assert (a.outcome, a.escapes, a.intervals) == (b.outcome, b.escapes, b.intervals), x0
        assert a.goals == b.goals and len(a.goals) > 1            # the chain was followed
        assert np.allclose(a.x, b.x, rtol=1e-7, atol=1e-9)
        assert a.time == pytest.approx(b.time, rel=1e-12)
        reached += a.outcome == "reached"
    assert reached >= 2


def test_a_step_towards_a_waypoint_is_the_safe_step_with_that_target(disc, stalling):
    design, ctl = disc
    stepper = wp.CompiledStepper(ctl)
    x0 = stalling[0]
    step = stepper.step_towards(x0, HAND[0])
    y, level, streak, status, report = ctl.safe_step(x0, 0, 0, target=HAND[0])
    assert status == bindings.OK and np.array_equal(step.x, y)
    assert (stepper.level, stepper.streak) == (level, streak)
    assert step.time == report["epsilon"] and step.P == ctl.potential(y, HAND[0])[0]
    assert not np.array_equal(y, ctl.safe_step(x0)[0])                  # the target mattered


def test_the_batch_runner_reaches_where_the_plain_batch_stalls(disc, stalling):
    """simulate_batch with the chain: the outcome fields of <name>_simulate_batch; the starts
    that stall without waypoints reach the target with them, in the free space."""
    design, ctl = disc
    starts = np.array(stalling[:8])
    intervals = round(T / design.epsilon)
    tol = 0.05
    plain = ctl.simulate_batch(starts, intervals, tolerance=tol)
    assert np.all(plain["distance"] >= tol)
    plan = wp.Plan(wp.Chains(fixed=HAND), design.spec.waypoints)
    out = wp.simulate_batch(ctl, starts, intervals, plan, tolerance=tol)
    assert set(plain) <= set(out)
    assert all(out[k].shape == plain[k].shape for k in plain)
    reached = (out["status"] == bindings.OK) & (out["distance"] < tol)
    assert reached.sum() >= 6
    assert np.all(out["first_within"][reached] > 0) and np.all(out["escapes"][reached] >= 1)
    assert np.all(out["min_clearance"] > 0) and np.all(out["time"] <= T + design.epsilon)
    assert np.all(out["time_within"][reached] <= out["time"][reached])
    assert np.all(out["attempts"] >= out["completed"]) and np.all(out["substeps"] > 0)


def test_the_runner_needs_the_safe_step(rolling_disc_plain):
    ctl = bindings.build(rolling_disc_plain)
    with pytest.raises(ValueError, match="safe step"):
        wp.CompiledStepper(ctl)


def test_a_plan_of_a_spec_chain(rolling_disc):
    spec = dataclasses.replace(rolling_disc.spec, waypoints=Waypoints(points=HAND))
    plan = wp.Plan.of(dataclasses.replace(rolling_disc, spec=spec))
    assert plan.chains.fixed == HAND and plan.rule.points == HAND


def test_the_sweep_follows_the_spec_waypoints_at_c_speed(rolling_disc):
    """sweep.run on a spec with waypoints uses the runner (no regeneration per goal): the
    batches carry the chains begun; with waypoints=False the same sweep is the plain batch."""
    from generator.tools import sweep

    spec = dataclasses.replace(rolling_disc.spec, duration=T, waypoints=Waypoints(points=HAND))
    design = dataclasses.replace(rolling_disc, spec=spec)
    with_chain = sweep.run(design, 16, seed=1)
    without = sweep.run(design, 16, seed=1, waypoints=False)
    assert with_chain.plan is not None and without.plan is None
    a = np.concatenate([r["distance"] for r in with_chain.done])
    b = np.concatenate([r["distance"] for r in without.done])
    tol = with_chain.tolerance
    assert "escapes" in with_chain.done[0] and "escapes" not in without.done[0]
    assert np.count_nonzero(a < tol) > np.count_nonzero(b < tol)
    with pytest.raises(sweep.SweepError, match="waypoints follow the package's eps"):
        sweep.run(design, 4, points=[sweep.Point(0.5, design.gamma, design.substeps)])


def test_run_s_trajectory_follows_the_chain(disc, stalling):
    """What `nhoa-gen run` reports for a spec with waypoints: the applied intervals' ends from
    x0 to the arrival, times increasing, the end within the tolerance of the target."""
    design, ctl = disc
    plan = wp.Plan(wp.Chains(fixed=HAND), design.spec.waypoints)
    traj = wp.simulate_trajectory(design, ctl, stalling[0], T, plan, tolerance=0.05)
    assert traj.ok and traj.code == 0 and len(traj.x) == traj.intervals + 1 == len(traj.t)
    assert np.array_equal(traj.x[0], stalling[0]) and np.all(np.diff(traj.t) > 0)
    assert np.linalg.norm(traj.x[-1] - np.array(design.spec.target)) < 0.05
    assert 0 < traj.min_clearance <= design.min_beta(stalling[0])


def test_verify_s_reaches_check_follows_the_spec_waypoints(rolling_disc, disc):
    """With waypoints in the spec the "reaches" check runs the rule from x0 (the paper's x0
    stalls at a spurious minimum without them, 3.4 from the target)."""
    from generator.checks import verify

    _, ctl = disc
    spec = dataclasses.replace(rolling_disc.spec, duration=T, waypoints=Waypoints(points=HAND))
    design = dataclasses.replace(rolling_disc, spec=spec)
    assert verify.following(rolling_disc, ctl) is None          # no waypoints: the plain run
    plain = verify.check_reaches(design, ctl, verify.from_x0(design, ctl))
    run = verify.following(design, ctl)
    chained = verify.check_reaches(design, ctl, run)
    assert not plain.ok and plain.details["final_distance"] > 3
    assert chained.ok and chained.details["status"] == 0
    # the rule stops on arrival, before the duration: the line gives the run's time, not T's
    assert 0 < run.time < T and chained.details["time"] == run.time
    assert f"t = {run.time:g})" in chained.summary and f"t = {T:g}" not in chained.summary


def test_a_kept_plan_does_not_keep_its_design_alive(rolling_disc):
    """Plan.of keeps a design's plan while the design lives (verify and run ask for the same
    one), and no longer: the design is freed once its last user lets it go."""
    design = dataclasses.replace(rolling_disc)              # a new object: its own plans
    rule = Waypoints(points=HAND)
    plan = wp.Plan.of(design, rule)
    assert wp.Plan.of(design, rule) is plan and wp.Plan.of(rolling_disc, rule) is not plan
    alive, key = weakref.ref(design), (id(design), rule)
    del design
    gc.collect()
    assert alive() is None and key not in wp._PLANS


@pytest.mark.parametrize("precision", ["double", "float"])
def test_the_rule_counts_time_in_intervals_of_eps(rigid_at_a_fifth, precision):
    """At eps = 0.2 (ten of it sum to 1.9999999999999998) a run that times out ends where the
    C safe step run to the same time ends (simulate_safe, as ``run``): the same intervals and
    time, not one interval past the duration; also where the package reports its intervals in
    float (0.2f is not 0.2)."""
    from generator.tools.simulate import simulate_safe

    d, ctl = rigid_at_a_fifth
    if precision == "float":
        ctl = bindings.build(d, precision="float")
    timeouts = 0
    for x0 in sample_starts(d, 12, seed=5):
        o = wp.follow(wp.CompiledStepper(ctl), x0, d.spec.target, wp.Chains(), d.spec.waypoints,
                      d.epsilon, 2.0, 1e-9)
        traj = simulate_safe(d, ctl, x0, 2.0, budget=2**31 - 1)
        if o.outcome == "timeout":
            timeouts += 1
            assert (o.intervals, o.time) == (traj.intervals, traj.t[-1]) and o.time >= 2.0
    assert timeouts >= 4


def test_the_batch_runner_treats_edge_starts_as_the_c_batch(disc):
    """A start already within the tolerance, one inside an obstacle and a NaN start get the
    C batch's status, first_within, time_within and min_clearance; a goal outside the free
    space is refused as the C batch refuses it."""
    design, ctl = disc
    target = np.array(design.spec.target)
    box = np.array(design.rank.box, dtype=float)
    points = np.random.default_rng(0).uniform(box[:, 0], box[:, 1], (2000, design.n))
    inside = points[~design.in_free_space(points)][0]           # in an obstacle or outside
    starts = np.array([target + 1e-4, np.full(design.n, np.nan), inside])
    plan = wp.Plan(wp.Chains(fixed=HAND), design.spec.waypoints)
    out = wp.simulate_batch(ctl, starts, 10, plan, tolerance=0.05)
    ref = ctl.simulate_batch(starts, 10, tolerance=0.05)
    for key in ("status", "first_within"):       # (the runner stops once reached)
        assert np.array_equal(out[key], ref[key]), key
    assert out["time_within"][0] == ref["time_within"][0] == 0.0
    assert np.array_equal(np.isnan(out["min_clearance"]), np.isnan(ref["min_clearance"]))
    with pytest.raises(bindings.ControllerError):
        wp.simulate_batch(ctl, starts[:1], 10, plan, target=[np.nan] * design.n)
