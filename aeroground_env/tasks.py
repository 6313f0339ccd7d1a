"""Task generation and evaluation: where each robot should be, and how fast it should move there.

Scenario logic only (no physics). The room is a grid of ``cell_size`` cells; pair i gets a
*home* point near its cell centre, where both of its robots start (the UAV above the UGV).

* UGV task: a closed ellipse through home for the NID offset point, leaning in a random direction
  so that it reaches well into the neighbouring cells (paths of different pairs cross); random
  size, lean and sense of rotation, constant angular rate with peak speed ``ugv_task_speed``.
* UAV task: a closed, C1 cubic-Hermite loop through ``n_waypoints`` waypoints at altitude (the first
  one above home); the others are spread up to about one cell away, so the loops cross as well.

Desired positions and velocities are evaluated for all pairs at once at any time t.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np

from aeroground_env import kernels
from aeroground_env.config import EnvConfig

Array = np.ndarray


@dataclass(frozen=True)
class Tasks:
    """Task parameters of N pairs (all arrays have N rows).

    home (N, 2); UGV ellipse: ugv_centre (N, 2), ugv_axes (N, 2) semi-axes (a, b), ugv_lean (N,)
    rotation of the ellipse, ugv_rate (N,) signed angular rate, the loop starts at home
    (parameter phase pi). UAV loop: uav_waypoints (N, W, 3), uav_tangents (N, W, 3) velocities at
    the waypoints, uav_knots (N, W + 1) cumulative times (uav_knots[:, -1] is the period).
    The arrays are read-only copies (a task set is never edited: a new episode draws a new one).
    """

    home: Array
    ugv_centre: Array
    ugv_axes: Array
    ugv_lean: Array
    ugv_rate: Array
    uav_waypoints: Array
    uav_tangents: Array
    uav_knots: Array

    def __post_init__(self) -> None:
        for f in fields(self):
            value = np.array(getattr(self, f.name))
            value.setflags(write=False)
            object.__setattr__(self, f.name, value)

    @cached_property
    def ugv_lean_heading(self) -> tuple[Array, Array]:
        """(cos, sin) (N,) each of ``ugv_lean``, computed once per task set."""
        return np.cos(self.ugv_lean), np.sin(self.ugv_lean)


def cell_centres(config: EnvConfig) -> Array:
    """Centres of the first n_pairs grid cells, row by row. -> (N, 2)."""
    cols, _ = config.grid_shape
    idx = np.arange(config.n_pairs)
    return (np.column_stack([idx % cols, idx // cols]) + 0.5) * config.cell_size


def make_tasks(config: EnvConfig, rng: np.random.Generator) -> Tasks:
    """Draw a seeded task set for every pair."""
    n = config.n_pairs
    home = cell_centres(config) + rng.uniform(-config.home_jitter, config.home_jitter, (n, 2))
    centre, axes, lean = _ugv_loops(config, home, rng)
    rate = config.ugv_task_speed / axes.max(axis=1) * rng.choice([-1.0, 1.0], n)
    waypoints = _uav_waypoints(config, home, rng)
    tangents, knots = _hermite_timing(waypoints, config.uav_task_speed)
    return Tasks(home, centre, axes, lean, rate, waypoints, tangents, knots)


def _ugv_loops(config: EnvConfig, home: Array, rng: np.random.Generator) -> tuple[Array, ...]:
    """Ellipses through ``home``; flipped or shrunk where they would leave the UGV box."""
    n, cell = config.n_pairs, config.cell_size
    a = rng.uniform(0.35, 0.55, n) * cell
    b = rng.uniform(0.2, 0.4, n) * cell
    lean = rng.uniform(-np.pi, np.pi, n)
    lo = np.array(config.ugv_box[0::2])
    hi = np.array(config.ugv_box[1::2])
    for _ in range(2):  # try the drawn lean, then the opposite one
        centre, half = _ellipse_centre_and_half_extent(home, a, b, lean)
        outside = np.any((centre - half < lo) | (centre + half > hi), axis=1)
        lean = np.where(outside, lean + np.pi, lean)
    centre, half = _ellipse_centre_and_half_extent(home, a, b, lean)
    # shrink what still does not fit: the ellipse scales about home, so the factor is exact
    room_lo, room_hi = home - lo, hi - home
    reach_lo, reach_hi = home - (centre - half), (centre + half) - home
    with np.errstate(divide="ignore"):
        factor = np.min(np.concatenate([room_lo / reach_lo, room_hi / reach_hi], axis=1), axis=1)
    factor = np.clip(factor, 0.0, 1.0)
    a, b = a * factor, b * factor
    centre, _ = _ellipse_centre_and_half_extent(home, a, b, lean)
    return centre, np.column_stack([a, b]), lean


def _ellipse_centre_and_half_extent(
    home: Array, a: Array, b: Array, lean: Array
) -> tuple[Array, Array]:
    """Centre of the ellipse whose parameter-pi point is home, and its AABB half extents."""
    c, s = np.cos(lean), np.sin(lean)
    centre = home + np.column_stack([a * c, a * s])
    half = np.column_stack([np.hypot(a * c, b * s), np.hypot(a * s, b * c)])
    return centre, half


def _uav_waypoints(config: EnvConfig, home: Array, rng: np.random.Generator) -> Array:
    n, w = config.n_pairs, config.n_waypoints
    lo = np.array(config.uav_box[0:4:2]) + 0.2
    hi = np.array(config.uav_box[1:4:2]) - 0.2
    base = rng.uniform(-np.pi, np.pi, (n, 1))
    angle = base + np.linspace(0.0, 2 * np.pi, w)[None, 1:] + rng.uniform(-0.4, 0.4, (n, w - 1))
    radius = rng.uniform(0.3, 0.8, (n, w - 1)) * config.cell_size
    xy = home[:, None, :] + radius[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    xy = np.concatenate([home[:, None, :], np.clip(xy, lo, hi)], axis=1)
    z = rng.uniform(*config.uav_altitude, (n, w, 1))
    return np.concatenate([xy, z], axis=2)


def _hermite_timing(waypoints: Array, speed: float) -> tuple[Array, Array]:
    """Segment durations and waypoint velocities of a closed C1 Hermite loop with peak speed.

    Durations start as chord / speed; the tangents are centripetal-free finite differences
    (P[k+1] - P[k-1]) / (T[k-1] + T[k]); the durations are then scaled per agent so that the
    sampled peak speed equals ``speed``.
    """
    nxt = np.roll(waypoints, -1, axis=1)
    prv = np.roll(waypoints, 1, axis=1)
    durations = np.maximum(np.linalg.norm(nxt - waypoints, axis=2), 1e-3) / speed
    tangents = (nxt - prv) / (np.roll(durations, 1, axis=1) + durations)[..., None]
    s = np.linspace(0.0, 1.0, 33)
    p0, p1 = waypoints, nxt
    m0, m1 = tangents * durations[..., None], np.roll(tangents, -1, axis=1) * durations[..., None]
    dh = _hermite_basis_derivative(s)  # (4, S)
    vel = (np.einsum("ks,nwd->nwsd", dh[0:1], p0) + np.einsum("ks,nwd->nwsd", dh[1:2], m0)
           + np.einsum("ks,nwd->nwsd", dh[2:3], p1) + np.einsum("ks,nwd->nwsd", dh[3:4], m1))
    peak = (np.linalg.norm(vel, axis=3).max(axis=2) / durations).max(axis=1)  # (N,)
    factor = (peak / speed)[:, None]
    durations = durations * factor
    tangents = tangents / factor[..., None]
    knots = np.concatenate([np.zeros((len(waypoints), 1)), np.cumsum(durations, axis=1)], axis=1)
    return tangents, knots


def _hermite_basis(s: Array) -> Array:
    """Cubic Hermite basis (h00, h10, h01, h11) at s in [0, 1]. (S,) -> (4, S)."""
    s2, s3 = s * s, s * s * s
    return np.stack([2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2])


def _hermite_basis_derivative(s: Array) -> Array:
    """d/ds of :func:`_hermite_basis`. (S,) -> (4, S)."""
    s2 = s * s
    return np.stack([6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s])


def ugv_setpoint(tasks: Tasks, t: float) -> tuple[Array, Array]:
    """Desired offset-point position and velocity of every UGV at time t. -> (N, 2), (N, 2)."""
    phase = np.pi + tasks.ugv_rate * t
    a, b = tasks.ugv_axes.T
    c, s = tasks.ugv_lean_heading
    cos, sin = np.cos(phase), np.sin(phase)
    ex, ey = a * cos, b * sin
    dx, dy = -a * sin * tasks.ugv_rate, b * cos * tasks.ugv_rate
    pos = tasks.ugv_centre + np.column_stack([c * ex - s * ey, s * ex + c * ey])
    vel = np.column_stack([c * dx - s * dy, s * dx + c * dy])
    return pos, vel


def uav_setpoint(tasks: Tasks, t: float) -> tuple[Array, Array]:
    """Desired position and velocity of every UAV on its task loop at time t. -> (N, 3), (N, 3)."""
    knots = tasks.uav_knots
    n, w = knots.shape[0], knots.shape[1] - 1
    tau = np.mod(t, knots[:, -1])
    done = kernels.call(2 * n, "uav_loop", tau, knots, tasks.uav_waypoints,
                        tasks.uav_tangents)  # a world of 2 N agent rows
    if done is not None:  # the same loop, bit for bit
        return done
    seg = np.clip(np.sum(tau[:, None] >= knots[:, 1:], axis=1), 0, w - 1)
    rows = np.arange(n)
    duration = knots[rows, seg + 1] - knots[rows, seg]
    s = ((tau - knots[rows, seg]) / duration)[None, :]
    nxt = (seg + 1) % w
    p0, p1 = tasks.uav_waypoints[rows, seg], tasks.uav_waypoints[rows, nxt]
    m0 = tasks.uav_tangents[rows, seg] * duration[:, None]
    m1 = tasks.uav_tangents[rows, nxt] * duration[:, None]
    h = _hermite_basis(s[0])
    dh = _hermite_basis_derivative(s[0])
    pos = h[0][:, None] * p0 + h[1][:, None] * m0 + h[2][:, None] * p1 + h[3][:, None] * m1
    vel = (dh[0][:, None] * p0 + dh[1][:, None] * m0 + dh[2][:, None] * p1
           + dh[3][:, None] * m1) / duration[:, None]
    return pos, vel
