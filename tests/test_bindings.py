"""The compiled controller (cffi bindings) against the sympy/numpy reference, its error statuses,
thread safety and the build cache."""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import generator
from generator import bindings
from generator.bindings import (BAD_ARGUMENT, NONFINITE_INPUT, OUTSIDE_FREE_SPACE, SINGULAR,
                                STEP_LEFT_FREE_SPACE, TAU_OUT_OF_RANGE, ControllerError)
from generator.reference import Reference
from generator.symbolic import free_samples, sampling_box

NAMES = ("rigid_body", "rolling_disc")
POINTS = 200            # random free-space states per example that stay free for one interval
CANDIDATES = 1000       # drawn to find them: most random states leave within one interval
MARGIN = 1e-6           # reference clearances within this of 0 are not classified
TOL_STEP = {"double": 1e-10, "float": 1e-4}
TOL_EXACT = 1e-12       # coefficients and controls in double
TOL_TRAJ = 1e-8
#
# Why 1e-4 is a sound bound for one float interval (relative, norm-wise):
#   float unit roundoff u = 2^-24 = 6.0e-8. One interval is SUBSTEPS = 100 RK4 steps of 4
#   stages; a stage evaluates the controls (about 20 operations and 3 sin/cos/cbrt calls), the
#   dynamics (4-5 operations, manifest "ops") and an update of the n states (~3 n operations):
#   about 40 roundings per stage, 100 * 4 * 40 = 1.6e4 per interval. The coefficients are
#   computed once (grad P 81-113 operations, an n x n LU); their relative error ~ u * cond(F)
#   enters the controls through sqrt/cbrt, which damp it. Independent roundings accumulate
#   like a random walk: sqrt(1.6e4) * u = 130 * 6e-8 = 8e-6; rounding the double input x to
#   float adds ~u times the Lipschitz constant of the interval map. 1e-4 is ~10x that estimate
#   and below the linear worst case 1.6e4 * u = 1e-3, so it holds with margin, yet a wrong
#   constant, a truncated literal or a formula slip (errors >= 1e-3) fails it. The measured
#   max (about 1e-6) is printed with -s and in the assertion message.


# -- fixtures -------------------------------------------------------------------------------------
def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


class Case:
    """One example: design, reference, both builds and the reference steps, computed once."""

    def __init__(self, design) -> None:
        self.design, self.spec, self.name = design, design.spec, design.name
        self.ref = Reference(design)
        self.c = generator.build(design, "double")
        self.f = generator.build(design, "float")
        box = sampling_box(self.spec, design.symbolic)
        # rows 0 and 1 are x0 and the target (grad P = 0 there): only random states
        candidates = free_samples(self.spec, design.symbolic, box, CANDIDATES, seed=11)[2:]
        self.points, self.steps, self.clearances, self.leaving = [], [], [], []
        for x in candidates:
            y, least = self.ref.step_with_clearance(x)
            if least > MARGIN:
                self.points.append(x)
                self.steps.append(y)
                self.clearances.append(least)
            elif least < -MARGIN and len(self.leaving) < POINTS:
                self.leaving.append(x)
            if len(self.points) == POINTS:
                break
        assert len(self.points) == POINTS, f"{self.name}: only {len(self.points)} staying states"
        self.points, self.steps = np.array(self.points), np.array(self.steps)


@pytest.fixture(scope="module")
def cases(rigid_body, rolling_disc) -> dict[str, Case]:
    return {d.name: Case(d) for d in (rigid_body, rolling_disc)}


@pytest.fixture(scope="module", params=NAMES)
def case(request, cases) -> Case:
    return cases[request.param]


