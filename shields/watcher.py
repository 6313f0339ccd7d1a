"""The Watcher: the edge node that picks, for every agent, the constraints that matter now.

What it sends an agent is *constraint data*: for each proximal neighbour (and, for a UAV, its
own UGV) the kind of barrier, the neighbour's point and velocity at the Watcher's snapshot, and
whether that neighbour runs a filter of its own. The agent's filter turns it into the paper's
rows ``A u >= -b`` with its own current state (:meth:`Watcher.rows`), adding its box rows, which
need no data; on the ideal link the rows equal the Watcher's own (:meth:`Watcher.select`).
Rows come padded with zero rows to the most any agent of the block has (at most the capacity
C): box rows first, then (UAVs) the landing funnel, then the AA / AGO (UAV) or GG (UGV) rows,
most urgent first (lowest speed at which the row holds whatever the agent commands).

Proximity bound. A neighbour row ``2 r.u_i - 2 r.v_j >= -xi(|r|^2 - s^2)`` is satisfied by every
admissible input once ``xi(d^2 - s^2) >= 2 d (V_i + V_j)``, where V_i bounds the agent's command
(sqrt(n) times its per-axis limit) and V_j is the largest speed of any agent of the neighbour's
kind in the snapshot; call that distance d*(V) (:func:`~shields.barriers.redundancy_distance`).
The Watcher activates every neighbour within ``d* + (V_i + V_j) a dt``, where a is the oldest age
its data may be used at (0 on the ideal link; ``LinkConfig.watchdog_age`` otherwise):
beyond it the row stays redundant for as long as the data is used, so pruning never changes the
filtered action (the tests check this against the all-pairs set). Candidates come
from k-d trees (``scipy.spatial.cKDTree``), O(N log N); no all-pairs distances. When more
neighbours are proximal than the capacity allows, the most critical are kept and the overflow
is counted.

Stale data. When an agent's data is ``age`` steps old (a slow or lossy link), each neighbour
may be up to ``rho = V_j age dt`` from its point in the data (``Watcher.reach_speed``). With the
age-aware margin (the default) every pair row is then built for any neighbour within that
reach (``docs/shield.md``, lemma 5): the barrier's lower bound ``(|r| - rho)^2 - s^2`` clipped
at 0, half of its budget each, and, for first-order agents, the 2^d rows of
:func:`~shields.barriers.uncertain_rows`; the quadrotor's rows against platforms take the
platform's worst velocity under its cap. The landing funnel cannot take that worst case (a
platform anywhere within ``rho`` leaves no room to land): the own platform is the pair's own
measurement instead (:meth:`Watcher.own_platform_now`), with this step's motion of the own UGV;
for first-order UAVs the own UGV yields to that funnel and its rows are hard (lemma 6,
:meth:`Watcher.platform_yields`). Without the margin (``link.unsafe_without_age_margin``) or
in the "paper" pairwise mode the data is used as if fresh, and the own UGV is dead-reckoned with
the velocity it last reported.

Layout: the data types and their packing are in :mod:`shields.constraints`, the pair rows from
the data's slots in :mod:`shields.rows`, the split of shared barriers and the escape speeds in
:mod:`shields.split`, the funnel's sampled-data rows in :mod:`shields.funnel`, the rows' forms
in :mod:`shields.barriers` (``Barrier.rows``, ``pairwise_rows``, ``hocbf_offset``). This
module selects the data and assembles the rows; it re-exports the names that used to live
here. The pair rows and most of the selection also run as numba kernels that give these
functions' bits (:mod:`shields.compiled`, where numba's cache holds them: ``_compiled_rows``,
``_pack`` and the calls in :meth:`Watcher.select_data`); the NumPy code here is the reference.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from aeroground_env import kernels
from aeroground_env.config import EnvConfig
from aeroground_env.pairs import PairList
from aeroground_env.rowwise import row_count, row_min
from aeroground_env.state import WorldState
from shields import barriers, constraints, split
from shields.config import ShieldConfig
from shields.constraints import (
    AA,
    AGC,
    AGC_ROWS,
    AGO,
    BOX,
    GG,
    KIND_NAMES,
    PAD,
    RELAX_FUNNEL,
    UAV_BOX_ROWS,
    UGV_BOX_ROWS,
    ConstraintData,
    ConstraintSet,
    RowBlock,
    StepForecast,
)
from shields.qp import resolve
from shields.rows import (
    PairSlots,
    first_order_pair_rows,
    quadrotor_pair_rows,
    write_pair_rows,
)

__all__ = ["Watcher", "uav_floor"]

Array = np.ndarray
_KIND_TABLE = np.array([0, 0, 1, 0, 1, 2])  # which point set a row's other agent is seen as


class Watcher:
    """Selects every agent's constraint data from a :class:`WorldState` and builds its rows.

    Parameters
    ----------
    env_config : the world (radii, bounds, speeds, funnel, UAV model).
    config : the shield (margins, class-K function, capacity, pairwise mode, link period).
    """

    def __init__(self, env_config: EnvConfig, config: ShieldConfig | None = None) -> None:
        config = config or ShieldConfig()
        config.check_against(env_config)
        self.env_config = env_config
        self.config = config
        self.xi = config.xi
        cfg, m = env_config, config.margin
        self.dynamic = cfg.uav_model == "dynamic"
        self.rate = config.dynamic_rate
        self.radius = np.zeros(len(KIND_NAMES))
        self.true_radius = np.zeros(len(KIND_NAMES))
        self.radius[[AA, AGO, GG]] = cfg.s_a + m, cfg.s_ag + m, cfg.s_g + m
        self.true_radius[[AA, AGO, GG]] = cfg.s_a, cfg.s_ag, cfg.s_g
        self.gamma = cfg.gamma + config.landing_margin
        ub, gb = cfg.uav_box, cfg.ugv_box
        self.floor = uav_floor(cfg)
        self.uav_box = barriers.BoxBarrier.make([ub[0] + m, ub[2] + m, self.floor],
                                                [ub[1] - m, ub[3] - m, ub[4] - m])
        self.ugv_box = barriers.BoxBarrier.make([gb[0] + m, gb[2] + m], [gb[1] - m, gb[3] - m])
        # the env's own box is the shield's widened by the margin; the floor is the shield's own
        self._uav_box_true = np.array([m, m, m, m, m, 0.0])
        self._ugv_box_true = np.full(UGV_BOX_ROWS, m)
        self.uav_speed = math.sqrt(3.0) * cfg.v_max
        self.ugv_speed = math.sqrt(2.0) * cfg.v_ugv_max
        self.platform_speed = min(self.ugv_speed, cfg.wheel_speed_max)
        self.docked_speed = self.platform_speed + cfg.land_tol_xy * cfg.omega_max
        # ... and at most its offset point's speed times sqrt(1 + (L / offset)^2): with the
        # centre's speed v = w.h and omega = w.n / offset (aeroground_env.dynamics.step_ugv),
        # |v| + L |omega| <= |w| sqrt(1 + (L / offset)^2) (the quadrotor's late rows)
        self.docked_top_speed = min(self.docked_speed, self.ugv_speed * math.hypot(
            1.0, cfg.land_tol_xy / cfg.offset))
        # the largest horizontal speed of a UAV relative to its platform
        self.funnel_top_speed = math.sqrt(2.0) * cfg.v_max + self.platform_speed
        # worst speed of the other agent of each pairwise kind, for the age-aware margin
        self.other_speed = np.zeros(len(KIND_NAMES))
        self.other_speed[[AA, AGO, GG]] = self.uav_speed, self.platform_speed, self.ugv_speed
        # ... and how far it may be from its last known point per second of the data's age (a
        # UAV neighbour may have docked since and ride its platform)
        self.reach_speed = self.other_speed.copy()
        self.reach_speed[AA] = max(self.uav_speed, self.docked_speed)
        # the funnel's convexity within one step's relative horizontal displacement
        reach = (math.sqrt(2.0) * cfg.v_max + self.platform_speed) * cfg.dt
        self.convexity = barriers.ConvexityTable.make(cfg.alpha, cfg.beta, reach)
        self.escape_limits = split.EscapeLimits(
            cfg.v_max, cfg.v_ugv_max, config.kappa, self.uav_box, self.ugv_box, cfg.alpha,
            cfg.beta, self.gamma, cfg.platform_height, self.platform_speed)
        self._grid: dict[tuple[int, float, float], tuple[Array, Array]] = {}
        # candidates from a neighbour list kept over steps, built again after about three
        # steps of the fastest body (exact whatever the motion: aeroground_env.pairs)
        self._neighbours = PairList(skin=6.0 * max(self.uav_speed, self.ugv_speed) * cfg.dt)

    # ---------------------------------------------------------------------------------------------
    def reach(self, kind: Array, docked: Array, elapsed: Array | float) -> Array:
        """How far (P,) m a neighbour may be from its point in data ``elapsed`` s old (lemma 5):
        ``Watcher.reach_speed`` of its kind (P,) times the age, but for a UAV docked in the data
        (``docked`` (P,) bool, AA rows only): it rides its platform rigidly, ``land_tol_xy`` at
        most off the centre, so its point moves at most the centre's travel plus the chord its
        offset turns through, ``platform_speed e + land_tol_xy min(omega_max e, 2)`` (never more
        than ``docked_speed e``)."""
        far = self.reach_speed[kind] * elapsed
        ride = self.platform_speed * elapsed + self._dock_chord(elapsed)
        return np.where(docked & (kind == AA), np.minimum(far, ride), far)

    def _dock_chord(self, elapsed: Array | float) -> Array:
        """The most a docked UAV's offset from its platform's centre (at most ``land_tol_xy``)
        moves as the platform turns for ``elapsed`` s: ``land_tol_xy min(omega_max e, 2)``."""
        cfg = self.env_config
        return np.minimum(cfg.omega_max * np.asarray(elapsed), 2.0) * cfg.land_tol_xy

    def box_reach(self, elapsed: Array) -> tuple[Array, Array]:
        """A kinematic UAV's reach over data ``elapsed`` (P,) s old, when it was flying in the
        data (lemma 5): (half (P,), extra (P,)) m, within the box of half-width ``half`` per
        axis around its point widened by a ball of radius ``extra``. It flies at most
        ``v_max`` per axis (its command is clipped to the speed box), and if it docks after
        ``t1`` it rides its platform for ``t2 = e - t1``, at most ``V_platform t2`` plus its
        offset's chord ``land_tol_xy min(omega_max t2, 2)``; a ball of ``v_max t2`` lies in the
        box of that half-width, so ``extra`` is the most that ride exceeds ``v_max t2`` by: the
        concave ``g(t2) = (V_platform - v_max) t2 + land_tol_xy min(omega_max t2, 2)`` at its
        break ``2 / omega_max`` or at ``e``, and 0 at least."""
        cfg = self.env_config
        elapsed = np.asarray(elapsed, dtype=float)

        def excess(t: Array) -> Array:
            return (self.platform_speed - cfg.v_max) * t + self._dock_chord(t)

        knee = np.minimum(elapsed, 2.0 / cfg.omega_max)
        extra = np.maximum(np.maximum(excess(knee), excess(elapsed)), 0.0)
        return cfg.v_max * elapsed, extra

    def activation_distance(self, kind: int, other_speed: float) -> float:
        """Distance beyond which a neighbour of this kind needs no row (see module docstring).

        ``other_speed``: the largest speed of an agent of the neighbour's kind in the snapshot
        (UGV platforms: their worst speed, since they pick this step's command before the UAVs
        do). A row shared with a filtered neighbour ("shared" pairwise mode) carries only half of
        xi(h) and no term of the neighbour's velocity, so it is redundant only once
        ``xi(d^2 - s^2) >= 4 d V_i``; both forms are covered. The quadrotor's second-order rows
        use the rate of ``ShieldConfig.dynamic_rate`` and keep ``h' + rate h >= 0``, which holds
        for any velocities beyond the same bound with that rate; one step of travel is added. On
        a non-ideal link the data may be used up to ``link.watchdog_age`` steps later (then the
        watchdog takes over), while the neighbour may speed up to its worst speed and the
        age-aware margin inflates its radius: the bound takes both into account. The late
        link's rows (lemma 5) take half of a lower bound of the budget, less a term of the
        neighbour's reach rho: the bound then uses ``2 V_i`` and adds ``2 rho`` (with
        ``D = |r| - rho - 2 rho`` beyond the redundancy distance, ``xi((|r| - rho)^2 - s^2) / 2
        >= 2 (|r| + rho) V_i`` holds since that distance exceeds ``4 V_i / kappa``).
        """
        uav_row = kind in (AA, AGO)
        own = self.uav_speed if uav_row else self.ugv_speed
        link = self.config.link
        worst = float(self.other_speed[kind])
        other = max(other_speed, worst) if (kind == AGO or not link.ideal) else other_speed
        if kind == AA:  # a docked UAV rides its platform, which may turn this step
            other = max(other, self.docked_speed)
        speed = own + other
        robust = self.age_robust(link.age_margin)  # every late row takes half (lemma 5)
        if (self.config.pairwise == "shared" and kind in (AA, GG)) or robust:
            speed = max(speed, 2.0 * own)
        steps = 0 if link.ideal else link.watchdog_age
        horizon = steps * self.env_config.dt
        if self.dynamic and uav_row:
            horizon += self.env_config.dt
        inflation = worst * steps * self.env_config.dt if (link.age_margin and not link.ideal) \
            else 0.0
        rate = self.rate if (self.dynamic and uav_row) else None
        # a late row's lower bound (|r| - rho)^2 - s^2 and its 2 rho |u| term: 2 rho more
        extra = 2.0 * inflation if robust else 0.0
        return self._redundancy(kind, speed, inflation, rate) + speed * horizon + extra

    def _redundancy(self, kind: int, speed: float, inflation: float = 0.0,
                    rate: float | None = None) -> float:
        s = float(self.radius[kind]) + inflation
        if rate is not None or self.config.class_k is None:
            kappa = rate if rate is not None else self.config.kappa
            return (speed + math.sqrt(speed * speed + kappa * kappa * s * s)) / kappa
        key = (kind, inflation, 0.0)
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
        """Every agent's data and rows at this snapshot: :meth:`select_data`, then
        :meth:`fresh_rows`.

        ``prune=False`` keeps every pair (all-pairs candidates, unlimited capacity): the reference
        used by the tests; O(N^2), for small N only.
        """
        return self.fresh_rows(state, self.select_data(state, prune))

    def fresh_rows(self, state: WorldState, data: ConstraintData) -> ConstraintSet:
        """The rows of data just taken at ``state`` (age 0), with the UAVs' barrier values
        computed without their rows: what :meth:`select` returns, and what an agent's filter
        builds from the Watcher's message (:mod:`shields.edge`)."""
        rows = self.rows(state, data, np.zeros(2 * state.n_pairs))
        return rows.with_uav_values(lambda: self.uav_values(state, data))

    def select_data(self, state: WorldState, prune: bool = True) -> ConstraintData:
        """Every agent's constraint data at this snapshot (the Watcher's message, the edge
        node's whole job): candidates, urgency order, capacity, speed caps."""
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
        reach = np.array([0.0, 0.0, 0.0, radius[AA], radius[AGO], radius[GG]]) if prune \
            else None
        done = kernels.call(self.kernel_rows(2 * n), "candidate_rows", i, j, landed,
                            points.point, points.vel, reach, module="shields.compiled")
        agent, other, kind, shared, point, vel, own = (
            done if done is not None else self._candidate_rows(points, i, j, landed, reach))
        escape = self.shared_escape_speeds(state, agent, other, own, point, shared)
        # most urgent first: the speed up to which a row holds for any command (the funnel: always)
        urgency = None if self.config.class_k is not None else kernels.call(
            self.kernel_rows(2 * n), "urgency", own, point, kind, shared, escape,
            module="shields.compiled", radius=self.radius, other_speed=self.other_speed,
            docked_speed=self.docked_speed, kappa=self.config.kappa, rate=self.rate,
            dynamic=self.dynamic, shared_mode=self.config.pairwise == "shared")
        if urgency is None:
            urgency = self._speed_cap(own, point, kind, shared, escape, lifetime=False)
            urgency[kind == AGC] = -np.inf
        if prune:
            capacity = self.config.row_capacity
            limit = np.concatenate([np.full(n, capacity - UAV_BOX_ROWS - (AGC_ROWS - 1)),
                                    np.full(n, capacity - UGV_BOX_ROWS)])
        else:
            limit = np.bincount(agent, minlength=2 * n)
        stamp = state.step if state.copy_index is None else np.tile(state.step, 2)
        data, dropped = self._pack(agent, other, kind, shared, point, vel, escape, urgency,
                                   limit, stamp)
        if dropped.size:
            speed_cap = np.full(2 * n, np.inf)
            np.minimum.at(speed_cap, agent[dropped],
                          self.dropped_caps(dropped, own, point, kind, shared, escape, urgency))
            data = dataclasses.replace(data, speed_cap=speed_cap)
            if self.age_robust(self.config.link.age_margin):  # platforms yield to them still
                data = constraints.with_yield_rows(data, agent[dropped], other[dropped],
                                                   kind[dropped], shared[dropped],
                                                   point[dropped], vel[dropped])
        return data

    @staticmethod
    def _candidate_rows(points: _Points, i: Array, j: Array, landed: Array,
                        reach: Array | None) -> tuple[Array, ...]:
        """The rows of the candidate pairs (i, j) (P,): each flying UAV's funnel row, then the
        pairs that need a row (within ``reach`` (6,) of their kind, None: all), in their
        order: (agent, other, kind, shared, point, vel, own)."""
        n = len(landed)
        uav_i, uav_j = i < n, j < n
        kind = np.where(uav_i, np.where(uav_j, AA, AGO), np.where(uav_j, PAD, GG)).astype(np.int8)
        i, j, kind = _keep(np.flatnonzero(kind != PAD), i, j, kind)  # UGVs ignore UAVs
        if reach is not None:
            rel = points.own(i) - points.of(j, kind)[0]
            near = np.einsum("pd,pd->p", rel, rel) <= np.square(reach)[kind]
            i, j, kind = _keep(np.flatnonzero(near), i, j, kind)
        agent, other = i, j
        shared = np.where(kind == AA, ~landed[j % n], kind == GG)
        valid = (other != agent) & ~((agent < n) & landed[agent % n])  # docked: no filter
        valid &= ~((kind == AGO) & (other - n == agent))  # own UGV: the funnel row, not AGO
        agent, other, kind, shared = _keep(np.flatnonzero(valid), agent, other, kind, shared)
        # the landing funnel of every flying UAV against its own UGV, most critical of all
        flying = np.flatnonzero(~landed)
        agent = np.concatenate([flying, agent])
        other = np.concatenate([flying + n, other])
        kind = np.concatenate([np.full(len(flying), AGC, dtype=np.int8), kind])
        shared = np.concatenate([np.zeros(len(flying), dtype=bool), shared])
        point, vel = points.of(other, kind)
        return agent, other, kind, shared, point, vel, points.own(agent)

    def uav_values(self, state: WorldState, data: ConstraintData) -> tuple[Array, Array, Array]:
        """The flying UAVs' barrier values of a fresh selection (``data`` taken at ``state``)
        without their rows: (agents (M,), h_min (M,), violations (M,)) at the env's radii, the
        same values the UAV block of :meth:`rows` holds (its box rows and one row per data
        slot; the funnel's extra rows and the reach's carry no value of their own). What the
        infos report after a step, at a fraction of the rows' cost."""
        flying = np.flatnonzero(~state.landed)
        own = state.uav_pos.take(flying, axis=0)
        h_box = self.uav_box.values(own) + self._uav_box_true
        h_min = row_min(h_box, initial=np.inf)
        violations = row_count(h_box < 0)
        count = data.count[flying]
        if count.sum() == 0:
            return flying, h_min, violations
        done = kernels.call(self.kernel_rows(2 * state.n_pairs), "slot_values", self, flying,
                            own, data, h_min, violations, module="shields.compiled")
        if done is not None:  # the same values, the slots in one pass
            return flying, *done
        row = np.repeat(np.arange(len(flying)), count)
        col = np.arange(len(row)) - np.repeat(np.cumsum(count) - count, count)
        slot = flying[row] * data.kind.shape[1] + col
        k = data.kind.reshape(-1)[slot]
        point = data.point.reshape(-1, 3).take(slot, axis=0)
        rel = own.take(row, axis=0) - point
        funnel = k == AGC
        radius = self.radius[k]
        hv = barriers.sphere_value(rel, radius)
        if funnel.any():
            cfg = self.env_config
            hv[funnel] = barriers.funnel_value(rel[funnel], cfg.alpha, cfg.beta, self.gamma)
        true_margin = radius**2 - self.true_radius[k] ** 2
        h_true = hv + np.where(funnel, self.config.landing_margin, true_margin)
        np.minimum.at(h_min, row, h_true)
        violations += np.bincount(row[h_true < 0], minlength=len(flying))
        return flying, h_min, violations

    def dropped_caps(self, dropped: Array, own: Array, point: Array, kind: Array, shared: Array,
                     escape: Array, urgency: Array) -> Array:
        """The speed caps (D,) of the candidate rows (P,) that capacity ``dropped`` (D,): the
        speeds up to which they hold for as long as the data may be used (:meth:`_speed_cap`).
        Without the late link's margin that is the ``urgency`` (P,) the rows were packed by
        (:meth:`_speed_cap` not for a lifetime, the same values), read instead of computed
        again; but for a funnel row's (urgency -inf: it is each UAV's first, so it is dropped
        only where nothing else is kept), which is computed."""
        if self.age_robust(self.config.link.age_margin) or (kind.take(dropped) == AGC).any():
            return self._speed_cap(own[dropped], point[dropped], kind[dropped], shared[dropped],
                                   escape[dropped])
        return urgency.take(dropped)

    def _speed_cap(self, own: Array, point: Array, kind: Array, shared: Array,
                   escape: Array, lifetime: bool = True) -> Array:
        """Speed (P,) up to which an agent's rows that capacity dropped hold for every command:
        a row ``2 r.u >= -q`` holds for all ``|u| <= V = q / (2 |r|)``; q is this agent's part of
        a shared barrier (:func:`shields.split.part`, whose other part the neighbour keeps), or
        ``xi(h) - 2 |r| V_o`` with V_o the other's worst speed. The quadrotor uses its
        second-order rate: its rows then keep ``h' + rate h >= 0``. Clipped at 0 (stop).

        On a late link (lemma 5, ``lifetime``: not for ordering the rows, which the snapshot's
        urgency does) the cap must hold for as long as the data may be used: up to
        ``link.watchdog_age`` steps, over which this agent travels at its worst speed and the
        dropped neighbour within its reach (:meth:`reach`), ``R`` in all. With the lower
        bound ``h- = (|r| - R)^2 - s^2`` (clipped at 0) the cap is ``q / (2 (|r| + R))``,
        ``q`` half of ``xi(h-)`` for a shared row (the neighbour keeps the other half, in its
        row or its own cap) and
        ``xi(h-) - 2 (|r| + R) V_o`` against a platform (whose UGV does not see the dropped
        row)."""
        rel = own - point
        square = np.einsum("pd,pd->p", rel, rel)
        d = np.maximum(np.sqrt(square), 1e-9)
        uav = kind != GG
        reach = 0.0
        late = lifetime and self.age_robust(self.config.link.age_margin)
        if late:
            horizon = self.config.link.watchdog_age * self.env_config.dt
            reach = np.where(uav, self.uav_speed, self.ugv_speed) * horizon \
                + self.reach(kind, ~shared, horizon)
            h = np.maximum(barriers.reach_lower_bound(d, reach, self.radius[kind]), 0.0)
        else:
            h = square - self.radius[kind] ** 2  # the barrier values at the shield's radii
        second_order = self.dynamic & uav
        xi = np.where(second_order, self.rate * h, self.xi(h))
        shared_row = shared & (self.config.pairwise == "shared")
        other = np.where(kind == AA, self.docked_speed, self.other_speed[kind])
        reach_d = d + reach
        if late and np.any(reach):
            q = np.where(shared_row, 0.5 * xi, xi - 2.0 * reach_d * other)
        else:
            q = np.where(shared_row, split.first_order_part(escape, d)(xi), xi - 2.0 * d * other)
        return np.maximum(0.0, q / (2.0 * reach_d))

    def shared_escape_speeds(self, state: WorldState, agent: Array, other: Array, own: Array,
                             point: Array, shared: Array) -> Array:
        """(P, 3) the escape speeds (:meth:`escape_speeds`) of the rows ``shared`` (P,) bool
        marks, zeros at the others. The compiled kernel
        (:func:`shields.compiled.shared_escape_speeds`) reads the rows where they lie."""
        done = kernels.call(self.kernel_rows(2 * state.n_pairs), "shared_escape_speeds",
                            self.escape_limits, state, agent, other, own, point, shared,
                            module="shields.compiled")
        if done is not None:
            return done
        escape = np.zeros((len(agent), 3))
        if shared.any():
            escape[shared] = self.escape_speeds(state, agent[shared], other[shared],
                                                own[shared], point[shared])
        return escape

    def escape_speeds(self, state: WorldState, agent: Array, other: Array, own: Array,
                      point: Array) -> Array:
        """(P, 3) escape speeds of the pairs (agent, other) at the snapshot: see
        :func:`shields.split.escape_speeds`. Each unordered pair is computed once: where both
        orders are rows (a shared barrier's two agents), the reversed one reads the same speeds
        with the two agents' swapped (what it would compute itself, but for a zero's sign at
        zero distance; of a pair's first order given twice, the first row). The compiled
        kernel (:func:`shields.compiled.pair_escape_speeds`) computes them where it runs."""
        n2 = 2 * state.n_pairs
        done = kernels.call(self.kernel_rows(n2), "pair_escape_speeds", self.escape_limits,
                            state, agent, other, own, point, module="shields.compiled")
        if done is not None:
            return done
        first = agent < other
        key = np.minimum(agent, other) * n2 + np.maximum(agent, other)
        mine = np.flatnonzero(first)
        order = mine[np.argsort(key[mine], kind="stable")]
        at = np.minimum(np.searchsorted(key[order], key), max(len(order) - 1, 0))
        found = order[at] if len(order) else np.zeros(len(key), dtype=np.intp)
        same_kind = (agent < state.n_pairs) == (other < state.n_pairs)
        mirrored = ~first & same_kind & (key[found] == key) if len(order) else np.zeros_like(first)
        compute = ~mirrored
        out = np.empty((len(agent), 3))
        out[compute] = split.escape_speeds(self.escape_limits, state, agent[compute],
                                           other[compute], own[compute], point[compute])
        out[mirrored] = out[found[mirrored]][:, [1, 0, 2]]
        return out

    def rows(self, state: WorldState, data: ConstraintData, age: Array,
             age_margin: bool = False, forecast: StepForecast | None = None) -> ConstraintSet:
        """The rows of every filtered agent from its own current state and its (possibly stale)
        data. age (2N,) steps since each agent's data was taken: with ``age_margin`` the pairwise
        radii grow with it, and the own UGV's platform is dead-reckoned (module docstring).
        ``forecast``: this step's UGV motion and UAV nominals (ideal link); without it the other
        agents' points are dead-reckoned with the velocities in the data. The UAVs' block is
        built on its first read (:class:`ConstraintSet`): the filter builds its own on the
        step's forecast (:meth:`uav_rows`), and these serve barrier values only. The inputs
        are not changed later (the state is a snapshot; data and age are not written to)."""
        n = state.n_pairs
        ugv = self._block(np.arange(n) + n, state.ugv_offset_pos, state.ugv_offset_vel, data,
                          age, age_margin, None, is_uav=False)

        def uav() -> RowBlock:  # built on first read (ConstraintSet)
            return self.uav_rows(state, data, age, age_margin, forecast)

        return ConstraintSet(uav, ugv, data, state.step, state.pairs_per_copy)

    def age_robust(self, age_margin: bool) -> bool:
        """Whether rows are built for data of any age (module docstring, "Stale data"): on a
        non-ideal link, with the age-aware margin, in the shared pairwise mode."""
        return age_margin and not self.config.link.ideal and self.config.pairwise == "shared"

    def platform_yields(self, age_margin: bool) -> bool:
        """Whether each UGV yields to its own UAV's landing funnel (``docs/shield.md``, lemma
        6): for first-order UAVs with age-robust rows (:meth:`age_robust`), whose pair rows
        are conservative enough to keep a UAV from following a platform that runs away. Its
        funnel rows then break at the UAV's stop, which meets them, and are hard."""
        return self.age_robust(age_margin) and not self.dynamic

    def own_platform_now(self, state: WorldState, data: ConstraintData) -> ConstraintData:
        """``data`` with each UAV's own platform (its funnel slot) at the state's current
        point and velocity: the pair's own measurement, not the Watcher's snapshot."""
        n = state.n_pairs
        agent, slot = np.nonzero(data.kind[:n] == AGC)
        if not len(agent):
            return data
        point, vel = data.point.copy(), data.vel.copy()
        point[agent, slot, :2] = state.ugv_pose[agent, :2]
        point[agent, slot, 2] = self.env_config.platform_height
        vel[agent, slot] = 0.0
        vel[agent, slot, :2] = state.ugv_vel[agent]
        return dataclasses.replace(data, point=point, vel=vel)

    def uav_rows(self, state: WorldState, data: ConstraintData, age: Array, age_margin: bool,
                 forecast: StepForecast | None) -> RowBlock:
        """The flying UAVs' block of :meth:`rows` alone (the shield's second stage)."""
        if self.age_robust(age_margin):
            data = self.own_platform_now(state, data)
        flying = np.flatnonzero(~state.landed)
        return self._block(flying, state.uav_pos.take(flying, axis=0),
                           state.uav_vel.take(flying, axis=0), data, age,
                           age_margin, forecast, is_uav=True)

    # ---------------------------------------------------------------------------------------------
    def _block(self, agents: Array, own: Array, own_vel: Array, data: ConstraintData, age: Array,
               age_margin: bool, forecast: StepForecast | None, is_uav: bool) -> RowBlock:
        """Box rows from the agents' own points (M, d), then (UAVs) the funnel's rows, then rows
        from their data slots (only the occupied slots are computed; most are padding)."""
        d = own.shape[1]
        second_order = self.dynamic and is_uav
        robust = self.age_robust(age_margin)  # the own platform is fresh (own_platform_now)
        # first-order rows for data of any age: 2^d rows per pair (barriers.uncertain_rows)
        spread = 2**d if (robust and not second_order) else 1
        slots = int(data.count[agents].max(initial=0))  # the most rows any agent has
        out, funnel_columns = self._box_rows(agents, data.overflow[agents], own, own_vel, is_uav,
                                             second_order, slots * spread, len(data.count))
        if slots == 0:  # box rows only (e.g. UGVs with no UGV near)
            return out
        cfg = self.env_config
        if not robust and self._compiled_rows(agents, own, own_vel, data, age, forecast, out,
                                              funnel_columns):
            return out
        pairs = self._pairs(agents, own, data, age, age_margin, forecast)
        if second_order:
            hv, grad, bv = quadrotor_pair_rows(
                pairs, own_vel, out, funnel_columns, cfg=cfg, rate=self.rate, gamma=self.gamma,
                convexity=self.convexity, top_speed=self.funnel_top_speed, robust=robust,
                other_top_speed=np.where(pairs.kind == AGO, self.platform_speed,
                                         self.docked_top_speed))
        else:
            nominal = None if forecast is None else forecast.nominal[pairs.src[pairs.funnel], :2]
            hv, grad, bv = first_order_pair_rows(
                pairs, nominal, out, funnel_columns, cfg=cfg, xi=self.xi, gamma=self.gamma,
                convexity=self.convexity, robust=robust)
        true_margin = pairs.radius**2 - self.true_radius[pairs.kind] ** 2
        write_pair_rows(pairs, hv, grad, bv, out, funnel_columns, spread=spread,
                        true_margin=true_margin, landing_margin=self.config.landing_margin)
        return out

    def _compiled_rows(self, agents: Array, own: Array, own_vel: Array, data: ConstraintData,
                       age: Array, forecast: StepForecast | None, out: RowBlock,
                       funnel: slice) -> bool:
        """The pair rows of a block written by the compiled kernels
        (:func:`shields.compiled.pair_rows`, NumPy's bits) where they take them: data of age 0
        (the rows of a late link's age-robust mode, :meth:`age_robust`, are NumPy's at any
        age) and the linear class-K function, in a world the env's kernels run
        (:func:`aeroground_env.kernels.companion_for`), or of any size where the shield's QP
        is the compiled one (numba is loaded then). False: NumPy's turn (nothing written)."""
        if self.config.class_k is not None or age.take(agents).any():
            return False
        done = kernels.call(self.kernel_rows(len(data.count)), "pair_rows", self, agents, own,
                            own_vel, data, forecast, out, funnel, module="shields.compiled")
        return done is not None

    def kernel_rows(self, rows: int) -> int:
        """The world size (agent rows) the shield's compiled kernels are asked for
        (:func:`aeroground_env.kernels.companion_for`): its own, or at least the env kernels'
        smallest where the shield's QP is the compiled one (numba is loaded then)."""
        if resolve(self.config.backend) == "compiled":
            return max(rows, kernels.MIN_ROWS)
        return rows

    def _pack(self, agent: Array, other: Array, kind: Array, shared: Array, point: Array,
              vel: Array, escape: Array, urgency: Array, limit: Array,
              stamp: int | Array) -> tuple[ConstraintData, Array]:
        """:func:`shields.constraints.pack`, by the compiled kernel where the rows' kernels
        run (:func:`shields.compiled.pack`, the same arrays)."""
        args = (agent, other, kind, shared, point, vel, escape, urgency, limit, stamp)
        done = kernels.call(self.kernel_rows(len(limit)), "pack", *args,
                            module="shields.compiled")
        return done if done is not None else constraints.pack(*args)

    def _box_rows(self, agents: Array, overflow: Array, own: Array, own_vel: Array,
                  is_uav: bool, second_order: bool, pair_columns: int,
                  kernel_rows: int = 0) -> tuple[RowBlock, slice]:
        """The block of ``agents`` (M,) with its box rows written (the first columns), room for
        the funnel's extra rows (UAVs: the columns of the returned slice, then padding) and
        ``pair_columns`` rows from the data, filled in place. own, own_vel (M, d). The box rows
        are written by the compiled kernel (:func:`shields.compiled.box_rows`, the same bits)
        for a world of ``kernel_rows`` agent rows where it runs, else by
        :meth:`write_box_rows`."""
        m, d = own.shape
        n_box = len((self.uav_box if is_uav else self.ugv_box).keep)
        n_fun = AGC_ROWS - 1 if is_uav else 0  # the funnel's extra columns
        c = n_box + n_fun + pair_columns
        out = RowBlock(agents, np.zeros((m, c, d)), np.zeros((m, c)), np.zeros((m, c)),
                       np.zeros((m, c)), np.zeros((m, c), dtype=np.int8),
                       np.full((m, c), -1, dtype=np.int64), overflow, np.ones((m, c)))
        if kernels.call(self.kernel_rows(kernel_rows), "box_rows", self, own, own_vel, is_uav,
                        second_order, out, module="shields.compiled") is None:
            self.write_box_rows(own, own_vel, is_uav, second_order, out)
        out.relax[:, n_box:n_box + n_fun] = RELAX_FUNNEL
        return out, slice(n_box, n_box + n_fun)

    def write_box_rows(self, own: Array, own_vel: Array, is_uav: bool, second_order: bool,
                       out: RowBlock) -> None:
        """Write the box rows of the agents at ``own`` (M, d) moving at ``own_vel`` (M, d) into
        the first columns of ``out`` (A, b, h, h_true, kind): the walls' values and gradients
        (:class:`shields.barriers.BoxBarrier`), the paper's first-order rows ``xi(h) + 0`` or
        (``second_order``: the quadrotor's UAVs) the second-order rows of a barrier with no
        curvature, and the values at the env's radii. The NumPy reference of
        :func:`shields.compiled.box_rows`."""
        m, d = own.shape
        walls = self.uav_box if is_uav else self.ugv_box
        box = walls.of(own)
        n_box = box.h.shape[1]
        out.A[:, :n_box] = box.grad
        out.h[:, :n_box] = box.h
        if second_order:  # hocbf_offset with no curvature, written out to keep its float order
            grad = np.broadcast_to(box.grad, (m, n_box, d))
            h_dot = np.einsum("mrd,md->mr", grad, own_vel)
            out.b[:, :n_box] = (-h_dot + (2.0 * self.rate * h_dot + self.rate**2 * box.h)
                                / self.env_config.quad.k_vel)
        else:  # the paper's rows, xi(h) + 0
            out.b[:, :n_box] = box.rows(self.xi)[1]
        out.h_true[:, :n_box] = box.h + (self._uav_box_true if is_uav else self._ugv_box_true)
        out.kind[:, :n_box] = BOX

    def _pairs(self, agents: Array, own: Array, data: ConstraintData, age: Array,
               age_margin: bool, forecast: StepForecast | None) -> PairSlots:
        """The occupied data slots of the agents (own (M, d) their points), with the other
        point's velocity over this step where the forecast knows it (platforms, docked UAVs;
        on a late link the own platform only), and the radius and reach of the data's age."""
        dt, d = self.env_config.dt, own.shape[1]
        robust = self.age_robust(age_margin)
        count = data.count[agents]  # slots fill from the left
        row = np.repeat(np.arange(len(agents)), count)
        col = np.arange(len(row)) - np.repeat(np.cumsum(count) - count, count)
        src = agents[row]
        slot = src * data.kind.shape[1] + col  # the occupied slots, flat
        k = data.kind.reshape(-1)[slot]
        who = data.other.reshape(-1)[slot]
        point = data.point.reshape(-1, 3).take(slot, axis=0)[:, :d]
        vel = data.vel.reshape(-1, 3).take(slot, axis=0)[:, :d]
        elapsed = age[src] * dt
        funnel = k == AGC
        if elapsed.any() and not robust:  # dead-reckon the own UGV's platform (module docstring)
            point = np.where(funnel[:, None], point + vel * elapsed[:, None], point)
        shared = data.shared.reshape(-1)[slot]
        if forecast is not None:  # this step's motion of platforms and docked UAVs is known
            n = len(forecast.platform)  # (on a late link: the own platform's only)
            moved = np.zeros_like(vel)
            platform = funnel if robust else (k == AGO) | funnel
            docked = (k == AA) & ~shared & (not robust)
            moved[platform] = forecast.platform[who[platform] % n, :d] / dt
            moved[docked] = forecast.docked[who[docked] % n, :d] / dt
            vel = np.where((platform | docked)[:, None], moved, vel)
        rel = own.take(row, axis=0) - point
        radius = self.radius[k]
        reach = np.zeros(len(k))
        box = extra = reach
        if robust:  # how far the other may be from its point in the data (lemma 5)
            reach = np.where(funnel, 0.0, self.reach(k, ~shared, elapsed))
            if not self.dynamic:  # a kinematic UAV flying in the data: its box
                flying = (k == AA) & shared
                half, wide = self.box_reach(elapsed)
                box, extra = np.where(flying, half, 0.0), np.where(flying, wide, 0.0)
        elif age_margin:
            radius = radius + self.other_speed[k] * elapsed
        dist = np.sqrt(np.einsum("pd,pd->p", rel, rel))
        return PairSlots(row, col, src, k, who, vel, rel, dist, radius, reach, box, extra,
                         funnel,
                      shared & (self.config.pairwise == "shared"), shared,
                      data.escape.reshape(-1, 3).take(slot, axis=0))

    def _candidates(self, state: WorldState, radius: dict[int, float],
                    prune: bool) -> tuple[Array, Array]:
        """Ordered (agent, other) pairs that may need a row: the snapshot's k-d tree over every
        UAV centre and UGV platform point (``WorldState.body_tree``, shared with the env),
        queried once with the largest activation distance (GG pairs are found through their
        platforms: offset points are ``offset`` from them) through a neighbour list kept over
        steps (:class:`aeroground_env.pairs.PairList`: the same pairs, or a few more just beyond
        the distance). The caller keeps the pairs within each kind's own distance, and orders
        them whatever order they come in (``constraints.pack``). ``prune=False``: every
        pair."""
        n = state.n_pairs
        if not prune:
            i, j = np.meshgrid(np.arange(2 * n), np.arange(2 * n), indexing="ij")
            i, j = i.ravel(), j.ravel()
            if state.copy_index is not None:  # a batched world: rows never join two copies
                copy = np.concatenate([state.copy_index, state.copy_index])
                same = copy[i] == copy[j]
                i, j = i[same], j[same]
            return i, j
        reach = max(radius[AA], radius[AGO], radius[GG] + 2 * self.env_config.offset)
        pairs = self._neighbours.within(lambda: state.body_tree, state.tree_points, reach)
        return (np.concatenate([pairs[:, 0], pairs[:, 1]]),
                np.concatenate([pairs[:, 1], pairs[:, 0]]))


