"""The Watcher: the edge node that picks, for every agent, the constraints that matter now.

What it sends an agent is *constraint data*: for each proximal neighbour (and, for a UAV, its
own UGV) the kind of barrier, the neighbour's point and velocity at the Watcher's snapshot, and
whether that neighbour runs a filter of its own. The agent's filter turns it into the paper's
rows ``A u >= -b`` with its own current state (:meth:`Watcher.rows`), adding its box rows, which
need no data; on the ideal link the rows equal the Watcher's own (:meth:`Watcher.select`).
Rows come padded with zero rows to the capacity C: box rows first, then (UAVs) the landing
funnel, then the AA / AGO (UAV) or GG (UGV) rows, most critical (lowest h) first.

Proximity bound. A neighbour row ``2 r.u_i - 2 r.v_j >= -xi(|r|^2 - s^2)`` is satisfied by every
admissible input once ``xi(d^2 - s^2) >= 2 d (V_i + V_j)``, where V_i bounds the agent's command
(sqrt(n) times its per-axis limit) and V_j is the largest speed of any agent of the neighbour's
kind in the snapshot; call that distance d*(V) (:func:`~shields.barriers.redundancy_distance`).
The Watcher activates every neighbour within ``d* + (V_i + V_j) a dt``, where a is the oldest age
its data is meant to be used at (0 on the ideal link; ``LinkConfig.design_age`` otherwise):
beyond it the row stays redundant for as long as the data is used, so pruning never changes the
filtered action (the tests check this against the all-pairs set). Candidates come
from k-d trees (``scipy.spatial.cKDTree``), O(N log N); no all-pairs distances. When more
neighbours are proximal than the capacity allows, the most critical are kept and the overflow
is counted.

Stale data. When an agent's data is ``age`` steps old (a slow or lossy link), each neighbour
may have moved up to ``V_j age dt`` since: :meth:`Watcher.rows` can inflate every pairwise
safety radius by that much (the age-aware margin; sound, since the agent knows its own state).
The landing funnel cannot take that worst case (a platform that may be anywhere within
``V age dt`` leaves no room to land), so the filter dead-reckons its own UGV with the velocity it
last reported instead: exact while the UGV keeps its velocity, as it does when it follows its
task.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aeroground_env.config import EnvConfig
from aeroground_env.state import WorldState
from shields import barriers
from shields.config import ShieldConfig

Array = np.ndarray

#: row kind codes (``RowBlock.kind``); 0 is a padding row
PAD, BOX, AGC, AA, AGO, GG = range(6)
KIND_NAMES: tuple[str, ...] = ("pad", "box", "AGC", "AA", "AGO", "GG")
UAV_BOX_ROWS, UGV_BOX_ROWS = 5, 4
_KIND_TABLE = np.array([0, 0, 1, 0, 1, 2])  # which point set a row's other agent is seen as


@dataclass(frozen=True)
class ConstraintData:
    """The Watcher's message, one row per agent of ``possible_agents`` (2N), D slots each.

    kind (2N, D) int8 barrier kind per slot (PAD where empty); other (2N, D) the other agent's
    index (-1 when empty); point, vel (2N, D, 3) the other agent's point (UAV centre, platform-top
    centre, or UGV offset point with z = 0) and velocity at the snapshot; shared (2N, D) the other
    agent runs a filter of its own; count (2N,) occupied slots, the first ``count`` of each row;
    overflow (2N,) proximal neighbours left out for capacity; limit (2N,) slots each agent may
    use (its capacity left after its box rows); stamp (2N,) the env step each agent's data was
    taken at (agents can hold data of different ages).
    """

    kind: Array
    other: Array
    point: Array
    vel: Array
    shared: Array
    count: Array
    overflow: Array
    limit: Array
    stamp: Array

    def take(self, rows: Array, source: ConstraintData) -> ConstraintData:
        """This data with the agents ``rows`` replaced by ``source``'s (both of equal shape)."""
        def mix(mine: Array, theirs: Array) -> Array:
            out = mine.copy()
            out[rows] = theirs[rows]
            return out

        return ConstraintData(mix(self.kind, source.kind), mix(self.other, source.other),
                              mix(self.point, source.point), mix(self.vel, source.vel),
                              mix(self.shared, source.shared), mix(self.count, source.count),
                              mix(self.overflow, source.overflow), self.limit,
                              mix(self.stamp, source.stamp))


