"""The status contract of every generated entry point (header.h.j2), through the bindings.

For each entry point and each code it can return, an input that really provokes the code, and the
documented side effects: outputs left unchanged on failure (checked with sentinel values), the
clearance that potential, step and simulate report, simulate's `completed` and rows, and
simulate_batch's per-outcome statuses (each as simulate's from that start). Codes that an
entry point cannot return by construction (TAU_OUT_OF_RANGE outside control, STEP_LEFT_FREE_SPACE
outside step/simulate, NONFINITE_RESULT from control) have no test; see the header comments.

SINGULAR cannot occur on the paper examples (det F is -2 and 1 everywhere, asserted below), so it
is provoked on tests/data/detsign.toml (det F = 2 (x1 + x2)); NONFINITE_RESULT on
tests/data/overflow.toml (a potential at the edge of double range); a NaN beta on
tests/data/halfspace.toml.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import generator
from generator.runtime.bindings import (STATUS, BAD_ARGUMENT, NO_SAFE_STEP, WORK_BUDGET,
                                        NONFINITE_INPUT, NONFINITE_RESULT, OK,
                                OUTSIDE_FREE_SPACE, SINGULAR, STEP_LEFT_FREE_SPACE,
                                TAU_OUT_OF_RANGE, Controller)
from generator.checks.reference import Reference
from generator.symbolic.designer import free_samples, sampling_box

from conftest import plain

DATA = Path(__file__).resolve().parent / "data"
NAMES = ("rigid_body", "rolling_disc")
PRECISIONS = ("double", "float")
SENTINEL = 12345.0      # written into every output before a call: a failure must leave it there
NONFINITE = (math.nan, math.inf, -math.inf)
INSIDE_OBSTACLE = {"rigid_body": [0.0, 0.0, 1.75],            # centre of obstacle 1
                   "rolling_disc": [-0.5, -2.0, 0.0, 0.0]}    # beta_1 = -1
OUTSIDE_WORKSPACE = {"rigid_body": [0.0, 0.0, 4.0], "rolling_disc": [10.0, 10.0, 0.0, 0.0]}
ON_BOUNDARY = {"rigid_body": [0.0, 0.0, 1.0],                 # beta_1 = 0.5625 - 0.5625 = 0
               "rolling_disc": [1.5, 1.75, 0.0, 0.0]}         # beta_3 = 4 * 0.25 + 0 - 1 = 0
FREE = {"rigid_body": [0.3, -0.4, 0.2], "rolling_disc": [-1.0, -1.5, 0.1, 0.2]}


@dataclass
class C:
    """Raw calls into one compiled package, with sentinel-filled outputs."""
    ctl: Controller

    def arr(self, values: Any) -> np.ndarray:
        return np.array(values, dtype=self.ctl.dtype)

    def buf(self, arr: np.ndarray) -> Any:
        return self.ctl.ffi.from_buffer(f"{self.ctl.name}_real[]", arr)

    def scalar(self) -> Any:
        cell = self.ctl.ffi.new(f"{self.ctl.name}_real *")
        cell[0] = SENTINEL
        return cell

    def fn(self, entry: str) -> Any:
        return getattr(self.ctl.lib, f"{self.ctl.name}_{entry}")

    def goal(self, target: Any = None) -> Any:
        """A target argument: ``target``, or the spec's (``<name>_target``)."""
        if target is None:
            return getattr(self.ctl.lib, f"{self.ctl.name}_target")
        return self.buf(self.arr(target))

    def coefficients(self, x: Any, target: Any = None) -> tuple[int, np.ndarray]:
        a = np.full(self.ctl.n, SENTINEL, self.ctl.dtype)
        return (self.fn("coefficients")(self.buf(self.arr(x)), self.goal(target), self.buf(a)),
                a.astype(float))

    def control(self, tau: float, a: Any) -> tuple[int, np.ndarray]:
        u = np.full(self.ctl.m, SENTINEL, self.ctl.dtype)
        return self.fn("control")(tau, self.buf(self.arr(a)), self.buf(u)), u.astype(float)

    def potential(self, x: Any, target: Any = None) -> tuple[int, float, float]:
        P, c = self.scalar(), self.scalar()
        return (self.fn("potential")(self.buf(self.arr(x)), self.goal(target), P, c),
                float(P[0]), float(c[0]))

    def step(self, x: Any, target: Any = None) -> tuple[int, np.ndarray, float]:
        xs, c = self.arr(x), self.scalar()
        return (self.fn("step")(self.buf(xs), self.goal(target), c), xs.astype(float),
                float(c[0]))

    def simulate(self, x: Any, intervals: int, target: Any = None
                 ) -> tuple[int, np.ndarray, np.ndarray, float, int]:
        """(status, x after, trajectory rows (sentinel where unwritten), min clearance,
        completed)"""
        xs, c = self.arr(x), self.scalar()
        traj = np.full((intervals + 1, self.ctl.n), SENTINEL, self.ctl.dtype)
        done = self.ctl.ffi.new(f"{self.ctl.name}_count *", -99)
        status = self.fn("simulate")(self.buf(xs), self.goal(target), intervals,
                                     self.buf(traj.ravel()), c, done)
        return status, xs.astype(float), traj.astype(float), float(c[0]), int(done[0])


