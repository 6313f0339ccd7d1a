"""Close pairs of points kept over steps: a Verlet (neighbour) list over a snapshot's k-d tree.

A k-d tree pair query costs the same whether it finds many pairs or none. Points move little per
step, so :class:`PairList` queries at ``radius + skin`` once and answers the next steps from
that list: the pairs of the list whose current distance is within the radius asked. It is
exact, never a guess: if every point has moved at most ``delta`` since the list was built, two
points now within ``r`` were within ``r + 2 delta`` then, so the list holds every such pair
while ``r + 2 delta <= radius + skin``; past that (or for points of another shape, e.g. a new
world) the list is built again. A teleport (a reset, a batched world's copy reset) is a large
move and so a rebuild.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

Array = np.ndarray

_TOL = 1e-9
"""Relative widening of the radius in the list's filter: the list answers a superset of what
the tree's own ``query_pairs(r)`` finds, whatever either rounds at ``r``."""


@dataclass
class _Kept:
    """One kept list: the points it was built at (P, k), its radius and its pairs (K, 2)."""

    points: Array
    radius: float
    pairs: Array


@dataclass
class PairList:
    """Pairs of points within a radius, from a list kept over steps (module docstring).

    skin : how much farther than asked the list is built, m (> 0): the points may then move
        ``skin / 2`` in all before it is built again.
    shapes : how many point sets of different shapes keep a list each, the most recently used
        (a batched world's every step, and now and then its ended copies alone).
    """

    skin: float
    shapes: int = 2
    built: int = field(default=0, init=False)
    """How many times a list was built (for tests and benchmarks)."""
    _kept: dict[tuple[int, ...], _Kept] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.skin) and self.skin > 0):
            raise ValueError(f"PairList.skin must be finite and > 0, got {self.skin}")
        if isinstance(self.shapes, bool) or not isinstance(self.shapes, int) or self.shapes < 1:
            raise ValueError(f"PairList.shapes must be an integer >= 1, got {self.shapes!r}")

    def within(self, tree: cKDTree, points: Array, radius: float) -> Array:
        """(K, 2) every pair ``i < j`` of ``points`` (P, k) (those ``tree`` is built over) at
        distance at most ``radius``, perhaps with a few just beyond it (a relative 1e-9): what
        ``tree.query_pairs(radius)`` finds, in the list's order."""
        kept = self._kept.pop(points.shape, None)
        if kept is None or not _covers(kept, points, radius):
            pairs = tree.query_pairs(radius + self.skin, output_type="ndarray").reshape(-1, 2)
            kept = _Kept(np.array(points, dtype=float), radius + self.skin, pairs)
            self.built += 1
        self._kept[points.shape] = kept  # the most recently used last
        while len(self._kept) > self.shapes:
            del self._kept[next(iter(self._kept))]
        rel = points.take(kept.pairs[:, 0], axis=0) - points.take(kept.pairs[:, 1], axis=0)
        near = np.einsum("pd,pd->p", rel, rel) <= (radius * (1.0 + _TOL)) ** 2
        return kept.pairs[near]


def _covers(kept: _Kept, points: Array, radius: float) -> bool:
    """Whether ``kept`` holds every pair of ``points`` (its shape) within ``radius``."""
    moved = points - kept.points
    delta = np.sqrt(np.einsum("pd,pd->p", moved, moved).max(initial=0.0))
    return bool(radius + 2.0 * delta <= kept.radius)
