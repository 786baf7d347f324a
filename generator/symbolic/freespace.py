"""The free space D: a sampling box, and samples of D by rejection (uniform or space-filling).

Works on numeric callables (points ``(N, n)`` to values ``(N,)`` or ``(N, k)``), so it does not
care which symbolic tool produced them.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

Batch = Callable[[np.ndarray], np.ndarray]
REACH = 1e6          # a workspace that reaches this far along an axis is called unbounded


class FreeSpaceError(ValueError):
    """The free space cannot be bounded or sampled."""


def derive_box(points: Sequence[Sequence[float]], workspace: Batch, rounds: int = 3) -> np.ndarray:
    """A box ``(n, 2)`` around the workspace, from axis-aligned rays.

    The rays start at ``points`` (x0 and the target), at their midpoint and then at the centre
    of the box found so far, and run until beta_0 < 0 (doubling, then bisection); then the box
    grows to the workspace points found by sampling just outside it (a rotated ellipse reaches
    past its axis rays). Give ``navigation.bounds`` to fix the box exactly.
    """
    pts = np.asarray(points, dtype=float)
    starts = [p for p in pts]
    box = np.stack([pts.min(axis=0), pts.max(axis=0)], axis=1)
    candidates = [pts.mean(axis=0)]
    for _ in range(rounds):
        for c in candidates:
            if workspace(c[None, :])[0] >= 0:
                starts.append(c)
        for p in starts:
            for i in range(pts.shape[1]):
                for direction in (-1.0, 1.0):
                    end = p[i] + direction * _ray(p, i, direction, workspace)
                    box[i, 0] = min(box[i, 0], end)
                    box[i, 1] = max(box[i, 1], end)
        starts = []
        candidates = [box.mean(axis=1)]
    box = _grow(box, workspace)
    width = box[:, 1] - box[:, 0]
    margin = 0.05 * np.where(width > 0, width, 1.0)
    return np.stack([box[:, 0] - margin, box[:, 1] + margin], axis=1)


def _grow(box: np.ndarray, workspace: Batch, draws: int = 20_000, seed: int = 12345
          ) -> np.ndarray:
    """Enlarge ``box`` until samples of a 25 % larger box find no workspace point outside it."""
    rng = np.random.default_rng(seed)
    for _ in range(20):
        width = box[:, 1] - box[:, 0]
        outer = np.stack([box[:, 0] - width / 4, box[:, 1] + width / 4], axis=1)
        pts = outer[:, 0] + (outer[:, 1] - outer[:, 0]) * rng.random((draws, box.shape[0]))
        inside = pts[workspace(pts) >= 0]
        if len(inside) == 0:
            return box
        grown = np.stack([np.minimum(box[:, 0], inside.min(axis=0)),
                          np.maximum(box[:, 1], inside.max(axis=0))], axis=1)
        if np.all(np.abs(grown - box) <= 1e-3 * width[:, None]):
            return grown
        box = grown
        if np.any(box[:, 1] - box[:, 0] > REACH):
            break
    raise FreeSpaceError("the workspace keeps growing past the sampled box; give navigation.bounds")


def _ray(p: np.ndarray, i: int, direction: float, workspace: Batch) -> float:
    def outside(t: float) -> bool:
        q = p.copy()
        q[i] += direction * t
        return bool(workspace(q[None, :])[0] < 0)

    lo, hi = 0.0, 1.0
    while not outside(hi):
        lo, hi = hi, 2.0 * hi
        if hi > REACH:
            raise FreeSpaceError(f"the workspace looks unbounded along axis {i + 1} "
                                 f"(beta_0 >= 0 beyond {REACH:g}); give navigation.bounds")
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if outside(mid) else (mid, hi)
    return hi


def sample(box: np.ndarray, count: int, clearance: Batch, seed: int = 0,
           batch: int = 4096, max_draws: int = 10_000_000, spread: bool = False) -> np.ndarray:
    """``count`` points of the free space inside ``box`` (all beta_j > 0): drawn uniformly, or
    with ``spread`` randomly shifted Halton points (Cranley-Patterson), which fill it evenly
    (diagnose's Newton seeds). Both are reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    dim = box.shape[0]
    shift = rng.random((dim,)) if spread else None
    kept: list[np.ndarray] = []
    have = drawn = 0
    while have < count:
        if drawn >= max_draws:
            raise FreeSpaceError(f"only {have} of {drawn} points drawn in the box lie in the "
                                 f"free space; check the obstacles or give tighter bounds")
        unit = (halton(batch, dim, drawn + 1, shift) if shift is not None
                else rng.random((batch, dim)))
        pts = box[:, 0] + (box[:, 1] - box[:, 0]) * unit
        drawn += batch
        good = pts[clearance(pts) > 0]
        kept.append(good)
        have += len(good)
    return np.concatenate(kept)[:count]


def halton(count: int, dim: int, start: int, shift: np.ndarray) -> np.ndarray:
    """Halton points ``start .. start+count-1`` in the unit cube, shifted mod 1."""
    idx = np.arange(start, start + count)
    out = np.empty((count, dim))
    for d, base in enumerate(_primes(dim)):
        value, f, i = np.zeros(count), 1.0, idx.copy()
        while np.any(i > 0):
            f /= base
            value += f * (i % base)
            i //= base
        out[:, d] = value
    return (out + shift) % 1.0


def _primes(k: int) -> list[int]:
    primes: list[int] = []
    candidate = 2
    while len(primes) < k:
        if all(candidate % p for p in primes):
            primes.append(candidate)
        candidate += 1
    return primes
