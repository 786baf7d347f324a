"""The exact resonance check (generator/symbolic/resonance.py) against the facts of
docs/paper-notes.md#resonances and a nilpotent flow.

Systems: rolling disc m=2, S1=(1,2), S2=((1,2),), S3=((1,2,2),); rigid body m=2, S1=(1,2),
S2=(), S3=((1,2,1),). Brackets are written in the module's Hall basis ([fi, fj], i < j;
[[fi, fj], fk], i < j, k >= i).
"""
from __future__ import annotations

import itertools
import json
import math
import random
import re
import time
import zlib
from fractions import Fraction

import numpy as np
import pytest

from generator.symbolic import resonance as r
from generator.symbolic.columns import Columns
from generator.symbolic.frequencies import assumption1

DISC = dict(m=2, S1=(1, 2), S2=((1, 2),), S3=((1, 2, 2),))
BODY = dict(m=2, S1=(1, 2), S2=(), S3=((1, 2, 1),))


def disc(K12: int, K3: tuple[int, int]) -> r.ResonanceReport:
    return r.check(Columns.of(DISC["m"], DISC["S1"], DISC["S2"], DISC["S3"], (K12,), (K3,)))


def body(K3: tuple[int, int]) -> r.ResonanceReport:
    return r.check(Columns.of(BODY["m"], BODY["S1"], BODY["S2"], BODY["S3"], (), (K3,)))


# ------------------------------------------------------------------------------ the method
def test_order_table_is_derived_from_the_alphas() -> None:
    table = {"-".join(k): o for k, o in r.order_table()}
    assert table == {"S1": 1, "S2": Fraction(1, 2), "S3": Fraction(1, 3),
                     "S2-S2": 1, "S2-S3": Fraction(5, 6), "S3-S3": Fraction(2, 3),
                     "S2-S3-S3": Fraction(7, 6), "S3-S3-S3": 1}
    # k >= 4 letters: k - sum(alpha) >= k (1 - 2/3) >= 4/3, so nothing is missing
    assert all(4 - 4 * a >= r.REMAINDER for a in r.ALPHA.values())


def test_basis_and_user_brackets() -> None:
    assert r.basis_coordinates(((2, 1), 1), 2) == {"[[f1, f2], f1]": -1}
    assert r.basis_coordinates((1, (1, 2)), 2) == {"[[f1, f2], f1]": -1}
    # Jacobi: [[f2, f3], f1] = [[f1, f3], f2] - [[f1, f2], f3]
    assert r.basis_coordinates(((2, 3), 1), 3) == {"[[f1, f2], f3]": -1, "[[f1, f3], f2]": 1}
    assert r.basis_coordinates((2, 1), 2) == {"[f1, f2]": -1}
    assert len(r._basis(3, 3)) == (3 ** 3 - 3) // 3          # dim of degree 3, Witt formula
    assert len(r._basis(2, 3)) == 2


def test_exact_iterated_integrals() -> None:
    # int_{s1<s2} cos(2 pi K s1) sin(2 pi K s2) = 1/(4 pi K): the S2 area
    for K in (1, 3):
        assert dict(r._signature((r._cos(K), r._sin(K)))) == {1: Fraction(1, 4 * K)}
        assert dict(r._signature((r._sin(K), r._sin(K)))) == {}     # S_aa = (S_a)^2/2 = 0
    # direct sum of the antiderivative at s = 1 agrees with the shortcut for the last step
    for nus in itertools.product(range(-3, 4), repeat=3):
        direct: dict[int, Fraction] = {}
        for (_, _, q), c in r._antiderivative(nus):
            direct[q] = direct.get(q, 0) + c
        assert {q: c for q, c in direct.items() if c} == dict(r._exp_signature(nus))