# -- 1. one interval ------------------------------------------------------------------------------
@pytest.mark.parametrize("precision", ["double", "float"])
def test_step_matches_the_reference(case, precision):
    ctl = case.c if precision == "double" else case.f
    errors, clearance_errors = [], []
    for x, expected, least in zip(case.points, case.steps, case.clearances):
        got, got_least = ctl.step_with_clearance(x)
        errors.append(rel(got, expected))
        clearance_errors.append(abs(got_least - least) / max(1.0, abs(least)))
        assert np.array_equal(ctl.step(x), got)
    worst = max(errors)
    print(f"\n{case.name} {precision}: max relative step error {worst:.3g} "
          f"(median {np.median(errors):.3g}) over {len(errors)} states; "
          f"max clearance error {max(clearance_errors):.3g}")
    assert worst <= TOL_STEP[precision], \
        f"{case.name} {precision}: max ||c - r|| / ||r|| = {worst:.3g} > {TOL_STEP[precision]:g}"
    assert max(clearance_errors) <= TOL_STEP[precision], max(clearance_errors)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_states_that_leave_in_one_interval_are_refused(case, precision):
    """Where the reference's interval leaves the free space, the C step reports it."""
    ctl = case.c if precision == "double" else case.f
    assert len(case.leaving) >= 20
    for x in case.leaving:
        with pytest.raises(ControllerError) as info:
            ctl.step(x)
        assert info.value.status == STEP_LEFT_FREE_SPACE, (x, info.value)


# -- 2. coefficients and controls --------------------------------------------------------------------
def test_coefficients_and_potential_match_the_reference(case):
    worst_a = worst_p = 0.0
    for x in case.points:
        worst_a = max(worst_a, rel(case.c.coefficients(x), case.ref.coefficients(x)))
        P, clearance = case.c.potential(x)
        worst_p = max(worst_p, rel([P, clearance], [case.ref.potential(x), case.ref.clearance(x)]))
    print(f"\n{case.name}: max relative error a {worst_a:.3g}, (P, clearance) {worst_p:.3g}")
    assert worst_a <= TOL_EXACT and worst_p <= TOL_EXACT, (worst_a, worst_p)


def test_controls_match_the_reference(case):
    eps = case.design.epsilon
    taus = [0.0, eps / 7, 0.25 * eps, eps / 3, 0.5 * eps, 0.77 * eps, float(np.nextafter(eps, 0))]
    rng = np.random.default_rng(5)
    worst = 0.0
    for x in case.points[:40]:
        a_values = [case.ref.coefficients(x), rng.normal(size=case.design.n)]
        for a in a_values:
            for tau in taus:
                worst = max(worst, rel(case.c.control(tau, a), case.ref.control(tau, a)))
    print(f"\n{case.name}: max relative control error {worst:.3g}")
    assert worst <= TOL_EXACT, worst


# -- 3. trajectories ---------------------------------------------------------------------------------
def test_trajectory_from_x0_matches_the_reference(case):
    expected = case.ref.simulate(case.spec.x0, 100)
    got = case.c.simulate(case.spec.x0, 100)
    assert got.shape == (101, case.design.n)
    err = float(np.max(np.abs(got - expected)) / np.max(np.abs(expected)))
    print(f"\n{case.name}: trajectory error over 100 intervals {err:.3g}")
    assert err <= TOL_TRAJ, err
    traj, least, completed, status = case.c.run(case.spec.x0, 100)
    assert (completed, status) == (100, 0) and np.array_equal(traj, got) and least > 0


# -- 4. bad input ------------------------------------------------------------------------------------
INSIDE_OBSTACLE = {"rigid_body": [0.0, 0.0, 1.75],          # centre of obstacle 1
                   "rolling_disc": [-0.5, -2.0, 0.0, 0.0]}  # beta_1 = -1
OUTSIDE_WORKSPACE = {"rigid_body": [0.0, 0.0, 4.0], "rolling_disc": [10.0, 10.0, 0.0, 0.0]}


def status_of(fn, *args) -> int:
    with pytest.raises(ControllerError) as info:
        fn(*args)
    assert info.value.status in bindings.STATUS
    return info.value.status


