"""Shared barriers: how two filtered agents split a pair's condition, and their escape speeds.

A pair of filtered agents (two flying UAVs, two UGVs) shares one barrier: the pair's condition
``c_i + c_j >= -budget`` on the two agents' contributions (first order: ``c = 2 r.u``, budget
``xi(h)``; the quadrotor's second-order rows: the drive ``curvature + 2 rate h' + rate^2 h``)
becomes one row each, ``c_i >= -q_i`` and ``c_j >= -q_j`` with ``q_i + q_j = budget``
(``docs/shield.md``, section 5). The parts depend on how fast each agent can move away from
the other (:func:`escape_speeds`, computed by the Watcher from one snapshot, so both agents of
a pair get the same split). Pure vectorized functions; P is the number of rows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from aeroground_env.rowwise import row_sum
from aeroground_env.state import WorldState
from shields.barriers import BoxBarrier, landing_funnel

Array = np.ndarray

CLOSING_SLOW = 1.0
"""m/s: two quadrotors closing faster than this (fully at twice it) split a shared barrier by
capacity, the faster braking more (:func:`hocbf_part`); slower pairs, e.g. UAVs landing near
each other, keep half and half."""

CORNER_RATE = 1.0
"""1/s: the walls' rate in the pinned measure of :func:`escape_speeds` (a UAV within about a
metre of the side walls or the ceiling, along the pair's line, counts as pinned in
proportion)."""


def reciprocal_part(budget: Array, mine: Array, theirs: Array) -> Array:
    """This agent's part q (P,) of a shared barrier's budget (P,): the pair's condition
    ``c_i + c_j >= -budget`` on the two agents' contributions becomes ``c_i >= -q_i`` and
    ``c_j >= -q_j`` with ``q_i + q_j = budget``. Half and half (the reciprocal form) while
    each can do its half; when one cannot (its best contribution ``mine`` / ``theirs`` (P,) is
    below ``-budget / 2``: pinned in a corner, pressed up by its own funnel), the other takes
    up what is missing."""
    half = 0.5 * budget
    return half + np.maximum(0.0, -mine - half) - np.maximum(0.0, -theirs - half)


def part(budget: Array, mine: Array, theirs: Array, cornered: Array) -> Array:
    """:func:`reciprocal_part`, blended (weight ``cornered`` (P,) in [0, 1]) with the split that
    shares the slack evenly between what each can do, ``(budget + theirs - mine) / 2``, as the
    walls pin one of the pair: the free agent (a fast pursuer) starts taking the larger part
    early, before the pinned one runs out of room. Both splits add up to the budget. The part
    is kept between 0 and the budget (their order when the budget is negative), for both
    agents alike (the clip commutes with ``q -> budget - q``): each part is then met by the
    agent standing still, so one command (stop) meets every shared row of an agent at once
    (``docs/shield.md``, lemma 1). (P,)."""
    q = _blend(budget, mine, theirs, cornered)
    return np.clip(q, np.minimum(budget, 0.0), np.maximum(budget, 0.0))


def _blend(budget: Array, mine: Array, theirs: Array, cornered: Array) -> Array:
    """:func:`part` before its clip."""
    even = 0.5 * (budget + theirs - mine)
    return cornered * even + (1.0 - cornered) * reciprocal_part(budget, mine, theirs)


def first_order_part(escape: Array, dist: Array) -> Callable[[Array], Array]:
    """The part function of a first-order shared row (for
    :func:`shields.barriers.pairwise_rows`): each agent's best contribution is ``2 |r|`` times
    its escape speed. escape (P, 3) from :func:`escape_speeds`, dist (P,) = ``|r|``."""
    def of(budget: Array) -> Array:
        return part(budget, 2.0 * dist * escape[:, 0], 2.0 * dist * escape[:, 1], escape[:, 2])

    return of


def hocbf_part(drive: Array, escape: Array, rel: Array, own_vel: Array, other_vel: Array,
               dist: Array, h_dot: Array, k_vel: float, rate: float) -> Array:
    """This quadrotor's part (P,) of a shared second-order barrier's ``drive`` (P,),
    ``curvature + 2 rate grad.(v_i - v_j) + rate^2 h`` with ``grad = 2 r``.

    By capacity first: i's most is ``k_vel (X_i - 2 r.v_i)``, j's ``k_vel (X_j + 2 r.v_j)``
    (X: the escape speeds times ``2 |r|``), and two quadrotors closing faster than
    :data:`CLOSING_SLOW` split by capacity too (each can brake what it flies). Then the part is
    kept where each agent's partial brake ``u = (1 - 2 rate / k_vel) v`` meets its row
    ``k_vel grad.(u - v) + part >= 0``: between its own velocity's term ``2 rate grad.v_i``
    and that plus the rest of the drive, ``curvature + rate^2 h`` (>= 0 in the safe set:
    ``curvature = 2 |v_i - v_j|^2``). The clip commutes with ``q -> drive - q`` (j's range is
    the complement), so the two parts still add up to the drive, and one command meets every
    such row of an agent at once (``docs/shield.md``, lemma 2). escape (P, 3), rel = r,
    own_vel, other_vel (P, 3); dist = ``|r|``, h_dot = ``h'`` (P,)."""
    reach = np.column_stack([escape[:, 0] - np.einsum("pd,pd->p", rel, own_vel)
                             / np.maximum(dist, 1e-12),
                             escape[:, 1] + np.einsum("pd,pd->p", rel, other_vel)
                             / np.maximum(dist, 1e-12)])
    closing = -h_dot / np.maximum(2.0 * dist, 1e-12)
    fast = np.clip((closing - CLOSING_SLOW) / CLOSING_SLOW, 0.0, 1.0)
    q = _blend(drive, 2.0 * k_vel * dist * reach[:, 0], 2.0 * k_vel * dist * reach[:, 1],
               np.maximum(escape[:, 2], fast))
    own = 4.0 * rate * np.einsum("pd,pd->p", rel, own_vel)  # 2 rate grad.v_i
    other = -4.0 * rate * np.einsum("pd,pd->p", rel, other_vel)  # 2 rate grad_j.v_j
    rest = drive - own - other
    lo = own + np.minimum(rest, 0.0)
    return np.clip(q, lo, lo + np.abs(rest))