@dataclass(frozen=True)
class RowBlock:
    """Constraint rows of the M filtered agents of one kind, padded to capacity C.

    agents (M,) indices into ``possible_agents``; A (M, C, d), b (M, C) rows of ``A u >= -b``;
    h (M, C) barrier values at the shield's radii, h_true (M, C) at the env's radii (< 0: the
    paper's safe set is violated); kind (M, C) int8 codes (see :data:`KIND_NAMES`); other (M, C)
    the other agent of a row (-1 otherwise); overflow (M,) proximal rows dropped for capacity.
    """

    agents: Array
    A: Array
    b: Array
    h: Array
    h_true: Array
    kind: Array
    other: Array
    overflow: Array

    @property
    def n_active(self) -> Array:
        """(M,) non-padding rows per agent."""
        return np.count_nonzero(self.kind != PAD, axis=1)


@dataclass(frozen=True)
class ConstraintSet:
    """Every agent's rows at one instant (env step ``step``), with the data they came from.

    uav covers the flying UAVs (docked ones are not filtered), ugv every UGV. The paper's
    scalability figures: ``full_rows_uav = 2N + 4`` and ``full_rows_ugv = N + 3`` rows per agent
    without pruning; ``links_star = 2N`` links to the Watcher versus ``links_full = 2N (2N - 1)``
    in a fully connected network.
    """

    uav: RowBlock
    ugv: RowBlock
    data: ConstraintData
    step: int
    n_pairs: int

    @property
    def full_rows_uav(self) -> int:
        return 2 * self.n_pairs + 4

    @property
    def full_rows_ugv(self) -> int:
        return self.n_pairs + 3

    @property
    def links_star(self) -> int:
        return 2 * self.n_pairs

    @property
    def links_full(self) -> int:
        return 2 * self.n_pairs * (2 * self.n_pairs - 1)


