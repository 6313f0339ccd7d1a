"""Observation vectors: one fixed-size float32 layout shared by UAVs and UGVs.

Both kinds use the same slots (UGV z components are 0), so one parameter-shared policy can read
either; slot 0 says which kind it is. Rows follow ``possible_agents`` order: uav_0..uav_{N-1},
ugv_0..ugv_{N-1}. "Controlled point": a UAV's centre; a UGV's NID offset point (``eq:NID``), at the
platform height. "Body point": a UAV's centre; a UGV's platform-top centre (x_g, y_g, H).

| index          | field                                                            |
|----------------|------------------------------------------------------------------|
| 0              | is_uav (1 UAV, 0 UGV)                                            |
| 1              | landing signal (1 after the signal)                              |
| 2:5            | own controlled point, world frame, m                             |
| 5:8            | own controlled-point velocity, m/s                               |
| 8:10           | own heading (cos, sin): UGV theta, UAV yaw psi                   |
| 10:13          | setpoint - controlled point, m                                   |
| 13:16          | setpoint velocity (feed-forward), m/s                            |
| 16:19          | partner body point - own body point, m                           |
| 19:22          | partner body-point velocity, m/s                                 |
| 22:24          | partner heading (cos, sin)                                       |
| 24             | UAV of this pair docked (0 or 1)                                 |
| 25:30          | distances to the box bounds of ``eq:box_cons`` (see below), m      |
| 30             | episode progress t / (max_cycles dt)                             |
| 31 + 8k : +3   | neighbour k body point - own body point, m (see below)           |
| 34 + 8k : +3   | neighbour k velocity - own body-point velocity, m/s              |
| 37 + 8k        | neighbour k is a UAV                                             |
| 38 + 8k        | neighbour k present (0: zero padding)                            |

Box distances: (x - x_lo, x_hi - x, y - y_lo, y_hi - y, z_hi - z) of the controlled point to
``EnvConfig.uav_box`` / ``ugv_box`` (a UGV's z slot is 0). Neighbours k = 0..K-1 are the K nearest
other bodies, nearest first, the partner excluded (it has its own slots).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from aeroground_env.config import EnvConfig

Array = np.ndarray

BASE_DIM = 31
NEIGHBOUR_DIM = 8


def observation_bound(config: EnvConfig) -> float:
    """A finite bound on every observation entry: positions and offsets stay within the room
    (twice its largest extent), speeds within 10 m/s."""
    return float(2 * max(*config.room_extent, config.room_height) + 10.0)


def observation_dim(n_neighbors: int) -> int:
    """Length of the observation vector for K = n_neighbors."""
    return BASE_DIM + NEIGHBOUR_DIM * n_neighbors


@dataclass(frozen=True)
class ObservationInputs:
    """Everything the observation needs, stacked over all 2N agents in ``possible_agents`` order.

    is_uav (2N,) bool; control_pos, control_vel (2N, 3); heading (2N, 2) cos/sin; body_pos,
    body_vel (2N, 3); setpoint_pos, setpoint_vel (2N, 3); partner (2N,) index of the pair partner;
    docked (2N,) bool (the pair's UAV docked); box_dist (2N, 5); landing_signal; progress.
    """

    is_uav: Array
    control_pos: Array
    control_vel: Array
    heading: Array
    body_pos: Array
    body_vel: Array
    setpoint_pos: Array
    setpoint_vel: Array
    partner: Array
    docked: Array
    box_dist: Array
    landing_signal: bool
    progress: float


def nearest_neighbours(tree: cKDTree, body_pos: Array, partner: Array, k: int) -> Array:
    """Indices (2N, k) of each agent's k nearest others (itself and its partner excluded), nearest
    first, -1 where fewer exist."""
    n = len(body_pos)
    if k == 0:
        return np.zeros((n, 0), dtype=np.intp)
    want = min(k + 2, n)
    _, idx = tree.query(body_pos, k=want)
    idx = idx.reshape(n, want)
    rows = np.arange(n)[:, None]
    keep = (idx != rows) & (idx != partner[:, None]) & (idx < n)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :k]
    chosen = np.take_along_axis(idx, order, axis=1)
    valid = np.take_along_axis(keep, order, axis=1)
    out = np.where(valid, chosen, -1)
    if out.shape[1] < k:
        out = np.pad(out, ((0, 0), (0, k - out.shape[1])), constant_values=-1)
    return out


def build_observations(inp: ObservationInputs, neighbours: Array) -> Array:
    """Assemble the observation matrix (2N, 31 + 8K) float32; see the module table."""
    n, k = len(inp.is_uav), neighbours.shape[1]
    obs = np.zeros((n, observation_dim(k)), dtype=np.float32)
    obs[:, 0] = inp.is_uav
    obs[:, 1] = float(inp.landing_signal)
    obs[:, 2:5] = inp.control_pos
    obs[:, 5:8] = inp.control_vel
    obs[:, 8:10] = inp.heading
    obs[:, 10:13] = inp.setpoint_pos - inp.control_pos
    obs[:, 13:16] = inp.setpoint_vel
    obs[:, 16:19] = inp.body_pos[inp.partner] - inp.body_pos
    obs[:, 19:22] = inp.body_vel[inp.partner]
    obs[:, 22:24] = inp.heading[inp.partner]
    obs[:, 24] = inp.docked
    obs[:, 25:30] = inp.box_dist
    obs[:, 30] = inp.progress
    if k:
        present = neighbours >= 0
        j = np.where(present, neighbours, 0)
        rel_pos = (inp.body_pos[j] - inp.body_pos[:, None, :]) * present[..., None]
        rel_vel = (inp.body_vel[j] - inp.body_vel[:, None, :]) * present[..., None]
        block = np.concatenate(
            [rel_pos, rel_vel, (inp.is_uav[j] & present)[..., None], present[..., None]], axis=2
        )
        obs[:, BASE_DIM:] = block.reshape(n, k * NEIGHBOUR_DIM)
    return obs
