"""The read-only world snapshot: the one way a shield (or any observer) reads the simulator."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from aeroground_env.collisions import body_points

Array = np.ndarray

COPY_SPACING = 1.0e6
"""Distance (m) between the copies of a batched world along the k-d tree's fourth coordinate
(:attr:`WorldState.tree_points`): far beyond any query radius, so no query pairs two copies."""


@dataclass(frozen=True)
class WorldState:
    """Ground truth of the N pairs at time ``t`` (arrays are read-only copies).

    Attributes
    ----------
    uav_pos, uav_vel : (N, 3) UAV centre position and velocity, world frame.
    uav_att : (N, 3) Euler angles (phi, theta, psi); zeros for the kinematic model.
    ugv_pose : (N, 3) [x, y, theta] of each UGV centre.
    ugv_vel : (N, 2) world-frame velocity of each UGV centre (x_g', y_g').
    ugv_omega : (N,) yaw rate.
    ugv_offset_pos, ugv_offset_vel : (N, 2) NID offset point rho_o (``eq:NID``) and its velocity.
    landed : (N,) bool, UAV i has docked on UGV i.
    landing_signal : whether the landing signal has been given.
    t : simulated time, s.
    step : env steps since reset.
    platform_height : height of the UGVs' landing platforms, m.
    copy_index : None for one env; in a view of several copies of a batched world
        (:class:`aeroground_env.world.World`) the (N,) copy of every pair, and then
        ``landing_signal``, ``t`` and ``step`` are (N,) per pair.
    """

    uav_pos: Array
    uav_vel: Array
    uav_att: Array
    ugv_pose: Array
    ugv_vel: Array
    ugv_omega: Array
    ugv_offset_pos: Array
    ugv_offset_vel: Array
    landed: Array
    landing_signal: bool
    t: float
    step: int
    platform_height: float
    copy_index: Array | None = None

    def __post_init__(self) -> None:
        for name in ("uav_pos", "uav_vel", "uav_att", "ugv_pose", "ugv_vel", "ugv_omega",
                     "ugv_offset_pos", "ugv_offset_vel", "landed"):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if self.copy_index is not None:
            index = np.array(self.copy_index, dtype=np.intp)
            index.setflags(write=False)
            object.__setattr__(self, "copy_index", index)

    @property
    def n_pairs(self) -> int:
        return len(self.uav_pos)

    @property
    def pairs_per_copy(self) -> int:
        """N of one copy: ``n_pairs``, or in a view of several copies n_pairs / copies."""
        if self.copy_index is None:
            return self.n_pairs
        return self.n_pairs // len(np.unique(self.copy_index))

    @cached_property
    def body_points(self) -> np.ndarray:
        """Every body's reference point: UAV centres, then UGV platform-top centres. (2N, 3)"""
        points = body_points(self.uav_pos, self.ugv_pose, self.platform_height)
        points.setflags(write=False)
        return points

    @cached_property
    def tree_points(self) -> np.ndarray:
        """The points :attr:`body_tree` is built over: :attr:`body_points` (2N, 3), or with
        ``copy_index`` (2N, 4), the copy times :data:`COPY_SPACING` as a fourth coordinate
        (distances within a copy are exactly the 3-D ones)."""
        if self.copy_index is None:
            return self.body_points
        lift = np.concatenate([self.copy_index, self.copy_index]) * COPY_SPACING
        points = np.column_stack([self.body_points, lift])
        points.setflags(write=False)
        return points

    @cached_property
    def body_tree(self) -> cKDTree:
        """A k-d tree over :attr:`tree_points`, built once per snapshot (the env's collision
        and neighbour queries and the Watcher share it): its pairs never join two copies."""
        return cKDTree(self.tree_points, balanced_tree=False)
