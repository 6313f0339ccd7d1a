"""Random world snapshots for the shield tests."""

from __future__ import annotations

import numpy as np
import pytest

from aeroground_env import EnvConfig, WorldState
from aeroground_env.dynamics import nid_inverse, offset_point


def random_state(config: EnvConfig, rng: np.random.Generator, spread: float = 1.0,
                 landed_share: float = 0.0) -> WorldState:
    """A snapshot with agents packed into ``spread`` of the room (small spread: dense)."""
    n = config.n_pairs
    lx, ly = config.room_extent
    ub = config.uav_box
    centre = np.array([lx / 2, ly / 2])
    half = spread * np.array([lx / 2, ly / 2]) - 0.6
    uav_xy = centre + rng.uniform(-1, 1, (n, 2)) * half
    uav = np.column_stack([uav_xy, rng.uniform(0.5, ub[4], n)])
    theta = rng.uniform(-np.pi, np.pi, n)
    ugv_xy = centre + rng.uniform(-1, 1, (n, 2)) * half
    pose = np.column_stack([ugv_xy, theta])
    offset_vel = rng.uniform(-1, 1, (n, 2)) * config.v_ugv_max
    v, omega = nid_inverse(offset_vel, theta, config.offset)
    centre_vel = v[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    uav_vel = rng.uniform(-1, 1, (n, 3)) * config.v_max
    landed = rng.random(n) < landed_share
    uav[landed] = np.column_stack([pose[landed, :2],
                                   np.full(landed.sum(), config.platform_height + config.gamma)])
    uav_vel[landed] = np.column_stack([centre_vel[landed], np.zeros(landed.sum())])
    return WorldState(
        uav_pos=uav, uav_vel=uav_vel, uav_att=np.zeros((n, 3)), ugv_pose=pose,
        ugv_vel=centre_vel, ugv_omega=omega, ugv_offset_pos=offset_point(pose, config.offset),
        ugv_offset_vel=offset_vel, landed=landed, landing_signal=False, t=0.0, step=0,
        platform_height=config.platform_height,
    )


@pytest.fixture
def make_state():
    return random_state