@dataclass(frozen=True)
class EscapeLimits:
    """What bounds an agent's escape: the speed limits (per axis, m/s), the walls' rate
    ``kappa``, the shield's boxes and the landing funnel (its shield ``gamma``, the platforms'
    height and worst speed)."""

    v_max: float
    v_ugv_max: float
    kappa: float
    uav_box: BoxBarrier
    ugv_box: BoxBarrier
    alpha: float
    beta: float
    gamma: float
    platform_height: float
    platform_speed: float


def escape_speeds(limits: EscapeLimits, state: WorldState, agent: Array, other: Array,
                  own: Array, point: Array) -> Array:
    """(P, 3): how fast ``agent`` can move away from ``other`` (both (P,) in
    ``possible_agents``) along the line between their points ``own``, ``point`` (P, 3), and
    ``other`` away from ``agent``, at the snapshot (m/s, negative when forced closer): the
    largest speed along it within each one's speed box, walls, ceiling and floor and, for a
    flying UAV, the least climb its funnel asks for (its vertical part); then how much the side
    walls and ceiling pin the more pinned of the two, in [0, 1] (1 - its escape speed at
    :data:`CORNER_RATE` over its speed limit): the weight of the even split by capacity in
    :func:`part`."""
    away = own - point
    away /= np.maximum(np.sqrt(np.einsum("pd,pd->p", away, away)), 1e-12)[:, None]
    p = len(agent)
    # both agents of every pair in one call per measure (escape works row by row)
    both, at, direction = (np.concatenate([agent, other]), np.concatenate([own, point]),
                           np.concatenate([away, -away]))
    free, pinned = escape(limits, state, both, at, direction)
    walls = np.minimum(pinned[:p], pinned[p:])
    limit = np.where(agent < state.n_pairs, limits.v_max, limits.v_ugv_max)
    return np.column_stack([free[:p], free[p:], np.clip(1.0 - walls / limit, 0.0, 1.0)])


def least_climb(limits: EscapeLimits, state: WorldState, kappa: float) -> Array:
    """(N,) the least vertical speed each UAV's landing funnel asks for at rate ``kappa``
    against a platform moving at ``platform_speed``; -inf for a docked UAV (m/s). One value per
    UAV (N pairs), gathered by :func:`escape` for its rows."""
    rel = state.uav_pos - np.column_stack([state.ugv_pose[:, :2],
                                           np.full(state.n_pairs, limits.platform_height)])
    fun = landing_funnel(rel, np.zeros((state.n_pairs, 2)), limits.alpha, limits.beta,
                         limits.gamma)
    slope = np.hypot(fun.grad[:, 0], fun.grad[:, 1])
    climb = -kappa * fun.h + slope * limits.platform_speed
    return np.where(state.landed, -np.inf, climb)


def escape(limits: EscapeLimits, state: WorldState, agent: Array, x: Array,
           direction: Array) -> tuple[Array, Array]:
    """Two largest speeds (P,) of ``agent`` (P,) at ``x`` (P, d) along ``direction`` (P, d):
    ``free`` within the speed box, the walls' rows at rate ``kappa`` and the funnel's least
    climb; ``pinned`` within the speed box and the side walls and ceiling at the slower
    :data:`CORNER_RATE`, no floor: how close the walls pin the agent."""
    n = state.n_pairs
    uav = agent < n
    d = x.shape[1]
    speed = np.where(uav, limits.v_max, limits.v_ugv_max)[:, None]
    lower = np.where(uav[:, None], limits.uav_box.lower[:d],
                     np.append(limits.ugv_box.lower, -np.inf)[:d])
    upper = np.where(uav[:, None], limits.uav_box.upper[:d],
                     np.append(limits.ugv_box.upper, np.inf)[:d])
    room_up, room_down = upper - x, x - lower
    out = []
    for kappa, floor in ((limits.kappa, True), (CORNER_RATE, False)):
        hi = np.clip(kappa * room_up, -speed, speed)
        lo = np.clip(-kappa * room_down, -speed, speed)
        if not floor and d > 2:  # a UAV's floor at -inf: its lower bound is the speed box's
            lo[uav, 2] = -speed[uav, 0]
        lo[~uav, 2:] = hi[~uav, 2:] = 0.0
        if floor and uav.any():  # the funnel's least climb
            climb = least_climb(limits, state, kappa).take(agent[uav])
            lo[uav, 2] = np.minimum(np.maximum(lo[uav, 2], climb), hi[uav, 2])
        out.append(row_sum(np.maximum(direction * hi, direction * lo)))
    return out[0], out[1]