class Watcher:
    """Selects every agent's constraint data from a :class:`WorldState` and builds its rows.

    Parameters
    ----------
    env_config : the world (radii, bounds, speeds, funnel).
    config : the shield (margins, class-K function, capacity, pairwise mode, link period).
    """

    def __init__(self, env_config: EnvConfig, config: ShieldConfig | None = None) -> None:
        config = config or ShieldConfig()
        config.check_against(env_config)
        self.env_config = env_config
        self.config = config
        self.xi = config.xi
        cfg, m = env_config, config.margin
        self.radius = np.zeros(len(KIND_NAMES))
        self.true_radius = np.zeros(len(KIND_NAMES))
        self.radius[[AA, AGO, GG]] = cfg.s_a + m, cfg.s_ag + m, cfg.s_g + m
        self.true_radius[[AA, AGO, GG]] = cfg.s_a, cfg.s_ag, cfg.s_g
        self.gamma = cfg.gamma + config.landing_margin
        ub, gb = cfg.uav_box, cfg.ugv_box
        self.uav_box = barriers.BoxBarrier.make([ub[0] + m, ub[2] + m, -np.inf],
                                                [ub[1] - m, ub[3] - m, ub[4] - m])
        self.ugv_box = barriers.BoxBarrier.make([gb[0] + m, gb[2] + m], [gb[1] - m, gb[3] - m])
        self.uav_speed = math.sqrt(3.0) * cfg.v_max
        self.ugv_speed = math.sqrt(2.0) * cfg.v_ugv_max
        # worst speed of the other agent of each pairwise kind, for the age-aware margin
        self.other_speed = np.zeros(len(KIND_NAMES))
        self.other_speed[[AA, AGO, GG]] = self.uav_speed, self.ugv_speed, self.ugv_speed
        self._grid: dict[tuple[int, float], tuple[Array, Array]] = {}

    # ---------------------------------------------------------------------------------------------
    def activation_distance(self, kind: int, other_speed: float) -> float:
        """Distance beyond which a neighbour of this kind needs no row (see module docstring).

        ``other_speed``: the largest speed of an agent of the neighbour's kind in the snapshot.
        A row shared with a filtered neighbour ("shared" pairwise mode) carries only half of
        xi(h) and no term of the neighbour's velocity, so it is redundant only once
        ``xi(d^2 - s^2) >= 4 d V_i``; both forms are covered. On a non-ideal link the data may be
        used ``design_age`` steps later, while the neighbour may speed up to its worst speed and
        the age-aware margin inflates its radius: the bound takes both into account.
        """
        own = self.uav_speed if kind in (AA, AGO) else self.ugv_speed
        link = self.config.link
        worst = float(self.other_speed[kind])
        other = other_speed if link.ideal else max(other_speed, worst)
        speed = own + other
        if self.config.pairwise == "shared" and kind in (AA, GG):
            speed = max(speed, 2.0 * own)
        horizon = link.design_age * self.env_config.dt
        inflation = worst * horizon if (link.age_margin and not link.ideal) else 0.0
        return self._redundancy(kind, speed, inflation) + (own + other) * horizon

    def _redundancy(self, kind: int, speed: float, inflation: float = 0.0) -> float:
        s = float(self.radius[kind]) + inflation
        if self.config.class_k is None:
            kappa = self.config.kappa
            return (speed + math.sqrt(speed * speed + kappa * kappa * s * s)) / kappa
        key = (kind, inflation)
        if key not in self._grid:  # monotone in speed: tabulate once, read conservatively
            speeds = np.linspace(0.0, 4.0 * (self.uav_speed + self.ugv_speed), 65)
            table = np.array([barriers.redundancy_distance(s, v, self.xi) for v in speeds])
            self._grid[key] = (speeds, table)
        speeds, table = self._grid[key]
        idx = int(np.searchsorted(speeds, speed))
        if idx >= len(speeds):
            return barriers.redundancy_distance(s, speed, self.xi)
        return float(table[idx])

    # ---------------------------------------------------------------------------------------------
    def select(self, state: WorldState, prune: bool = True) -> ConstraintSet:
        """Every agent's data and rows at this snapshot.

        ``prune=False`` keeps every pair (all-pairs candidates, unlimited capacity): the reference
        used by the tests; O(N^2), for small N only.
        """
        cfg = self.env_config
        n = state.n_pairs
        points = _points(state, cfg.platform_height)
        speeds = {kind: math.sqrt(float(np.einsum("ij,ij->i", v, v).max(initial=0.0)))
                  for kind, v in (("uav", state.uav_vel), ("ugv", state.ugv_vel),
                                  ("offset", state.ugv_offset_vel))}
        landed = state.landed
        radius = {AA: self.activation_distance(AA, speeds["uav"]),
                  AGO: self.activation_distance(AGO, speeds["ugv"]),
                  GG: self.activation_distance(GG, speeds["offset"])}
        i, j = self._candidates(state, radius, prune)
        uav_i, uav_j = i < n, j < n
        kind = np.where(uav_i, np.where(uav_j, AA, AGO), np.where(uav_j, PAD, GG)).astype(np.int8)
        i, j, kind = i[kind != PAD], j[kind != PAD], kind[kind != PAD]  # UGVs ignore UAVs
        if prune:
            dist = np.linalg.norm(points.own(i) - points.of(j, kind)[0], axis=1)
            reach = np.array([0.0, 0.0, 0.0, radius[AA], radius[AGO], radius[GG]])
            near = dist <= reach[kind]
            i, j, kind = i[near], j[near], kind[near]
        agent, other = i, j
        shared = np.where(kind == AA, ~landed[j % n], kind == GG)
        valid = (other != agent) & ~((agent < n) & landed[agent % n])  # docked: no filter
        valid &= ~((kind == AGO) & (other - n == agent))  # own UGV: the funnel row, not AGO
        agent, other, kind, shared = agent[valid], other[valid], kind[valid], shared[valid]
        # the landing funnel of every flying UAV against its own UGV, most critical of all
        flying = np.flatnonzero(~landed)
        agent = np.concatenate([flying, agent])
        other = np.concatenate([flying + n, other])
        kind = np.concatenate([np.full(len(flying), AGC, dtype=np.int8), kind])
        shared = np.concatenate([np.zeros(len(flying), dtype=bool), shared])
        point, vel = points.of(other, kind)
        h = self._values(points.own(agent), point, kind)
        h[kind == AGC] = -np.inf  # always kept, always first
        if prune:
            limit = np.concatenate([np.full(n, self.config.capacity - UAV_BOX_ROWS),
                                    np.full(n, self.config.capacity - UGV_BOX_ROWS)])
        else:
            limit = np.bincount(agent, minlength=2 * n)
        data = _pack(agent, other, kind, shared, point, vel, h, limit, state.step)
        return self.rows(state, data, np.zeros(2 * n))

    def rows(self, state: WorldState, data: ConstraintData, age: Array,
             age_margin: bool = False) -> ConstraintSet:
        """The rows of every filtered agent from its own current state and its (possibly stale)
        data. age (2N,) steps since each agent's data was taken: with ``age_margin`` the pairwise
        radii grow with it, and the own UGV's platform is dead-reckoned (module docstring)."""
        n = state.n_pairs
        flying = np.flatnonzero(~state.landed)
        uav = self._block(flying, state.uav_pos[flying], data, age, age_margin, self.uav_box)
        ugv = self._block(np.arange(n) + n, state.ugv_offset_pos, data, age, age_margin,
                          self.ugv_box)
        return ConstraintSet(uav, ugv, data, state.step, n)

    # ---------------------------------------------------------------------------------------------
    def _block(self, agents: Array, own: Array, data: ConstraintData, age: Array,
               age_margin: bool, walls: barriers.BoxBarrier) -> RowBlock:
        """Box rows from the agents' own points (M, d), then rows from their data slots (only
        the occupied slots are computed; most are padding)."""
        m, d = own.shape
        box = walls.of(own)
        n_box = box.h.shape[1]
        slots = int(data.limit[agents].max(initial=0))
        cap = n_box + slots
        A = np.zeros((m, cap, d))
        b, h, h_true = np.zeros((m, cap)), np.zeros((m, cap)), np.zeros((m, cap))
        kind = np.zeros((m, cap), dtype=np.int8)
        other = np.full((m, cap), -1, dtype=np.int64)
        A[:, :n_box] = box.grad
        b[:, :n_box] = self.xi(box.h)
        h[:, :n_box] = box.h
        h_true[:, :n_box] = box.h + self.config.margin
        kind[:, :n_box] = BOX
        count = data.count[agents]  # slots fill from the left
        row = np.repeat(np.arange(m), count)
        col = np.arange(len(row)) - np.repeat(np.cumsum(count) - count, count)
        src = agents[row]
        k = data.kind[src, col]
        point, vel = data.point[src, col, :d], data.vel[src, col, :d]
        elapsed = age[src] * self.env_config.dt
        funnel = k == AGC
        if elapsed.any():  # dead-reckon the own UGV's platform (module docstring)
            point = np.where(funnel[:, None], point + vel * elapsed[:, None], point)
        rel = own[row] - point
        radius = self.radius[k]
        if age_margin:
            radius = radius + self.other_speed[k] * elapsed
        bar = barriers.sphere(rel, vel, radius)
        hv, grad, dh_dt = bar.h, bar.grad, bar.dh_dt
        if funnel.any():
            cfg = self.env_config
            fun = barriers.landing_funnel(rel[funnel], vel[funnel, :2], cfg.alpha, cfg.beta,
                                          self.gamma)
            hv[funnel], grad[funnel], dh_dt[funnel] = fun.h, fun.grad, fun.dh_dt
        bv = self.xi(hv) + dh_dt
        if self.config.pairwise == "shared":
            bv = np.where(data.shared[src, col], 0.5 * self.xi(hv), bv)
        col = col + n_box
        A[row, col] = grad
        b[row, col] = bv
        h[row, col] = hv
        h_true[row, col] = hv + np.where(funnel, self.config.landing_margin,
                                         radius**2 - self.true_radius[k] ** 2)
        kind[row, col] = k
        other[row, col] = data.other[src, col - n_box]
        return RowBlock(agents, A, b, h, h_true, kind, other, data.overflow[agents])

    def _values(self, own: Array, point: Array, kind: Array) -> Array:
        """Barrier values (ranking only) of candidate rows: own, point (P, 3)."""
        rel = own - point
        return np.einsum("pd,pd->p", rel, rel) - self.radius[kind] ** 2

    def _candidates(self, state: WorldState, radius: dict[int, float],
                    prune: bool) -> tuple[Array, Array]:
        """Ordered (agent, other) pairs that may need a row: the snapshot's k-d tree over every
        UAV centre and UGV platform point (``WorldState.body_tree``, shared with the env),
        queried once with the largest activation distance (GG pairs are found through their
        platforms: offset points are ``offset`` from them). The caller keeps the pairs within
        each kind's own distance. ``prune=False``: every pair."""
        n = state.n_pairs
        if not prune:
            i, j = np.meshgrid(np.arange(2 * n), np.arange(2 * n), indexing="ij")
            return i.ravel(), j.ravel()
        reach = max(radius[AA], radius[AGO], radius[GG] + 2 * self.env_config.offset)
        pairs = state.body_tree.query_pairs(reach, output_type="ndarray").reshape(-1, 2)
        return (np.concatenate([pairs[:, 0], pairs[:, 1]]),
                np.concatenate([pairs[:, 1], pairs[:, 0]]))


