"""Assumption 1 of the paper, evaluated literally on the integer frequencies.

Assumption 1 is sufficient, not necessary (docs/paper-notes.md#resonances): the rigid
body's K = (1, 3) breaks it harmlessly and the disc's K12 = 1 resonates with (3, 7) although it
holds. It is reported as a warning; :mod:`generator.symbolic.resonance` decides exactly and
chooses the frequencies.
"""
from __future__ import annotations

from itertools import product
from typing import Sequence

Triple = tuple[int, int, int]


def s3_components(K1: int, K2: int) -> tuple[int, int, int, int]:
    """``(K1, K2, K3, K4)`` with ``K3 = K1 + K2`` and ``K4 = K2 - K1`` (eq. ``phi``)."""
    return K1, K2, K1 + K2, K2 - K1


def assumption1(S2: Sequence[tuple[int, int]], K2: Sequence[int], S3: Sequence[Triple],
                K3: Sequence[tuple[int, int]]) -> list[str]:
    """Every way the given frequencies break Assumption 1, as readable sentences."""
    problems = []
    for a in range(len(K2)):
        for b in range(a + 1, len(K2)):
            if abs(K2[a]) == abs(K2[b]):
                (i, j), (k, h) = S2[a], S2[b]
                problems.append(f"the S2 pairs ({i}, {j}) and ({k}, {h}) oscillate at the same "
                                f"frequency |K| = {abs(K2[a])} (inputs {i}, {j} and {k}, {h})")
    terms = [(value, s, q) for q, pair in enumerate(K3)
             for s, value in enumerate(s3_components(*pair), start=1)]
    seen = set()
    for (v1, s1, q1), (v2, s2, q2), (v3, s3, q3) in product(terms, repeat=3):
        allowed = len({s1, s2, s3}) == 3 and q1 == q2 == q3
        if allowed:
            continue
        for c1, c2, c3 in product((1, -1), repeat=3):
            if c1 * v1 + c2 * v2 == c3 * v3:
                key = _relation((c1, s1, q1), (c2, s2, q2), (-c3, s3, q3))
                if key not in seen:
                    seen.add(key)
                    problems.append(
                        f"{_words(((c1, s1, q1, v1), (c2, s2, q2, v2), (c3, s3, q3, v3)), S3)} "
                        f"({_term(c1, s1, S3[q1], True)} {_term(c2, s2, S3[q2])} = "
                        f"{_term(c3, s3, S3[q3], True)}: {c1 * v1} {'+' if c2 > 0 else '-'} "
                        f"{v2} = {c3 * v3})")
                break
    return problems


# eq. phi: an S3 entry (l1, l2, l3) sends cos(K1 .) to input l1, sin(K2 .) to l2 and their
# product, which oscillates at K3 = K1 + K2 and K4 = K2 - K1, to l3
_ROLES = {1: ("cosine", 0, "K1"), 2: ("sine", 1, "K2"), 3: ("product", 2, "K3 = K1 + K2"),
          4: ("product", 2, "K4 = K2 - K1")}


def _words(terms: tuple[tuple[int, int, int, int], ...], S3: Sequence[Triple]) -> str:
    """``c1 K_a + c2 K_b = c3 K_c`` in words: which oscillation, on which input, at which
    frequency, of which S3 entry."""
    same = len({q for _, _, q, _ in terms}) == 1

    def part(s: int, q: int, v: int) -> str:
        role, slot, name = _ROLES[s]
        where = "" if same else f" of the S3 triple {tuple(S3[q])}"
        return f"the {role} on input {S3[q][slot]} at {name} = {v}{where}"

    (c1, s1, q1, v1), (c2, s2, q2, v2), (c3, s3, q3, v3) = terms
    first = ("minus " if c1 < 0 else "") + part(s1, q1, v1)
    if (s1, q1) == (s2, q2) and c1 == c2:
        left = f"{first} twice"
    else:
        left = f"{first} {'plus' if c2 > 0 else 'minus'} {part(s2, q2, v2)}"
    text = f"{left} equals {'minus ' if c3 < 0 else ''}{part(s3, q3, v3)}"
    return f"in the S3 triple {tuple(S3[q1])}, {text}" if same else text


def _relation(*terms: tuple[int, int, int]) -> tuple[tuple[int, int, int], ...]:
    """A relation ``sum c K = 0`` up to order and overall sign, to report it once."""
    ordered = sorted(terms, key=lambda t: (t[1], t[2], t[0]))
    if ordered[0][0] < 0:
        ordered = [(-c, s, q) for c, s, q in ordered]
    return tuple(ordered)


def _term(c: int, s: int, triple: Triple, first: bool = False) -> str:
    sign = ("" if c > 0 else "-") if first else ("+" if c > 0 else "-")
    return f"{sign}K{s}{''.join(str(i) for i in triple)}" if first else \
        f"{sign} K{s}{''.join(str(i) for i in triple)}"
