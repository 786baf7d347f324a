"""The columns of F(x): the index sets S1, S2, S3, their frequencies and m, as one value.

F's columns (eq. ``fmatrix``) are ``f_i`` (i in S1), ``[f_j1, f_j2]`` (S2) and
``[[f_l1, f_l2], f_l3]`` (S3), in that order; the coefficient ``a`` (eq. ``a``) and the control
terms (eqs. ``cont``/``phi``) follow the same order. Iterating a :class:`Columns` gives one
:class:`Entry` per column, so no caller keeps a column counter of its own. Plain ints only: the
independent reference reads it too, so this module imports nothing from the CasADi side.
"""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

Index2 = tuple[int, int]
Index3 = tuple[int, int, int]


class Entry(NamedTuple):
    """One column of F: its kind, its 1-based inputs, its frequencies and its 0-based index.

    ``K`` is ``()`` for S1, ``(K,)`` for S2 and ``(K1, K2)`` for S3."""

    kind: str
    inputs: tuple[int, ...]
    K: tuple[int, ...]
    column: int

    @property
    def label(self) -> str:
        """The column as a bracket: ``f1``, ``[f1, f2]``, ``[[f1, f2], f1]``."""
        f = [f"f{i}" for i in self.inputs]
        if self.kind == "S1":
            return f[0]
        if self.kind == "S2":
            return f"[{f[0]}, {f[1]}]"
        return f"[[{f[0]}, {f[1]}], {f[2]}]"


def index_sets(S1: Sequence[int], S2: Sequence[Sequence[int]], S3: Sequence[Sequence[int]]
               ) -> tuple[tuple[int, ...], ...]:
    """The inputs of the columns of index sets without frequencies (the bracket search)."""
    return (*((i,) for i in S1), *(tuple(p) for p in S2), *(tuple(t) for t in S3))


@dataclass(frozen=True)
class Columns:
    """m and the index sets (1-based) with their frequencies: one K per S2 entry, one pair
    ``(K1, K2)`` per S3 entry."""

    m: int
    S1: tuple[int, ...]
    S2: tuple[Index2, ...]
    S3: tuple[Index3, ...]
    K2: tuple[int, ...]
    K3: tuple[Index2, ...]

    def __post_init__(self) -> None:
        if len(self.K2) != len(self.S2) or len(self.K3) != len(self.S3):
            raise ValueError("K2/K3 must have one frequency (pair) per S2/S3 entry")

    @classmethod
    def of(cls, m: int, S1: Sequence[int], S2: Sequence[Sequence[int]],
           S3: Sequence[Sequence[int]], K2: Sequence[int], K3: Sequence[Sequence[int]]
           ) -> Columns:
        """Columns from any sequences (lists from TOML or JSON), as tuples."""
        return cls(m, tuple(S1), tuple(tuple(p) for p in S2),  # type: ignore[misc]
                   tuple(tuple(t) for t in S3), tuple(K2),  # type: ignore[misc]
                   tuple(tuple(k) for k in K3))  # type: ignore[misc]

    def __iter__(self) -> Iterator[Entry]:
        kinds = [*(("S1", (i,), ()) for i in self.S1),
                 *(("S2", tuple(p), (K,)) for p, K in zip(self.S2, self.K2)),
                 *(("S3", tuple(t), tuple(k)) for t, k in zip(self.S3, self.K3))]
        for column, (kind, inputs, K) in enumerate(kinds):
            yield Entry(kind, inputs, K, column)

    def __len__(self) -> int:
        return len(self.S1) + len(self.S2) + len(self.S3)

    @property
    def inputs(self) -> tuple[tuple[int, ...], ...]:
        """The inputs of every column, in the order of F."""
        return tuple(e.inputs for e in self)

    @property
    def oscillating(self) -> bool:
        """Whether any control term oscillates (an S2 or S3 entry)."""
        return bool(self.S2 or self.S3)

    def to_json(self) -> dict[str, Any]:
        return {"S1": list(self.S1), "S2": [list(p) for p in self.S2],
                "S3": [list(t) for t in self.S3],
                "frequencies": {"S2": list(self.K2), "S3": [list(k) for k in self.K3]}}
