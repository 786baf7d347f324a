"""The compiled controller (cffi bindings) against the sympy/numpy reference, how the bindings
report errors (the C status contract itself is tests/test_status.py), the GIL and thread safety,
and the build cache."""
from __future__ import annotations

import ctypes
import threading

import numpy as np
import pytest

import generator
from generator.runtime import bindings
from generator.runtime.bindings import STEP_LEFT_FREE_SPACE, ControllerError
from generator.checks.reference import Reference
from generator.symbolic.designer import free_samples, sampling_box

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
def cases(rigid_body_plain, rolling_disc_plain) -> dict[str, Case]:
    """The paper's examples with the safeguard off: simulate is the plain step's."""
    return {d.name: Case(d) for d in (rigid_body_plain, rolling_disc_plain)}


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


# -- 2. coefficients and controls ------------------------------------------------------------------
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
    taus = [0.0, eps / 7, 0.25 * eps, eps / 3, 0.5 * eps, 0.77 * eps, float(np.nextafter(eps, 0)),
            eps]
    rng = np.random.default_rng(5)
    worst = 0.0
    for x in case.points[:40]:
        a_values = [case.ref.coefficients(x), rng.normal(size=case.design.n)]
        for a in a_values:
            for tau in taus:
                worst = max(worst, rel(case.c.control(tau, a), case.ref.control(tau, a)))
    print(f"\n{case.name}: max relative control error {worst:.3g}")
    assert worst <= TOL_EXACT, worst


# -- 3. trajectories -------------------------------------------------------------------------------
def test_trajectory_from_x0_matches_the_reference(case):
    expected = case.ref.simulate(case.spec.x0, 100)
    got = case.c.simulate(case.spec.x0, intervals=100)
    assert got.x.shape == (101, case.design.n) and got.status.code == 0
    err = float(np.max(np.abs(got.x - expected)) / np.max(np.abs(expected)))
    print(f"\n{case.name}: trajectory error over 100 intervals {err:.3g}")
    assert err <= TOL_TRAJ, err
    traj, least, completed, status = case.c.run(case.spec.x0, 100)
    assert (completed, status) == (100, 0) and np.array_equal(traj, got.x) and least > 0


# -- 4. bad input (the status contract of every entry point is tests/test_status.py) -------------
def test_bindings_refuse_bad_shapes_and_counts_before_calling_c(case):
    x = np.array(case.points[0])
    with pytest.raises(ValueError):
        case.c.run(x, -1)
    with pytest.raises(ValueError):
        case.c.step(x[:-1])


@pytest.mark.parametrize("precision", ["double", "float"])
def test_a_failing_step_leaves_the_callers_array_alone(case, precision):
    ctl = case.c if precision == "double" else case.f
    x0 = case.leaving[0]
    arr = np.array(x0)
    with pytest.raises(ControllerError) as info:
        ctl.step_with_clearance(arr)
    assert info.value.status == STEP_LEFT_FREE_SPACE and np.array_equal(arr, x0)
    assert info.value.function == f"{case.name}_step"
    traj, least, completed, status = ctl.run(x0, 10)
    assert (completed, status) == (0, STEP_LEFT_FREE_SPACE) and least <= 0
    assert traj.shape == (1, case.design.n) and np.array_equal(traj[0], np.array(x0, ctl.dtype))
    result = ctl.simulate(x0, intervals=10)
    assert (result.status.code, len(result.x)) == (STEP_LEFT_FREE_SPACE, 1)
    assert np.array_equal(result.x[0], np.array(x0, ctl.dtype)) and not result.reached


# -- 5. threads ----------------------------------------------------------------------------------
THREADS = 16
GIL_INTERVALS = 100_000   # about a second of <name>_simulate: the window the watcher looks into


def watch_simulate(simulate, n: int, target) -> tuple[int, int, np.ndarray]:
    """Run simulate(x, target, intervals, trajectory, least, done) (raw addresses) on a thread for
    GIL_INTERVALS intervals from the target, while this thread watches the trajectory buffer:
    (status, watcher iterations that saw it partly written while the call ran, trajectory)."""
    x = np.array(target, dtype=float)            # a = 0 at the target: every interval is OK
    goal = np.array(target, dtype=float)
    traj = np.full((GIL_INTERVALS + 1, n), np.nan)
    cells = np.zeros(2)                          # least (a double) and done (a long)
    started, returned = threading.Event(), threading.Event()
    result: list[int] = []

    def call() -> None:
        started.set()
        result.append(simulate(x.ctypes.data, goal.ctypes.data, GIL_INTERVALS, traj.ctypes.data,
                               cells.ctypes.data, cells.ctypes.data + 8))
        returned.set()

    worker = threading.Thread(target=call)
    partial = 0
    worker.start()
    started.wait()
    while not returned.is_set():
        if not np.isnan(traj[1, 0]) and np.isnan(traj[-1, 0]) and not returned.is_set():
            partial += 1          # Python ran while the C call was half-way
    worker.join()
    return result[0], partial, traj


