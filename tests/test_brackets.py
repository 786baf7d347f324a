"""The automatic choice of S1, S2, S3 (generator/symbolic/brackets.py)."""
from __future__ import annotations

import time
import tomllib
import types

import casadi as ca
import numpy as np
import pytest

import generator
from generator.spec import expressions
from generator.symbolic import designer as symbolic
from generator.symbolic.brackets import (SINGULAR, BracketError, Choice, candidates, choose,
                                         given_sets)
from generator.symbolic.columns import index_sets
from generator.symbolic.lie import bracket, fmatrix

from conftest import EXAMPLES

NEW_SPECS = {
    "kinematic_car": ((1, 2), ((1, 2),), ((1, 2, 1),)),
    "chained_form": ((1, 2), ((1, 2),), ((1, 2, 1),)),
    "nilpotent_235": ((1, 2), ((1, 2),), ((1, 2, 1), (1, 2, 2))),
}


# -- helpers --------------------------------------------------------------------------------
def from_spec(name: str, samples: int = 2000):
    """Fields, state and free-space samples of ``examples/<name>.toml``, as design() has them."""
    spec = generator.load_spec(EXAMPLES / f"{name}.toml")
    x = ca.SX.sym("x", spec.n)
    env = dict(spec.parameters) | {s: x[i] for i, s in enumerate(spec.states)}

    def sx(text: str) -> ca.SX:
        return ca.SX(expressions.evaluate(expressions.parse(text), env, symbolic.CASADI))

    fields = [ca.vertcat(*[sx(e) for e in f]) for f in spec.fields]
    betas = types.SimpleNamespace(
        betas_fun=ca.Function("betas", [x], [ca.vertcat(*[sx(b) for b in spec.betas])]))
    box = symbolic.sampling_box(spec, betas)
    return spec, fields, x, symbolic.free_samples(spec, betas, box, samples)


def system(*rows: tuple[str, ...], n: int):
    """Fields from expression strings over x1..xn."""
    x = ca.SX.sym("x", n)
    env = {f"x{i + 1}": x[i] for i in range(n)}
    fields = [ca.vertcat(*[ca.SX(expressions.evaluate(expressions.parse(e), env, symbolic.CASADI))
                           for e in row]) for row in rows]
    return fields, x


def box(n: int, lo: float = -1.0, hi: float = 1.0, count: int = 2000, seed: int = 0,
        **fixed: tuple[float, float]) -> np.ndarray:
    """Uniform points in a box; ``x2=(0.1, 1)`` narrows one coordinate."""
    bounds = np.array([[lo, hi]] * n, dtype=float)
    for name, (a, b) in fixed.items():
        bounds[int(name[1:]) - 1] = (a, b)
    rng = np.random.default_rng(seed)
    return bounds[:, 0] + (bounds[:, 1] - bounds[:, 0]) * rng.random((count, n))


def sigma(fields, x, choice: Choice, points: np.ndarray) -> np.ndarray:
    """Singular values of F at every point, computed independently of the search."""
    F = ca.Function("F", [x], [fmatrix(fields, x, index_sets(choice.S1, choice.S2, choice.S3))])
    n = points.shape[1]
    values = np.array(F.map(len(points))(points.T), dtype=float)
    return np.linalg.svd(values.reshape(n, len(points), n).transpose(1, 0, 2), compute_uv=False)


def spans(fields, x, choice: Choice, points: np.ndarray) -> None:
    s = sigma(fields, x, choice, points)
    assert len(choice.S1) + len(choice.S2) + len(choice.S3) == points.shape[1]
    assert np.all(s[:, -1] > SINGULAR * s[:, 0])
    assert choice.min_singular_value == pytest.approx(s[:, -1].min(), rel=1e-9)
    assert choice.alpha == pytest.approx(1.0 / s[:, -1].min(), rel=1e-9)


# -- the paper's examples and the new specs -------------------------------------------------
def test_rigid_body_choice(rigid_body):
    spec, fields, x, points = from_spec("rigid_body")
    choice = choose(fields, x, points, spec.n)
    assert (choice.S1, choice.S2, choice.S3) == ((1, 2), (), ((1, 2, 1),))
    spans(fields, x, choice, points)
    # the same points as the design's rank check, so the same alpha
    assert choice.alpha == pytest.approx(rigid_body.rank.alpha, rel=1e-9)


