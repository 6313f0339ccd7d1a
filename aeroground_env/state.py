"""The read-only world snapshot: the one way a shield (or any observer) reads the simulator."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from aeroground_env.collisions import body_points

Array = np.ndarray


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

    def __post_init__(self) -> None:
        for name in ("uav_pos", "uav_vel", "uav_att", "ugv_pose", "ugv_vel", "ugv_omega",
                     "ugv_offset_pos", "ugv_offset_vel", "landed"):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_pairs(self) -> int:
        return len(self.uav_pos)

    @cached_property
    def body_points(self) -> np.ndarray:
        """Every body's reference point: UAV centres, then UGV platform-top centres. (2N, 3)"""
        points = body_points(self.uav_pos, self.ugv_pose, self.platform_height)
        points.setflags(write=False)
        return points

    @cached_property
    def body_tree(self) -> cKDTree:
        """A k-d tree over :attr:`body_points`, built once per snapshot (the env's collision
        and neighbour queries and the Watcher share it)."""
        return cKDTree(self.body_points, balanced_tree=False)