def build(path: Path, precision: str = "double") -> tuple[generator.Design, C]:
    """The spec's package with the safeguard off: simulate's codes are the plain step's."""
    d = plain(generator.design(generator.load_spec(path)))
    return d, C(generator.build(d, precision))


@pytest.fixture(scope="module")
def paper(rigid_body_plain, rolling_disc_plain) -> dict[tuple[str, str], C]:
    return {(d.name, p): C(generator.build(d, p)) for d in (rigid_body_plain, rolling_disc_plain)
            for p in PRECISIONS}


@pytest.fixture(scope="module")
def refs(rigid_body, rolling_disc) -> dict[str, Reference]:
    return {d.name: Reference(d) for d in (rigid_body, rolling_disc)}


@pytest.fixture(scope="module", params=[(n, p) for n in NAMES for p in PRECISIONS],
                ids=lambda key: f"{key[0]}-{key[1]}")
def pkg(request, paper) -> tuple[str, C]:
    return request.param[0], paper[request.param]


@pytest.fixture(scope="module")
def detsign() -> C:
    return build(DATA / "detsign.toml")[1]


@pytest.fixture(scope="module")
def overflow() -> C:
    return build(DATA / "overflow.toml")[1]


# States of tests/data/overflow.toml (P = 4e307 |x|^2, grad P = 8e307 x; F = (e1, (0,1,x1), e3)):
GRAD_INF = [2.3, 0.0, 0.0]        # grad P_1 = 1.8e308: Inf
A_INF = [1.6, 1.6, 0.0]           # grad P finite, a_3 ~ -gamma (g3 - x1 g2) = 1.6 * 6.4e307: Inf;
#                                   also P = 4e307 * 5.12: Inf, clearance 9 - 5.12 = 3.88
RK4_INF = [0.1, 0.1, 0.1]         # a ~ 1e307 finite, the RK4 stages overflow
DETSIGN_PLANE = [0.3, -0.3, 0.1]  # x1 + x2 = 0: det F = 0


def nonfinite_variants(x: list[float]):
    for i in range(len(x)):
        for bad in NONFINITE:
            y = list(x)
            y[i] = bad
            yield y


def test_boundary_states_are_on_the_boundary(refs):
    """The boundary states below have clearance 0 in exact arithmetic (the reference's sympy
    expansion of beta_3 rounds to -4.4e-16; the C's factored form gives 0.0 exactly)."""
    for name in NAMES:
        assert abs(refs[name].clearance(ON_BOUNDARY[name])) <= 1e-15


def test_paper_examples_cannot_be_singular(refs):
    """det F is constant on both paper examples, so SINGULAR needs another spec (detsign)."""
    rng = np.random.default_rng(3)
    for name, det in (("rigid_body", -2.0), ("rolling_disc", 1.0)):
        for _ in range(50):
            x = rng.uniform(-5, 5, size=refs[name].n)
            assert np.linalg.det(refs[name].fmatrix(x)) == pytest.approx(det, rel=1e-12)


def test_status_string_of_an_unknown_code(pkg):
    """The known codes are compared with bindings.STATUS in test_bindings.py."""
    _, c = pkg
    for unknown in (-1, max(STATUS) + 1, 1 << 30):
        assert c.ctl.ffi.string(c.fn("status_string")(unknown)).decode() == "unknown status"


# -- coefficients: OK, NONFINITE_INPUT, OUTSIDE_FREE_SPACE, SINGULAR, NONFINITE_RESULT, BAD_ARGUMENT
def test_coefficients_ok(pkg, refs):
    name, c = pkg
    status, a = c.coefficients(FREE[name])
    assert status == OK and np.all(np.isfinite(a))
    tol = 1e-12 if c.ctl.dtype == np.float64 else 1e-4
    assert np.allclose(a, refs[name].coefficients(FREE[name]), rtol=tol, atol=tol)


def test_coefficients_nonfinite_input(pkg):
    name, c = pkg
    for x in nonfinite_variants(FREE[name]):
        status, a = c.coefficients(x)
        assert status == NONFINITE_INPUT and np.all(a == SENTINEL), x


def test_coefficients_outside_free_space(pkg, refs):
    name, c = pkg
    for x in (INSIDE_OBSTACLE[name], OUTSIDE_WORKSPACE[name], ON_BOUNDARY[name]):
        status, a = c.coefficients(x)
        assert status == OUTSIDE_FREE_SPACE and np.all(a == SENTINEL), x


def test_coefficients_singular(detsign):
    for x in (DETSIGN_PLANE, [1e-14, -1e-14, 0.5]):
        assert detsign.potential(x)[0] == OK                # a free-space state
        status, a = detsign.coefficients(x)
        assert status == SINGULAR and np.all(a == SENTINEL), x
    assert detsign.coefficients([0.3, -0.2, 0.1])[0] == OK  # off the plane


def test_coefficients_nonfinite_result(overflow):
    for x in (GRAD_INF, A_INF):
        assert overflow.potential(x)[2] > 0                 # in the free space
        status, a = overflow.coefficients(x)
        assert status == NONFINITE_RESULT and np.all(a == SENTINEL), x
    status, a = overflow.coefficients(RK4_INF)
    assert status == OK and np.all(np.isfinite(a)) and np.max(np.abs(a)) > 1e306


