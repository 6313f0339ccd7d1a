"""The landing funnel's sampled-data rows: the kinematic UAV's piecewise curvature rows and the
quadrotor's horizontal speed row (``docs/shield.md``, sections 1 and 2).

Both are built from :func:`shields.barriers.landing_funnel` and the funnel's convexity table
(:class:`shields.barriers.ConvexityTable`). Pure vectorized functions over P UAVs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aeroground_env.config import QuadrotorParams
from shields.barriers import ClassK, ConvexityTable, landing_funnel
from shields.config import ACCELERATION_SHARE
from shields.constraints import AGC_ROWS

Array = np.ndarray

FUNNEL_SPEED_MIN = 0.1
"""m/s: the horizontal speed relative to its platform that the quadrotor's speed row always
allows over its funnel (landing UAVs keep pace with their platform, well under it)."""
_PIECES = ((0, 0), (0, 1), (1, 0), (1, 1))
"""The chord piece (0: lower, 1: upper) each of the funnel's :data:`AGC_ROWS` rows takes on the
x and y axes."""
FUNNEL_SPEED_RAMP = 0.05
"""m above the funnel over which the quadrotor's allowed horizontal speed ramps down to
:data:`FUNNEL_SPEED_MIN`."""


@dataclass(frozen=True)
class FunnelRows:
    """The funnel rows of P UAVs: h (P,) at the shield's gamma, grad (P, 4, 3), b (P, 4),
    real (P, 4) False for the curvature rows of UAVs where the funnel is concave (padding)."""

    h: Array
    grad: Array
    b: Array
    real: Array


def funnel_rows(rel: Array, platform_vel: Array, nominal: Array | None, *,
                convexity: ConvexityTable, xi: ClassK, alpha: float, beta: float, gamma: float,
                v_max: float, dt: float) -> FunnelRows:
    """The kinematic UAV's sampled-data funnel rows.

    Over one step the UAV moves ``u dt`` and its platform ``delta``, so the horizontal
    relative displacement is ``w = u_xy dt - delta`` and, with M the funnel's convexity
    within reach (``convexity``), ``h+ >= h + u_z dt - grad g . w - M/2 |w|^2``. Each ``w_k^2``
    is bounded above on its range by the chords through its ends and a breakpoint (the nominal
    command's ``w_k``): the 2 x 2 choices give 4 linear rows whose conjunction implies
    ``h+ >= (1 - kappa dt) h`` for every admissible command, exactly so at the nominal. Each
    starts from the paper's row of the funnel (:meth:`shields.barriers.Barrier.rows`).

    rel (P, 3) UAV minus platform top; platform_vel (P, 3) the platform's velocity over the
    step; nominal (P, 2) the UAVs' nominal horizontal velocities (None: break where the UAV
    keeps pace); v_max the per-axis speed limit. -> rows (P, 4).
    """
    fun = landing_funnel(rel, platform_vel[:, :2], alpha, beta, gamma)
    # fun.grad = [-grad g, 1]; fun.dh_dt = grad g . platform velocity
    delta = platform_vel[:, :2] * dt
    lo, hi = -v_max * dt - delta, v_max * dt - delta
    # no nominal yet: break where the UAV keeps pace
    brk = np.clip(np.zeros_like(delta) if nominal is None else nominal * dt - delta, lo, hi)
    convex = convexity(np.hypot(rel[:, 0], rel[:, 1]))
    half = 0.5 * convex[:, None]
    base_grad, base_b = fun.rows(xi)
    p = len(rel)
    # each horizontal axis's w^2 <= (a + z) w - a z on a chord piece [a, z], w = u dt - delta:
    # the lower piece [lo, brk] or the upper [brk, hi]; rows (0, 0), (0, 1), (1, 0), (1, 1)
    # take the (x, y) pieces
    ends = ((lo + brk, lo * brk), (brk + hi, brk * hi))  # (a + z, a z) per piece, (P, 2) each
    slope = [half * total for total, _ in ends]
    term = [half * (total * delta + product) / dt for total, product in ends]
    grad = np.repeat(base_grad[:, None, :], AGC_ROWS, axis=1)
    b = np.empty((p, AGC_ROWS))
    for c, (px, py) in enumerate(_PIECES):
        grad[:, c, 0] -= slope[px][:, 0]
        grad[:, c, 1] -= slope[py][:, 1]
        b[:, c] = base_b + term[px][:, 0] + term[py][:, 1]
    real = np.ones((p, AGC_ROWS), dtype=bool)
    real[:, 1:] = (convex > 0.0)[:, None]
    return FunnelRows(fun.h, grad, b, real)


def platform_speed_caps(rel: Array, *, convexity: ConvexityTable, xi: ClassK, alpha: float,
                        beta: float, gamma: float, dt: float) -> Array:
    """How fast (P,) m/s each UAV's own platform may move this step so that the UAV's stop
    still meets its funnel rows (``docs/shield.md``, lemma 6). With the UAV still, the
    horizontal relative displacement is ``w = -delta``, ``|delta| <= V dt`` (the platform-top
    centre moves no faster than the offset point), and ``h+ >= h + grad g . delta - M/2
    |delta|^2``; so ``|grad g| V + M V^2 dt / 2 <= xi(h)`` keeps ``h+ >= (1 - kappa dt) h``:
    the largest such V. M is the funnel's convexity within one step's reach (``convexity``,
    clipped at 0), h the funnel at the shield's ``gamma``; h < 0 gives 0 (the platform stops).
    rel (P, 3) UAV minus platform top -> (P,)."""
    fun = landing_funnel(rel, np.zeros((len(rel), 2)), alpha, beta, gamma)
    slope = np.hypot(fun.grad[:, 0], fun.grad[:, 1])
    curve = np.maximum(convexity(np.hypot(rel[:, 0], rel[:, 1])), 0.0) * dt
    budget = np.maximum(xi(np.maximum(fun.h, 0.0)), 0.0)
    # the positive root of curve V^2 / 2 + slope V = budget, in the form that stays exact
    # as curve -> 0 (V = budget / slope) and as slope -> 0 (V = sqrt(2 budget / curve))
    root = slope + np.sqrt(slope * slope + 2.0 * curve * budget)
    speed = np.where(root > 0.0, 2.0 * budget / np.maximum(root, 1e-300), np.inf)
    return np.where(budget > 0.0, speed, 0.0)


def climb_acceleration(quad: QuadrotorParams) -> float:
    """a_v, m/s^2: the share of the quadrotor's vertical acceleration its funnel speed row may
    use (:func:`funnel_speed_rows`)."""
    return ACCELERATION_SHARE * quad.gravity * min(quad.max_thrust - 1.0, 0.9)


def funnel_speed_rows(rel: Array, w: Array, own_vel: Array, h: Array, h_dot: Array, *,
                      convexity: ConvexityTable, rate: float, quad: QuadrotorParams,
                      top_speed: float) -> tuple[Array, Array, Array]:
    """The quadrotor's speed row over its funnel: where the funnel is convex (M > 0), a UAV
    crossing it at the horizontal relative speed ``|w_xy|`` needs ``M |w_xy|^2`` of climb just
    to follow it, more than the thrust gives when low and fast. The barrier
    ``S = V^2(h) - |w_xy|^2``, ``V^2 = V_min^2 + (a_v + rate^2 h) / M`` (a_v: the share of the
    vertical acceleration the rows may use; ramped to V_min close to the funnel) keeps that
    term within reach; its first-order row ``S' + rate S >= 0`` with ``w' = k_vel (u - v)`` is
    linear in u. The row is real only where it can bind: where crossing the funnel at
    ``top_speed`` (the largest horizontal speed relative to the platform, m/s) would need more
    than a_v of climb, ``M top_speed^2 > a_v``; elsewhere the funnel row's own curvature term
    covers the climb (in the funnel's far tail M is tiny and the ramp to V_min asked a UAV
    hugging the flat funnel for 0.1 m/s, which its brake could not meet). rel, w, own_vel
    (P, 3), h, h_dot (P,) of the funnel row -> grad (P, 3), b (P,), real (P,)."""
    k_vel = quad.k_vel
    convex = convexity(np.hypot(rel[:, 0], rel[:, 1]))
    a_v = climb_acceleration(quad)
    real = convex * top_speed**2 > a_v
    m = np.where(real, convex, 1.0)
    # V^2(h): what the climb a_v and the row's own rate^2 h can serve, M |w|^2 <= a_v +
    # rate^2 h, ramped down to V_min over the last FUNNEL_SPEED_RAMP metres above the funnel
    # (below it, a UAV must brake, not orbit the platform on centripetal credit)
    ramp = np.clip(h / FUNNEL_SPEED_RAMP, 0.0, 1.0)
    above = np.maximum(h, 0.0)
    limit = FUNNEL_SPEED_MIN**2 + (a_v * ramp + rate * rate * above) / m
    slope = (np.where((h > 0.0) & (h < FUNNEL_SPEED_RAMP), a_v / FUNNEL_SPEED_RAMP, 0.0)
             + np.where(h > 0.0, rate * rate, 0.0)) / m
    s = limit - np.einsum("pd,pd->p", w[:, :2], w[:, :2])
    grad = np.zeros_like(w)
    grad[:, :2] = -2.0 * w[:, :2]
    # S' = dV^2/dh h' - 2 w_xy . k_vel (u_xy - v_xy) (the platform's acceleration within a
    # step is left out); the row is (S' + rate S) / k_vel >= 0
    b = -np.einsum("pd,pd->p", grad, own_vel) + (slope * h_dot + rate * s) / k_vel
    return grad, b, real