@pytest.mark.parametrize("precision", ["double", "float"])
def test_bad_states_raise_the_documented_status(case, precision):
    ctl = case.c if precision == "double" else case.f
    n = case.design.n
    good = case.points[0]
    for bad in (np.nan, np.inf, -np.inf):
        x = good.copy()
        x[n - 1] = bad
        for fn in (ctl.coefficients, ctl.step, ctl.potential):
            assert status_of(fn, x) == NONFINITE_INPUT, (fn.__name__, x)
        traj, _, completed, status = ctl.run(x, 3)
        assert (status, completed, len(traj)) == (NONFINITE_INPUT, 0, 1)
    for x in (INSIDE_OBSTACLE[case.name], OUTSIDE_WORKSPACE[case.name]):
        for fn in (ctl.coefficients, ctl.step, ctl.potential):
            assert status_of(fn, x) == OUTSIDE_FREE_SPACE, (fn.__name__, x)
        traj, least, completed, status = ctl.run(x, 3)
        assert (status, completed, len(traj)) == (OUTSIDE_FREE_SPACE, 0, 1) and least < 0
    with pytest.raises(ControllerError) as info:
        ctl.step(INSIDE_OBSTACLE[case.name])
    assert info.value.function == f"{case.name}_step"


@pytest.mark.parametrize("precision", ["double", "float"])
def test_potential_outside_the_free_space_reports_the_clearance(case, precision):
    """Outside D, potential returns OUTSIDE_FREE_SPACE but still writes the (negative) clearance;
    P is NaN there for these examples (prod beta < -d^4), which is why it is not success."""
    ctl = case.c if precision == "double" else case.f
    p = case.name
    for x in (INSIDE_OBSTACLE[case.name], OUTSIDE_WORKSPACE[case.name]):
        xs = np.array(x, dtype=ctl.dtype)
        P, clearance = ctl.ffi.new(f"{p}_real *"), ctl.ffi.new(f"{p}_real *")
        status = getattr(ctl.lib, f"{p}_potential")(ctl.ffi.from_buffer(f"{p}_real[]", xs),
                                                     P, clearance)
        assert status == OUTSIDE_FREE_SPACE
        assert clearance[0] < 0
        assert clearance[0] == pytest.approx(case.ref.clearance(x), rel=1e-6)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_bad_control_arguments(case, precision):
    ctl = case.c if precision == "double" else case.f
    eps = case.design.epsilon
    a = case.ref.coefficients(case.points[0])
    ctl.control(0.0, a)
    ctl.control(float(np.nextafter(np.float32(eps), np.float32(0))), a)
    assert status_of(ctl.control, eps, a) == TAU_OUT_OF_RANGE
    assert status_of(ctl.control, -0.1, a) == TAU_OUT_OF_RANGE
    assert status_of(ctl.control, 2 * eps, a) == TAU_OUT_OF_RANGE
    assert status_of(ctl.control, math.nan, a) == NONFINITE_INPUT
    assert status_of(ctl.control, math.inf, a) == NONFINITE_INPUT
    for bad in (np.nan, np.inf):
        b = a.copy()
        b[0] = bad
        assert status_of(ctl.control, 0.1 * eps, b) == NONFINITE_INPUT


def test_null_pointers_and_negative_counts(case):
    lib, ffi, p = case.c.lib, case.c.ffi, case.name
    x = np.array(case.points[0])
    buf = ffi.from_buffer(f"{p}_real[]", x)
    out = ffi.new(f"{p}_real *")
    assert getattr(lib, f"{p}_step")(ffi.NULL, out) == BAD_ARGUMENT
    assert getattr(lib, f"{p}_step")(buf, ffi.NULL) == BAD_ARGUMENT
    assert getattr(lib, f"{p}_coefficients")(buf, ffi.NULL) == BAD_ARGUMENT
    assert getattr(lib, f"{p}_potential")(buf, out, ffi.NULL) == BAD_ARGUMENT
    assert getattr(lib, f"{p}_simulate")(buf, -1, ffi.NULL, out, ffi.NULL) == BAD_ARGUMENT
    assert np.array_equal(x, case.points[0])
    with pytest.raises(ValueError):
        case.c.run(x, -1)
    with pytest.raises(ValueError):
        case.c.step(x[:-1])