def test_c_calls_release_the_gil(cases):
    """cffi's API mode wraps every C call in Py_BEGIN/END_ALLOW_THREADS (cffi docs: "C function
    calls are done with the GIL released"; the generated wrapper has the macros). Proof without a
    clock: a Python thread watches the trajectory buffer that one long <name>_simulate call
    fills. Were the GIL held, no Python would run until the call returned and the watcher could
    only see the buffer untouched or complete; it must see it partly written while the call runs.
    The control: the same call through ctypes.PyDLL, which holds the GIL, is never seen half-way."""
    case = cases["rolling_disc"]
    ctl = case.c
    so = next((ctl.package.parent / "build").glob("*.so"))

    def via_cffi(x, target, intervals, traj, least, done):
        cast = ctl.ffi.cast
        return ctl.lib.rolling_disc_simulate(cast("rolling_disc_real *", x),
                                             cast("rolling_disc_real *", target), intervals,
                                             cast("rolling_disc_real *", traj),
                                             cast("rolling_disc_real *", least),
                                             cast("rolling_disc_count *", done))

    status, partial, traj = watch_simulate(via_cffi, ctl.n, case.spec.target)
    assert status == 0 and not np.isnan(traj).any()
    print(f"\nwatcher iterations while simulate was half-way: {partial} (cffi)", end="")
    assert partial > 0, "no Python bytecode ran during the C call: the GIL was held"
    held = ctypes.PyDLL(str(so)).rolling_disc_simulate
    held.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p,
                     ctypes.c_void_p, ctypes.c_void_p]
    status, partial, traj = watch_simulate(held, ctl.n, case.spec.target)
    print(f", {partial} (ctypes.PyDLL, GIL held)")
    assert status == 0 and not np.isnan(traj).any() and partial == 0


@pytest.mark.parametrize("precision", ["double", "float"])
def test_concurrent_steps_equal_serial_steps(case, precision):
    """THREADS threads, held at a barrier so that they really overlap, each stepping its own
    states; every result equals the serial one bit for bit (re-entrant C, no shared state)."""
    ctl = case.c if precision == "double" else case.f
    states = list(case.points) * 2
    serial = [ctl.step_with_clearance(x) for x in states]
    barrier = threading.Barrier(THREADS)
    parallel: list = [None] * len(states)

    def work(k: int) -> None:
        barrier.wait()
        for i in range(k, len(states), THREADS):
            parallel[i] = ctl.step_with_clearance(states[i])

    threads = [threading.Thread(target=work, args=(k,)) for k in range(THREADS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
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


# -- 7. simulate_batch's arguments ----------------------------------------------------------------
@pytest.mark.parametrize("precision", ["double", "float"])
def test_simulate_batch_refuses_a_target_outside_the_free_space(case, precision):
    """A finite target far outside (1e200 in double, 1e30 in float: finite, but its squared
    distance overflows) used to give status OK with distance = inf. The target must be a point
    where P is defined (in the free space): else BAD_ARGUMENT and no outcome."""
    ctl = case.c if precision == "double" else case.f
    x, n = case.points[0], case.design.n
    good = ctl.simulate_batch([x], 2)
    assert good["status"][0] == 0 and np.isfinite(good["distance"][0])
    expected = np.linalg.norm(np.array(good["x"][0], float) - case.spec.target)
    assert abs(good["distance"][0] - expected) <= 1e-5 * max(expected, 1.0)
    huge = 1e200 if precision == "double" else 1e30
    for target in ([huge] * n, [0.0] * (n - 1) + [huge], [0.0] * (n - 1) + [-huge],
                   list(case.spec.x0[:-1]) + [50.0]):         # outside the workspace
        with pytest.raises(ControllerError) as info:
            ctl.simulate_batch([x], 2, target=target)
        assert info.value.status == bindings.BAD_ARGUMENT, target


def test_simulate_batch_refuses_a_target_of_the_wrong_length(case):
    x, n = case.points[0], case.design.n
    for target in (list(case.spec.target)[:-1], list(case.spec.target) + [0.0], []):
        with pytest.raises(ValueError, match=f"target must have {n} entries"):
            case.c.simulate_batch([x], 2, target=target)


@pytest.mark.parametrize("what", ["starts", "target"])
def test_simulate_batch_refuses_complex_input(case, what):
    """Complex values were cast to real with a ComplexWarning (the imaginary part dropped)."""
    import warnings

    x, target = np.array(case.points[0]), np.array(case.spec.target, float)
    if what == "starts":
        x = x + np.eye(len(x))[0] * 1j
    else:
        target = target + np.eye(len(x))[0] * 1j
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=f"{what} must be real"):
            case.c.simulate_batch([x], 2, target=target)
        with pytest.raises(ValueError, match="must be real"):
            case.c.step(case.points[0] + 1j)


def test_simulate_batch_refuses_starts_that_are_not_rows_of_n(case):
    n = case.design.n
    with pytest.raises(ValueError, match=f"starts must have {n} columns"):
        case.c.simulate_batch(np.zeros((2, n + 1)), 2)
    with pytest.raises(ValueError, match=f"starts must have {n} columns"):
        case.c.simulate_batch(np.zeros(2 * n), 2)