def test_prefilter_is_sound(monkeypatch: pytest.MonkeyPatch) -> None:
    """Skipping provably-zero words changes nothing (compared with computing every word)."""
    rng = random.Random(5)
    cases = [(DISC, ((1,), ((3, 7),))), (BODY, ((), ((1, 3),))), (DISC, ((1,), ((1, 2),)))]
    for _ in range(6):
        pair = tuple(sorted(rng.sample(range(1, 9), 2)))
        cases.append((DISC, ((rng.randint(1, 6),), (pair,))))
    sys3 = dict(m=3, S1=(1, 2, 3), S2=((1, 2),), S3=((1, 2, 3), (2, 3, 1)))
    cases.append((sys3, ((2,), ((3, 7), (4, 11)))))
    reports = {}
    for flag in (True, False):
        monkeypatch.setattr(r, "PREFILTER", flag)
        r.clear_caches()
        reports[flag] = [r.check(Columns.of(s["m"], s["S1"], s["S2"], s["S3"], *K))
                         for s, K in cases]
    r.clear_caches()
    assert reports[True] == reports[False]


# ----------------------------------------------- the paper's examples (docs/paper-notes.md)
def test_disc_paper_frequencies_resonate_at_7_6() -> None:
    assert assumption1(DISC["S2"], (1,), DISC["S3"], ((3, 7),)) == []   # literally fine
    rep = disc(1, (3, 7))
    assert not rep.ok
    assert rep.worst_order == Fraction(7, 6)
    [bad] = rep.harmful
    assert bad.kinds == "S2-S3-S3" and bad.order == Fraction(7, 6)
    assert bad.entries == ("S2[0] (1, 2)", "S3[0] (1, 2, 2)", "S3[0] (1, 2, 2)")
    # K12 + K1 = K4 ... here 1 + 3 = 4 = K2 - K1: the sin of the S2 entry (u2), cos 3 (u1) and
    # the product component (frequencies 4, 10, u2): inputs (2, 1, 2), along [[f1, f2], f2]
    assert bad.bracket == "[[f1, f2], f2]"
    assert bad.monomial == "|a12|^(1/2) cbrt(a122)^2"            # no sign(a12): the sin letter
    assert bad.coefficient == pytest.approx(0.95884490, rel=1e-7)
    assert "eps^(1/6)" in bad.severity
    assert bad.relation == ("1 + 3 = 4 (the sine on input 2 at 1, the cosine on input 1 at 3, "
                            "the product on input 2 at 4)")
    assert bad.describe().startswith(
        "the S2 pair (1, 2) at K = 1 (cosine on input 1, sine on input 2) and the S3 triple "
        "(1, 2, 2) at (K1, K2) = (3, 7) (cosine on input 1 at 3, sine on input 2 at 7, their "
        "product on input 2 at 10 and 4) twice excite the unintended bracket [[f1, f2], f2] "
        "through the frequencies 1 + 3 = 4")
    assert bad.describe().endswith(f"at order eps^(7/6) (S2-S3-S3): it {bad.severity} (for "
                                   "small eps the state drifts along it faster than the "
                                   "theorem allows, so P decreases less reliably)")
    js = json.loads(json.dumps(rep.to_json()))
    assert js["ok"] is False
    assert js["harmful"][0]["order"] == "7/6" and js["harmful"][0]["kinds"] == "S2-S3-S3"
    assert {t["bracket"] for t in js["intended"]} == {"f1", "f2", "[f1, f2]", "[[f1, f2], f2]"}


def test_disc_with_K12_2_is_clean() -> None:
    rep = disc(2, (3, 7))
    assert rep.ok and rep.harmful == () and rep.worst_order is None
    assert [t.bracket for t in rep.intended] == ["f1", "f2", "[f1, f2]", "[[f1, f2], f2]"]
    assert all(t.coefficient == 1.0 for t in rep.intended)


def test_rigid_body_1_3_is_harmless_although_assumption1_is_violated() -> None:
    assert assumption1((), (), BODY["S3"], ((1, 3),))        # K1 + K1 = K2 - K1 literally
    rep = body((1, 3))
    # cos 1 (u1) twice with the product's sin 2 (u1): the three letters sit on one input
    assert rep.ok and rep.harmful == ()
    [intended] = [t for t in rep.terms if t.kinds == "S3-S3-S3"]
    assert intended.bracket == "[[f1, f2], f1]" and intended.coefficient == 1.0
    assert intended.monomial == "a121"