@pytest.mark.parametrize("precision", ["double", "float"])
def test_a_step_that_leaves_the_free_space_leaves_x_unchanged(case, precision):
    ctl = case.c if precision == "double" else case.f
    p = case.name
    x0 = case.leaving[0]
    x = np.array(x0, dtype=ctl.dtype)
    before = x.copy()
    least = ctl.ffi.new(f"{p}_real *")
    status = getattr(ctl.lib, f"{p}_step")(ctl.ffi.from_buffer(f"{p}_real[]", x), least)
    assert status == STEP_LEFT_FREE_SPACE
    assert np.array_equal(x, before), "the C step changed x on failure"
    assert least[0] <= 0
    # through the bindings: the caller's array is not touched either
    arr = np.array(x0)
    with pytest.raises(ControllerError) as info:
        ctl.step_with_clearance(arr)
    assert info.value.status == STEP_LEFT_FREE_SPACE and np.array_equal(arr, x0)
    # run(): nothing completed, the one row is the start
    traj, least, completed, status = ctl.run(x0, 10)
    assert (completed, status) == (0, STEP_LEFT_FREE_SPACE) and least <= 0
    assert traj.shape == (1, case.design.n) and np.array_equal(traj[0], before.astype(float))


def test_run_reports_where_a_long_trajectory_fails(cases):
    """The rigid body from its x0 leaves the free space within the spec's duration (README)."""
    case = cases["rigid_body"]
    intervals = 4000
    traj, least, completed, status = case.c.run(case.spec.x0, intervals)
    assert status == STEP_LEFT_FREE_SPACE and 0 < completed < intervals
    assert traj.shape == (completed + 1, case.design.n) and least <= 0
    assert np.array_equal(traj[0], case.spec.x0)
    # the last row is the start of the failing interval: it is free, its interval is not
    assert case.c.potential(traj[-1])[1] > 0
    assert status_of(case.c.step, traj[-1]) == STEP_LEFT_FREE_SPACE
    assert np.array_equal(case.c.step(traj[-2]), traj[-1])
    with pytest.raises(ControllerError) as info:
        case.c.simulate(case.spec.x0, intervals)
    assert info.value.status == STEP_LEFT_FREE_SPACE
    # the C simulate leaves x at the start of the failing interval
    x = np.array(case.spec.x0, dtype=float)
    done = case.c.ffi.new("long *")
    out = case.c.ffi.new("rigid_body_real *")
    assert case.c.lib.rigid_body_simulate(case.c.ffi.from_buffer("rigid_body_real[]", x),
                                          intervals, case.c.ffi.NULL, out, done) == status
    assert done[0] == completed and np.array_equal(x, traj[-1])


FOLD = """\
name = "fold"
description = "F(x) = (f1, f2, [f1, f2]) is singular on the plane x1 = 0"

[system]
states = ["x1", "x2", "x3"]
fields = [["1", "0", "0"], ["0", "1", "x1**2/2"]]   # [f1, f2] = (0, 0, x1)

[brackets]
S1 = [1, 2]
S2 = [[1, 2]]
S3 = []

[navigation]
target = [1, 0, 0.5]
workspace = "9 - x1**2 - x2**2 - x3**2"
obstacles = ["(x1 - 1)**2 + (x2 - 1.5)**2 + x3**2 - 0.25"]

[control]
epsilon = 0.5
gamma = 0.5

[simulation]
x0 = [2, -1, 0]
"""


def test_singular_F_is_reported(tmp_path):
    """det F = x1: singular on a plane of the free space that random sampling never hits, so
    the design's rank check passes and the C LU solve must catch it."""
    path = tmp_path / "fold.toml"
    path.write_text(FOLD)
    d = generator.design(generator.load_spec(path))
    ctl = generator.build(d, "double")
    assert rel(ctl.coefficients([0.5, 0.2, 0.1]), Reference(d).coefficients([0.5, 0.2, 0.1])) \
        <= TOL_EXACT
    for x1 in (0.0, 1e-14, -1e-13):
        x = [x1, 0.2, 0.1]
        assert ctl.potential(x)[1] > 0                        # a free-space state
        assert status_of(ctl.coefficients, x) == SINGULAR
        assert status_of(ctl.step, x) == SINGULAR
        assert ctl.run(x, 2)[2:] == (0, SINGULAR)


