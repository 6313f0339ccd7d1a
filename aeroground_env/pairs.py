"""Close pairs and nearest neighbours of points kept over steps: Verlet (neighbour) lists over a
snapshot's k-d tree.

A k-d tree pair query costs the same whether it finds many pairs or none. Points move little per
step, so :class:`PairList` queries at ``radius + skin`` once and answers the next steps from
that list: the pairs of the list whose current distance is within the radius asked. It is
exact, never a guess: if every point has moved at most ``delta`` since the list was built, two
points now within ``r`` were within ``r + 2 delta`` then, so the list holds every such pair
while ``r + 2 delta <= radius + skin``; past that (or for points of another shape, e.g. a new
world) the list is built again. A teleport (a reset, a batched world's copy reset) is a large
move and so a rebuild.

:class:`NearestList` does the same for the k nearest of every point (the observations'
neighbours): it keeps each point's ``k + spare`` nearest from a tree query, with the distance of
the farthest kept, and answers the next steps by sorting each point's kept candidates by their
current distance. A point's answer is exact while its k-th candidate is nearer than any point it
did not keep can have come (module docstring of the class); the points for which that no longer
holds are queried again, alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from aeroground_env import kernels
from aeroground_env.rowwise import row_take

Array = np.ndarray

_TOL = 1e-9
"""Relative widening of the radius in the list's filter: the list answers a superset of what
the tree's own ``query_pairs(r)`` finds, whatever either rounds at ``r``."""

TreeSource = cKDTree | Callable[[], cKDTree]
"""A k-d tree, or a function that gives it (e.g. ``lambda: state.body_tree``): the lists build
it only when they query it (a list built again, points queried again)."""

BRUTE_FORCE_MAX = 16
"""At most this many points queried again are answered by their distances to every point
(exact, the tree's distances bit for bit) instead of by the tree, which is then not built."""

COMPILED_BRUTE_FORCE_MAX = 64
""":data:`BRUTE_FORCE_MAX` where the compiled kernels answer (:mod:`aeroground_env.kernels`):
their pass over every point cost less than building and querying the tree for up to about
100 points among 2 000, and for all 128 tried among 256 or 20 000 (docs/speed.md)."""


def tree_of(source: TreeSource) -> cKDTree:
    """The tree of a :data:`TreeSource`."""
    return source() if callable(source) else source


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

    def within(self, tree: TreeSource, points: Array, radius: float) -> Array:
        """(K, 2) every pair ``i < j`` of ``points`` (P, k) (those ``tree`` is built over) at
        distance at most ``radius``, perhaps with a few just beyond it (a relative 1e-9): what
        ``tree.query_pairs(radius)`` finds, in the list's order."""
        kept = self._kept.pop(points.shape, None)
        if kept is None or not _covers(kept, points, radius):
            pairs = tree_of(tree).query_pairs(radius + self.skin,
                                              output_type="ndarray").reshape(-1, 2)
            kept = _Kept(np.array(points, dtype=float), radius + self.skin, pairs)
            self.built += 1
        self._kept[points.shape] = kept  # the most recently used last
        while len(self._kept) > self.shapes:
            del self._kept[next(iter(self._kept))]
        limit = (radius * (1.0 + _TOL)) ** 2
        done = kernels.call(len(points), "pairs_within", points, kept.pairs, limit)
        if done is not None:  # the same pairs
            return done
        squared = squared_distances(points, kept.pairs[:, 1], kept.pairs[:, 0])
        # take of the indices: 10x faster than a boolean mask over a (K, 2) array's rows
        return kept.pairs.take(np.flatnonzero(squared <= limit), axis=0)


def _covers(kept: _Kept, points: Array, radius: float) -> bool:
    """Whether ``kept`` holds every pair of ``points`` (its shape) within ``radius``."""
    return bool(radius + 2.0 * _largest_motion(points, kept.points) <= kept.radius)


def _largest_motion(points: Array, before: Array) -> float:
    """The largest distance any of ``points`` (P, d) moved from ``before`` (P, d)."""
    return float(np.sqrt(_squared_motion(points, before).max(initial=0.0)))


def _squared_motion(points: Array, before: Array) -> Array:
    """|points - before|^2 (P,) of ``points`` and ``before`` (P, d), summed coordinate by
    coordinate (as the compiled kernel sums it; ``einsum``'s order depends on the machine's
    vector width)."""
    moved = points - before
    out = moved[:, 0] * moved[:, 0]
    for k in range(1, moved.shape[1]):
        out += moved[:, k] * moved[:, k]
    return out


