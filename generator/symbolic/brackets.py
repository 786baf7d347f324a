"""Automatic choice of the index sets S1, S2, S3: which fields and brackets make up F(x).

The rank condition (eq. ``rank``) asks for n vector fields f_i and Lie brackets [f_j1, f_j2],
[[f_l1, f_l2], f_l3] whose matrix F(x) (eq. ``fmatrix``) is nonsingular on the free space. When a
spec gives no ``[brackets]``, or only some of S1, S2, S3, :func:`choose` picks the missing sets:

1. **Lowest order first**: the fewest order-3 brackets, then the fewest order-2 brackets, so as
   many plain fields as possible. Higher orders cost the most: the S2 amplitudes grow like
   ``eps^(-1/2)``, the S3 ones like ``eps^(-2/3)``, and every bracket adds frequencies that
   Assumption 1 has to keep apart.
2. **Then the best worst-case conditioning**: among sets of the same order profile, the one with
   the smallest ``alpha = max_x ||F(x)^-1||_2 = 1 / min_x sigma_min(F(x))`` over the points, the
   constant by which Theorem 1 bounds the controls.

A set qualifies when F is nonsingular at every point (``sigma_min > SINGULAR * sigma_max``, as
in :func:`generator.symbolic.rank_check`) and ``det F`` keeps one sign over the points: a sign
change means F is singular on a surface between two sampled points (in the free space, if it
is connected) even when no sample lies on it; the rigid body's ``{f1, f2, [f1, f2]}`` with
``det F = 2 (x1 + x2)`` is such a set. A zero of even multiplicity between the samples is not
detected.

The search evaluates every candidate column once over all points (one mapped CasADi
Function), skips order profiles that the ranks of the candidate pools rule out, and tests the
sets of each profile with batched SVDs: on 8 points, on ``screen`` points for the survivors,
then the best-conditioned on all points. When the next profile has more sets than the rest
of the budget (``max_sets``), one greedy pass completes the set instead (lowest order first,
each step the column that keeps the partial F best conditioned) and :attr:`Choice.note` says
so; m = 3, n = 6 (14 candidates, 3003 sets of 6 in all) is always searched exhaustively.

All of it runs on a :class:`Budget` of symbolic work (brackets estimated before they are built,
comparisons, the numeric search), so that fields whose brackets would blow up, or too many
inputs, fail in seconds with :class:`GraphError` instead of exhausting memory or time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations, islice, product
from typing import Iterable, Iterator, NoReturn, Sequence

import casadi as ca
import numpy as np

from .columns import index_sets
from .lie import SINGULAR, bracket, columns

Index = tuple[int, ...]
Given = tuple[tuple | None, tuple | None, tuple | None]

MAX_SETS = 10_000      # sets tested exhaustively before the search turns greedy
FIRST = 8              # points of the first screening stage
CONFIRM = 16           # best screened sets confirmed on all points at a time
CHUNK = 40_000         # matrices per batched SVD
MAX_NODES = 10_000_000  # symbolic work of the brackets, in node operations (see Budget)
COMPARE_COST = 500      # node operations charged per comparison of two columns, on top of sizes
SEARCH_COST = 1 / 30    # node operations charged per number the search compares (see choose)


@dataclass(frozen=True)
class Choice:
    """The chosen index sets (1-based) and the conditioning of F over the points."""

    S1: tuple[int, ...]
    S2: tuple[tuple[int, int], ...]
    S3: tuple[tuple[int, int, int], ...]
    min_singular_value: float    # min over the points of sigma_min(F)
    alpha: float                 # max over the points of ||F^-1||_2
    candidates: int              # distinct candidate columns considered
    combinations: int            # sets (or partial sets, when greedy) evaluated
    note: str = ""               # set when the choice was not found exhaustively


class BracketError(ValueError):
    """No set of fields and brackets of order <= 3 spans R^n at every point."""

    def __init__(self, message: str, rank: int, point: tuple[float, ...]) -> None:
        super().__init__(message)
        self.rank = rank          # the largest rank reached (numerically, at the worst point)
        self.point = point        # a point where that rank is reached


def candidates(fields: Sequence[ca.SX], x: ca.SX, budget: Budget | None = None
               ) -> list[tuple[str, tuple[int, ...], ca.SX]]:
    """The distinct candidate columns, lowest order first, with 1-based indices.

    ``("S1", (i,), f_i)``; ``("S2", (i, j), [f_i, f_j])`` for i < j (``[f_j, f_i]`` is its
    negative); ``("S3", (i, j, k), [[f_i, f_j], f_k])`` for i < j and k >= i. The triples with
    k < i are dropped: then i, j, k are distinct and by the Jacobi identity
    ``[[f_j, f_k], f_i] = [[f_i, f_k], f_j] - [[f_i, f_j], f_k]``, so of each Jacobi triple
    the two members whose first index is the smallest, (i, j, k) and (i, k, j), are kept. The
    kept brackets span, at each x, everything the dropped ones do. Columns that simplify to
    zero, or to plus or minus an earlier column, are skipped. The work is charged to
    ``budget`` (a new :class:`Budget` of :data:`MAX_NODES` if None): :class:`GraphError` beyond.
    """
    m = len(fields)
    budget = Budget(x) if budget is None else budget
    raw: list[tuple[str, Index, ca.SX]] = [("S1", (i,), ca.SX(fields[i - 1]))
                                           for i in range(1, m + 1)]
    pairs = {(i, j): budget.bracket(fields[i - 1], fields[j - 1])
             for i in range(1, m + 1) for j in range(i + 1, m + 1)}
    raw += [("S2", ij, b) for ij, b in pairs.items()]
    raw += [("S3", (i, j, k), budget.bracket(b, fields[k - 1]))
            for (i, j), b in pairs.items() for k in range(i, m + 1)]
    kept: list[tuple[str, Index, ca.SX]] = []
    for kind, index, col in raw:
        if budget.compare(col, col) and _zero(col):
            continue
        if any(budget.compare(col, c) and (_zero(col - c) or _zero(col + c)) for _, _, c in kept):
            continue
        kept.append((kind, index, col))
    return kept


class GraphError(ValueError):
    """The symbolic graph of the brackets would grow past the budget of :class:`Budget`."""


class Budget:
    """A bound on the symbolic work of bracket computation, so that a hostile spec fails in
    seconds instead of exhausting memory or time: every bracket is charged, before it is
    built, an upper estimate of its nodes (n times those of its two arguments), and every
    comparison of two columns their nodes plus :data:`COMPARE_COST`."""

    def __init__(self, x: ca.SX, limit: int | None = None) -> None:
        self.x, self.used = x, 0
        self.limit = MAX_NODES if limit is None else limit
        self._sizes: dict[int, tuple[ca.SX, int]] = {}     # by id, holding the expression

    def size(self, e: ca.SX) -> int:
        """Nodes of the algorithm that evaluates ``e`` (shared subexpressions once)."""
        if id(e) not in self._sizes:
            self._sizes[id(e)] = (e, ca.Function("size", [self.x], [e]).n_nodes())
        return self._sizes[id(e)][1]

    def charge(self, nodes: int) -> None:
        self.used += nodes
        if self.used > self.limit:
            raise GraphError(f"the Lie brackets of the fields would take more than "
                             f"{self.limit:.3g} symbolic node operations: simplify the fields,"
                             f" or list the index sets in [brackets]")

    def columns(self, fields: Sequence[ca.SX], S2: Sequence[tuple[int, int]],
                S3: Sequence[tuple[int, int, int]]) -> None:
        """Charge the estimate of the columns of :func:`generator.lie.columns`, unbuilt."""
        n, size = self.x.numel(), [0, *(self.size(f) for f in fields)]
        for j1, j2 in S2:
            self.charge(n * (size[j1] + size[j2]))
        for l1, l2, l3 in S3:
            inner = n * (size[l1] + size[l2])
            self.charge(inner + n * (inner + size[l3]))

    def bracket(self, f: ca.SX, g: ca.SX) -> ca.SX:
        self.charge(self.x.numel() * (self.size(f) + self.size(g)))
        return ca.simplify(bracket(f, g, self.x))

    def compare(self, a: ca.SX, b: ca.SX) -> bool:
        """Charge a comparison of ``a`` and ``b``; True, to chain it with the comparison."""
        self.charge(self.size(a) + self.size(b) + COMPARE_COST)
        return True


def choose(fields: Sequence[ca.SX], x: ca.SX, points: np.ndarray, n: int,
           given: Given = (None, None, None), *, screen: int = 200,
           max_sets: int = MAX_SETS, budget: Budget | None = None) -> Choice:
    """Choose S1, S2, S3 (keeping the ``given`` ones) so that F spans R^n at every point.

    ``points`` is ``(N, n)``, samples of the free space; ``given`` holds the spec's S1, S2, S3
    where it lists them, None where they are to be chosen. Raises :class:`BracketError` when no
    set qualifies, :class:`GraphError` when the brackets would exceed ``budget`` (one
    :class:`Budget` for the columns, the candidates and the search; a new one of
    :data:`MAX_NODES` if None), ``ValueError`` when the given sets do not fit the system.
    """
    given = _check_given(given, len(fields), n)
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    budget = Budget(x) if budget is None else budget
    budget.columns(fields, given[1] or (), given[2] or ())
    fixed = columns(fields, x, index_sets(*(g or () for g in given)))
    pool = [c for c in candidates(fields, x, budget) if given[_KIND[c[0]]] is None]
    cols = [*fixed, *(c[2] for c in pool)]
    # the search compares every pair of columns at every point (_redundant), then screens sets
    budget.charge(int(len(cols) ** 2 / 2 * len(pts) * n * SEARCH_COST))
    fun = ca.Function("columns", [x], [ca.horzcat(*cols)]) if cols else None
    search = _Search(fun, pts, n, len(fixed), [(_KIND[k], i) for k, i, _ in pool], given,
                     screen, max_sets)
    return search.run()


def given_sets(spec) -> Given:
    """A spec's S1, S2, S3 where its ``[brackets]`` lists them, None where it does not."""
    return tuple(getattr(spec, k) if k in spec.given else None
                 for k in ("S1", "S2", "S3"))   # type: ignore[return-value]  # tuple() of 3