HALFSPACE = """\
name = "halfspace"
description = "obstacle 2 is the half-space x1 <= -2, its beta sqrt(x1 + 2) is NaN inside it"

[system]
states = ["x1", "x2", "x3"]
fields = [["1", "0", "0"], ["0", "1", "x1"]]   # [f1, f2] = (0, 0, 1): det F = 1

[brackets]
S1 = [1, 2]
S2 = [[1, 2]]
S3 = []

[navigation]
target = [1, 0, 0.5]
workspace = "9 - x1**2 - x2**2 - x3**2"
obstacles = ["(x1 - 1)**2 + (x2 - 1.5)**2 + x3**2 - 0.25", "sqrt(x1 + 2)"]

[control]
epsilon = 0.5
gamma = 0.5

[simulation]
x0 = [0, -1, 0]
"""


def test_a_nan_beta_counts_as_outside_the_free_space(tmp_path):
    """An obstacle may be written with a function that is NaN inside it (sqrt, log, acos are in
    the whitelist): here beta_2 = sqrt(x1 + 2) > 0 exactly outside the half-space x1 <= -2.
    The design treats a NaN beta as not free (np.min propagates NaN, NaN > 0 is false), and so
    must the C: a min over the betas that skipped a NaN would call a point inside the obstacle
    free and let an RK4 substep enter it unnoticed.
    """
    path = tmp_path / "halfspace.toml"
    path.write_text(HALFSPACE)
    d = generator.design(generator.load_spec(path))
    x = [-2.5, 0.0, 0.0]
    assert math.isnan(d.clearance(x))                       # the design: not free
    ctl = generator.build(d, "double")
    try:
        P, clearance = ctl.potential(x)
    except ControllerError:
        pass
    else:
        assert not clearance > 0, \
            f"halfspace_potential({x}) = OK, P = {P}, clearance = {clearance} > 0 (beta_2 is NaN)"
    assert status_of(ctl.coefficients, x) == OUTSIDE_FREE_SPACE
    assert status_of(ctl.step, x) == OUTSIDE_FREE_SPACE


# -- 5. threads ----------------------------------------------------------------------------------
@pytest.mark.parametrize("precision", ["double", "float"])
def test_concurrent_steps_equal_serial_steps(case, precision):
    ctl = case.c if precision == "double" else case.f
    states = list(case.points) * 3
    serial = [ctl.step_with_clearance(x) for x in states]
    with ThreadPoolExecutor(max_workers=8) as pool:
        parallel = list(pool.map(ctl.step_with_clearance, states))
    for (xs, cs), (xp, cp) in zip(serial, parallel):
        assert np.array_equal(xs, xp) and (cs == cp)


# -- 6. the build cache ----------------------------------------------------------------------------
def test_second_build_reuses_the_cached_one(case, build_cache):
    first = generator.build(case.design, "double")
    sos = sorted(first.package.parent.rglob("*.so"))
    assert sos, first.package.parent
    stamps = {so: so.stat().st_mtime_ns for so in sos}
    entries = sorted(p.name for p in build_cache.iterdir())
    second = generator.build(case.design, "double")
    assert second.package == first.package == case.c.package
    assert first.package.is_relative_to(build_cache)
    assert {so: so.stat().st_mtime_ns for so in sos} == stamps, "rebuilt"
    assert sorted(p.name for p in build_cache.iterdir()) == entries
    assert np.array_equal(second.step(case.points[0]), case.c.step(case.points[0]))
    assert generator.build(case.design, "float").package != first.package


def test_the_status_tables_agree(case):
    """bindings.STATUS, the header's enum and <name>_status_string name the same codes."""
    import re

    header = (case.c.package / f"{case.name}.h").read_text()
    enum = {int(v): k for k, v in re.findall(rf"{case.name.upper()}_([A-Z_]+) = (\d+)", header)}
    assert set(enum) == set(bindings.STATUS)
    for code, text in bindings.STATUS.items():
        c_text = case.c.ffi.string(getattr(case.c.lib, f"{case.name}_status_string")(code))
        assert c_text.decode() == text, (code, enum[code])
        assert getattr(bindings, enum[code]) == code