def test_coefficients_bad_argument(pkg):
    name, c = pkg
    x = c.arr(FREE[name])
    a = np.full(c.ctl.n, SENTINEL, c.ctl.dtype)
    null = c.ctl.ffi.NULL
    assert c.fn("coefficients")(null, c.goal(), c.buf(a)) == BAD_ARGUMENT
    assert c.fn("coefficients")(c.buf(x), null, c.buf(a)) == BAD_ARGUMENT
    assert c.fn("coefficients")(c.buf(x), c.goal(), null) == BAD_ARGUMENT
    assert np.all(a == SENTINEL)


# -- control: OK, NONFINITE_INPUT, TAU_OUT_OF_RANGE, BAD_ARGUMENT ---------------------------------
def test_control_ok_on_the_whole_interval(pkg):
    name, c = pkg
    eps = c.ctl.dtype(c.ctl.epsilon)
    a = [0.3, -0.2, 0.1, 0.05][: c.ctl.n]
    last = float(np.nextafter(eps, c.ctl.dtype(0)))
    for tau in (0.0, -0.0, 5e-324 if c.ctl.dtype == np.float64 else 1e-45, 0.5 * float(eps), last,
                float(eps)):        # the closed interval: an RK4 model's last stage is at eps
        status, u = c.control(tau, a)
        assert status == OK and np.all(np.isfinite(u)) and not np.any(u == SENTINEL), tau