def test_rolling_disc_choice(rolling_disc):
    spec, fields, x, points = from_spec("rolling_disc")
    choice = choose(fields, x, points, spec.n)
    assert (choice.S1, choice.S2, choice.S3) == ((1, 2), ((1, 2),), ((1, 2, 2),))
    spans(fields, x, choice, points)
    assert choice.alpha == pytest.approx(rolling_disc.rank.alpha, rel=1e-9)
    # [[f1, f2], f1] = 0, so the paper's set is the only one of its order profile
    assert [i for k, i, _ in candidates(fields, x)] == [(1,), (2,), (1, 2), (1, 2, 2)]


def test_rolling_disc_needs_no_second_order_three_bracket():
    """The disc needs one order-3 bracket and no more: with none allowed it is refused."""
    spec, fields, x, points = from_spec("rolling_disc")
    with pytest.raises(BracketError) as err:
        choose(fields, x, points, spec.n, given=(None, None, ()))
    assert err.value.rank == 3


@pytest.mark.parametrize("name", sorted(NEW_SPECS))
def test_new_specs(name):
    doc = tomllib.loads((EXAMPLES / f"{name}.toml").read_text())
    assert "brackets" not in doc                  # they exercise the automatic choice
    spec, fields, x, points = from_spec(name)
    start = time.perf_counter()
    choice = choose(fields, x, points, spec.n)
    assert time.perf_counter() - start < 5
    assert (choice.S1, choice.S2, choice.S3) == NEW_SPECS[name]
    assert choice.note == ""
    spans(fields, x, choice, points)


def test_kinematic_car_brackets_closed_form():
    spec, fields, x, points = from_spec("kinematic_car", samples=50)
    L = spec.parameters["L"]
    cols = {i: ca.Function("c", [x], [c]) for k, i, c in candidates(fields, x)}
    for p in points:
        theta, phi = p[2], p[3]
        sec2 = 1.0 / np.cos(phi) ** 2
        np.testing.assert_allclose(np.array(cols[(1, 2)](p)).ravel(), [0, 0, -sec2 / L, 0],
                                   atol=1e-12)
        np.testing.assert_allclose(np.array(cols[(1, 2, 1)](p)).ravel(),
                                   [np.sin(theta) * sec2 / L, -np.cos(theta) * sec2 / L, 0, 0],
                                   atol=1e-12)
        assert abs(p[3]) < np.pi / 2


def test_nilpotent_235_growth_vector():
    """Ranks 2, 3, 5 of the fields and brackets up to orders 1, 2, 3: the (2,3,5) system."""
    spec, fields, x, points = from_spec("nilpotent_235", samples=50)
    order = {"S1": 1, "S2": 2, "S3": 3}
    cands = candidates(fields, x)
    for top, rank in ((1, 2), (2, 3), (3, 5)):
        cols = [c for k, _, c in cands if order[k] <= top]
        fun = ca.Function("F", [x], [ca.horzcat(*cols)])
        assert all(np.linalg.matrix_rank(np.array(fun(p))) == rank for p in points)


# -- preferences ----------------------------------------------------------------------------
def test_lower_order_wins_over_better_conditioning():
    """{f1, f2, [f1, f2]} spans (badly conditioned); {f1, f2, [[f1, f2], f2]} spans better."""
    fields, x = system(("1", "0", "0"), ("0", "1", "x1*x2"), n=3)    # [f1, f2] = x2 e3
    points = box(3, x2=(0.05, 1.0))
    choice = choose(fields, x, points, 3)
    assert (choice.S1, choice.S2, choice.S3) == ((1, 2), ((1, 2),), ())
    spans(fields, x, choice, points)
    third = choose(fields, x, points, 3, given=(None, (), None))
    assert third.S3 == ((1, 2, 2),)
    assert third.alpha < choice.alpha / 5


def test_better_conditioned_set_of_the_same_profile_wins():
    """[[f1, f2], f1] = -e3 and [[f1, f2], f2] = -3 e3: the second conditions F better."""
    fields, x = system(("1", "0", "0"), ("0", "1", "x1**2/2 + 3*x1*x2"), n=3)
    points = box(3)
    choice = choose(fields, x, points, 3)
    assert (choice.S1, choice.S2, choice.S3) == ((1, 2), (), ((1, 2, 2),))
    assert choice.combinations >= 2
    spans(fields, x, choice, points)
    first = choose(fields, x, points, 3, given=((1, 2), (), ((1, 2, 1),)))
    assert first.alpha > choice.alpha