# ----------------------------------------------------------------------- hand-made resonances
def test_two_S2_entries_with_one_frequency_break_the_averaging() -> None:
    rep = r.check(Columns.of(3, (1, 2, 3), ((1, 2), (1, 3)), (), (2, 2), ()))
    assert not rep.ok and rep.worst_order == 1
    got = {(t.kinds, t.bracket, t.monomial) for t in rep.harmful}
    # cos on u1 of one entry with sin on u2/u3 of the other: areas [f1, f3] and [f1, f2]
    assert got == {("S2-S2", "[f1, f2]", "|a12|^(1/2) sign(a13) |a13|^(1/2)"),
                   ("S2-S2", "[f1, f3]", "sign(a12) |a12|^(1/2) |a13|^(1/2)")}
    assert all(t.severity == "breaks the first-order averaging" for t in rep.harmful)
    assert r.check(Columns.of(3, (1, 2, 3), ((1, 2), (1, 3)), (), (1, 2), ())).ok


def test_s3_resonance_at_order_2_3() -> None:
    """Disc with (K1, K2) = (1, 2): K4 = K2 - K1 = K1, so the product component on u2 carries
    sin(2 pi s)/2 next to cos(2 pi s) on u1: a nonzero area [f1, f2] of order eps^(2/3)."""
    rep = disc(2, (1, 2))
    assert not rep.ok and rep.worst_order == Fraction(2, 3)
    order23 = [t for t in rep.harmful if t.order == Fraction(2, 3)]
    assert [(t.kinds, t.bracket) for t in order23] == [("S3-S3", "[f1, f2]")]
    assert order23[0].severity == "breaks the first-order averaging"
    # the same coincidence also spoils the intended bracket (-2.5 instead of 1)
    assert any("needs 1" in p for p in rep.problems)


def test_s3_resonance_at_order_1() -> None:
    """Triple (1, 2, 3), (K1, K2) = (2, 3): K4 = 1 and K1 = 2 = K4 + K4, so the product component
    (u3) twice with cos 2 (u1) resonates: [[f1, f3], f3] at order eps^1."""
    rep = r.check(Columns.of(3, (1, 2, 3), (), ((1, 2, 3),), (), ((2, 3),)))
    assert not rep.ok and rep.worst_order == 1
    assert [(t.kinds, t.bracket) for t in rep.harmful] == [("S3-S3-S3", "[[f1, f3], f3]")]
    assert rep.problems == ()                  # the intended term itself is still exact
    # on the disc the same coincidence lands on the intended bracket and changes it to 13/8
    rep = r.check(Columns.of(2, (1, 2), (), ((1, 2, 2),), (), ((2, 3),)))
    assert not rep.ok and rep.worst_order == 1
    [excess] = rep.harmful
    assert excess.bracket == "[[f1, f2], f2]" and excess.coefficient == pytest.approx(0.625)


def test_disc_1_3_is_harmless_although_assumption1_is_violated() -> None:
    """(1, 3): 2 K1 = K4, but cos(theta) on u1 with sin(2 theta) on u2 traces the primitive path
    (sin theta, sin^2 theta): a parabola run back and forth, a tree-like path with trivial
    signature. The exact check sees no term; Assumption 1 is only sufficient."""
    assert assumption1(DISC["S2"], (2,), DISC["S3"], ((1, 3),))
    assert r.check(Columns.of(2, (1, 2), (), ((1, 2, 2),), (), ((1, 3),))).ok


def test_S2_S3_collision_not_covered_by_assumption1() -> None:
    """Assumption 1 never compares S2 with S3 frequencies: K12 = K1 = 1 is literally fine."""
    assert assumption1(DISC["S2"], (1,), DISC["S3"], ((1, 4),)) == []
    rep = disc(1, (1, 4))
    assert rep.worst_order == Fraction(5, 6)
    assert ("S2-S3", "[f1, f2]") in {(t.kinds, t.bracket) for t in rep.harmful}


# -------------------------------------------------------------------------- intended terms
def _random_valid(rng: random.Random, S2, S3, tries: int = 20000):
    for _ in range(tries):
        K2 = tuple(rng.randint(1, 12) for _ in S2)
        K3 = tuple(tuple(sorted(rng.sample(range(1, 40), 2))) for _ in S3)
        if r._literal_ok(K2, K3) and not assumption1(S2, K2, S3, K3):
            return K2, K3
    raise AssertionError("no valid random frequencies")