def _keep(at: Array, *arrays: Array) -> tuple[Array, ...]:
    """The entries ``at`` (K,) of each of ``arrays`` (P, ...): one index for all (faster than a
    boolean mask per array)."""
    return tuple(a.take(at, axis=0) for a in arrays)


def uav_floor(config: EnvConfig) -> float:
    """Height of the UAVs' floor row: ``gamma`` above the platforms' height, the landing
    funnel's lowest level (the shield's funnel, at ``gamma + landing_margin``, stays above it).
    Above it no UAV body reaches any UGV (or the floor), whatever the funnel row does: the
    sphere clears every platform top by ``gamma - uav_radius`` (checked against the
    quadrotor's measured vertical tube, :data:`shields.config.QUAD_FLOOR_CLEARANCE`)."""
    return config.platform_height + config.gamma


@dataclass(frozen=True)
class _Points:
    """The points barriers are taken between, in ``possible_agents`` numbering: UAV centres,
    UGV platform-top centres (seen by UAVs) and UGV offset points (seen by UGVs), stacked in
    that order: point, vel (3N, 3)."""

    point: Array
    vel: Array

    def of(self, other: Array, kind: Array) -> tuple[Array, Array]:
        """Point and velocity (P, 3) of each ``other`` agent in a row of ``kind``: a UAV's
        centre (AA), a UGV's platform-top centre (AGO, AGC) or offset point (GG)."""
        n = len(self.point) // 3
        table = _KIND_TABLE[kind]  # 0: UAV centres, 1: platforms, 2: offset points
        row = table * n + other % n
        return self.point.take(row, axis=0), self.vel.take(row, axis=0)

    def own(self, agent: Array) -> Array:
        """Each agent's own point (P, 3): UAV centre or UGV offset point (z = 0)."""
        n = len(self.point) // 3  # UAV a: row a; UGV a (n <= a < 2n): its offset point, a + n
        return self.point.take(np.where(agent < n, agent, agent + n), axis=0)


def _points(state: WorldState, platform_height: float) -> _Points:
    n = state.n_pairs
    point, vel = np.zeros((3 * n, 3)), np.zeros((3 * n, 3))
    point[:n], vel[:n] = state.uav_pos, state.uav_vel
    point[n:2 * n, :2], point[n:2 * n, 2] = state.ugv_pose[:, :2], platform_height
    vel[n:2 * n, :2] = state.ugv_vel
    point[2 * n:, :2], vel[2 * n:, :2] = state.ugv_offset_pos, state.ugv_offset_vel
    return _Points(point, vel)