@dataclass(frozen=True)
class _Points:
    """The points barriers are taken between, in ``possible_agents`` numbering: UAV centres,
    UGV platform-top centres (seen by UAVs) and UGV offset points (seen by UGVs)."""

    uav: Array
    uav_vel: Array
    platform: Array
    platform_vel: Array
    offset: Array
    offset_vel: Array

    def of(self, other: Array, kind: Array) -> tuple[Array, Array]:
        """Point and velocity (P, 3) of each ``other`` agent in a row of ``kind``: a UAV's
        centre (AA), a UGV's platform-top centre (AGO, AGC) or offset point (GG)."""
        n = len(self.uav)
        table = _KIND_TABLE[kind]  # 0: UAV centres, 1: platforms, 2: offset points
        row = table * n + other % n
        return (np.concatenate([self.uav, self.platform, self.offset])[row],
                np.concatenate([self.uav_vel, self.platform_vel, self.offset_vel])[row])

    def own(self, agent: Array) -> Array:
        """Each agent's own point (P, 3): UAV centre or UGV offset point (z = 0)."""
        n = len(self.uav)
        idx = agent % n
        return np.where((agent < n)[:, None], self.uav[idx], self.offset[idx])


def _points(state: WorldState, platform_height: float) -> _Points:
    n = state.n_pairs
    zeros = np.zeros((n, 1))
    return _Points(
        uav=state.uav_pos, uav_vel=state.uav_vel,
        platform=np.column_stack([state.ugv_pose[:, :2], np.full(n, platform_height)]),
        platform_vel=np.column_stack([state.ugv_vel, zeros]),
        offset=np.column_stack([state.ugv_offset_pos, zeros]),
        offset_vel=np.column_stack([state.ugv_offset_vel, zeros]),
    )