# -- the search -----------------------------------------------------------------------------
_KIND = {"S1": 0, "S2": 1, "S3": 2}
Profile = tuple[int, int, int]       # free columns of order 1, 2, 3


class _Search:
    """The columns ``V[p, :, c]`` at every point p: the given ones first, then the free pool."""

    def __init__(self, fun: ca.Function | None, points: np.ndarray, n: int, g: int,
                 pool: list[tuple[int, Index]], given: Given, screen: int, max_sets: int) -> None:
        self.fun, self.points, self.n, self.g, self.given = fun, points, n, g, given
        self.N = points.shape[0]
        V = _evaluate(fun, points, n, g + len(pool))
        self.keep = list(range(g))
        for c in range(g, V.shape[2]):
            if not _redundant(V, c, self.keep):
                self.keep.append(c)
        self.V = V[:, :, self.keep]
        labels = [(-1, ())] * g + pool
        self.labels = [labels[c] for c in self.keep]
        self.by_kind = [[c for c in range(g, len(self.keep)) if self.labels[c][0] == k]
                        for k in range(3)]
        self.screen = _spread(np.arange(self.N), screen)
        self.first = _spread(self.screen, FIRST)
        self.max_sets, self.budget, self.tested = max_sets, max_sets, 0
        self.note = ""
        self.best_rank = -1
        self.best_set: tuple[int, ...] = ()

    def run(self) -> Choice:
        self._pool_spans()
        for profile in self._profiles():
            count = math.prod(math.comb(len(self.by_kind[k]), profile[k]) for k in range(3))
            if count > self.budget:
                self.note = (f"greedy choice: the {count} sets of order profile {profile} "
                             f"exceed the search budget of {self.max_sets}, so the result may "
                             f"not be the lowest-order or best-conditioned set")
                found = self._greedy()
            else:
                self.budget -= count
                found = self._exhaustive(profile)
            if found is not None:
                return self._choice(found)
            if self.note:
                break
        self._fail()

    # -- order profiles, fewest order-3 then fewest order-2 first -----------------------------
    def _profiles(self) -> Iterator[Profile]:
        need = self.n - self.g
        r1 = self._pool_rank(self.by_kind[0])[0].min()
        r12 = self._pool_rank(self.by_kind[0] + self.by_kind[1])[0].min()
        for n3 in range(need + 1):
            for n2 in range(need - n3 + 1):
                profile = (need - n2 - n3, n2, n3)
                if any(profile[k] and self.given[k] is not None for k in range(3)):
                    continue
                if any(profile[k] > len(self.by_kind[k]) for k in range(3)):
                    continue
                if self.g + profile[0] > r1 or self.g + profile[0] + profile[1] > r12:
                    continue      # the fields (with the order-2 brackets) would be dependent
                yield profile

    def _pool_rank(self, pool: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The rank of the given columns together with ``pool`` at every point, and sigma_n."""
        cols = list(range(self.g)) + pool
        if not cols:
            return np.zeros(self.N, int), np.zeros(self.N)
        M = self.V[:, :, cols]
        finite = np.isfinite(M).all(axis=(1, 2))
        sigma = np.linalg.svd(np.where(finite[:, None, None], M, 0.0), compute_uv=False)
        rank = np.where(finite, (sigma > SINGULAR * sigma[:, :1]).sum(axis=1), 0)
        last = sigma[:, self.n - 1] if sigma.shape[1] >= self.n else np.zeros(self.N)
        return rank, np.where(finite, last, 0.0)

    def _pool_spans(self) -> None:
        """Refuse at once where even all candidates together do not span R^n."""
        rank, last = self._pool_rank(self.by_kind[0] + self.by_kind[1] + self.by_kind[2])
        worst = int(np.lexsort((last, rank))[0])
        if rank[worst] < self.n:
            given = self._given_text()
            why = "the system needs brackets of order 4 or more, or loses rank in the free space"
            if given:
                why += ", or the given sets leave out brackets it needs"
            raise BracketError(
                f"no fields and brackets of order <= 3{given} span R^{self.n}: rank "
                f"{rank[worst]} at x = {_vec(self.points[worst])} ({why})",
                int(rank[worst]), _tuple(self.points[worst]))

    # -- one profile, exhaustively: screen on few points, then more, then confirm on all ------
    def _exhaustive(self, profile: Profile) -> tuple[int, ...] | None:
        parts = [combinations(self.by_kind[k], profile[k]) for k in range(3)]
        sets = (tuple(range(self.g)) + sum(p, ()) for p in product(*parts))
        passed: list[tuple[float, tuple[int, ...]]] = []
        while batch := list(islice(sets, max(1, CHUNK // max(len(self.first), 1)))):
            self.tested += len(batch)
            S = self._screened(np.array(batch, dtype=int), self.first)
            if len(S):
                ok, alpha, rank = self._assess(S, self.screen)
                self._record(S[~ok], rank[~ok])
                passed += [(float(a), tuple(int(c) for c in s)) for a, s in zip(alpha[ok], S[ok])]
        order = sorted(range(len(passed)), key=lambda q: (passed[q][0], q))
        for start in range(0, len(order), CONFIRM):
            S = np.array([passed[q][1] for q in order[start:start + CONFIRM]], dtype=int)
            ok, alpha, rank = self._assess(S, None)
            self._record(S[~ok], rank[~ok])
            if ok.any():
                return tuple(int(c) for c in S[_first_min(np.where(ok, alpha, np.inf))])
        return None

    def _screened(self, S: np.ndarray, rows: np.ndarray) -> np.ndarray:
        ok, _, rank = self._assess(S, rows)
        self._record(S[~ok], rank[~ok])
        return S[ok]

    # -- greedily, past the budget: add the lowest-order column that keeps F best conditioned -
    def _greedy(self) -> tuple[int, ...] | None:
        chosen = list(range(self.g))
        while len(chosen) < self.n:
            scored = []
            for k in range(3):
                options = [c for c in self.by_kind[k] if c not in chosen]
                if options:
                    S = np.array([chosen + [c] for c in options], dtype=int)
                    self.tested += len(S)
                    score = self._partial_score(S)
                    scored.append((options, score))
                    if score.max() > SINGULAR:
                        break
            if not scored:
                return None
            options, score = max(scored, key=lambda o: o[1].max())
            chosen.append(options[_first_min(-score)])
        S = np.array([sorted(chosen)], dtype=int)
        ok, _, rank = self._assess(S, None)
        self._record(S[~ok], rank[~ok])
        return tuple(S[0]) if ok[0] else None

    def _partial_score(self, S: np.ndarray) -> np.ndarray:
        """The worst relative sigma_min of each (n x k) set over the screen points."""
        if S.shape[1] == self.n:
            ok, alpha, _ = self._assess(S, self.screen)
            return np.where(ok, 1.0 / alpha, 0.0)
        sigma, finite = self._sigma(S, self.screen)
        return np.where(finite, sigma[..., -1] / np.maximum(sigma[..., 0], 1e-300), 0.0).min(1)

    # -- evaluation ---------------------------------------------------------------------------
    def _matrices(self, S: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
        """``(sets, points, n, k)``: the columns of each set at each point."""
        V = self.V if rows is None else self.V[rows]
        return V[:, :, S].transpose(2, 0, 1, 3)

    def _sigma(self, S: np.ndarray, rows: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        M = self._matrices(S, rows)
        finite = np.isfinite(M).all(axis=(2, 3))
        return np.linalg.svd(np.where(finite[..., None, None], M, 0.0), compute_uv=False), finite

    def _assess(self, S: np.ndarray, rows: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per n x n set: qualifies, alpha, rank at the worst point (n - 1 on a sign change)."""
        step = max(1, CHUNK // (self.N if rows is None else max(len(rows), 1)))
        out = [self._assess_chunk(S[i:i + step], rows) for i in range(0, len(S), step)]
        if not out:
            return np.zeros(0, bool), np.zeros(0), np.zeros(0, int)
        ok, alpha, rank = (np.concatenate(parts) for parts in zip(*out))
        return ok, alpha, rank

    def _assess_chunk(self, S: np.ndarray, rows: np.ndarray | None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        M = self._matrices(S, rows)
        finite = np.isfinite(M).all(axis=(2, 3))
        M = np.where(finite[..., None, None], M, 0.0)
        sigma = np.linalg.svd(M, compute_uv=False)
        smax, smin = sigma[..., 0], sigma[..., -1]
        regular = finite & (smin > SINGULAR * smax)
        sign = np.sign(np.linalg.det(M))
        flips = ((sign > 0) & regular).any(axis=1) & ((sign < 0) & regular).any(axis=1)
        ok = regular.all(axis=1) & ~flips
        rank = np.where(finite, (sigma > SINGULAR * smax[..., None]).sum(axis=2), 0).min(axis=1)
        rank = np.where(flips, np.minimum(rank, self.n - 1), rank)
        alpha = np.full(len(S), np.inf)
        alpha[ok] = 1.0 / smin[ok].min(axis=1)
        return ok, alpha, rank

    def _record(self, S: np.ndarray, rank: np.ndarray) -> None:
        """Remember the failed set of highest rank, for the error if none qualifies."""
        if len(S) and rank.max() > self.best_rank:
            q = int(np.argmax(rank))
            self.best_rank, self.best_set = int(rank[q]), tuple(int(c) for c in S[q])

    # -- results ------------------------------------------------------------------------------
    def _sets(self, cols: Sequence[int]) -> tuple[tuple, tuple, tuple]:
        chosen: list[list] = [[], [], []]
        for c in sorted(cols[self.g:]):
            kind, index = self.labels[c]
            chosen[kind].append(index[0] if kind == 0 else index)
        return tuple(self.given[k] if self.given[k] is not None else tuple(chosen[k])
                     for k in range(3))   # type: ignore[return-value]  # tuple() of 3

    def _choice(self, cols: tuple[int, ...]) -> Choice:
        sigma, _ = self._sigma(np.array([cols]), None)
        smallest = float(sigma[0, :, -1].min())
        S1, S2, S3 = self._sets(cols)
        return Choice(S1=S1, S2=S2, S3=S3, min_singular_value=smallest, alpha=1.0 / smallest,
                      candidates=len(self.keep) - self.g, combinations=self.tested,
                      note=self.note)

    def _fail(self) -> NoReturn:
        """No single set qualifies, although all candidates together span R^n at every point."""
        cols = self.best_set
        if not cols:
            raise BracketError(f"no set of {self.n} fields and brackets of order <= 3 "
                               f"spans R^{self.n}", self.n - 1, _tuple(self.points[0]))
        _, _, rank = self._assess(np.array([cols]), None)
        sigma, finite = self._sigma(np.array([cols]), None)
        sigma, finite = sigma[0], finite[0]
        rel = np.where(finite, sigma[:, -1] / np.maximum(sigma[:, 0], 1e-300), 0.0)
        at = np.where(finite, (sigma > SINGULAR * sigma[:, :1]).sum(axis=1), 0)
        r, flips = int(rank[0]), ""
        if at.min() <= r:
            point = _tuple(self.points[int(np.lexsort((rel, at))[0])])
        else:
            point = self._sign_change(cols)
            flips = (" (det F changes sign between two sampled points; x is on the segment "
                     "between them, where F is singular)")
        S1, S2, S3 = self._sets(cols)
        greedy = " (searched greedily past the budget: give [brackets])" if self.note else ""
        raise BracketError(
            f"no single set of {self.n} fields and brackets of order <= 3{self._given_text()} "
            f"spans R^{self.n} at every sampled point: the best, S1 = {_text(S1)}, "
            f"S2 = {_text(S2)}, S3 = {_text(S3)}, has rank {r} at x = {_vec(point)}"
            f"{flips}{greedy}", r, point)

    def _sign_change(self, cols: tuple[int, ...]) -> tuple[float, ...]:
        """Bisect det F between the closest two sampled points where its sign differs."""
        assert self.fun is not None, "a set was found, so there are columns to evaluate"
        det = np.linalg.det(self._matrices(np.array([cols]), None)[0])
        pos, neg = self.points[det > 0], self.points[det < 0]
        d = (pos ** 2).sum(1)[:, None] + (neg ** 2).sum(1)[None, :] - 2.0 * pos @ neg.T
        i, j = np.unravel_index(np.argmin(d), d.shape)
        lo, hi = pos[i], neg[j]
        index = [self.keep[c] for c in cols]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            s = np.linalg.det(np.array(self.fun(mid), dtype=float)[:, index])
            if not (s > 0 or s < 0):
                break
            lo, hi = (mid, hi) if s > 0 else (lo, mid)
        return _tuple(0.5 * (lo + hi))

    def _given_text(self) -> str:
        given = [f"{name} = {_text(g)}" for name, g in zip(("S1", "S2", "S3"), self.given)
                 if g is not None]
        return f" with the given {', '.join(given)}" if given else ""


# -- helpers --------------------------------------------------------------------------------
def _check_given(given: Given, m: int, n: int) -> Given:
    """The given sets as tuples, checked against m and n."""
    if len(given) != 3:
        raise ValueError("given must hold (S1, S2, S3), None for each set to be chosen")
    S1 = None if given[0] is None else tuple(int(i) for i in given[0])
    S2 = None if given[1] is None else tuple(tuple(int(i) for i in e) for e in given[1])
    S3 = None if given[2] is None else tuple(tuple(int(i) for i in e) for e in given[2])
    entries = [(i,) for i in S1 or ()] + list(S2 or ()) + list(S3 or ())
    if not all(1 <= i <= m for e in entries for i in e):
        raise ValueError(f"given index sets must use input indices 1..{m}")
    if any(len(e) != 2 or e[0] == e[1] for e in S2 or ()):
        raise ValueError("given S2 entries must be pairs [j1, j2] with j1 != j2")
    if any(len(e) != 3 or e[0] == e[1] for e in S3 or ()):
        raise ValueError("given S3 entries must be triples [l1, l2, l3] with l1 != l2")
    if any(len(set(S)) != len(S) for S in (S1, S2, S3) if S is not None):
        raise ValueError("a given index set lists an entry twice")
    if len(entries) > n:
        raise ValueError(f"the given sets hold {len(entries)} columns, more than n = {n}")
    return S1, S2, S3


def _evaluate(fun: ca.Function | None, points: np.ndarray, n: int, count: int) -> np.ndarray:
    """All columns at all points through one mapped Function: ``(N, n, count)``."""
    N = points.shape[0]
    if fun is None:
        return np.zeros((N, n, 0))
    values = np.array(fun.map(N)(points.T), dtype=float)      # n x (N count), a block per point
    return values.reshape(n, N, count).transpose(1, 0, 2).copy()


def _redundant(V: np.ndarray, c: int, earlier: Iterable[int], tol: float = 1e-12) -> bool:
    """Column c vanishes, or equals plus or minus an earlier column, at every point."""
    a = V[:, :, c]
    if not np.isfinite(a).all():
        return False
    if not np.any(a):
        return True
    for k in earlier:
        b = V[:, :, k]
        if np.isfinite(b).all():
            scale = max(np.abs(a).max(), np.abs(b).max())
            if np.abs(a - b).max() <= tol * scale or np.abs(a + b).max() <= tol * scale:
                return True
    return False


def _zero(v: ca.SX) -> bool:
    v = ca.simplify(ca.SX(v))
    return all(v[r].is_zero() for r in range(v.numel()))


def _spread(rows: np.ndarray, count: int) -> np.ndarray:
    """About ``count`` of ``rows``, evenly spread (all of them if there are fewer)."""
    if len(rows) <= count:
        return rows
    return rows[np.unique(np.linspace(0, len(rows) - 1, count).round().astype(int))]


def _first_min(values: np.ndarray, rtol: float = 1e-9) -> int:
    """The first index within ``rtol`` of the minimum: ties go to the earlier set."""
    best = values.min()
    return int(np.flatnonzero(values <= best + rtol * abs(best))[0])


def _text(entries: Sequence) -> str:
    return str([list(e) if isinstance(e, tuple) else e for e in entries])


def _vec(point: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(v):.6g}" for v in point) + "]"


def _tuple(point: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in point)
