"""The Watcher: the edge node that picks, for every agent, the constraint rows that matter now.

For each agent it sends the paper's constraint matrix ``A`` (C x d) and vector ``b`` (C), padded
with zero rows to the capacity C: first the agent's box rows, then (UAVs) its own landing-funnel
row, then the AA / AGO (UAV) or GG (UGV) rows of its *proximal* neighbours only.

Proximity bound. A neighbour row ``2 r.u_i - 2 r.v_j >= -xi(|r|^2 - s^2)`` is satisfied by every
admissible input once ``xi(d^2 - s^2) >= 2 d (V_i + V_j)``, where V_i bounds the agent's command
(sqrt(n) times its per-axis limit) and V_j is the largest speed of any agent of the neighbour's
kind *in the current snapshot*; call that distance d*(V) (:func:`~shields.barriers.
redundancy_distance`). The Watcher activates every neighbour within ``d* + (V_i + V_j) (k - 1) dt``,
k the Watcher period: beyond it the row is redundant for every step until the next update, so
pruning never changes the filtered action (the tests check this against the all-pairs set).
Candidates come from k-d trees (``scipy.spatial.cKDTree``), O(N log N); no all-pairs distances.
When more neighbours are proximal than the capacity allows, the most critical (lowest h) are kept
and the overflow is counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from aeroground_env.config import EnvConfig
from aeroground_env.state import WorldState
from shields import barriers
from shields.config import ShieldConfig

Array = np.ndarray

#: row kind codes (``RowBlock.kind``); 0 is a padding row
PAD, BOX, AGC, AA, AGO, GG = range(6)
KIND_NAMES: tuple[str, ...] = ("pad", "box", "AGC", "AA", "AGO", "GG")
UAV_FIXED_ROWS = 6  # 5 box rows + the AGC row
UGV_FIXED_ROWS = 4


@dataclass(frozen=True)
class RowBlock:
    """Constraint rows of the M filtered agents of one kind, padded to capacity C.

    agents (M,) indices into ``possible_agents``; A (M, C, d), b (M, C) rows of ``A u >= -b``;
    h (M, C) barrier values at the shield's radii, h_true (M, C) at the env's radii (< 0: the
    paper's safe set is violated); kind (M, C) int8 codes (see :data:`KIND_NAMES`); other (M, C)
    the other agent of a pairwise row (-1 otherwise); overflow (M,) proximal rows dropped for
    capacity.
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
    """The Watcher's message to every agent at one instant (``t``, ``step``).

    uav covers the flying UAVs (docked ones are not filtered), ugv every UGV. The scalability
    figures of the paper: ``full_rows_uav = 2N + 4``, ``full_rows_ugv = N + 3`` rows per agent
    without pruning; ``links_star = 2N`` links to the Watcher versus ``links_full = 2N (2N - 1)``
    in a fully connected network.
    """

    uav: RowBlock
    ugv: RowBlock
    t: float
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


@dataclass(frozen=True)
class _Rows:
    """Rows before capacity selection: agent (P,) row owner in its block's numbering, other (P,)
    index into possible_agents, kind (P,), A (P, d), b (P,), h (P,), h_true (P,)."""

    agent: Array
    other: Array
    kind: Array
    A: Array
    b: Array
    h: Array
    h_true: Array


class Watcher:
    """Builds every agent's constraint rows from a :class:`WorldState`.

    Parameters
    ----------
    env_config : the world (radii, bounds, speeds, funnel).
    config : the shield (margins, class-K function, capacity, Watcher period).
    """

    def __init__(self, env_config: EnvConfig, config: ShieldConfig | None = None) -> None:
        config = config or ShieldConfig()
        config.check_against(env_config)
        if config.capacity < UAV_FIXED_ROWS:
            raise ValueError(f"capacity must be >= {UAV_FIXED_ROWS}, got {config.capacity}")
        self.env_config = env_config
        self.config = config
        self.xi = config.xi
        cfg, m = env_config, config.margin
        self.radius = {AA: cfg.s_a + m, AGO: cfg.s_ag + m, GG: cfg.s_g + m}
        self.true_radius = {AA: cfg.s_a, AGO: cfg.s_ag, GG: cfg.s_g}
        self.gamma = cfg.gamma + config.landing_margin
        ub, gb = cfg.uav_box, cfg.ugv_box
        self.uav_lower = np.array([ub[0] + m, ub[2] + m, -np.inf])
        self.uav_upper = np.array([ub[1] - m, ub[3] - m, ub[4] - m])
        self.ugv_lower = np.array([gb[0] + m, gb[2] + m])
        self.ugv_upper = np.array([gb[1] - m, gb[3] - m])
        self.uav_speed = math.sqrt(3.0) * cfg.v_max
        self.ugv_speed = math.sqrt(2.0) * cfg.v_ugv_max
        self._grid: dict[int, tuple[Array, Array]] = {}

    # ---------------------------------------------------------------------------------------------
    def activation_distance(self, kind: int, own_speed: float, other_speed: float) -> float:
        """Distance beyond which a neighbour of this kind needs no row (see module docstring)."""
        speed = own_speed + other_speed
        slack_steps = (self.config.watcher_period - 1) * self.env_config.dt
        return self._redundancy(kind, speed) + speed * slack_steps

    def _redundancy(self, kind: int, speed: float) -> float:
        s = self.radius[kind]
        if self.config.class_k is None:
            kappa = self.config.kappa
            return (speed + math.sqrt(speed * speed + kappa * kappa * s * s)) / kappa
        if kind not in self._grid:  # monotone in speed: tabulate once, read conservatively
            speeds = np.linspace(0.0, 4.0 * (self.uav_speed + self.ugv_speed), 65)
            table = np.array([barriers.redundancy_distance(s, v, self.xi) for v in speeds])
            self._grid[kind] = (speeds, table)
        speeds, table = self._grid[kind]
        idx = int(np.searchsorted(speeds, speed))
        if idx >= len(speeds):
            return barriers.redundancy_distance(s, speed, self.xi)
        return float(table[idx])

    # ---------------------------------------------------------------------------------------------
    def select(self, state: WorldState, prune: bool = True) -> ConstraintSet:
        """The rows of every agent at this snapshot.

        ``prune=False`` keeps every pair (all-pairs candidates, unlimited capacity): the reference
        used by the tests; O(N^2), for small N only.
        """
        cfg = self.env_config
        n = state.n_pairs
        platform = np.column_stack([state.ugv_pose[:, :2], np.full(n, cfg.platform_height)])
        ugv_vel3 = np.column_stack([state.ugv_vel, np.zeros(n)])
        flying = np.flatnonzero(~state.landed)
        uav_speed = float(np.linalg.norm(state.uav_vel, axis=1).max(initial=0.0))
        ugv_speed = float(np.linalg.norm(state.ugv_vel, axis=1).max(initial=0.0))
        offset_speed = float(np.linalg.norm(state.ugv_offset_vel, axis=1).max(initial=0.0))

        # --- UAV rows: box, own landing funnel, AA and AGO neighbours --------------------------
        block_of_uav = np.full(n, -1)
        block_of_uav[flying] = np.arange(len(flying))
        aa_i, aa_j = self._pairs(state.uav_pos, state.uav_pos, AA, self.uav_speed, uav_speed,
                                 prune, same=True)
        keep = ~state.landed[aa_i]
        aa_i, aa_j = aa_i[keep], aa_j[keep]
        ago_i, ago_j = self._pairs(state.uav_pos, platform, AGO, self.uav_speed, ugv_speed,
                                   prune, same=False)
        keep = ~state.landed[ago_i] & (ago_i != ago_j)
        ago_i, ago_j = ago_i[keep], ago_j[keep]
        uav_cands = self._sphere_candidates(
            [(AA, aa_i, aa_j, state.uav_pos, state.uav_pos, state.uav_vel, 0,
              ~state.landed[aa_j]),
             (AGO, ago_i, ago_j, state.uav_pos, platform, ugv_vel3, n,
              np.zeros(len(ago_i), dtype=bool))],
            block_of_uav,
        )
        pos = state.uav_pos[flying]
        box_u = barriers.box(pos, self.uav_lower, self.uav_upper)
        funnel = barriers.landing_funnel(pos - platform[flying], state.ugv_vel[flying],
                                         cfg.alpha, cfg.beta, self.gamma)
        m = len(flying)
        fixed_h = np.column_stack([box_u.h, funnel.h])
        fixed = _Rows(
            agent=np.repeat(np.arange(m), UAV_FIXED_ROWS),
            other=np.column_stack([np.full((m, 5), -1), flying + n]).ravel(),
            kind=np.tile(np.array([BOX] * 5 + [AGC], dtype=np.int8), m),
            A=np.concatenate([np.broadcast_to(box_u.grad, (m, 5, 3)), funnel.grad[:, None]],
                             axis=1).reshape(-1, 3),
            b=(self.xi(fixed_h) + np.column_stack([box_u.dh_dt, funnel.dh_dt])).ravel(),
            h=fixed_h.ravel(),
            h_true=(fixed_h + np.array([self.config.margin] * 4 + [0.0]
                                       + [self.config.landing_margin])).ravel(),
        )
        uav_block = self._assemble(flying, fixed, UAV_FIXED_ROWS, uav_cands, prune)

        # --- UGV rows: box on the offset point, GG neighbours ----------------------------------
        rho, rho_vel = state.ugv_offset_pos, state.ugv_offset_vel
        gg_i, gg_j = self._pairs(rho, rho, GG, self.ugv_speed, offset_speed, prune, same=True)
        ugv_cands = self._sphere_candidates(
            [(GG, gg_i, gg_j, rho, rho, rho_vel, n, np.ones(len(gg_i), dtype=bool))],
            np.arange(n))
        box_g = barriers.box(rho, self.ugv_lower, self.ugv_upper)
        fixed = _Rows(
            agent=np.repeat(np.arange(n), UGV_FIXED_ROWS),
            other=np.full(n * UGV_FIXED_ROWS, -1),
            kind=np.full(n * UGV_FIXED_ROWS, BOX, dtype=np.int8),
            A=np.broadcast_to(box_g.grad, (n, 4, 2)).reshape(-1, 2),
            b=(self.xi(box_g.h) + box_g.dh_dt).ravel(),
            h=box_g.h.ravel(),
            h_true=(box_g.h + self.config.margin).ravel(),
        )
        ugv_block = self._assemble(np.arange(n) + n, fixed, UGV_FIXED_ROWS, ugv_cands, prune)
        return ConstraintSet(uav_block, ugv_block, state.t, state.step, n)

    # ---------------------------------------------------------------------------------------------
    def _pairs(
        self, points: Array, others: Array, kind: int, own_speed: float, other_speed: float,
        prune: bool, same: bool,
    ) -> tuple[Array, Array]:
        """Candidate (i, j) index pairs, both orders for ``same`` point sets (i != j)."""
        n_i, n_j = len(points), len(others)
        if not prune:
            i, j = np.meshgrid(np.arange(n_i), np.arange(n_j), indexing="ij")
            i, j = i.ravel(), j.ravel()
            keep = i != j if same else np.ones(len(i), dtype=bool)
            return i[keep], j[keep]
        radius = self.activation_distance(kind, own_speed, other_speed)
        tree = cKDTree(points)
        if same:
            pairs = tree.query_pairs(radius, output_type="ndarray").reshape(-1, 2)
            return (np.concatenate([pairs[:, 0], pairs[:, 1]]),
                    np.concatenate([pairs[:, 1], pairs[:, 0]]))
        found = tree.sparse_distance_matrix(cKDTree(others), radius, output_type="ndarray")
        return found["i"].astype(np.intp), found["j"].astype(np.intp)

    def _sphere_candidates(
        self,
        groups: list[tuple[int, Array, Array, Array, Array, Array, int, Array]],
        block_of: Array,
    ) -> _Rows:
        """Spherical rows for each (kind, i, j, own points, other points, other velocities,
        offset of j in possible_agents, shared (P,) bool: j runs a filter of its own)."""
        parts = []
        for kind, i, j, own, other, other_vel, j_offset, shared in groups:
            bar = barriers.sphere(own[i] - other[j], other_vel[j], self.radius[kind])
            b = self.xi(bar.h) + bar.dh_dt
            if self.config.pairwise == "shared":
                b = np.where(shared, 0.5 * self.xi(bar.h), b)
            delta = self.radius[kind] ** 2 - self.true_radius[kind] ** 2
            parts.append(_Rows(block_of[i], j + j_offset, np.full(len(i), kind, dtype=np.int8),
                               bar.grad, b, bar.h, bar.h + delta))
        return _Rows(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in ("agent", "other", "kind", "A", "b", "h", "h_true")))

    def _assemble(
        self, agents: Array, fixed: _Rows, n_fixed: int, cands: _Rows, prune: bool
    ) -> RowBlock:
        """Fixed rows (n_fixed per agent, agent-major in ``fixed``) first, then up to the
        capacity of candidate rows, lowest h first."""
        m = len(agents)
        d = fixed.A.shape[1]
        per_agent = np.bincount(cands.agent, minlength=m)
        slots = self.config.capacity - n_fixed
        if not prune:
            slots = int(per_agent.max(initial=0))
        order = np.lexsort((cands.h, cands.agent))
        start = np.cumsum(per_agent) - per_agent
        owner = cands.agent[order]
        rank = np.arange(len(order)) - start[owner]
        kept = rank < slots
        sel, owner, col = order[kept], owner[kept], n_fixed + rank[kept]
        cap = n_fixed + slots
        A = np.zeros((m, cap, d))
        b, h, h_true = np.zeros((m, cap)), np.zeros((m, cap)), np.zeros((m, cap))
        kind = np.zeros((m, cap), dtype=np.int8)
        other = np.full((m, cap), -1, dtype=np.int64)
        for dest, rows in ((A, fixed.A), (b, fixed.b), (h, fixed.h), (h_true, fixed.h_true),
                           (kind, fixed.kind), (other, fixed.other)):
            dest[:, :n_fixed] = rows.reshape(m, n_fixed, *rows.shape[1:])
        for dest, rows in ((A, cands.A), (b, cands.b), (h, cands.h), (h_true, cands.h_true),
                           (kind, cands.kind), (other, cands.other)):
            dest[owner, col] = rows[sel]
        overflow = per_agent - np.bincount(owner, minlength=m)
        return RowBlock(agents, A, b, h, h_true, kind, other, overflow)
