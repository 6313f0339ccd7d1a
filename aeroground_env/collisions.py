"""Physical collisions at the bodies' radii (not the barriers' safety radii).

Bodies: a UAV is a sphere of ``uav_radius`` about its centre; a UGV is a vertical cylinder of
``ugv_radius`` from the floor to ``platform_height``. A docked UAV rides on its own platform and is
not in contact with it. Kinds: AA (UAV-UAV), AG (UAV-UGV, its own UGV included: a hard landing or
a side hit), GG (UGV-UGV), wall (a body through a wall, the ceiling, or for a UAV the floor).

Candidate pairs come from one k-d tree over all body points (O(N log N)); the exact tests run on
the candidates only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aeroground_env.config import EnvConfig
from aeroground_env.pairs import TreeSource, tree_of

Array = np.ndarray

KINDS: tuple[str, ...] = ("AA", "AG", "GG", "wall")


@dataclass(frozen=True)
class Contacts:
    """Bodies in contact after a step.

    counts (2N, 4) int: per agent (``possible_agents`` order) the bodies it overlaps, per kind of
    :data:`KINDS`; pairs (P, 2) agent indices i < j of overlapping pairs (walls excluded);
    pair_kind (P,) index into KINDS; min_gap (4,) the smallest surface gap seen per kind over the
    candidates (inf when none), negative when overlapping.
    """

    counts: Array
    pairs: Array
    pair_kind: Array
    min_gap: Array


def body_points(uav_pos: Array, ugv_pose: Array, platform_height: float) -> Array:
    """Reference point of every body: UAV centres, then UGV platform-top centres. -> (2N, 3)."""
    ugv = np.column_stack([ugv_pose[:, :2], np.full(len(ugv_pose), platform_height)])
    return np.concatenate([uav_pos, ugv], axis=0)


def candidate_radius(config: EnvConfig) -> float:
    """Body-point distance beyond which no two bodies can touch."""
    return max(config.collision_distances.values())


def detect_contacts(
    tree: TreeSource, points: Array, docked: Array, config: EnvConfig,
    candidates: Array | None = None,
) -> Contacts:
    """Find all overlapping bodies.

    Parameters
    ----------
    tree : k-d tree over ``points`` (or the function that gives it), queried only without
        ``candidates``.
    points : (2N, 3) from :func:`body_points`.
    docked : (N,) bool, UAV i sits on UGV i.
    candidates : (P, 2) the pairs i < j within :func:`candidate_radius` (and perhaps a few
        more), if already known (a :class:`~aeroground_env.pairs.PairList`'s): else the tree's.
    """
    n = len(points) // 2
    pairs = (tree_of(tree).query_pairs(candidate_radius(config),
                                       output_type="ndarray").reshape(-1, 2)
             if candidates is None else candidates)
    i, j = pairs[:, 0], pairs[:, 1]
    both_uav, both_ugv = j < n, i >= n
    mixed = ~both_uav & ~both_ugv
    gap = np.full(len(pairs), np.inf)
    dist = np.linalg.norm(points[i] - points[j], axis=1)
    gap[both_uav] = dist[both_uav] - 2 * config.uav_radius
    gap[both_ugv] = dist[both_ugv] - 2 * config.ugv_radius
    uav, ugv = i[mixed], j[mixed]
    gap[mixed] = _sphere_cylinder_gap(points[uav], points[ugv], config)
    own_dock = mixed.copy()
    own_dock[mixed] = (ugv - n == uav) & docked[uav]
    gap[own_dock] = np.inf
    kind = np.where(both_uav, 0, np.where(mixed, 1, 2))

    min_gap = np.full(len(KINDS), np.inf)
    for k in range(3):
        sel = (kind == k) & np.isfinite(gap)
        if sel.any():
            min_gap[k] = gap[sel].min()
    hit = gap < 0
    counts = np.zeros((2 * n, len(KINDS)), dtype=np.int64)
    np.add.at(counts, (i[hit], kind[hit]), 1)
    np.add.at(counts, (j[hit], kind[hit]), 1)
    wall_gap = _wall_gaps(points, config)
    counts[:, 3] = wall_gap < 0
    min_gap[3] = wall_gap.min() if len(wall_gap) else np.inf
    return Contacts(counts, pairs[hit], kind[hit], min_gap)


def _sphere_cylinder_gap(centre: Array, top: Array, config: EnvConfig) -> Array:
    """Surface gap between UAV spheres and UGV cylinders given by their platform-top centres."""
    radial = np.linalg.norm(centre[:, :2] - top[:, :2], axis=1) - config.ugv_radius
    above = centre[:, 2] - top[:, 2]
    below = -centre[:, 2]
    dz = np.maximum.reduce([above, below, np.zeros_like(above)])
    dr = np.maximum(radial, 0.0)
    inside = np.maximum(radial, np.maximum(above, below))  # <= 0 when the centre is inside
    return np.where((dr > 0) | (dz > 0), np.hypot(dr, dz), inside) - config.uav_radius


def _wall_gaps(points: Array, config: EnvConfig) -> Array:
    """Smallest gap from each body to the room's walls (and ceiling/floor for UAVs). -> (2N,)."""
    n = len(points) // 2
    lx, ly = config.room_extent
    x, y, z = points.T
    radius = np.concatenate([np.full(n, config.uav_radius), np.full(n, config.ugv_radius)])
    gap = np.minimum.reduce([x, lx - x, y, ly - y]) - radius
    uav_vertical = np.minimum(z[:n], config.room_height - z[:n]) - config.uav_radius
    gap[:n] = np.minimum(gap[:n], uav_vertical)
    return gap