@pytest.mark.parametrize("system", [
    DISC, BODY,
    dict(m=3, S1=(1, 2, 3), S2=((1, 2), (2, 3)), S3=((1, 2, 3),)),
    dict(m=3, S1=(1,), S2=((1, 2),), S3=((2, 3, 1), (2, 1, 1))),
    dict(m=2, S1=(1, 2), S2=((2, 1),), S3=((2, 1, 1), (1, 2, 2))),
])
def test_intended_coefficients_are_exactly_one(system) -> None:
    """``sign(a) r^2 I = a`` (S2) and ``c^3 I = a`` (S3) exactly, for random K of Assumption 1."""
    rng = random.Random(zlib.crc32(repr(system).encode()))
    S1, S2, S3 = system["S1"], system["S2"], system["S3"]
    for _ in range(4):
        K2, K3 = _random_valid(rng, S2, S3)
        rep = r.check(Columns.of(system["m"], S1, S2, S3, K2, K3))
        assert rep.problems == (), (K2, K3, rep.problems)
        want = [f"f{i}" for i in S1] + [f"[f{a}, f{b}]" for a, b in S2] + \
            [f"[[f{a}, f{b}], f{c}]" for a, b, c in S3]
        assert [t.bracket for t in rep.intended] == want
        assert all(t.coefficient == 1.0 for t in rep.intended)
        names = [f"a{i}" for i in S1] + ["a" + "".join(map(str, e)) for e in S2 + S3]
        assert [t.monomial for t in rep.intended] == names


# -------------------------------------------------------------------------------- choose()
def test_choose_disc() -> None:
    K2, K3 = r.choose(DISC["m"], DISC["S1"], DISC["S2"], DISC["S3"])
    assert (K2, K3) == r.choose(DISC["m"], DISC["S1"], DISC["S2"], DISC["S3"])  # deterministic
    assert assumption1(DISC["S2"], K2, DISC["S3"], K3) == []
    assert r.check(Columns.of(DISC["m"], DISC["S1"], DISC["S2"], DISC["S3"], K2, K3)).ok
    top = max(K2 + K3[0])
    for K in range(1, top + 1):                    # nothing smaller (lexicographically) passes
        for a, b in itertools.combinations(range(1, top + 1), 2):
            if max(K, b) < top or (max(K, b) == top and (K, a, b) < K2 + K3[0]):
                assert assumption1(DISC["S2"], (K,), DISC["S3"], ((a, b),)) or \
                    not disc(K, (a, b)).ok
    assert (K2, K3) == ((3,), ((1, 6),))


def test_choose_rigid_body() -> None:
    K2, K3 = r.choose(BODY["m"], BODY["S1"], BODY["S2"], BODY["S3"])
    assert K2 == () and K3 != ((1, 3),)
    assert assumption1((), (), BODY["S3"], K3) == [] and body(K3[0]).ok
    assert K3 == ((1, 4),)


def test_choose_keeps_given_frequencies() -> None:
    assert r.choose(**DISC, K2_given=(2,), K3_given=((3, 7),)) == ((2,), ((3, 7),))
    K2, K3 = r.choose(**DISC, K2_given=None, K3_given=((3, 7),))
    assert K3 == ((3, 7),) and disc(K2[0], (3, 7)).ok and K2 != (1,)
    K2, K3 = r.choose(**DISC, K2_given=(1,))
    assert K2 == (1,) and disc(1, K3[0]).ok
    with pytest.raises(ValueError, match="resonate"):
        r.choose(**DISC, K2_given=(1,), K3_given=((3, 7),))
    with pytest.raises(ValueError, match="resonate"):
        r.choose(3, (1, 2, 3), ((1, 2), (1, 3)), (), K2_given=(2, 2))
    # given frequencies that break Assumption 1 literally (harmlessly) are kept, and the free
    # ones add no further violation
    given = ((1, 3),)
    assert assumption1((), (), DISC["S3"], given)
    K2, K3 = r.choose(**DISC, K3_given=given)
    assert K3 == given and disc(K2[0], given[0]).ok
    assert (len(assumption1(DISC["S2"], K2, DISC["S3"], K3))
            == len(assumption1((), (), DISC["S3"], given)))
    with pytest.raises(ValueError, match="no frequencies"):
        r.choose(**DISC, bound=3)


