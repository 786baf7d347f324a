"""The reference's safe-step rule (issue 14) against closed forms, not against itself.

The plane: x' = u (fully actuated, F = I), P = |x|^2, a disc obstacle of radius 1 at (2, 0).
An interval with lambda = eps gamma moves x along the segment to (1 - 2 lambda) x, its k-th
substep state is (1 - 2 lambda k / N) x (RK4 is exact for a constant velocity), so the accepted
lambda, the end state, the attempts and the held case all follow from that formula alone.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import generator
from generator.checks.reference import (P_ROUNDOFF, Reference, SafeState, Settings, safe_step)
from generator.spec.reader import Safeguard, Spec

ROOT = Path(__file__).resolve().parents[1]
PLANE = """
name = "plane"
[system]
states = ["x1", "x2"]
fields = [["1", "0"], ["0", "1"]]
[brackets]
S1 = [1, 2]
S2 = []
S3 = []
[navigation]
target = [0, 0]
workspace = "100 - x1**2 - x2**2"
obstacles = ["(x1 - 2)**2 + x2**2 - 1"]
potential = "x1**2 + x2**2"
[control]
epsilon = {eps}
gamma = {gamma}
substeps = 10
[simulation]
x0 = [4, 0.1]
"""


def plane(tmp_path: Path, eps: float = 0.5, gamma: float = 0.5) -> Reference:
    path = tmp_path / f"plane_{eps}_{gamma}.toml"
    path.write_text(PLANE.format(eps=eps, gamma=gamma))
    s: Spec = generator.load_spec(path)
    return Reference.from_values(s, s.S1, s.S2, s.S3, (), (), s.epsilon, s.gamma, s.substeps)


def clearance(y: np.ndarray) -> float:
    return min(100 - y @ y, (y[0] - 2) ** 2 + y[1] ** 2 - 1)


def expected_lambda(x: np.ndarray, lam: float, floor_lam: float, margin: float,
                    N: int = 10) -> tuple[float | None, int]:
    """The first lambda, halving from lam, whose segment is safe; None past the floor."""
    attempts = 0
    while lam >= floor_lam:
        attempts += 1
        states = [(1 - 2 * lam * k / N) * x for k in range(1, N + 1)]
        least = min(clearance(y) for y in states)
        if least > 0 and least >= margin * clearance(x) and abs(1 - 2 * lam) <= 1:
            return lam, attempts
        lam /= 2
    return None, attempts


@pytest.mark.parametrize("mode", ["eps", "gain"])
@pytest.mark.parametrize("margin", [0.0, 0.1, 0.5])
@pytest.mark.parametrize("start", [(4.0, 0.1), (3.3, -0.4), (-3.0, 3.0), (2.0, 1.2)])
def test_accepted_interval_is_the_closed_form(tmp_path: Path, mode: str, margin: float,
                                              start: tuple[float, float]) -> None:
    ref = plane(tmp_path)
    x = np.array(start)
    lam, attempts = expected_lambda(x, 0.25, 0.25 * 2.0 ** -Safeguard().floor, margin)
    assert lam is not None
    r = safe_step(ref, x, SafeState(0.25), Safeguard(mode=mode, margin=margin))
    assert r.decision == "accepted" and r.attempts == attempts
    np.testing.assert_allclose(r.x, (1 - 2 * lam) * x, rtol=0, atol=1e-13)
    assert math.isclose(r.epsilon * r.gamma, lam, rel_tol=1e-15)
    # eps mode shortens the interval at gamma = 0.5, gain mode keeps eps = 0.5
    assert (r.gamma if mode == "eps" else r.epsilon) == 0.5
    assert r.state == SafeState(0.25 if attempts == 1 else lam, 1)


def test_a_start_needing_the_margin_takes_more_attempts(tmp_path: Path) -> None:
    """(4, 0.1) heads into the obstacle: lambda 1/4 ends inside it, 1/8 ends 0.0056 from it
    (accepted without margin), 1/16 at 1.26 (the first with 10 % of the start's 3.01)."""
    ref = plane(tmp_path)
    x = np.array([4.0, 0.1])
    assert safe_step(ref, x, SafeState(0.25), Safeguard()).attempts == 2
    r = safe_step(ref, x, SafeState(0.25), Safeguard(margin=0.1))
    assert r.attempts == 3
    np.testing.assert_allclose(r.x, [3.5, 0.0875], atol=1e-13)


def test_an_increase_of_P_is_rejected(tmp_path: Path) -> None:
    """eps 1, gamma 1.5: lambda 1.5 overshoots to -2 x (P x4, path clear of the obstacle),
    0.75 ends at -x/2."""
    ref = plane(tmp_path, eps=1.0, gamma=1.5)
    x = np.array([-3.0, 3.0])
    r = safe_step(ref, x, SafeState(1.5), Safeguard())
    assert r.decision == "accepted" and r.attempts == 2
    np.testing.assert_allclose(r.x, -0.5 * x, atol=1e-13)


def test_the_round_off_allowance_admits_an_unchanged_P(tmp_path: Path) -> None:
    """lambda = 1 maps x to -x: P equal up to round-off, accepted."""
    ref = plane(tmp_path, eps=1.0, gamma=1.0)
    x = np.array([-3.0, 3.0])
    r = safe_step(ref, x, SafeState(1.0), Safeguard())
    assert r.decision == "accepted" and r.attempts == 1
    assert abs(ref.potential(r.x) - ref.potential(x)) <= P_ROUNDOFF * ref.potential(x)


@pytest.mark.parametrize("near, per_lambda", [("hold", 1), ("s1", 2)])
def test_held_at_the_floor(tmp_path: Path, near: str, per_lambda: int) -> None:
    """From 0.001 outside the obstacle, heading into it, no lambda >= 1/4 2^-4 is safe: the
    state holds after floor + 1 attempts (and as many of the S1 descent, which on the plane is
    the same segment) and lambda stays at the floor."""
    ref = plane(tmp_path)
    x = np.array([3.001, 0.0])
    guard = Safeguard(floor=4, near_boundary=near)
    assert expected_lambda(x, 0.25, 0.25 / 16, 0.0) == (None, 5)
    r = safe_step(ref, x, SafeState(0.25, 3), guard)
    assert r.decision == "held" and r.attempts == 5 * per_lambda
    assert np.array_equal(r.x, x) and r.state == SafeState(0.25 / 16, 0)
    again = safe_step(ref, x, r.state, guard)
    assert again.decision == "held" and again.attempts == 1 + 5 * (per_lambda - 1)


def test_regrowth_doubles_after_a_streak_and_never_exceeds_the_spec(tmp_path: Path) -> None:
    """Far from the obstacle every lambda <= 1/4 is safe: from 1/16, regrowth 3, lambda is
    1/16 for 3 intervals, 1/8 for 3, then 1/4 for ever."""
    ref = plane(tmp_path)
    x, state = np.array([-3.0, 3.0]), SafeState(0.25 / 4)
    lams = []
    for _ in range(10):
        lams.append(state.lam)
        r = safe_step(ref, x, state, Safeguard(regrowth=3))
        assert r.decision == "accepted" and r.attempts == 1
        np.testing.assert_allclose(r.x, (1 - 2 * state.lam) * x, atol=1e-13)
        x, state = r.x, r.state
    assert lams == [1 / 16] * 3 + [1 / 8] * 3 + [1 / 4] * 4


@pytest.mark.parametrize("mode", ["eps", "gain"])
@pytest.mark.parametrize("u_max,halvings", [(10.0, 0), (4.0, 0), (3.9, 1), (1.5, 2), (0.9, 3)])
def test_u_max_halves_the_gain(tmp_path: Path, mode: str, u_max: float, halvings: int) -> None:
    """u = a = -2 gamma x, so max |u_i| = 2 gamma max |x_i| = 4 at (-4, 1), gamma 1/2 (far from
    the obstacle: the first attempt is safe)."""
    ref = plane(tmp_path)
    x = np.array([-4.0, 1.0])
    r = safe_step(ref, x, SafeState(0.25), Safeguard(mode=mode, u_max=u_max))
    assert r.halvings == halvings and r.doublings == 0 and r.attempts == 1
    assert r.gamma == 0.5 * 2.0 ** -halvings and r.epsilon == 0.5
    assert 2 * r.gamma * 4 <= u_max
    assert r.state == SafeState(0.25, 1)


@pytest.mark.parametrize("u_max, eps, halvings", [(4.0, 0.125, 0), (2.0, 0.25, 0), (1.5, 0.5, 0),
                                                  (0.9, 0.5, 1)])
def test_u_max_lengthens_a_short_interval_first(tmp_path: Path, u_max: float, eps: float,
                                                halvings: int) -> None:
    """Mode eps at lambda 1/16: eps 1/8, gamma 1/2, max |u_i| = 2 gamma 4 = 4. Over u_max, eps
    doubles at constant lambda (gamma halves with it) up to the spec's 1/2, then gamma halves:
    the interval keeps lambda = 1/16 (end (1 - 2 lambda) x) unless the gain must shrink."""
    ref = plane(tmp_path)
    x = np.array([-4.0, 1.0])
    r = safe_step(ref, x, SafeState(0.0625), Safeguard(u_max=u_max))
    assert r.decision == "accepted" and r.attempts == 1
    assert r.epsilon == eps and r.doublings == round(math.log2(eps / 0.125))
    assert r.halvings == halvings and r.gamma == 0.0625 / eps * 2.0 ** -halvings
    assert 2 * r.gamma * 4 <= u_max
    np.testing.assert_allclose(r.x, (1 - 2 * r.epsilon * r.gamma) * x, atol=1e-13)


def test_u_max_below_the_floor_holds(tmp_path: Path) -> None:
    ref = plane(tmp_path)
    x = np.array([-4.0, 1.0])
    r = safe_step(ref, x, SafeState(0.25), Safeguard(u_max=4 / 2 ** 5, floor=4))
    assert r.decision == "held" and r.attempts == 0 and np.array_equal(r.x, x)


HEISENBERG = """
name = "heisenberg"
[system]
states = ["x1", "x2", "x3"]
fields = [["1", "0", "-x2"], ["0", "1", "x1"]]
[brackets]
S1 = [1, 2]
S2 = [{ pair = [1, 2], K = 1 }]
S3 = []
[navigation]
target = [0, 0, 1]
workspace = "100 - x1**2 - x2**2 - x3**2"
obstacles = ["(x1 - 4.5)**2 + x2**2 + x3**2 - 1"]
potential = "x1**2 + x2**2 + (x3 - 1)**2"
[control]
epsilon = 0.5
gamma = 0.5
substeps = 20
[simulation]
x0 = [3.2, 0, 0]
"""


@pytest.mark.parametrize("mode", ["eps", "gain"])
def test_s1_descent_near_a_boundary_is_the_closed_form(tmp_path: Path, mode: str) -> None:
    """The Heisenberg system x' = (u1, u2, x1 u2 - x2 u1) with a margin of 99 %: the oscillating
    intervals (S2 bracket) cannot keep it, the S1 descent u = -gamma (f_i . grad P) is constant,
    so x(t) = x + t (u1, u2, x1 u2 - x2 u1) exactly; the first lambda whose segment stays clear
    of the obstacle at (4.5, 0, 0) and lowers P is applied."""
    path = tmp_path / "heisenberg.toml"
    path.write_text(HEISENBERG)
    s = generator.load_spec(path)
    ref = Reference.from_values(s, s.S1, s.S2, s.S3, (1,), (), 0.5, 0.5, 20)
    x = np.array([3.2, 0.0, 0.0])
    grad = np.array([2 * x[0], 2 * x[1], 2 * (x[2] - 1)])
    g = np.array([grad[0] - x[1] * grad[2], grad[1] + x[0] * grad[2]])      # f_i . grad P
    c0 = (x[0] - 4.5) ** 2 + x[1] ** 2 + x[2] ** 2 - 1

    def end(lam: float, frac: float = 1.0) -> np.ndarray:
        u = -g                         # u = -gamma g over eps = lam / gamma: t u = -lam g
        return x + frac * lam * np.array([u[0], u[1], x[0] * u[1] - x[1] * u[0]])

    def safe(lam: float) -> bool:
        ys = [end(lam, k / 20) for k in range(1, 21)]
        least = min((y[0] - 4.5) ** 2 + y[1] ** 2 + y[2] ** 2 - 1 for y in ys)
        P = lambda y: y[0] ** 2 + y[1] ** 2 + (y[2] - 1) ** 2   # noqa: E731
        return least >= 0.99 * c0 and P(end(lam)) < P(x)

    lam = next(0.25 * 2.0 ** -j for j in range(5) if safe(0.25 * 2.0 ** -j))
    r = safe_step(ref, x, SafeState(0.25), Safeguard(mode=mode, floor=4, margin=0.99))
    held = safe_step(ref, x, SafeState(0.25), Safeguard(mode=mode, floor=4, margin=0.99,
                                                        near_boundary="hold"))
    assert held.decision == "held" and held.attempts == 5
    assert r.decision == "descent" and r.attempts == 5 + round(math.log2(0.25 / lam)) + 1
    np.testing.assert_allclose(r.x, end(lam), rtol=0, atol=1e-12)
    assert r.state == SafeState(0.25 / 16, 0)
    assert math.isclose(r.epsilon * r.gamma, lam, rel_tol=1e-15)


def test_unknown_mode_and_rule_are_refused(tmp_path: Path) -> None:
    ref = plane(tmp_path)
    with pytest.raises(ValueError, match="mode"):
        safe_step(ref, np.array([-3.0, 3.0]), SafeState(0.25), Safeguard(mode="off"))
    with pytest.raises(ValueError, match="rule"):
        ref.coefficients(np.array([-3.0, 3.0]), rule="pseudo")
    for bad in (SafeState(0.5), SafeState(0.25 / 32), SafeState(0.25, -1)):
        with pytest.raises(ValueError, match="lambda"):
            safe_step(ref, np.array([-3.0, 3.0]), bad, Safeguard(floor=4))


# -- the rigid body: properties of the interval map the rule relies on --------------------------
@pytest.fixture(scope="module")
def rigid() -> Reference:
    return Reference(generator.design(generator.load_spec(ROOT / "examples" / "rigid_body.toml")))


def test_one_interval_depends_on_eps_gamma_only(rigid: Reference) -> None:
    """Time rescaling of a driftless system: (eps, gamma) and (eps / 4, 4 gamma) give the same
    interval, so the modes `eps` and `gain` differ only in the time an interval takes."""
    x = np.array([0.3, -1.2, -2.5])
    for lam in (0.25, 0.25 / 8, 0.25 / 64):
        a, ca = rigid.interval(x, lam / 0.5, 0.5)
        b, cb = rigid.interval(x, 0.5, lam / 0.5)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        assert math.isclose(ca, cb, rel_tol=1e-12)


def test_transpose_coefficients_average_to_minus_gamma_F_FT_grad_P(rigid: Reference) -> None:
    """With a = -gamma F^T grad P the averaged velocity is F a = -gamma F F^T grad P: the mean
    velocity over an interval approaches it as eps shrinks (the one-step property)."""
    for x in (np.array([0.3, -1.2, -2.5]), np.array([-1.0, 1.5, 0.4])):
        F, g = rigid.fmatrix(x), rigid.grad_P(x)
        expected = -0.5 * F @ F.T @ g
        assert np.linalg.norm(expected + 0.5 * g) > 0.1 * np.linalg.norm(expected)  # not F^-1
        errors, off = [], 0.0
        for eps in (0.01, 0.001):
            end, _ = rigid.interval(x, eps, 0.5, "transpose")
            velocity = (end - x) / eps
            errors.append(np.linalg.norm(velocity - expected) / np.linalg.norm(expected))
            off = np.linalg.norm(velocity + 0.5 * g) / np.linalg.norm(expected)   # eq. a's field
        assert errors[1] < 0.05 and errors[1] < 0.7 * errors[0] and off > 10 * errors[1]


def test_plain_step_unchanged(rigid: Reference) -> None:
    """interval() at the design's eps and gamma is the plain step, bit for bit."""
    x = np.array([0.3, -1.2, -2.5])
    end, least = rigid.interval(x, rigid.epsilon, rigid.gamma)
    assert np.array_equal(end, rigid.step(x)) and least == rigid.step_with_clearance(x)[1]
    assert Settings.of(rigid.settings).gamma == 0.5