def test_sign_change_of_det_refuses_a_set():
    """det(f1, f2, [f1, f2]) = 2 (x1 + x2) for the rigid body: zero on a plane no sample hits."""
    spec, fields, x, _ = from_spec("rigid_body")
    points = box(3, -3.0, 3.0)                 # without x0 = (0, 0, -3), where it vanishes
    choice = choose(fields, x, points, 3)
    assert choice.S2 == () and choice.S3 == ((1, 2, 1),)
    with pytest.raises(BracketError) as err:
        choose(fields, x, points, 3, given=(None, None, ()))
    assert err.value.rank == 2
    assert "changes sign" in str(err.value)
    assert abs(err.value.point[0] + err.value.point[1]) < 1e-9     # on the plane x1 + x2 = 0


def test_given_sets_of_a_spec():
    assert given_sets(generator.load_spec(EXAMPLES / "rigid_body.toml")) == \
        ((1, 2), (), ((1, 2, 1),))
    assert given_sets(generator.load_spec(EXAMPLES / "kinematic_car.toml")) == (None,) * 3


# -- given sets -----------------------------------------------------------------------------
def test_given_sets_are_kept():
    spec, fields, x, points = from_spec("rolling_disc")
    only_s1 = choose(fields, x, points, 4, given=((2, 1), None, None))
    assert (only_s1.S1, only_s1.S2, only_s1.S3) == ((2, 1), ((1, 2),), ((1, 2, 2),))
    only_s3 = choose(fields, x, points, 4, given=(None, None, ((1, 2, 2),)))
    assert (only_s3.S1, only_s3.S2) == ((1, 2), ((1, 2),))
    flipped = choose(fields, x, points, 4, given=(None, ((2, 1),), None))
    assert flipped.S2 == ((2, 1),) and flipped.S3 == ((1, 2, 2),)
    full = choose(fields, x, points, 4, given=((1, 2), ((1, 2),), ((1, 2, 2),)))
    assert full.combinations == 1
    # the worse-conditioned of two sets is kept when it is given
    fields, x = system(("1", "0", "0"), ("0", "1", "x1**2/2 + 3*x1*x2"), n=3)
    kept = choose(fields, x, box(3), 3, given=(None, None, ((1, 2, 1),)))
    assert (kept.S1, kept.S2, kept.S3) == ((1, 2), (), ((1, 2, 1),))


def test_given_sets_that_cannot_span_are_refused():
    spec, fields, x, points = from_spec("chained_form")
    with pytest.raises(BracketError) as err:               # [[f1, f2], f2] = 0
        choose(fields, x, points, 4, given=(None, (), None))
    assert err.value.rank == 3 and "given S2 = []" in str(err.value)
    with pytest.raises(BracketError):
        choose(fields, x, points, 4, given=((1, 2), ((1, 2),), ((1, 2, 2),)))
    with pytest.raises(ValueError):
        choose(fields, x, points, 4, given=((1, 2, 3), None, None))
    with pytest.raises(ValueError):
        choose(fields, x, points, 4, given=((1, 2), ((1, 2),), ((1, 2, 1), (1, 2, 1))))


# -- refusals -------------------------------------------------------------------------------
def test_chained_form_in_r5_needs_order_four():
    fields, x = system(("1", "0", "x2", "x3", "x4"), ("0", "1", "0", "0", "0"), n=5)
    points = box(5)
    with pytest.raises(BracketError) as err:
        choose(fields, x, points, 5)
    message = str(err.value)
    assert err.value.rank == 4 and "\n" not in message
    assert message.startswith("no fields and brackets of order <= 3 span R^5: rank 4 at x = [")
    assert "order 4 or more" in message
    assert len(err.value.point) == 5
    assert any(np.allclose(err.value.point, p) for p in points)