def _pack(agent: Array, other: Array, kind: Array, shared: Array, point: Array, vel: Array,
          h: Array, limit: Array, step: int) -> ConstraintData:
    """Candidate rows into per-agent slots, lowest h first, at most ``limit[agent]`` each."""
    n_agents = len(limit)
    slots = int(limit.max(initial=0))
    per_agent = np.bincount(agent, minlength=n_agents)
    order = np.lexsort((h, agent))
    start = np.cumsum(per_agent) - per_agent
    owner = agent[order]
    rank = np.arange(len(order)) - start[owner]
    kept = rank < limit[owner]
    sel, owner, col = order[kept], owner[kept], rank[kept]
    # a shared row takes half of the pair's barrier: it stays shared only if the neighbour kept
    # its own half (capacity may have dropped it), else this agent takes the whole barrier
    forward = agent[sel] * n_agents + other[sel]
    shared_kept = shared[sel] & np.isin(other[sel] * n_agents + agent[sel], forward)
    out_kind = np.zeros((n_agents, slots), dtype=np.int8)
    out_other = np.full((n_agents, slots), -1, dtype=np.int64)
    out_point = np.zeros((n_agents, slots, 3))
    out_vel = np.zeros((n_agents, slots, 3))
    out_shared = np.zeros((n_agents, slots), dtype=bool)
    out_kind[owner, col] = kind[sel]
    out_other[owner, col] = other[sel]
    out_point[owner, col] = point[sel]
    out_vel[owner, col] = vel[sel]
    out_shared[owner, col] = shared_kept
    count = np.bincount(owner, minlength=n_agents)
    return ConstraintData(out_kind, out_other, out_point, out_vel, out_shared, count,
                          per_agent - count, limit, np.full(n_agents, step))
