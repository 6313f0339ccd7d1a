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
class PairList:
    """Pairs of points within a radius, from a list kept over steps (module docstring).

    skin : how much farther than asked the list is built, m (> 0): the points may then move
        ``skin / 2`` in all before it is built again.
    """

    skin: float
    built: int = field(default=0, init=False)
    """How many times the list was built (for tests and benchmarks)."""
    _points: Array | None = field(default=None, init=False, repr=False)
    _radius: float = field(default=-np.inf, init=False, repr=False)
    _pairs: Array = field(default_factory=lambda: np.zeros((0, 2), dtype=np.intp), init=False,
                          repr=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.skin) and self.skin > 0):
            raise ValueError(f"PairList.skin must be finite and > 0, got {self.skin}")

    def within(self, tree: cKDTree, points: Array, radius: float) -> Array:
        """(K, 2) every pair ``i < j`` of ``points`` (P, k) (those ``tree`` is built over) at
        distance at most ``radius``, perhaps with a few just beyond it (a relative 1e-9): what
        ``tree.query_pairs(radius)`` finds, in the list's order."""
        if not self._covers(points, radius):
            self._radius = radius + self.skin
            self._pairs = tree.query_pairs(self._radius, output_type="ndarray").reshape(-1, 2)
            self._points = np.array(points, dtype=float)
            self.built += 1
        rel = points[self._pairs[:, 0]] - points[self._pairs[:, 1]]
        near = np.einsum("pd,pd->p", rel, rel) <= (radius * (1.0 + _TOL)) ** 2
        return self._pairs[near]

    def _covers(self, points: Array, radius: float) -> bool:
        """Whether the list holds every pair of ``points`` within ``radius``."""
        if self._points is None or self._points.shape != points.shape:
            return False
        moved = points - self._points
        delta = np.sqrt(np.einsum("pd,pd->p", moved, moved).max(initial=0.0))
        return bool(radius + 2.0 * delta <= self._radius)