def test_rank_lost_on_a_region_is_refused():
    """f2 = e2 + ((x1 + |x1|)/2)^4 e3: every bracket vanishes where x1 < 0."""
    fields, x = system(("1", "0", "0"), ("0", "1", "(x1 + abs(x1))**4/16"), n=3)
    with pytest.raises(BracketError) as err:
        choose(fields, x, box(3), 3)
    assert err.value.rank == 2 and err.value.point[0] < 0


def test_no_single_set_spans_everywhere():
    """f3 spans e3 only where x1 > 0, [f1, f2] only where x1 < 0: together they span."""
    fields, x = system(("1", "0", "0"), ("0", "1", "(x1 - abs(x1))**2/4"),
                       ("0", "0", "(x1 + abs(x1))/2"), n=3)
    with pytest.raises(BracketError) as err:
        choose(fields, x, box(3), 3)
    assert err.value.rank == 2
    assert str(err.value).startswith("no single set of 3 fields and brackets")


# -- candidates -----------------------------------------------------------------------------
def test_duplicates_up_to_sign_and_zeros_are_skipped():
    # rigid body: [[f1, f2], f2] = [[f1, f2], f1] = (0, 0, -2)
    spec, fields, x, _ = from_spec("rigid_body")
    assert [i for _, i, _ in candidates(fields, x)] == [(1,), (2,), (1, 2), (1, 2, 1)]
    # x3' = -x1^2 u2 - x2^2 u1: [[f1, f2], f2] = -[[f1, f2], f1]
    fields, x = system(("1", "0", "-x2**2"), ("0", "1", "-x1**2"), n=3)
    assert [i for _, i, _ in candidates(fields, x)] == [(1,), (2,), (1, 2), (1, 2, 1)]
    # f3 = -f1 is a duplicate; [f1, f3] = 0
    fields, x = system(("1", "x1", "0"), ("0", "1", "x1"), ("-1", "-x1", "0"), n=3)
    kept = [i for _, i, _ in candidates(fields, x)]
    assert (3,) not in kept and (1, 3) not in kept


def test_jacobi_representatives_for_three_inputs():
    fields, x = system(("1", "0", "x2*x3", "x2**2", "x3**3", "x2*x3**2"),
                       ("0", "1", "x1**2", "-x1*x3", "x1**3", "x3*x1**2"),
                       ("x2**2", "0", "1", "x1*x2**2", "-x2**3", "x1*x2"), n=6)
    cands = candidates(fields, x)
    kinds = [k for k, _, _ in cands]
    assert (kinds.count("S1"), kinds.count("S2"), kinds.count("S3")) == (3, 3, 8)
    triples = [i for k, i, _ in cands if k == "S3"]
    assert triples == [(1, 2, 1), (1, 2, 2), (1, 2, 3), (1, 3, 1), (1, 3, 2), (1, 3, 3),
                       (2, 3, 2), (2, 3, 3)]
    # the dropped [[f2, f3], f1] is [[f1, f3], f2] - [[f1, f2], f3]
    f1, f2, f3 = fields
    dropped = bracket(bracket(f2, f3, x), f1, x)
    by_index = {i: c for _, i, c in cands}
    rest = ca.Function("r", [x], [dropped - by_index[(1, 3, 2)] + by_index[(1, 2, 3)]])
    for p in box(6, count=20):
        np.testing.assert_allclose(np.array(rest(p)).ravel(), 0, atol=1e-10)


def test_three_inputs_six_states_is_fast():
    fields, x = system(("1", "0", "x2*x3", "x2**2", "x3**3", "x2*x3**2"),
                       ("0", "1", "x1**2", "-x1*x3", "x1**3", "x3*x1**2"),
                       ("x2**2", "0", "1", "x1*x2**2", "-x2**3", "x1*x2"), n=6)
    points = box(6, -0.4, 0.4)
    start = time.perf_counter()
    choice = choose(fields, x, points, 6)
    assert time.perf_counter() - start < 5
    assert choice.candidates == 14 and choice.combinations > 100 and choice.note == ""
    assert len(choice.S3) > 0                   # the order-2 sets all lose rank
    spans(fields, x, choice, points)


def test_greedy_past_the_budget():
    spec, fields, x, points = from_spec("rigid_body")
    choice = choose(fields, x, points, 3, max_sets=0)
    assert "greedy" in choice.note
    assert (choice.S1, choice.S2, choice.S3) == ((1, 2), (), ((1, 2, 1),))
    spans(fields, x, choice, points)
