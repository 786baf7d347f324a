"""Exact resonance check of the controls of eqs. ``cont``/``phi``, replacing Assumption 1.

Method. Over one interval ``[t_j, t_j + eps)`` the coefficients ``a`` are frozen, so the flow of
``x' = sum_k u_k f_k(x)`` is given by the Chen-Fliess series, ``x(eps) = exp(Z) x0`` with ``Z``
the log-signature of the control path mapped to vector fields (a word ``w1..wk`` acts as
``L_{w1}..L_{wk}``, so ``ab - ba`` acts as the paper's bracket ``[f_a, f_b]``). Every control
component (the S1 constant, the cos/sin of an S2 entry, the three shapes of an S3 entry) is a
formal letter with amplitude order ``eps^-alpha`` (alpha = 0, 1/2, 2/3); a word of k letters has
iterated integral ``eps^(k - sum alpha)`` times an eps-free integral of the shapes over
``0 < s1 < .. < sk < 1``, which is computed exactly: the shapes are sums of ``exp(2 pi i nu s)``,
integrals of ``s^p exp(2 pi i nu s)`` are done by parts, and every value lies in ``Q[1/(2 pi i)]``
(rational coefficients of powers of ``1/pi`` after taking the real part), so zero is exact zero.
The log-signature is taken per word (``log S`` over the compositions of the word), the letters are
mapped to their inputs (a Lie homomorphism), and the words of one group of S-entries (and one
parity of ``sign(a)`` factors of its S2 entries: different amplitude monomials of ``a(x)`` cannot
cancel) are written in a Hall basis of the free Lie algebra on the m inputs (words that are
provably zero are skipped first, see ``_may_be_nonzero``). Only groups of order
``k - sum alpha < 4/3`` (the remainder of Theorem 1) matter; the table is derived from the alphas.
The intended terms (``eps a_i f_i``, ``eps a [f_j1, f_j2]``, ``eps a [[f_l1, f_l2], f_l3]``, eq.
``a``) are checked to have coefficient exactly 1; any other nonzero coefficient is a harmful
resonance. Unlike Assumption 1 this is necessary and sufficient up to ``O(eps^(4/3))`` for
generic fields (the free Lie algebra): a flagged bracket that vanishes identically for a
particular system is harmless there.

Basis (``bracket`` strings): degree 1 ``fi``; degree 2 ``[fi, fj]`` with ``i < j``; degree 3
``[[fi, fj], fk]`` with ``i < j`` and ``k >= i`` (a Hall basis). Other brackets reduce by
antisymmetry, ``[[fj, fi], fk] = -[[fi, fj], fk]``, and Jacobi, ``[[fj, fk], fi] =
[[fi, fk], fj] - [[fi, fj], fk]`` for ``i < j < k``; :func:`basis_coordinates` does it for you.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property, lru_cache
from itertools import combinations_with_replacement, permutations, product
from typing import Iterator, Optional, Sequence

from .columns import Columns
from .frequencies import assumption1, s3_components

REMAINDER = Fraction(4, 3)          # Theorem 1: x(eps) - x0 = -eps gamma grad P + O(eps^(4/3))
ALPHA = {"S1": Fraction(0), "S2": Fraction(1, 2), "S3": Fraction(2, 3)}
# Words of k >= 4 letters cannot matter: every alpha is <= 2/3, so k - sum alpha >= k/3 >= 4/3.
MAX_DEGREE = 3
CHOOSE_BOUND = 60
#: Prefixes the exhaustive frequency search may analyse (each one exact check of the groups it
#: adds) before the greedy choice takes over: a count, not seconds, so that every machine
#: chooses the same frequencies. examples/nilpotent_235.toml needs 136,463 (a few seconds);
#: the paper's examples fewer than 100.
CHOOSE_BUDGET = 200_000
PREFILTER = True    # skip words that are provably zero (see _may_be_nonzero); a speed switch

Word = tuple[int, ...]
PiNum = dict[int, Fraction]         # sum_q c_q pi^(-q), exact; {} is zero


# ----------------------------------------------------------------------------- exact numbers
def _add(x: PiNum, y: PiNum, scale: Fraction = Fraction(1)) -> PiNum:
    out = dict(x)
    for q, c in y.items():
        v = out.get(q, 0) + scale * c
        if v:
            out[q] = v
        else:
            out.pop(q, None)
    return out


def _mul(x: PiNum, y: PiNum) -> PiNum:
    out: PiNum = {}
    for q1, c1 in x.items():
        for q2, c2 in y.items():
            v = out.get(q1 + q2, 0) + c1 * c2
            if v:
                out[q1 + q2] = v
            else:
                out.pop(q1 + q2, None)
    return out


def _float(x: PiNum) -> float:
    return float(sum(float(c) * math.pi ** (-q) for q, c in x.items()))


# ------------------------------------------------------------------- exact iterated integrals
@lru_cache(maxsize=None)
def _antiderivative(nus: tuple[int, ...]) -> tuple[tuple[tuple[int, int, int], Fraction], ...]:
    """``F(s) = int_{0<s1<..<sk<s} prod exp(2 pi i nu_j s_j)`` as terms ``((p, mu, q), c)``:
    ``c z^q s^p exp(2 pi i mu s)``, ``z = 1/(2 pi i)``; integration by parts for ``mu != 0``."""
    if not nus:
        return (((0, 0, 0), Fraction(1)),)
    out: dict[tuple[int, int, int], Fraction] = {}

    def put(key: tuple[int, int, int], c: Fraction) -> None:
        v = out.get(key, 0) + c
        if v:
            out[key] = v
        else:
            out.pop(key, None)

    nu = nus[-1]
    for (p, mu, q), c in _antiderivative(nus[:-1]):
        lam = mu + nu
        if lam == 0:                         # int_0^s t^p dt
            put((p + 1, 0, q), c / (p + 1))
            continue
        # int_0^s t^p e^{2 pi i lam t} dt = sum_j (-1)^j p!/(p-j)! (z/lam)^(j+1) s^(p-j) e^(..)
        #                                  - (-1)^p p! (z/lam)^(p+1)
        falling = 1
        for j in range(p + 1):
            put((p - j, lam, q + j + 1), c * (-1) ** j * falling / Fraction(lam) ** (j + 1))
            falling *= p - j
        put((0, 0, q + p + 1), -c * (-1) ** p * math.factorial(p) / Fraction(lam) ** (p + 1))
    return tuple(out.items())


@lru_cache(maxsize=None)
def _exp_signature(nus: tuple[int, ...]) -> tuple[tuple[int, Fraction], ...]:
    """``int_{0<s1<..<sk<1} prod exp(2 pi i nu_j s_j)`` as ``sum_q c_q z^q`` (integer nu).

    The last integral is taken at s = 1 directly: ``int_0^1 s^p e^(2 pi i lam s) ds`` is
    ``1/(p+1)`` for ``lam = 0`` and ``sum_{j<p} (-1)^j p!/(p-j)! (z/lam)^(j+1)`` otherwise."""
    if not nus:
        return ((0, Fraction(1)),)
    out: dict[int, Fraction] = {}
    nu = nus[-1]
    for (p, mu, q), c in _antiderivative(nus[:-1]):
        lam = mu + nu
        if lam == 0:
            out[q] = out.get(q, 0) + c / (p + 1)
            continue
        falling = 1
        for j in range(p):
            term = c * (-1) ** j * falling / Fraction(lam) ** (j + 1)
            out[q + j + 1] = out.get(q + j + 1, 0) + term
            falling *= p - j
    return tuple((q, c) for q, c in sorted(out.items()) if c)


Shape = tuple[int, tuple[tuple[int, int, int], ...]]
# (h, ((nu, re, im), ..)): 2^-h sum (re + i im) exp(2 pi i nu s), Gaussian-integer coefficients


def _shape_mul(x: Shape, y: Shape) -> Shape:
    out: dict[int, tuple[int, int]] = {}
    for n1, r1, i1 in x[1]:
        for n2, r2, i2 in y[1]:
            o = out.get(n1 + n2, (0, 0))
            out[n1 + n2] = (o[0] + r1 * r2 - i1 * i2, o[1] + r1 * i2 + i1 * r2)
    return x[0] + y[0], tuple(sorted((n, r, i) for n, (r, i) in out.items() if r or i))


def _cos(K: int) -> Shape:
    return 1, ((-K, 1, 0), (K, 1, 0))


def _sin(K: int) -> Shape:
    return 1, ((-K, 0, 1), (K, 0, -1))


CONST: Shape = (0, ((0, 1, 0),))


@lru_cache(maxsize=None)
def _signature(shapes: tuple[Shape, ...]) -> tuple[tuple[int, Fraction], ...]:
    """The real iterated integral ``int_{0<s1<..<sk<1} prod phi_j(s_j)`` as ``sum_q c_q pi^-q``."""
    acc: dict[int, list[Fraction]] = {}
    for choice in product(*(sh[1] for sh in shapes)):
        re, im = 1, 0
        for _, r, i in choice:
            re, im = re * r - im * i, re * i + im * r
        for q, c in _exp_signature(tuple(n for n, _, _ in choice)):
            o = acc.setdefault(q, [Fraction(0), Fraction(0)])
            o[0] += re * c
            o[1] += im * c
    scale = Fraction(1, 2 ** sum(sh[0] for sh in shapes))
    out: PiNum = {}
    for q, (c_re, c_im) in acc.items():     # z^q = (-i/2)^q pi^-q
        for _ in range(q):
            c_re, c_im = c_im / 2, -c_re / 2
        assert c_im == 0, "iterated integral of real shapes must be real"
        if c_re:
            out[q] = c_re * scale
    return tuple(sorted(out.items()))


def _compositions(k: int) -> list[list[tuple[int, int]]]:
    """All splittings of ``range(k)`` into consecutive nonempty blocks."""
    if k == 0:
        return [[]]
    out = []
    for cut in product((False, True), repeat=k - 1):
        blocks, start = [], 0
        for i, c in enumerate(cut, start=1):
            if c:
                blocks.append((start, i))
                start = i
        blocks.append((start, k))
        out.append(blocks)
    return out


@lru_cache(maxsize=None)
def _log_signature(shapes: tuple[Shape, ...]) -> tuple[tuple[int, Fraction], ...]:
    """Coefficient of the word in ``log S``: ``sum (-1)^(r+1)/r prod S[u_i]`` over w = u_1..u_r."""
    total: PiNum = {}
    for blocks in _compositions(len(shapes)):
        r = len(blocks)
        term: PiNum = {0: Fraction((-1) ** (r + 1), r)}
        for a, b in blocks:
            term = _mul(term, dict(_signature(shapes[a:b])))
            if not term:
                break
        total = _add(total, term)
    return tuple(sorted(total.items()))


# ------------------------------------------------------------------------ Hall basis (deg<=3)
Bracket = int | tuple  # i | (i, j) | ((i, j), k), 1-based inputs


def _expand(b) -> dict[Word, int]:
    """A bracket (nested pairs of 1-based letters) as a word polynomial, ``[x,y] = xy - yx``."""
    if isinstance(b, int):
        return {(b,): 1}
    x, y = _expand(b[0]), _expand(b[1])
    out: dict[Word, int] = {}
    for wx, cx in x.items():
        for wy, cy in y.items():
            out[wx + wy] = out.get(wx + wy, 0) + cx * cy
            out[wy + wx] = out.get(wy + wx, 0) - cx * cy
    return {w: c for w, c in out.items() if c}


def _basis(m: int, k: int) -> list:
    if k == 1:
        return list(range(1, m + 1))
    pairs = [(i, j) for i in range(1, m + 1) for j in range(i + 1, m + 1)]
    if k == 2:
        return pairs
    return [((i, j), h) for (i, j) in pairs for h in range(i, m + 1)]


def _decompose(tensor: dict[Word, PiNum], m: int, k: int) -> list[tuple[Bracket, PiNum]]:
    """Hall-basis coordinates of a homogeneous Lie element given on words (exact, checked).

    ``[[i,j],l]`` with ``l != i`` is the only basis element containing the word ``ijl``; for
    ``l == i`` the word ``iji`` appears twice in it and in no other element."""
    out = []
    residual = {w: dict(c) for w, c in tensor.items() if c}
    for b in _basis(m, k):
        lead = b if k == 1 else (b if k == 2 else (b[0][0], b[0][1], b[1]))
        word = (lead,) if k == 1 else tuple(lead)
        c = residual.get(word, {})
        if k == 3 and b[1] == b[0][0]:
            c = {q: v / 2 for q, v in c.items()}
        if not c:
            continue
        out.append((b, c))
        for w, e in _expand(b).items():
            residual[w] = _add(residual.get(w, {}), c, Fraction(-e))
    leftover = {w: c for w, c in residual.items() if c}
    assert not leftover, f"degree-{k} element is not a Lie polynomial: {leftover}"
    return out


def bracket_str(b: Bracket) -> str:
    """Paper notation: ``f1``, ``[f1, f2]``, ``[[f1, f2], f1]``."""
    if isinstance(b, int):
        return f"f{b}"
    return f"[{bracket_str(b[0])}, {bracket_str(b[1])}]"


def basis_coordinates(b: Bracket, m: int) -> dict[str, Fraction]:
    """A bracket such as ``((2, 1), 1)`` (i.e. ``[[f2, f1], f1]``) in the Hall basis used here."""
    k = len(next(iter(_expand(b))))
    tensor = {w: {0: Fraction(c)} for w, c in _expand(b).items()}
    return {bracket_str(e): c[0] for e, c in _decompose(tensor, m, k)}


# ------------------------------------------------------------------------------ the controls
@dataclass(frozen=True)
class _Letter:
    input: int
    shape: Shape
    signed: bool          # carries sign(a): the cos of an S2 entry (eq. phi)

    @cached_property
    def freqs(self) -> frozenset[int]:
        return frozenset(abs(n) for n, _, _ in self.shape[1])


@dataclass(frozen=True)
class _Entry:
    kind: str
    indices: tuple[int, ...]
    freqs: tuple[int, ...]

    @cached_property
    def letters(self) -> tuple[_Letter, ...]:
        if self.kind == "S1":
            return (_Letter(self.indices[0], CONST, False),)
        if self.kind == "S2":
            (j1, j2), (K,) = self.indices, self.freqs
            return _Letter(j1, _cos(K), True), _Letter(j2, _sin(K), False)
        (l1, l2, l3), (k1, k2) = self.indices, self.freqs
        return (_Letter(l1, _cos(k1), False), _Letter(l2, _sin(k2), False),
                _Letter(l3, _shape_mul(_cos(k1), _sin(k2)), False))

    @property
    def amplitude(self) -> float:
        """The eps- and a-free constant shared by the entry's letters (eq. phi)."""
        if self.kind == "S1":
            return 1.0
        if self.kind == "S2":
            return 2.0 * math.sqrt(math.pi * self.freqs[0])
        _, _, k3, k4 = s3_components(*self.freqs)
        return 2.0 * math.copysign(abs(2 * math.pi ** 2 * k3 * k4) ** (1 / 3), k4)

    @property
    def letter_names(self) -> tuple[str, ...]:
        """What each of :attr:`letters` is, in words (eq. phi), aligned with them."""
        if self.kind == "S1":
            return (f"the constant on input {self.indices[0]}",)
        if self.kind == "S2":
            return (f"the cosine on input {self.indices[0]}",
                    f"the sine on input {self.indices[1]}")
        l1, l2, l3 = self.indices
        return (f"the cosine on input {l1}", f"the sine on input {l2}",
                f"the product on input {l3}")

    def words(self) -> str:
        """The entry, its frequencies and where its oscillations go, in words (eq. phi)."""
        if self.kind == "S1":
            return f"the S1 input {self.indices[0]} (constant)"
        if self.kind == "S2":
            (j1, j2), (K,) = self.indices, self.freqs
            return (f"the S2 pair {self.indices} at K = {K} (cosine on input {j1}, sine on "
                    f"input {j2})")
        (l1, l2, l3), (k1, k2) = self.indices, self.freqs
        return (f"the S3 triple {self.indices} at (K1, K2) = ({k1}, {k2}) (cosine on input {l1} "
                f"at {k1}, sine on input {l2} at {k2}, their product on input {l3} at "
                f"{k1 + k2} and {k2 - k1})")

    def exact_power(self, n: int) -> Optional[PiNum]:
        """``amplitude^n`` exactly, when it is rational times a power of pi."""
        if self.kind == "S1":
            return {0: Fraction(1)}
        if self.kind == "S2" and n % 2 == 0:            # (4 pi K)^(n/2)
            return {-(n // 2): Fraction(4 * self.freqs[0]) ** (n // 2)}
        if self.kind == "S3" and n % 3 == 0:            # (16 pi^2 K3 K4)^(n/3)
            _, _, k3, k4 = s3_components(*self.freqs)
            return {-2 * (n // 3): Fraction(16 * k3 * k4) ** (n // 3)}
        return None

    def monomial(self, n: int, parity: int) -> str:
        """This entry's factor of the amplitude monomial: n letters, parity of sign(a)s."""
        if self.kind == "S1":
            return f"a{self.indices[0]}"
        name = "a" + "".join(map(str, self.indices))
        if self.kind == "S2":
            if n == 2:
                return name if parity else f"|{name}|"
            return (f"sign({name}) " if parity else "") + f"|{name}|^({n}/2)"
        return name if n == 3 else (f"cbrt({name})" if n == 1 else f"cbrt({name})^{n}")


def _entries(cols: Columns) -> list[tuple[str, _Entry]]:
    """``(label, entry)`` for every S-entry, validated, in the column order of F."""
    out: list[tuple[str, _Entry]] = []
    position = {"S1": 0, "S2": 0, "S3": 0}
    for kind, idx, K, _ in cols:
        _inputs(cols.m, idx)
        if kind == "S2" and (len(idx) != 2 or idx[0] == idx[1] or int(K[0]) != K[0] or
                             K[0] <= 0):
            raise ValueError(f"S2 entry {idx}: need j1 != j2 and an integer K > 0 (got {K[0]})")
        if kind == "S3" and (len(idx) != 3 or idx[0] == idx[1] or len(K) != 2 or
                             any(int(k) != k or k <= 0 for k in K) or K[0] == K[1]):
            raise ValueError(f"S3 entry {idx}: need l1 != l2 and integers K1 != K2 > 0 "
                             f"(got {K})")
        label = f"{kind}[{position[kind]}] {idx[0] if kind == 'S1' else idx}"
        position[kind] += 1
        out.append((label, _Entry(kind, idx, tuple(int(k) for k in K))))
    return out


def _inputs(m: int, idx: Sequence[int]) -> None:
    if any(not 1 <= i <= m for i in idx):
        raise ValueError(f"input indices {tuple(idx)} out of range 1..{m}")


def order_table(below: Optional[Fraction] = REMAINDER) -> list[tuple[tuple[str, ...], Fraction]]:
    """Kinds of letter combinations with ``k - sum alpha < below`` (all if None), ``k <= 3``.

    With the alphas of eq. ``cont`` and ``below = 4/3``: S1, S2, S3 (k = 1); S2-S2 (1),
    S2-S3 (5/6), S3-S3 (2/3); S2-S3-S3 (7/6), S3-S3-S3 (1). S1 letters never enter a
    combination of k >= 2 below 4/3 (S1-S3 is exactly 4/3), and k >= 4 is impossible."""
    out: list[tuple[tuple[str, ...], Fraction]] = []
    for k in range(1, MAX_DEGREE + 1):
        for kinds in combinations_with_replacement(sorted(ALPHA), k):
            order = k - sum((ALPHA[x] for x in kinds), Fraction(0))
            if below is None or order < below:
                out.append((kinds, order))
    return out


def _groups(entries: Sequence[tuple[str, _Entry]], below: Optional[Fraction],
            containing: Optional[int] = None) -> Iterator[tuple[tuple[int, ...], Fraction]]:
    """Multisets of entry positions (sorted) per :func:`order_table` row."""
    by_kind = {kind: [p for p, (_, e) in enumerate(entries) if e.kind == kind] for kind in ALPHA}
    for kinds, order in order_table(below):
        parts = [combinations_with_replacement(by_kind[kind], kinds.count(kind))
                 for kind in sorted(set(kinds))]
        for choice in product(*parts):
            group = tuple(sorted(p for part in choice for p in part))
            if containing is None or containing in group:
                yield group, order


# --------------------------------------------------------------------------- one group, exact
def _may_be_nonzero(letters: Sequence[_Letter]) -> bool:
    """Sound pre-filter for one word of zero-mean letters (every frequency nonzero).

    With ``Y`` the oscillating primitives, ``S_ab = area(a, b)`` and ``S_abc = T_abc +
    area(a, b) Y_c(0) - Y_a(0) area(b, c)``, where ``T_abc`` needs exponents with
    ``nu_a + nu_b + nu_c = 0`` and an area needs ``nu_a + nu_b = 0`` (same |frequency|)."""
    if not PREFILTER or any(0 in x.freqs for x in letters):
        return True
    if len(letters) == 1:
        return False
    if len(letters) == 2:
        return bool(letters[0].freqs & letters[1].freqs)
    a, b, c = letters
    if any(_signature((x.shape, y.shape)) for x, y in ((a, b), (b, c))):
        return True
    return any(max(x, y, z) * 2 == x + y + z for x in a.freqs for y in b.freqs for z in c.freqs)


@dataclass(frozen=True)
class _Part:
    parity: tuple[int, ...]                   # sign(a) parity per S2 member
    target: Optional[Bracket]                 # the bracket eq. a wants, if intended
    scaled: Optional[PiNum]                   # its exact coefficient over eps * a
    others: tuple[tuple[Bracket, PiNum], ...]  # every other nonzero basis coefficient


def _target(members: Sequence[tuple[_Entry, int]], parity: tuple[int, ...]) -> Optional[Bracket]:
    """The bracket eq. ``a`` wants from a group of one entry (and sign parity), if any."""
    if len(members) != 1:
        return None
    e, n = members[0]
    if e.kind == "S1" and n == 1:
        return e.indices[0]
    if e.kind == "S2" and n == 2 and parity == (1,):
        return tuple(e.indices)
    if e.kind == "S3" and n == 3:
        l1, l2, l3 = e.indices
        return ((l1, l2), l3)
    return None


@lru_cache(maxsize=None)
def _analyse(m: int, members: tuple[tuple[_Entry, int], ...]) -> tuple[_Part, ...]:
    """Exact degree-k Lie content of one group (entries with multiplicities), per parity."""
    slots = [j for j, (_, n) in enumerate(members) for _ in range(n)]
    k = len(slots)
    s2 = [j for j, (e, _) in enumerate(members) if e.kind == "S2"]
    tensors: dict[tuple[int, ...], dict[Word, PiNum]] = {}
    for arrangement in sorted(set(permutations(slots))):
        for letters in product(*(members[j][0].letters for j in arrangement)):
            if not _may_be_nonzero(letters):
                continue
            value = _log_signature(tuple(x.shape for x in letters))
            if not value:
                continue
            parity = tuple(sum(x.signed for x, j in zip(letters, arrangement) if j == s) % 2
                           for s in s2)
            word = tuple(x.input for x in letters)
            tensor = tensors.setdefault(parity, {})
            tensor[word] = _add(tensor.get(word, {}), dict(value))
    wanted = (1,) if members[0][0].kind == "S2" else ()
    parities = set(tensors) | ({wanted} if _target(members, wanted) is not None else set())
    parts = []
    for parity in sorted(parities):
        tensor = dict(tensors.get(parity, {}))
        target, scaled = _target(members, parity), None
        if target is not None:
            t = _expand(target)
            lead = min(t)
            lam = {q: c / t[lead] for q, c in tensor.get(lead, {}).items()}
            scaled = lam    # a target is one entry of 1, 2 or 3 letters: exact_power is not None
            for e, n in members:
                scaled = _mul(scaled, e.exact_power(n))  # type: ignore[arg-type]
            for w, c in t.items():
                tensor[w] = _add(tensor.get(w, {}), lam, Fraction(-c))
        others = tuple(_decompose(tensor, m, k))
        if target is not None or others:
            parts.append(_Part(parity, target, scaled, others))
    return tuple(parts)


def _group_terms(m: int, entries: Sequence[tuple[str, _Entry]], group: tuple[int, ...],
                 order: Fraction) -> tuple[list[Term], list[str]]:
    distinct = sorted(set(group))
    members = tuple((entries[p][1], group.count(p)) for p in distinct)
    labels = tuple(entries[p][0] for p in group)
    kinds = "-".join(entries[p][1].kind for p in group)
    amp = math.prod(e.amplitude ** n for e, n in members)
    s2 = [j for j, (e, _) in enumerate(members) if e.kind == "S2"]
    terms: list[Term] = []
    problems: list[str] = []
    for part in _analyse(m, members):
        par = dict(zip(s2, part.parity))
        monomial = " ".join(e.monomial(n, par.get(j, 0)) for j, (e, n) in enumerate(members))
        if part.target is not None:
            value = _float(part.scaled)  # type: ignore[arg-type]  # set whenever target is
            if part.scaled:
                terms.append(Term(labels, kinds, order, bracket_str(part.target), value, True,
                                  monomial))
            if part.scaled != {0: Fraction(1)}:
                # eq. a needs exactly +1 (docs/paper-notes.md#descent-sign): report the excess too
                problems.append(f"{kinds} ({', '.join(labels)}): the intended "
                                f"{bracket_str(part.target)} has coefficient {value:.6g}, "
                                f"eq. a needs 1")
                terms.append(Term(labels, kinds, order, bracket_str(part.target), value - 1.0,
                                  False, monomial))
        for b, c in part.others:
            terms.append(Term(labels, kinds, order, bracket_str(b), _float(c) * amp, False,
                              monomial, _group_words(members),
                              _relation([entries[p][1] for p in group], _letters_of(b))))
    return terms, problems


def _group_words(members: Sequence[tuple[_Entry, int]]) -> str:
    """The entries of a group in words: ``the S2 pair .. and the S3 triple .. twice``."""
    times = {1: "", 2: " twice", 3: " three times"}
    return " and ".join(e.words() + times[n] for e, n in members)


def _letters_of(b: Bracket) -> list[int]:
    """The inputs of a bracket's letters, sorted: ``[[f1, f2], f2]`` has (1, 2, 2)."""
    return sorted(_expand(b).popitem()[0])


def _relation(slots: Sequence[_Entry], inputs: list[int]) -> str:
    """One coincidence of frequencies through which the group's letters on ``inputs`` can
    excite the bracket (``1 + 3 = 4 (the sine on input 2, ...)``), or ``""``: a product of
    oscillations has a nonzero mean over one interval only if its frequencies add up to 0."""
    for picks in product(*(tuple(zip(e.letters, e.letter_names)) for e in slots)):
        if sorted(x.input for x, _ in picks) != inputs:
            continue
        moving = [(x, name) for x, name in picks if 0 not in x.freqs]
        if len(moving) < 2:
            continue
        for nus in product(*(sorted(x.freqs) for x, _ in moving)):
            for signs in product((1, -1), repeat=len(nus)):
                if signs[0] < 0 or sum(c * v for c, v in zip(signs, nus)) != 0:
                    continue
                left = [str(v) for c, v in zip(signs, nus) if c > 0]
                right = [str(v) for c, v in zip(signs, nus) if c < 0]
                names = ", ".join(f"{name} at {v}" for (_, name), v in zip(moving, nus))
                return f"{' + '.join(left)} = {' + '.join(right)} ({names})"
    return ""


# ---------------------------------------------------------------------------------- reports
@dataclass(frozen=True)
class Term:
    """One nonzero bracket coefficient of ``x(eps) - x0`` below the ``eps^(4/3)`` remainder.

    The displacement carries ``coefficient * eps^order * monomial(a) * bracket``."""
    entries: tuple[str, ...]
    kinds: str
    order: Fraction
    bracket: str
    coefficient: float
    intended: bool
    monomial: str = ""
    words: str = ""                   # the entries, their frequencies and inputs, in words
    relation: str = ""                # a coincidence of frequencies that excites the bracket

    def describe(self) -> str:
        """The term in words: which entries (inputs, frequencies), the coincidence of their
        frequencies, the bracket and its order, and why it matters."""
        who = self.words or f"{self.kinds} ({', '.join(self.entries)})"
        through = f" through the frequencies {self.relation}" if self.relation else ""
        what = self.bracket if self.intended else f"the unintended bracket {self.bracket}"
        text = (f"{who} excite{'' if ' and ' in who else 's'} {what}{through}, at order "
                f"eps^({self.order}) ({self.kinds})")
        if self.intended:
            return text
        why = ("one interval moves the state along it as much as down the gradient of P, so P "
               "may not decrease" if self.order <= 1 else "for small eps the state drifts along "
               "it faster than the theorem allows, so P decreases less reliably")
        return f"{text}: it {self.severity} ({why})"

    @property
    def severity(self) -> str:
        if self.intended:
            return "intended"
        if self.order <= 1:
            return "breaks the first-order averaging"
        return (f"dominates the eps^(4/3) remainder of Theorem 1, lowering the one-step "
                f"accuracy to eps^({self.order - 1})")

    def to_json(self) -> dict:
        return {"kinds": self.kinds, "entries": list(self.entries), "order": str(self.order),
                "bracket": self.bracket, "coefficient": self.coefficient,
                "monomial": self.monomial}


@dataclass(frozen=True)
class ResonanceReport:
    """All nonzero Lie-bracket terms of one interval of order below ``eps^(4/3)``."""
    ok: bool
    terms: tuple[Term, ...]
    problems: tuple[str, ...] = field(default=())   # intended terms missing or of wrong size

    @property
    def harmful(self) -> tuple[Term, ...]:
        return tuple(t for t in self.terms if not t.intended)

    @property
    def intended(self) -> tuple[Term, ...]:
        return tuple(t for t in self.terms if t.intended)

    @property
    def worst_order(self) -> Fraction | None:
        return min((t.order for t in self.harmful), default=None)

    def to_json(self) -> dict:
        return {"ok": self.ok, "harmful": [t.to_json() for t in self.harmful],
                "intended": [t.to_json() for t in self.intended],
                "problems": list(self.problems)}


def check(cols: Columns) -> ResonanceReport:
    """Exact Lie content of the controls of eqs. ``cont``/``phi`` below ``eps^(4/3)``.

    ``ok`` iff every intended term has coefficient exactly 1 (times ``eps a``, eq. ``a``) and
    no other bracket coefficient is nonzero: the exact condition Assumption 1 is sufficient
    for."""
    return lie_terms(cols)


def lie_terms(cols: Columns, below: Optional[Fraction] = REMAINDER) -> ResonanceReport:
    """:func:`check` for the combinations of order ``< below``; ``below=None`` takes every
    combination of degree <= 3 (then ``ok`` still judges all of them)."""
    entries = _entries(cols)
    terms: list[Term] = []
    problems: list[str] = []
    for group, order in _groups(entries, below):
        t, p = _group_terms(cols.m, entries, group, order)
        terms += t
        problems += p
    return ResonanceReport(not problems and all(t.intended for t in terms), tuple(terms),
                           tuple(problems))


def clear_caches() -> None:
    """Forget the memoised integrals and group analyses (for timing)."""
    for f in (_antiderivative, _exp_signature, _signature, _log_signature, _analyse):
        f.cache_clear()


# ----------------------------------------------------------------------------------- choose
def _literal_ok(K2: Sequence[int], K3: Sequence[tuple[int, int]]) -> bool:
    """Fast equivalent of ``not frequencies.assumption1(...)``: no ``|x| = |y| + |z|`` among
    the S3 frequencies except three different ``K_s`` of one entry, and distinct ``|K_j1j2|``."""
    if len({abs(k) for k in K2}) != len(K2):
        return False
    terms = [(abs(v), s, q) for q, pair in enumerate(K3)
             for s, v in enumerate(s3_components(*pair))]
    by_value: dict[int, list[tuple[int, int]]] = {}
    for v, s, q in terms:
        by_value.setdefault(v, []).append((s, q))
    for v1, s1, q1 in terms:
        for v2, s2, q2 in terms:
            for s3, q3 in by_value.get(v1 + v2, ()):
                if not (q1 == q2 == q3 and len({s1, s2, s3}) == 3):
                    return False
    return True


def choose(m: int, S1: Sequence[int], S2: Sequence[tuple[int, int]],
           S3: Sequence[tuple[int, int, int]], K2_given: Optional[Sequence[Optional[int]]] = None,
           K3_given: Optional[Sequence[Optional[tuple[int, int]]]] = None,
           bound: int = CHOOSE_BOUND, budget: int = CHOOSE_BUDGET
           ) -> tuple[tuple[int, ...], tuple[tuple[int, int], ...]]:
    """The smallest free frequencies passing Assumption 1 literally and :func:`check`.

    Given frequencies are kept (if they break Assumption 1 literally, the free ones add no
    further violation); free ones (``None``) are searched by increasing largest free
    value, then lexicographically (S2 values, then S3 pairs ``(K1, K2)`` with ``K1 < K2``). A
    depth-first search prunes a prefix as soon as its entries alone resonate (a resonance of a
    subsystem stays one of the whole system). Once it has analysed ``budget`` prefixes (many
    free entries) it falls back to a greedy choice, entry by entry: just as safe, not always
    the smallest. The budget counts work, not time: the choice does not depend on the machine."""
    S2 = [tuple(p) for p in S2]  # type: ignore[misc]  # tuple() forgets the pair's length
    S3 = [tuple(t) for t in S3]  # type: ignore[misc]  # and the triple's
    K2g = list(K2_given) if K2_given is not None else [None] * len(S2)
    K3g = [None if k is None else tuple(k) for k in K3_given] if K3_given is not None \
        else [None] * len(S3)
    if len(K2g) != len(S2) or len(K3g) != len(S3):
        raise ValueError("K2_given/K3_given must be aligned with S2/S3")
    f2 = [e for e, K in enumerate(K2g) if K is not None]
    f3 = [q for q, K in enumerate(K3g) if K is not None]
    sub: tuple[list, list, list, list] = (
        [S2[e] for e in f2], [K2g[e] for e in f2], [S3[q] for q in f3], [K3g[q] for q in f3])
    baseline = len(assumption1(*sub))   # given frequencies may break it; free ones add nothing

    def literal_ok(k2: list, k3: list, s2: list, s3: list) -> bool:
        return _literal_ok(k2, k3) if not baseline else len(assumption1(s2, k2, s3, k3)) == baseline

    rep = check(Columns.of(m, S1, sub[0], sub[2], sub[1], sub[3]))
    if not rep.ok:
        raise ValueError("the given frequencies resonate: " + "; ".join(
            [t.describe() for t in rep.harmful] + list(rep.problems)))
    free = [("S2", e) for e, K in enumerate(K2g) if K is None] + \
           [("S3", q) for q, K in enumerate(K3g) if K is None]
    memo: dict[tuple, bool] = {}

    def subsystem(values: tuple) -> tuple[list, list, list, list]:
        s2, k2, s3, k3 = (list(x) for x in sub)
        for (kind, i), v in zip(free, values):
            if kind == "S2":
                s2.append(S2[i])
                k2.append(v)
            else:
                s3.append(S3[i])
                k3.append(v)
        return s2, k2, s3, k3

    def valid(values: tuple) -> bool:
        if values not in memo:
            s2, k2, s3, k3 = subsystem(values)
            ok = literal_ok(k2, k3, s2, s3)
            if ok:
                entries = _entries(Columns.of(m, S1, s2, s3, k2, k3))
                new = len(S1) + (len(s2) - 1 if free[len(values) - 1][0] == "S2"
                                 else len(s2) + len(s3) - 1)
                for group, order in _groups(entries, REMAINDER, containing=new):
                    terms, problems = _group_terms(m, entries, group, order)
                    if problems or not all(t.intended for t in terms):
                        ok = False
                        break
            memo[values] = ok
        return memo[values]

    def domain(kind: str, top: int) -> list:
        return [K for K in range(1, top + 1)] if kind == "S2" else \
            [(a, b) for a in range(1, top + 1) for b in range(a + 1, top + 1)]

    def search(values: tuple, top: int) -> Optional[tuple]:
        if len(memo) > budget:
            raise TimeoutError
        if len(values) == len(free):
            return values
        for v in domain(free[len(values)][0], top):
            if valid(values + (v,)) and (found := search(values + (v,), top)) is not None:
                return found
        return None

    def greedy() -> Optional[tuple]:
        """Entry by entry, the smallest value (by its largest frequency, then lexicographic)
        that keeps the prefix free of resonances: fast, not always the smallest maximum."""
        values: tuple = ()
        for kind, _ in free:
            options = sorted(domain(kind, 4 * bound),
                             key=lambda v: (v if kind == "S2" else (max(v), v)))
            value = next((v for v in options if valid(values + (v,))), None)
            if value is None:
                return None
            values += (value,)
        return values

    def searched() -> Iterator[Optional[tuple]]:
        try:
            for top in range(1, bound + 1):
                yield search((), top)
        except TimeoutError:            # too many free entries for the exhaustive search
            yield greedy()

    for found in searched():
        if found is None:
            continue
        K2: list = list(K2g)
        K3: list = list(K3g)
        for (kind, i), v in zip(free, found):
            (K2 if kind == "S2" else K3)[i] = v
        if len(assumption1(S2, K2, S3, K3)) != baseline or \
                not check(Columns.of(m, S1, S2, S3, K2, K3)).ok:
            raise AssertionError(f"pruned search accepted {K2}, {K3}")  # pragma: no cover
        return tuple(K2), tuple(tuple(p) for p in K3)
    raise ValueError(f"no frequencies with maximum <= {bound} pass Assumption 1 and the exact "
                     f"resonance check for S2={S2}, S3={S3} (given K2={K2g}, K3={K3g})")