@dataclass
class _Nearest:
    """One kept k-nearest list: the candidates (P, c) of each point (nearest first at the last
    answer), the distance of the farthest when they were queried (P,), the odometer then (P,)
    and the point then (P, d)."""

    candidates: Array
    bound: Array
    odometer: Array
    at: Array
    last: Array
    """The points of the previous answer (P, d), from which the next step's motion is taken."""
    travelled: float = 0.0
    """The odometer: the largest motion of any point, summed over the answers so far, m."""


@dataclass
class NearestList:
    """Each point's k nearest points (itself included), nearest first, from candidate lists
    kept over steps: what ``tree.query(points, k)`` returns, distances included.

    Each point keeps its ``k + spare`` nearest of a tree query and the distance ``r`` of the
    farthest of them. Every step adds the largest motion of any point since the previous step
    to an odometer ``D``; a point ``j`` it did not keep was at least ``r`` away when its list was
    queried, so it is now at least ``r - m - (D - D_then)`` away, ``m`` the point's own
    displacement since (``j`` moved at most ``D - D_then``). While the point's k-th candidate is
    nearer than that, its k nearest are among its candidates, in the order of their current
    distances; the points for which that no longer holds are queried again (only they: up to
    :data:`BRUTE_FORCE_MAX` of them, :data:`COMPILED_BRUTE_FORCE_MAX` with the compiled kernels,
    by their distances to every point, without the tree, more by the tree). A teleport (a
    reset) is a large motion: every point is queried again. Distances are computed in the
    tree's own order of operations (squared differences summed coordinate by coordinate, then
    the square root), so they are the query's bit for bit; among candidates at exactly the same
    distance the order may differ from the tree's, which leaves it unspecified as well.

    spare : candidates kept beyond k (>= 1): more make each step's sort longer and the queries
        again rarer.
    shapes : how many point sets of different shapes keep a list each (:class:`PairList`).
    """

    spare: int = 14
    shapes: int = 2
    queried: int = field(default=0, init=False)
    """How many points were queried so far (for tests and benchmarks)."""
    _kept: dict[tuple[int, ...], _Nearest] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("spare", "shapes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"NearestList.{name} must be an integer >= 1, got {value!r}")

    def query(self, tree: TreeSource, points: Array, k: int) -> tuple[Array, Array]:
        """Distances (P, k) and indices (P, k) of the k nearest of each of ``points`` (P, d),
        those ``tree`` is built over (1 <= k <= P), nearest first: ``tree.query(points, k)``."""
        n = len(points)
        c = min(k + self.spare, n)
        kept = self._kept.pop(points.shape, None)
        if kept is None or kept.candidates.shape[1] != c:
            dist, idx = tree_of(tree).query(points, k=c)
            now = np.array(points, dtype=float)
            kept = _Nearest(idx.reshape(n, c), _bound(dist.reshape(n, c), c, n),
                            np.zeros(n), now, now)
            self.queried += n
            last = None
        else:
            last, kept.last = kept.last, np.array(points, dtype=float)
        self._kept[points.shape] = kept  # the most recently used last
        while len(self._kept) > self.shapes:
            del self._kept[next(iter(self._kept))]
        kept.travelled, kept.candidates, dist, stale = nearest_step(
            points, last, kept.at, kept.bound, kept.odometer, kept.travelled, kept.candidates, k)
        if len(stale):
            most = BRUTE_FORCE_MAX if kernels.compiled_for(n) is None \
                else COMPILED_BRUTE_FORCE_MAX
            if len(stale) <= most and points.shape[1] <= 4 and np.isfinite(points).all():
                again, idx = nearest_by_distance(points, stale, c)
            else:
                again, idx = tree_of(tree).query(points[stale], k=c)
            again, idx = again.reshape(len(stale), c), idx.reshape(len(stale), c)
            kept.candidates[stale] = idx
            kept.bound[stale] = _bound(again, c, n)
            kept.odometer[stale] = kept.travelled
            kept.at[stale] = points[stale]
            dist[stale] = again[:, :k]
            self.queried += len(stale)
        return dist, kept.candidates[:, :k].copy()


def nearest_step(points: Array, last: Array | None, at: Array, bound: Array, odometer: Array,
                 travelled: float, candidates: Array, k: int) -> tuple[float, Array, Array, Array]:
    """One step of a kept nearest list (:class:`NearestList`) at ``points`` (P, d): the odometer
    ``travelled`` plus the largest motion of any point since ``last`` (P, d) (None: the list
    was just queried), each point's ``candidates`` (P, c) by distance (a stable sort), the
    distances (P, k) of the first k, and the points (S,) whose k nearest may no longer be
    among their candidates: not nearer than their reach ``bound - |point - at| - (travelled -
    odometer)`` (bound, odometer (P,), at (P, d): the farthest candidate, the odometer and the
    point at each one's query), shrunk by the list's tolerance. -> (travelled, candidates,
    distances, stale). Large sets take the compiled kernel where :mod:`aeroground_env.kernels`
    chose it (the same values)."""
    done = kernels.call(len(points), "nearest_step", points, last, at, bound, odometer,
                        travelled, candidates, k)
    if done is not None:
        return done
    if last is not None:
        travelled += _largest_motion(points, last)
    squared, candidates = sort_by_distance(points, candidates)  # nearly sorted the next step
    dist = np.sqrt(squared[:, :k])
    reach = bound - np.sqrt(_squared_motion(points, at)) - (travelled - odometer)
    stale = np.flatnonzero(~(dist[:, -1] < reach * (1.0 - _TOL)))
    return travelled, candidates, dist, stale


def nearest_by_distance(points: Array, rows: Array, c: int) -> tuple[Array, Array]:
    """Distances (R, c) and indices (R, c) of the c nearest of ``points`` (P, d) (finite,
    d <= 4) to each of ``points[rows]`` (R,), nearest first, from the distances to every
    point: ``cKDTree(points).query(points[rows], k=c)``'s, the distances bit for bit (squared
    differences summed coordinate by coordinate, as the tree sums up to four, then the square
    root). Equal distances come by index; which of several points at the c-th distance are
    among the c is open, as the tree leaves it (the compiled kernel, which large sets take
    where :mod:`aeroground_env.kernels` chose it, keeps the lowest indices)."""
    done = kernels.call(len(points), "nearest_by_distance", points, rows, c)
    if done is not None:
        return done
    squared = squared_distances(points, np.arange(len(points))[None, :], rows[:, None])
    near = np.argpartition(squared, c - 1, axis=1)[:, :c] if c < len(points) else np.broadcast_to(
        np.arange(len(points)), squared.shape)
    near_sq = np.take_along_axis(squared, near, axis=1)
    order = np.lexsort((near, near_sq), axis=-1)
    return (np.sqrt(np.take_along_axis(near_sq, order, axis=1)),
            np.take_along_axis(near, order, axis=1).astype(np.intp))


def _bound(dist: Array, c: int, n: int) -> Array:
    """How far (P,) every point not among the c nearest of each point was: the c-th distance,
    or infinity where the c nearest are all n points."""
    return np.full(len(dist), np.inf) if c == n else dist[:, -1].copy()


def sort_by_distance(points: Array, candidates: Array) -> tuple[Array, Array]:
    """Each point's candidates by distance: the squared distances (P, c) of ``points`` (P, d)
    to their ``candidates`` (P, c) (indices into ``points``), ascending, and the candidates in
    that order (a stable sort: equal distances keep their order; NaN last). Large sets take the
    compiled kernel where :mod:`aeroground_env.kernels` chose it (the same values)."""
    done = kernels.call(len(points), "sort_by_distance", points, candidates)
    if done is not None:
        return done
    squared = squared_distances(points, candidates)
    order = np.argsort(squared, axis=1, kind="stable")
    return row_take(squared, order), row_take(candidates, order)


def squared_distances(points: Array, candidates: Array, own: Array | None = None) -> Array:
    """|points[candidates] - points[own]|^2, summed coordinate by coordinate as the k-d tree
    sums them (so that the square roots are its distances, bit for bit; the compiled filters
    sum so too), in the points' dtype. ``own`` (broadcast with ``candidates``; None: each row's
    own point, ``candidates`` (P, c) then): e.g. a pair list's first column against its
    second."""
    # a coordinate at a time, one gather each: 1.5-7x faster than one (P, c, d) gather at
    # P = 2000, c = 12 (the same operations in the same order)
    own_shape = (len(points), 1) if own is None else np.shape(own)
    out = np.zeros(np.broadcast_shapes(np.shape(candidates), own_shape), dtype=points.dtype)
    for column in points.T:
        x = np.ascontiguousarray(column)
        rel = x.take(candidates) - (x[:, None] if own is None else x.take(own))
        rel *= rel
        out += rel
    return out