def test_choose_three_inputs() -> None:
    S1, S2, S3 = (1, 2, 3), ((1, 2), (2, 3)), ((1, 2, 3),)
    K2, K3 = r.choose(3, S1, S2, S3)
    assert assumption1(S2, K2, S3, K3) == [] and r.check(Columns.of(3, S1, S2, S3, K2, K3)).ok


# ---------------------------------------------------------------------------------- speed
def test_check_speed_three_inputs() -> None:
    r.clear_caches()
    start = time.perf_counter()
    rep = r.check(Columns.of(3, (1, 2, 3), ((1, 2), (2, 3)), ((1, 2, 3),), (1, 2), ((3, 7),)))
    r.check(Columns.of(3, (1,), ((1, 2),), ((1, 2, 3), (2, 3, 1)), (1,), ((3, 7), (4, 11))))
    elapsed = time.perf_counter() - start
    assert elapsed < 1.0, elapsed
    assert rep.worst_order == Fraction(7, 6)


# ------------------------------------------------ independent check: a nilpotent system flow
def _fields(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free nilpotent step-3 system on 2 inputs in R^5: f1 = e1, f2 = (0, 1, x1, x1^2/2, x1 x2).
    At 0: [f1, f2] = e3, [[f1, f2], f1] = -e4, [[f1, f2], f2] = -e5; brackets of length 4
    vanish, so from x0 = 0 with zero-mean controls x(eps) is exactly the degree-<=3 Lie part."""
    one, zero = np.ones_like(x[0]), np.zeros_like(x[0])
    return (np.array([one, zero, zero, zero, zero]),
            np.array([zero, one, x[0], x[0] ** 2 / 2, x[0] * x[1]]))


DIRECTIONS = {"[f1, f2]": (2, 1.0), "[[f1, f2], f1]": (3, -1.0), "[[f1, f2], f2]": (4, -1.0)}


def _controls(s: float, eps: float, S2, K2, a2, S3, K3, a3) -> list[np.ndarray]:
    """Eqs. cont/phi for the S2/S3 entries (no S1), ``s = tau/eps``, vectorised over a."""
    u = [np.zeros_like(a2[0] if a2 else a3[0]) for _ in range(2)]
    for (j1, j2), K, a in zip(S2, K2, a2):
        amp = eps ** -0.5 * 2 * math.sqrt(math.pi * K) * np.sqrt(np.abs(a))
        u[j1 - 1] = u[j1 - 1] + amp * np.sign(a) * math.cos(2 * math.pi * K * s)
        u[j2 - 1] = u[j2 - 1] + amp * math.sin(2 * math.pi * K * s)
    for (l1, l2, l3), (k1, k2), a in zip(S3, K3, a3):
        c = eps ** (-2 / 3) * 2 * np.cbrt(2 * math.pi ** 2 * (k1 + k2) * (k2 - k1)) * np.cbrt(a)
        c1, s2 = math.cos(2 * math.pi * k1 * s), math.sin(2 * math.pi * k2 * s)
        u[l1 - 1] = u[l1 - 1] + c * c1
        u[l2 - 1] = u[l2 - 1] + c * s2
        u[l3 - 1] = u[l3 - 1] + c * c1 * s2
    return u


def _flow(eps: float, S2, K2, a2, S3, K3, a3, steps: int) -> np.ndarray:
    """RK4 in ``s = tau/eps`` over one interval from x0 = 0, one column per sample of a."""
    x = np.zeros((5, len((a2 or a3)[0])))
    h = 1.0 / steps

    def rhs(s: float, x: np.ndarray) -> np.ndarray:
        u = _controls(s, eps, S2, K2, a2, S3, K3, a3)
        f1, f2 = _fields(x)
        return eps * (u[0] * f1 + u[1] * f2)

    for n in range(steps):
        s = n * h
        k1 = rhs(s, x)
        k2 = rhs(s + h / 2, x + h / 2 * k1)
        k3 = rhs(s + h / 2, x + h / 2 * k2)
        k4 = rhs(s + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _monomial(text: str, values: dict[str, np.ndarray]) -> np.ndarray:
    out = np.ones_like(next(iter(values.values())))
    for tok in text.split():
        if m := re.fullmatch(r"sign\((a\d+)\)", tok):
            out = out * np.sign(values[m[1]])
        elif m := re.fullmatch(r"\|(a\d+)\|(?:\^\((\d+)/2\))?", tok):
            out = out * np.abs(values[m[1]]) ** (int(m[2]) / 2 if m[2] else 1)
        elif m := re.fullmatch(r"cbrt\((a\d+)\)(?:\^(\d+))?", tok):
            out = out * np.cbrt(values[m[1]]) ** int(m[2] or 1)
        else:
            out = out * values[tok]
    return out


def _predicted(eps: float, rep: r.ResonanceReport, values) -> np.ndarray:
    x = np.zeros((5, len(next(iter(values.values())))))
    for t in rep.terms:
        row, sign = DIRECTIONS[t.bracket]
        x[row] += sign * t.coefficient * eps ** float(t.order) * _monomial(t.monomial, values)
    return x


@pytest.mark.parametrize("S2, K2, S3, K3", [
    (((1, 2),), (1,), ((1, 2, 2),), ((3, 7),)),              # the disc's resonant choice
    (((1, 2),), (2,), ((1, 2, 2),), ((3, 7),)),
    ((), (), ((1, 2, 1),), ((1, 3),)),                       # the rigid body's choice
    (((1, 2),), (1,), ((1, 2, 1), (1, 2, 2)), ((1, 4), (2, 7))),   # a badly resonant design
])
def test_nilpotent_flow_matches_exact_prediction(S2, K2, S3, K3) -> None:
    """x(eps) from RK4 equals the sum of ALL degree-<=3 terms (orders >= 4/3 included) to 1e-9
    relative, for either sign of every a: integrals, Lie projection and sign bookkeeping."""
    rep = r.lie_terms(Columns.of(2, (), S2, S3, K2, K3), below=None)
    rng = np.random.default_rng(3)
    names = ["a" + "".join(map(str, e)) for e in list(S2) + list(S3)]
    values = {n: rng.choice([-1, 1], 4) * rng.uniform(0.3, 2.0, 4) for n in names}
    a2 = [values[n] for n in names[:len(S2)]]
    a3 = [values[n] for n in names[len(S2):]]
    steps = max(2000, 400 * max([k1 + k2 for k1, k2 in K3] + list(K2)))
    for eps in (0.1, 0.003):
        x = _flow(eps, S2, K2, a2, S3, K3, a3, steps)
        want = _predicted(eps, rep, values)
        assert np.allclose(x[:2], 0, atol=1e-12)
        scale = np.abs(want).max()
        assert np.abs(x - want).max() < 1e-9 * scale, (eps, x - want)


def test_nilpotent_flow_slope_of_the_disc_resonance() -> None:
    """The disc's K12 = 1, (3, 7): after removing the intended -eps a122 along e5 the rest shrinks
    like eps^(7/6) (the harmful S2-S3-S3 term); with K12 = 2 like eps^(4/3) or faster."""
    slopes = {}
    for K12 in (1, 2):
        residual = []
        epss = (1e-5, 1e-6)
        for eps in epss:
            x = _flow(eps, ((1, 2),), (K12,), [np.array([0.8])], ((1, 2, 2),), ((3, 7),),
                      [np.array([0.6])], 3000)
            residual.append(abs(x[4, 0] + eps * 0.6))
        slopes[K12] = math.log(residual[0] / residual[1]) / math.log(epss[0] / epss[1])
    assert abs(slopes[1] - 7 / 6) < 0.05, slopes
    assert slopes[2] > 4 / 3 - 0.02, slopes


def test_choose_falls_back_to_a_greedy_choice_when_the_search_is_too_long() -> None:
    """Three rigid bodies side by side: the exhaustive search takes minutes (it finds maximum
    30); with no budget the greedy fallback answers, with a valid choice."""
    S1, S3 = (1, 2, 3, 4, 5, 6), ((1, 2, 1), (3, 4, 3), (5, 6, 5))
    K2, K3 = r.choose(6, S1, (), S3, budget=0)
    assert K2 == () and len(K3) == 3
    assert assumption1((), (), S3, K3) == [] and r.check(Columns.of(6, S1, (), S3, (), K3)).ok
    # within budget the result is the exhaustive one (the disc: nothing smaller passes)
    assert r.choose(**DISC) == ((3,), ((1, 6),))


class _SlowClock:
    """A clock on which every reading is an hour after the previous one."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 3600.0
        return self.now


def _slow_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("perf_counter", "monotonic", "time", "process_time"):
        monkeypatch.setattr(time, name, _SlowClock())


BROCKETT_4 = {"m": 4, "S1": (1, 2, 3, 4), "S3": (),
              "S2": ((1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4))}
NILPOTENT = {"m": 2, "S1": (), "S2": ((1, 2),), "S3": ((1, 2, 1), (1, 2, 2))}
COPIES_3 = {"m": 6, "S1": (1, 2, 3, 4, 5, 6), "S2": (), "S3": ((1, 2, 1), (3, 4, 3), (5, 6, 5))}


@pytest.mark.parametrize("system, expected", [
    (BROCKETT_4, ((1, 2, 3, 4, 5, 6), ())),
    # examples/nilpotent_235.toml: 136,463 prefixes, a few seconds; a greedy choice would be
    # ((1,), ((2, 7), (13, 30))), the exhaustive one has the smaller maximum 17
    (NILPOTENT, ((2,), ((10, 17), (12, 16)))),
])
def test_choose_does_not_depend_on_the_clock(system, expected, monkeypatch) -> None:
    """The search's budget counts work, not seconds: a clock that jumps an hour per reading
    (a very slow machine) leaves the choice as it is."""
    assert r.choose(**system) == expected
    r.clear_caches()
    _slow_clock(monkeypatch)
    assert r.choose(**system) == expected
    K2, K3 = expected
    cols = Columns.of(system["m"], system["S1"], system["S2"], system["S3"], K2, K3)
    assert assumption1(cols.S2, K2, cols.S3, K3) == [] and r.check(cols).ok


def test_choose_three_rigid_bodies_under_a_slow_clock(monkeypatch) -> None:
    """Three rigid bodies: the exhaustive search runs out of its work budget (it would take
    minutes) and the greedy choice answers, the same one on a very slow clock."""
    _slow_clock(monkeypatch)
    K2, K3 = r.choose(**COPIES_3)
    assert (K2, K3) == ((), ((1, 4), (11, 24), (33, 74))) == r.choose(**COPIES_3, budget=0)


def test_assumption1_says_which_inputs_and_frequencies() -> None:
    """Each violation in words: the entries, the inputs their oscillations drive, the
    frequencies, and the paper's K notation (eq. phi: cosine to l1, sine to l2, product to l3)."""
    assert assumption1(((1, 2), (1, 3)), (2, -2), (), ()) == [
        "the S2 pairs (1, 2) and (1, 3) oscillate at the same frequency |K| = 2 (inputs 1, 2 "
        "and 1, 3)"]
    # (1, 2, 3) at (1, 2): cos at 1 on input 1, sin at 2 on input 2; (2, 3, 1) at (1, 3): cos
    # at 1 on input 2, sin at 3 on input 3, the product at 4 and 2 on input 1
    first, second, *_ = assumption1((), (), ((1, 2, 3), (2, 3, 1)), ((1, 2), (1, 3)))
    assert first == ("in the S3 triple (1, 2, 3), the cosine on input 1 at K1 = 1 twice equals "
                     "the sine on input 2 at K2 = 2 (K1123 + K1123 = K2123: 1 + 1 = 2)")
    assert second == ("the cosine on input 1 at K1 = 1 of the S3 triple (1, 2, 3) twice equals "
                      "the product on input 1 at K4 = K2 - K1 = 2 of the S3 triple (2, 3, 1) "
                      "(K1123 + K1123 = K4231: 1 + 1 = 2)")