def test_control_stays_finite_for_the_largest_finite_a(pkg):
    """Why control has no NONFINITE_RESULT: with every a_k at +-max or the smallest denormal,
    at 1000 tau across the interval, u is finite."""
    name, c = pkg
    big = float(np.finfo(c.ctl.dtype).max)
    tiny = float(np.finfo(c.ctl.dtype).smallest_subnormal)
    n, eps = c.ctl.n, c.ctl.epsilon
    taus = [float(c.ctl.dtype(v)) for v in np.linspace(0, eps, 1000, endpoint=False)]
    for a in ([big] * n, [-big] * n, [big, -big] * (n // 2) + [big] * (n % 2), [tiny] * n):
        for tau in taus:
            status, u = c.control(tau, a)
            assert status == OK and np.all(np.isfinite(u)), (a, tau, u)


def test_control_nonfinite_input(pkg):
    name, c = pkg
    a = [0.3, -0.2, 0.1, 0.05][: c.ctl.n]
    for tau in NONFINITE:
        status, u = c.control(tau, a)
        assert status == NONFINITE_INPUT and np.all(u == SENTINEL), tau
    for bad in nonfinite_variants(a):
        status, u = c.control(0.1 * c.ctl.epsilon, bad)
        assert status == NONFINITE_INPUT and np.all(u == SENTINEL), bad


def test_control_tau_out_of_range(pkg):
    name, c = pkg
    eps = c.ctl.dtype(c.ctl.epsilon)
    a = [0.3, -0.2, 0.1, 0.05][: c.ctl.n]
    tiny = 5e-324 if c.ctl.dtype == np.float64 else 1e-45
    for tau in (-tiny, -0.1, float(np.nextafter(eps, c.ctl.dtype(1e9))), 2 * float(eps),
                1e300 if c.ctl.dtype == np.float64 else 1e38):
        status, u = c.control(tau, a)
        assert status == TAU_OUT_OF_RANGE and np.all(u == SENTINEL), tau


def test_control_bad_argument(pkg):
    name, c = pkg
    a = c.arr([0.3, -0.2, 0.1, 0.05][: c.ctl.n])
    u = np.full(c.ctl.m, SENTINEL, c.ctl.dtype)
    assert c.fn("control")(0.0, c.ctl.ffi.NULL, c.buf(u)) == BAD_ARGUMENT
    assert c.fn("control")(0.0, c.buf(a), c.ctl.ffi.NULL) == BAD_ARGUMENT
    assert np.all(u == SENTINEL)


# -- potential: OK, NONFINITE_INPUT, OUTSIDE_FREE_SPACE, NONFINITE_RESULT, BAD_ARGUMENT ------------
def test_potential_ok(pkg, refs):
    name, c = pkg
    status, P, clearance = c.potential(FREE[name])
    tol = 1e-12 if c.ctl.dtype == np.float64 else 1e-5
    assert status == OK
    assert P == pytest.approx(refs[name].potential(FREE[name]), rel=tol)
    assert clearance == pytest.approx(refs[name].clearance(FREE[name]), rel=tol) and clearance > 0


def test_potential_nonfinite_input_writes_nothing(pkg):
    name, c = pkg
    for x in nonfinite_variants(FREE[name]):
        assert c.potential(x) == (NONFINITE_INPUT, SENTINEL, SENTINEL), x


def test_potential_outside_free_space_reports_the_clearance(pkg, refs):
    name, c = pkg
    for x in (INSIDE_OBSTACLE[name], OUTSIDE_WORKSPACE[name]):
        status, _, clearance = c.potential(x)
        assert status == OUTSIDE_FREE_SPACE and clearance < 0
        assert clearance == pytest.approx(refs[name].clearance(x), rel=1e-6), x
    status, _, clearance = c.potential(ON_BOUNDARY[name])
    assert status == OUTSIDE_FREE_SPACE and clearance == 0.0


@pytest.fixture(scope="module")
def halfspace() -> tuple[generator.Design, C]:
    return build(DATA / "halfspace.toml")


def test_potential_nan_beta_is_outside_free_space(halfspace):
    """beta_2 = sqrt(x1 + 2) is NaN inside the half-space: not free, clearance NaN (a min that
    skipped the NaN would call the point free)."""
    d, c = halfspace
    x = [-2.5, 0.0, 0.0]
    assert math.isnan(d.min_beta(x))                   # the design: not free
    status, _, clearance = c.potential(x)
    assert status == OUTSIDE_FREE_SPACE and math.isnan(clearance)
    assert c.coefficients(x)[0] == OUTSIDE_FREE_SPACE
    assert c.step(x)[0] == OUTSIDE_FREE_SPACE
    status, _, _, least, done = c.simulate(x, 2)
    assert (status, done) == (OUTSIDE_FREE_SPACE, 0) and math.isnan(least)


def test_potential_nonfinite_result(overflow):
    status, P, clearance = overflow.potential(A_INF)
    assert status == NONFINITE_RESULT and P == math.inf
    assert clearance == pytest.approx(9 - 1.6 ** 2 * 2, rel=1e-14)
    assert overflow.potential(RK4_INF)[0] == OK


def test_potential_bad_argument(pkg):
    name, c = pkg
    x = c.buf(c.arr(FREE[name]))
    P, clearance = c.scalar(), c.scalar()
    null = c.ctl.ffi.NULL
    t = c.goal()
    for args in ((null, t, P, clearance), (x, null, P, clearance), (x, t, null, clearance),
                 (x, t, P, null)):
        assert c.fn("potential")(*args) == BAD_ARGUMENT
    assert P[0] == SENTINEL and clearance[0] == SENTINEL


# -- step: OK, the codes of coefficients, STEP_LEFT_FREE_SPACE, NONFINITE_RESULT (RK4), BAD_ARGUMENT
def test_step_ok(pkg, refs):
    name, c = pkg
    x = FREE[name]
    status, y, least = c.step(x)
    assert status == OK and np.all(np.isfinite(y)) and not np.array_equal(y, x)
    assert 0 < least <= c.potential(x)[2] and least <= c.potential(y)[2]
    tol = 1e-10 if c.ctl.dtype == np.float64 else 1e-4
    assert np.allclose(y, refs[name].step(x), rtol=tol, atol=tol)


@pytest.mark.parametrize("kind", ["nonfinite", "outside"])
def test_step_rejects_x_and_leaves_everything_unchanged(pkg, refs, kind):
    name, c = pkg
    if kind == "nonfinite":
        cases = [(x, NONFINITE_INPUT) for x in nonfinite_variants(FREE[name])]
    else:
        cases = [(x, OUTSIDE_FREE_SPACE) for x in
                 (INSIDE_OBSTACLE[name], OUTSIDE_WORKSPACE[name], ON_BOUNDARY[name])]
    for x, code in cases:
        status, after, least = c.step(x)
        assert status == code and least == SENTINEL, x
        assert np.array_equal(after, c.arr(x).astype(float), equal_nan=True), x


def test_step_singular(detsign):
    status, after, least = detsign.step(DETSIGN_PLANE)
    assert status == SINGULAR and np.array_equal(after, DETSIGN_PLANE) and least == SENTINEL


def test_step_nonfinite_result_from_coefficients_and_from_rk4(overflow):
    for x in (GRAD_INF, A_INF, RK4_INF):   # RK4_INF: the coefficients are OK, a substep is not
        status, after, least = overflow.step(x)
        assert status == NONFINITE_RESULT and np.array_equal(after, x) and least == SENTINEL, x


def leaving_state(ref: Reference, design: generator.Design) -> list[float]:
    """The first seeded free-space sample whose interval leaves the free space per the reference."""
    box = sampling_box(design.spec, design.symbolic)
    for x in free_samples(design.spec, design.symbolic, box, 400, seed=7)[2:]:
        if ref.step_with_clearance(x)[1] < -1e-6:
            return list(x)
    raise AssertionError("no leaving state among 400 samples")


@pytest.fixture(scope="module")
def leaving(rigid_body, rolling_disc, refs) -> dict[str, list[list[float]]]:
    """Per example: a state just outside obstacle 1's surface (rigid body) and a seeded sample,
    both leaving within one interval per the reference."""
    near = (np.array([0.0, 0.0, 1.75]) + 0.75 * (1 + 1e-6) *
            np.array([-0.7124141204476029, -0.23433354760498926, 0.0074185210312432]) /
            np.linalg.norm([-0.7124141204476029, -0.23433354760498926, 0.0074185210312432]))
    out = {"rigid_body": [list(near), leaving_state(refs["rigid_body"], rigid_body)],
           "rolling_disc": [leaving_state(refs["rolling_disc"], rolling_disc)]}
    for name, states in out.items():
        for x in states:
            assert refs[name].clearance(x) > 0 and refs[name].step_with_clearance(x)[1] < 0
    return out


def test_step_left_free_space(pkg, leaving):
    name, c = pkg
    for x in leaving[name]:
        status, after, least = c.step(x)
        assert status == STEP_LEFT_FREE_SPACE, x
        assert np.array_equal(after, c.arr(x).astype(float)) and not least > 0


def test_a_substep_into_a_nan_beta_leaves_the_free_space(halfspace):
    """From a free state near the half-space x1 <= -2 a substep lands where beta_2 is NaN: step
    reports STEP_LEFT_FREE_SPACE with a NaN clearance (not a min that skipped it), simulate
    keeps the NaN."""
    d, c = halfspace
    x = [-1.9835507766537424, 1.8697438099747066, 0.7322592892385011]
    assert d.min_beta(x) > 0
    status, after, least = c.step(x)
    assert status == STEP_LEFT_FREE_SPACE and math.isnan(least) and np.array_equal(after, x)
    status, after, traj, least, done = c.simulate(x, 3)
    assert (status, done) == (STEP_LEFT_FREE_SPACE, 0) and math.isnan(least)


def test_step_bad_argument(pkg):
    name, c = pkg
    x = c.arr(FREE[name])
    least = c.scalar()
    null = c.ctl.ffi.NULL
    assert c.fn("step")(null, c.goal(), least) == BAD_ARGUMENT and least[0] == SENTINEL
    assert c.fn("step")(c.buf(x), null, least) == BAD_ARGUMENT and least[0] == SENTINEL
    assert c.fn("step")(c.buf(x), c.goal(), null) == BAD_ARGUMENT
    assert np.array_equal(x, c.arr(FREE[name]))


# -- simulate: OK, BAD_ARGUMENT, the codes of potential at x, those of step -----------------------
def test_simulate_ok_and_zero_intervals(pkg):
    name, c = pkg
    x = FREE[name]
    status, after, traj, least, done = c.simulate(x, 3)
    assert (status, done) == (OK, 3) and np.array_equal(traj[0], c.arr(x).astype(float))
    for j in range(3):
        s, y, _ = c.step(traj[j])
        assert s == OK and np.array_equal(traj[j + 1], y)
    assert np.array_equal(after, traj[3]) and 0 < least <= c.potential(x)[2]
    status, after, traj, least, done = c.simulate(x, 0)
    assert (status, done) == (OK, 0) and np.array_equal(traj[0], after)
    assert least == c.potential(x)[2]


def test_simulate_bad_argument(pkg):
    name, c = pkg
    x = c.arr(FREE[name])
    least, done = c.scalar(), c.ctl.ffi.new(f"{c.ctl.name}_count *", -99)
    null = c.ctl.ffi.NULL
    t = c.goal()
    assert c.fn("simulate")(null, t, 3, null, least, done) == BAD_ARGUMENT and done[0] == 0
    done[0] = -99
    assert c.fn("simulate")(c.buf(x), t, 3, null, null, done) == BAD_ARGUMENT and done[0] == 0
    done[0] = -99
    assert c.fn("simulate")(c.buf(x), null, 3, null, least, done) == BAD_ARGUMENT
    assert done[0] == 0 and least[0] == SENTINEL
    xs, cell, d = c.arr(FREE[name]), c.scalar(), c.ctl.ffi.new(f"{c.ctl.name}_count *", -99)
    assert c.fn("simulate")(c.buf(xs), t, -1, null, cell, d) == BAD_ARGUMENT
    assert d[0] == 0 and cell[0] == SENTINEL and np.array_equal(xs, c.arr(FREE[name]))
    assert c.fn("simulate")(c.buf(xs), t, 2, null, cell, null) == OK   # completed may be NULL


def test_simulate_rejects_x(pkg, refs):
    name, c = pkg
    for x in nonfinite_variants(FREE[name]):
        status, after, traj, least, done = c.simulate(x, 2)
        assert (status, done, least) == (NONFINITE_INPUT, 0, SENTINEL)
        assert np.all(traj == SENTINEL)
    for x in (INSIDE_OBSTACLE[name], OUTSIDE_WORKSPACE[name], ON_BOUNDARY[name]):
        status, after, traj, least, done = c.simulate(x, 2)
        assert (status, done) == (OUTSIDE_FREE_SPACE, 0) and np.all(traj == SENTINEL)
        assert least == c.potential(x)[2] and not least > 0
        assert np.array_equal(after, c.arr(x).astype(float))


def test_simulate_singular_and_nonfinite_result(detsign, overflow):
    status, after, traj, least, done = detsign.simulate(DETSIGN_PLANE, 2)
    assert (status, done) == (SINGULAR, 0) and np.array_equal(after, DETSIGN_PLANE)
    assert np.array_equal(traj[0], DETSIGN_PLANE) and np.all(traj[1:] == SENTINEL)
    assert least == detsign.potential(DETSIGN_PLANE)[2]
    # P(x) itself is Inf: rejected before any step, nothing written but completed
    status, after, traj, least, done = overflow.simulate(A_INF, 2)
    assert (status, done, least) == (NONFINITE_RESULT, 0, SENTINEL) and np.all(traj == SENTINEL)
    # P(x) is finite, the first interval's RK4 overflows
    status, after, traj, least, done = overflow.simulate(RK4_INF, 2)
    assert (status, done) == (NONFINITE_RESULT, 0) and np.array_equal(after, RK4_INF)
    assert least == overflow.potential(RK4_INF)[2]


def test_simulate_stops_where_an_interval_leaves(pkg, leaving):
    """From a leaving state: nothing completed, x and row 0 the start, no other row written."""
    name, c = pkg
    start = leaving[name][0]
    status, after, traj, least, done = c.simulate(start, 5)
    assert (status, done) == (STEP_LEFT_FREE_SPACE, 0) and np.array_equal(traj[0], after)
    assert np.all(traj[1:] == SENTINEL) and not least > 0


def test_simulate_failure_after_completed_intervals(paper, rigid_body):
    """The rigid body from its x0 leaves the free space after some hundreds of intervals
    (README): completed > 0, the rows up to it written, x left at the failing interval's start,
    whose own step fails with the same code."""
    c = paper[("rigid_body", "double")]
    status, after, traj, least, done = c.simulate(rigid_body.spec.x0, 4000)
    assert status == STEP_LEFT_FREE_SPACE and 0 < done < 4000 and not least > 0
    assert np.array_equal(traj[done], after) and np.all(traj[done + 1:] == SENTINEL)
    assert c.potential(after)[2] > 0 and c.step(after)[0] == STEP_LEFT_FREE_SPACE
    assert c.step(traj[done - 1])[1].tolist() == after.tolist()
    rows, least2, done2, status2 = c.ctl.run(rigid_body.spec.x0, 4000)   # the bindings agree
    assert (status2, done2, least2) == (status, done, least)
    assert np.array_equal(rows, traj[:done + 1])


# -- simulate_batch: OK with a status per outcome, NONFINITE_INPUT (target), BAD_ARGUMENT --------
def _batch_call(c: C, starts: list[list[float]], intervals: int = 3, **change: Any
                ) -> tuple[int, Any]:
    """Raw `<name>_simulate_batch` with the package's constants changed by `change` and the
    outcomes pre-filled with sentinels."""
    ffi, m = c.ctl.ffi, c.ctl.manifest
    params = ffi.new(f"{c.ctl.name}_batch_params *")
    params.epsilon = change.get("epsilon", m["epsilon"])
    params.gamma = change.get("gamma", m["gamma"])
    params.substeps = change.get("substeps", m["substeps"])
    params.target = list(change.get("target", m["target"]))
    params.tolerance = change.get("tolerance", 0.1)
    for key in ("safeguard", "coefficients", "floor", "regrowth", "margin", "u_max",
                "near_boundary", "budget"):
        setattr(params, key, change.get(key, 0))     # 0: the plain controller, not read
    outcomes = ffi.new(f"{c.ctl.name}_outcome[]", max(len(starts), 1))
    for o in outcomes:
        o.status, o.completed, o.min_clearance = -99, -99, SENTINEL
    flat = c.arr([v for x in starts for v in x]) if starts else c.arr([0.0])
    status = c.fn("simulate_batch")(change.get("starts_ptr", c.buf(flat)),
                                    change.get("count", len(starts)), intervals,
                                    change.get("params", params), change.get("outcomes", outcomes))
    return status, outcomes


def _untouched(outcomes: Any) -> bool:
    return all((o.status, o.completed, o.min_clearance) == (-99, -99, SENTINEL) for o in outcomes)


def test_simulate_batch_each_outcome_has_simulate_s_status(pkg, leaving):
    """One call over free, non-finite, outside and leaving starts: OK, and each outcome's status,
    completed and clearance are simulate's from that start (NaN clearance for a non-finite one)."""
    name, c = pkg
    starts = [FREE[name], *nonfinite_variants(FREE[name]), INSIDE_OBSTACLE[name],
              OUTSIDE_WORKSPACE[name], ON_BOUNDARY[name], leaving[name][0]]
    status, outcomes = _batch_call(c, starts)
    assert status == OK
    for x, o in zip(starts, outcomes):
        want, _, _, least, done = c.simulate(x, 3)
        assert (o.status, o.completed) == (want, done), x
        if want == NONFINITE_INPUT:
            assert math.isnan(o.min_clearance)
        else:
            assert o.min_clearance == least
    assert [o.status for o in outcomes].count(OK) == 1


def test_simulate_batch_singular_and_nonfinite_result_outcomes(detsign, overflow):
    status, [o] = _batch_call(detsign, [DETSIGN_PLANE])
    assert status == OK and (o.status, o.completed) == (SINGULAR, 0)
    status, [o] = _batch_call(overflow, [RK4_INF])
    assert status == OK and (o.status, o.completed) == (NONFINITE_RESULT, 0)


def test_simulate_batch_nonfinite_target_writes_no_outcome(pkg):
    name, c = pkg
    for target in nonfinite_variants(FREE[name]):
        status, outcomes = _batch_call(c, [FREE[name]], target=target)
        assert status == NONFINITE_INPUT and _untouched(outcomes)


@pytest.mark.parametrize("change", [
    {"count": -1}, {"epsilon": 0.0}, {"epsilon": -0.5}, {"epsilon": math.nan},
    {"epsilon": math.inf}, {"gamma": 0.0}, {"gamma": math.nan}, {"tolerance": -1e-3},
    {"tolerance": math.nan}, {"substeps": 0}, {"substeps": 3}, {"substeps": -100}],
    ids=lambda change: "-".join(f"{k}={v}" for k, v in change.items()))
def test_simulate_batch_bad_argument_writes_no_outcome(pkg, change):
    name, c = pkg
    status, outcomes = _batch_call(c, [FREE[name]], **change)
    assert status == BAD_ARGUMENT and _untouched(outcomes)


@pytest.mark.parametrize("null", ["starts", "params", "outcomes"])
def test_simulate_batch_null_pointers(pkg, null):
    name, c = pkg
    key = "starts_ptr" if null == "starts" else null
    status, outcomes = _batch_call(c, [FREE[name]], **{key: c.ctl.ffi.NULL})
    assert status == BAD_ARGUMENT
    if null != "outcomes":          # with NULL outcomes, the buffer was never passed
        assert _untouched(outcomes)


def test_simulate_batch_negative_intervals(pkg):
    name, c = pkg
    status, outcomes = _batch_call(c, [FREE[name]], intervals=-1)
    assert status == BAD_ARGUMENT and _untouched(outcomes)


# -- the safe step (issue 14): every code of <name>_safe_step and <name>_coefficients_rule -------
def _safe_call(c: C, x: Any, level: int = 0, streak: int = 0, null: str = "",
               target: Any = None) -> tuple[int, np.ndarray, tuple[int, int], Any]:
    """Raw <name>_safe_step with a sentinel state (when valid: as given) and report."""
    ffi = c.ctl.ffi
    xs = c.arr(x)
    state = ffi.new(f"{c.ctl.name}_safe_state *")
    state.level, state.streak = level, streak
    report = ffi.new(f"{c.ctl.name}_safe_report *")
    report.kind, report.attempts, report.epsilon = -99, -99, SENTINEL
    args = {"x": c.buf(xs), "target": c.goal(target), "state": state, "report": report}
    args[null] = ffi.NULL if null else args.get(null)
    status = c.fn("safe_step")(args["x"], args["target"], args["state"], args["report"])
    return status, xs.astype(float), (state.level, state.streak), report


def _report_untouched(report: Any) -> bool:
    return (report.kind, report.attempts, report.epsilon) == (-99, -99, SENTINEL)


@pytest.fixture(scope="module")
def tight(rigid_body) -> C:
    """The rigid body with floor 0 and no descent: an interval that leaves is held at once."""
    spec = rigid_body.spec
    guard = dataclasses.replace(spec.safeguard, floor=0, near_boundary="hold")
    return C(generator.build(generator.design(dataclasses.replace(spec, safeguard=guard))))


def test_safe_step_ok_advances_x_and_reports(pkg):
    name, c = pkg
    status, x, state, report = _safe_call(c, FREE[name])
    assert status == OK and not np.array_equal(x, c.arr(FREE[name]))
    assert report.kind in (0, 1) and report.attempts >= 1 and report.epsilon > 0
    assert state[0] >= 0 and 0 < report.min_clearance <= c.potential(FREE[name])[2]


@pytest.mark.parametrize("where", ["nonfinite", "inside", "outside"])
def test_safe_step_refuses_x_and_writes_nothing(pkg, where):
    name, c = pkg
    cases = {"nonfinite": [(y, NONFINITE_INPUT) for y in nonfinite_variants(FREE[name])],
             "inside": [(INSIDE_OBSTACLE[name], OUTSIDE_FREE_SPACE)],
             "outside": [(OUTSIDE_WORKSPACE[name], OUTSIDE_FREE_SPACE),
                         (ON_BOUNDARY[name], OUTSIDE_FREE_SPACE)]}[where]
    for x, code in cases:
        status, after, state, report = _safe_call(c, x, 3, 1)
        assert status == code, x
        assert np.array_equal(after, c.arr(x), equal_nan=True) and state == (3, 1)
        assert _report_untouched(report)


def test_safe_step_singular_and_nonfinite_result(detsign, overflow):
    status, x, state, report = _safe_call(detsign, DETSIGN_PLANE, 2, 0)
    assert status == SINGULAR and state == (2, 0) and _report_untouched(report)
    assert np.array_equal(x, DETSIGN_PLANE)
    for y in (GRAD_INF, A_INF):
        status, x, state, report = _safe_call(overflow, y)
        assert status == NONFINITE_RESULT and np.array_equal(x, y) and _report_untouched(report)


@pytest.mark.parametrize("level, streak, null", [
    (-1, 0, ""), (11, 0, ""), (0, -1, ""), (0, 4, ""), (0, 0, "x"), (0, 0, "target"),
    (0, 0, "state"), (0, 0, "report")])
def test_safe_step_bad_argument(pkg, level, streak, null):
    """FLOOR = 10 and REGROWTH = 4 (the spec's defaults): level 11 and streak 4 are refused."""
    name, c = pkg
    guard = c.ctl.manifest["safeguard"]
    assert (guard["floor"], guard["regrowth"]) == (10, 4)
    status, x, state, report = _safe_call(c, FREE[name], level, streak, null)
    assert status == BAD_ARGUMENT and np.array_equal(x, c.arr(FREE[name]))
    if null != "state":
        assert state == (level, streak)
    if null != "report":
        assert _report_untouched(report)


def test_safe_step_no_safe_step_holds_the_state(tight, leaving):
    """Floor 0, no descent: from a state whose interval leaves, NO_SAFE_STEP, x unchanged, one
    attempt, kind 2 (held); <name>_simulate returns the same code with nothing completed."""
    for x0 in leaving["rigid_body"]:
        status, x, state, report = _safe_call(tight, x0)
        assert status == NO_SAFE_STEP and np.array_equal(x, c_arr := tight.arr(x0))
        assert (report.kind, report.attempts, state) == (2, 1, (0, 0))
        status, after, traj, least, done = tight.simulate(x0, 5)
        assert (status, done) == (NO_SAFE_STEP, 0) and np.array_equal(after, c_arr)


def test_coefficients_rule_codes(pkg, detsign):
    name, c = pkg
    a = np.full(c.ctl.n, SENTINEL, c.ctl.dtype)
    cl = c.scalar()
    for rule in (-1, 3):
        x = c.buf(c.arr(FREE[name]))
        assert c.fn("coefficients_rule")(x, c.goal(), rule, c.buf(a), cl) == BAD_ARGUMENT
    x = c.buf(c.arr(FREE[name]))
    assert c.fn("coefficients_rule")(x, c.ctl.ffi.NULL, 0, c.buf(a), cl) == BAD_ARGUMENT
    assert np.all(a == SENTINEL) and cl[0] == SENTINEL
    plane = detsign.buf(detsign.arr(DETSIGN_PLANE))
    b, cd = np.full(detsign.ctl.n, SENTINEL, detsign.ctl.dtype), detsign.scalar()
    t = detsign.goal()
    assert detsign.fn("coefficients_rule")(plane, t, 0, detsign.buf(b), cd) == SINGULAR
    assert detsign.fn("coefficients_rule")(plane, t, 1, detsign.buf(b), cd) == OK   # no LU
    assert np.all(np.isfinite(b))


@pytest.mark.parametrize("change", [
    {"safeguard": 3}, {"safeguard": -1}, {"coefficients": 2}, {"floor": -1}, {"floor": 61},
    {"regrowth": 0}, {"margin": 1.0}, {"margin": -0.1}, {"margin": math.nan}, {"u_max": -1.0},
    {"u_max": math.nan}, {"near_boundary": 2}, {"budget": 0}],
    ids=lambda change: "-".join(f"{k}={v}" for k, v in change.items()))
def test_simulate_batch_bad_safeguard_settings(pkg, change):
    name, c = pkg
    settings = {"safeguard": 1, "regrowth": 4, "floor": 10, "budget": 10 ** 6} | change
    status, outcomes = _batch_call(c, [FREE[name]], **settings)
    assert status == BAD_ARGUMENT and _untouched(outcomes)


def test_simulate_batch_work_budget_and_held_outcomes(tight, leaving):
    """A budget below one interval's worst case: WORK_BUDGET before any work; a held start:
    NO_SAFE_STEP with nothing completed."""
    x0 = leaving["rigid_body"][0]
    status, [free, held] = _batch_call(tight, [FREE["rigid_body"], x0], safeguard=1, regrowth=4,
                                       floor=0, budget=10 ** 6)
    assert status == OK and (free.status, held.status) == (OK, NO_SAFE_STEP)
    assert held.completed == 0 and held.attempts == 1
    status, [o] = _batch_call(tight, [FREE["rigid_body"]], safeguard=1, regrowth=4, floor=0,
                              budget=2 * tight.ctl.manifest["substeps"] - 1)
    assert status == OK and (o.status, o.completed, o.substeps) == (WORK_BUDGET, 0, 0)


# -- the target argument (issue 14, section 2): checked like x -----------------------------------
def test_a_nonfinite_target_is_nonfinite_input_and_writes_nothing(pkg):
    """Every entry that takes a target returns NONFINITE_INPUT for a NaN or Inf in it, its
    outputs untouched (x too)."""
    name, c = pkg
    x = FREE[name]
    for target in nonfinite_variants(FREE[name]):
        status, a = c.coefficients(x, target)
        assert status == NONFINITE_INPUT and np.all(a == SENTINEL), target
        assert c.potential(x, target) == (NONFINITE_INPUT, SENTINEL, SENTINEL)
        status, after, least = c.step(x, target)
        assert status == NONFINITE_INPUT and least == SENTINEL
        assert np.array_equal(after, c.arr(x).astype(float))
        status, after, traj, least, done = c.simulate(x, 3, target)
        assert (status, done, least) == (NONFINITE_INPUT, 0, SENTINEL)
        assert np.all(traj == SENTINEL) and np.array_equal(after, c.arr(x).astype(float))
        status, after, state, report = _safe_call(c, x, 2, 1, target=target)
        assert status == NONFINITE_INPUT and state == (2, 1) and _report_untouched(report)
        a = np.full(c.ctl.n, SENTINEL, c.ctl.dtype)
        cl = c.scalar()
        assert c.fn("coefficients_rule")(c.buf(c.arr(x)), c.goal(target), 1, c.buf(a),
                                         cl) == NONFINITE_INPUT
        assert np.all(a == SENTINEL) and cl[0] == SENTINEL
