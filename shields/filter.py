"""``ShieldFilter``: the per-step CBF-QP filter math of :class:`~shields.wrapper.CBFShield`,
as pure functions of a world state.

Every method takes the :class:`~aeroground_env.state.WorldState` explicitly and reads the number
of pairs P from it (``state.n_pairs``) or from the arrays it is given, never from
``EnvConfig.n_pairs``: the same filter runs on one env's world (P = N) or on a batched world of
B env copies laid out as one state (P = B N, agents ordered [all UAVs, all UGVs], 2P rows). The
env config gives only the physical constants (speed limits, the UGV's unicycle step).

One call of :meth:`ShieldFilter.filter` (README "The shield"): the UGVs' batched QP first (they
avoid UGVs, and yield to the flying UAVs near their platforms: :meth:`platform_caps`), then the
UAVs', whose rows know where every platform goes this step. Each kind's box rows become hard
bounds on u; every other row is hard too but the landing funnel's, and one backup command per
agent meets them all (:meth:`backup`, :meth:`_solve`; ``docs/shield.md``, section 0).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from aeroground_env import kernels
from aeroground_env.config import EnvConfig
from aeroground_env.dynamics import UgvPlan
from aeroground_env.rowwise import row_any, row_count, row_max
from aeroground_env.state import WorldState
from aeroground_env.world import ugv_step
from shields.barriers import late_platform_speed, reach_lower_bound
from shields.config import ShieldConfig
from shields.constraints import AA, AGC, AGO, BOX, ConstraintSet, RowBlock, StepForecast
from shields.fallback import fallback_velocity
from shields.funnel import platform_speed_caps
from shields.qp import QPProblem, QPSolution, Status, resolve, solve
from shields.telemetry import FilterResult
from shields.watcher import Watcher

__all__ = ["LOOSEN_TOL", "ShieldFilter", "box_bounds"]

Array = np.ndarray

LOOSEN_TOL = 1e-6
"""A row loosened by at most this much (in its own units) at the backup counts as met: the
backup sits on the boundary of some rows by construction (lemmas 1-3), where rounding, or a
quadrotor a hair outside the set (its tube: up to 3e-7 measured in crowds pinned at the
ceiling), can make a hard QP look infeasible."""


@dataclass(frozen=True, eq=False)
class ShieldFilter:
    """The filter of one step, for a world with any number of pairs P.

    Parameters
    ----------
    env_config : the env's constants (v_max, v_ugv_max, the UGV's geometry and dt); its
        ``n_pairs`` is not used.
    config : the shield's parameters (backend, slack weight, margin, link: on the ideal link the
        UAVs' rows get the forecast of the UGVs' step, ``enabled=False`` forecasts the UGVs'
        nominal commands instead of their filtered ones).
    watcher : builds the UAVs' rows once the UGVs are solved.
    """

    env_config: EnvConfig
    config: ShieldConfig
    watcher: Watcher

    def __post_init__(self) -> None:
        resolve(self.config.backend)  # "auto" decides now, not in the first step

    def nominal(self, uav: Array, ugv: Array) -> Array:
        """Normalized actions uav (P, 3), ugv (P, 2) -> nominal velocities (2P, 3) in m/s (UGV
        rows: third entry 0)."""
        cfg = self.env_config
        n = len(uav)
        u_nominal = np.zeros((2 * n, 3))
        u_nominal[:n], u_nominal[n:, :2] = uav * cfg.v_max, ugv * cfg.v_ugv_max
        return u_nominal

    def filter(self, state: WorldState, u_nominal: Array, sel: ConstraintSet,
               age: Array) -> tuple[FilterResult, ConstraintSet]:
        """Every filtered agent's QP at ``state``, one batched call per kind.

        Parameters
        ----------
        state : the world the rows ``sel`` describe (P pairs).
        u_nominal : (2P, 3) nominal velocities, m/s (:meth:`nominal`).
        sel : the rows each agent's filter has (the Watcher's selection, or the rows built from
            the data each agent holds).
        age : (2P,) steps of the data behind each agent's rows.

        Returns
        -------
        the result and the rows that were used (the UAVs' built on the UGVs' commands).
        """
        n2 = len(u_nominal)
        stages = self.stages(state, u_nominal, sel, age)
        u_safe = u_nominal.copy()
        status = np.zeros(n2, dtype=np.int8)
        slack = np.zeros(n2)
        binding = np.zeros(n2, dtype=int)
        filtered = np.zeros(n2, dtype=bool)
        loosened = np.zeros(n2, dtype=int)
        uav_sol = self._solve(stages.uav)
        for stage, sol in ((stages.uav, uav_sol), (stages.ugv, stages.ugv_sol)):
            rows = stage.rows
            u_safe[rows], status[rows], slack[rows] = sol.u, sol.status, sol.slack
            on_bound = ((np.abs(sol.u - stage.problem.lo) < 1e-9)
                        | (np.abs(sol.u - stage.problem.hi) < 1e-9)) & (stage.problem.hi
                                                                        > stage.problem.lo)
            binding[rows] = row_count(sol.active) + row_count(on_bound)
            filtered[rows] = True
            loosened[rows] = _broken_rows(stage, sol)
        change = u_safe - u_nominal
        intervention = np.sqrt(np.einsum("pd,pd->p", change, change))
        return FilterResult(u_nominal, u_safe, intervention, status, slack, binding, filtered,
                            age, self.watchdog(age), loosened, stages.plan), stages.used

    def stages(self, state: WorldState, u_nominal: Array, sel: ConstraintSet,
               age: Array) -> _Stages:
        """Both kinds' QPs at ``state`` (u_nominal (2P, 3) m/s, age (2P,)): UGVs first (they avoid
        UGVs only, and are solved here), then the UAVs, whose rows know where every UGV's
        platform goes this step (exact on the ideal link: the same unicycle step as the env)."""
        cfg = self.env_config
        n = state.n_pairs
        target, fallback = self._targets(state, u_nominal, age)
        cap = sel.data.speed_cap
        ugv_cap = np.minimum(cap, self.platform_caps(state, sel, age))
        ugv = self._stage(sel.ugv, target, fallback, cfg.v_ugv_max, ugv_cap,
                          np.zeros((n, 3)), kernel_rows=self.watcher.kernel_rows(2 * n))
        ugv_sol = self._solve(ugv)
        forecast = None
        link = self.config.link
        if link.ideal or self.watcher.age_robust(link.age_margin):  # late link: own UGV only
            applied = ugv_sol.u if self.config.enabled else u_nominal[n:]
            forecast = self._forecast(state, self.env_velocity(applied[:, :2],
                                                               cfg.v_ugv_max),
                                      u_nominal[:n])
        uav_block = self.watcher.uav_rows(state, sel.data, age, link.age_margin, forecast)
        uav = self._stage(uav_block, target, fallback, cfg.v_max, cap,
                          self.backup(state, uav_block.agents),
                          soft_funnel=not self.watcher.platform_yields(link.age_margin),
                          kernel_rows=self.watcher.kernel_rows(2 * n))
        # the rows used, with the speed caps applied (reported as info["shield"]["speed_cap"])
        data = dataclasses.replace(sel.data, speed_cap=ugv_cap) if np.isfinite(
            ugv_cap).any() else sel.data
        used = ConstraintSet(uav_block, sel.ugv, data, sel.step, sel.n_pairs)
        return _Stages(uav, ugv, ugv_sol, used, None if forecast is None else forecast.plan)

    def qp_problem(self, state: WorldState, u_nominal: Array, sel: ConstraintSet,
                   age: Array) -> tuple[Array, QPProblem, Array]:
        """The QPs of :meth:`stages` as one batch, UAVs then UGVs, rows padded to the wider
        kind: (agents (M,) rows in the world's agent order, the problem, fallback controls
        (M, 3)). u_nominal (2P, 3) m/s, age (2P,)."""
        stages = self.stages(state, u_nominal, sel, age)
        uav, ugv = stages.uav.problem, stages.ugv.problem
        width = max(uav.n_rows, ugv.n_rows)
        rows = np.concatenate([stages.uav.rows, stages.ugv.rows])
        A = np.concatenate([_pad_rows(p.A, width) for p in (uav, ugv)])
        b = np.concatenate([_pad_rows(p.b, width) for p in (uav, ugv)])
        relax = np.concatenate([_pad_rows(p.relax - 1.0, width) + 1.0 for p in (uav, ugv)])
        problem = QPProblem(np.concatenate([uav.u_nom, ugv.u_nom]), A, b,
                            np.concatenate([uav.lo, ugv.lo]), np.concatenate([uav.hi, ugv.hi]),
                            relax)
        return rows, problem, np.concatenate([stages.uav.fallback, stages.ugv.fallback])

    def watchdog(self, age: Array) -> Array:
        """Agents whose data is too old to follow their policy: age (2P,) -> (2P,) bool."""
        return age > self.config.link.watchdog_age

    def backup(self, state: WorldState, uavs: Array) -> Array:
        """The command (M, 3) m/s that meets every hard row of the UAVs ``uavs`` (M,) at once
        (``docs/shield.md``, lemmas 1-3): stop for kinematic UAVs, the partial brake
        ``(1 - 2 rate / k_vel) v`` for the quadrotor. (A UGV's is stop.)"""
        if self.env_config.uav_model == "kinematic":
            return np.zeros((len(uavs), 3))
        brake = 1.0 - 2.0 * self.watcher.rate / self.env_config.quad.k_vel
        return brake * np.asarray(state.uav_vel).take(uavs, axis=0)

    def platform_caps(self, state: WorldState, sel: ConstraintSet, age: Array) -> Array:
        """Speed caps (2P,) m/s on the UGVs' offset points (inf elsewhere) that keep every
        flying UAV's rows against their platforms, and the UAVs docked on them, met by the
        UAV's backup (``docs/shield.md``, lemma 3): a UGV may close on a flying UAV's sphere
        only as fast as the UAV's budget allows, ``xi(h) / (2 |r|)`` (first order) or
        ``rate h / (4 |r|)`` (the quadrotor's rows), over ``1 + land_tol_xy / offset`` for a
        docked UAV (it also swings with its platform's turn). A UGV's platform-top centre (and
        a docked UAV) moves no faster than its offset point, so capping the offset point's
        speed caps them (0 where the row is already violated: the UGV stops). On a late link
        (lemma 5) ``h`` is the lower bound ``max(h-, 0)`` of the true barrier, ``rho`` the reach
        of the UAV's data of age ``age`` (2P,) steps, and a first-order UAV's UGV keeps the half
        of the budget the UAV's row leaves, ``xi(h) / (4 (|r| + rho))`` (a quadrotor's,
        ``rate h / (8 (|r| + rho))``: section 7); UAVs that have docked
        since the data was taken count as docked; and each UGV yields to its own flying UAV's
        funnel (:meth:`Watcher.platform_yields`, lemma 6: ``funnel.platform_speed_caps``)."""
        cfg, watcher, data = self.env_config, self.watcher, sel.data
        n = state.n_pairs
        caps = np.full(2 * n, np.inf)
        uav_rows = data.kind[:n]
        docked_row = (uav_rows == AA) & ~data.shared[:n]
        robust = watcher.age_robust(self.config.link.age_margin)
        first_order = cfg.uav_model != "dynamic"
        if robust:
            docked_row |= (uav_rows == AA) & state.landed[data.other[:n] % n]
        if watcher.platform_yields(self.config.link.age_margin):  # each to its UAV's funnel
            uav = np.flatnonzero((uav_rows == AGC).any(axis=1) & ~np.asarray(state.landed))
            top = np.column_stack([np.asarray(state.ugv_pose)[uav, :2],
                                   np.full(len(uav), cfg.platform_height)])
            caps[n + uav] = platform_speed_caps(
                np.asarray(state.uav_pos)[uav] - top, convexity=watcher.convexity,
                xi=watcher.xi, alpha=cfg.alpha, beta=cfg.beta, gamma=watcher.gamma, dt=cfg.dt)
        mask = (uav_rows == AGO) | docked_row
        if not mask.any():
            return caps
        agent, slot = np.nonzero(mask)
        other = data.other[agent, slot]
        rel = np.asarray(state.uav_pos)[agent] - data.point[agent, slot]
        dist = np.maximum(np.sqrt(np.einsum("pd,pd->p", rel, rel)), 1e-9)
        kind = uav_rows[agent, slot]
        reach = watcher.reach(kind, ~data.shared[agent, slot], age[agent] * cfg.dt) if robust \
            else 0.0
        h = reach_lower_bound(dist, reach, watcher.radius[kind])  # of the true barrier (lemma 5)
        if robust:
            h = np.maximum(h, 0.0)
        if not first_order and robust:  # half the budget, the UAV's row keeps the other half
            speed = late_platform_speed(watcher.rate, h, dist + reach)
        elif not first_order:  # the platform's worst velocity in the quadrotor's row
            speed = watcher.rate * h / (4.0 * dist)
        elif robust:  # the half the UAV's late-link row leaves
            speed = watcher.xi(h) / (4.0 * (dist + reach))
        else:
            speed = watcher.xi(h) / (2.0 * dist)
        docked = docked_row[agent, slot]
        speed = np.where(docked, speed / (1.0 + cfg.land_tol_xy / cfg.offset), speed)
        ugv = np.where(docked, other % n, other - n) + n  # the platform's UGV, agent index
        np.minimum.at(caps, ugv, np.maximum(speed, 0.0))
        return caps

    # ---------------------------------------------------------------------------------------------
    def _targets(self, state: WorldState, u_nominal: Array, age: Array) -> tuple[Array, Array]:
        """What each filter projects (2P, 3): the nominal, or the safe behaviour for agents whose
        data is older than the watchdog's limit; and the fallback controls (2P, 3)."""
        fallback = np.zeros_like(u_nominal)
        fallback[: state.n_pairs] = fallback_velocity(state.uav_pos, self.env_config,
                                                      self.config.margin)
        watched = self.watchdog(age)
        if not watched.any():
            return u_nominal, fallback
        return np.where(watched[:, None], fallback, u_nominal), fallback

    @staticmethod
    def _stage(block: RowBlock, target: Array, fallback: Array, speed: float,
               cap: Array, backup: Array, soft_funnel: bool = True,
               kernel_rows: int = 0) -> _Stage:
        """One kind's batched QP: its box rows become hard bounds on u (with the speed box and
        the speed cap (2P,): capacity's, and for UGVs the platform caps), the other rows
        (pairs, funnel) rows of the QP; columns that are padding for every agent are left out.
        target, fallback (2P, 3); backup (M, 3) the command that meets the block's hard rows
        (:meth:`_solve`); ``soft_funnel`` False: the funnel's rows are hard too (lemma 6).
        ``kernel_rows``: the world size the compiled bounds are asked for
        (:meth:`Watcher.kernel_rows`; 0: NumPy's)."""
        rows = block.agents
        m, _, d = block.A.shape
        n_box = _n_box(block)
        keep = slice(n_box, max(_last_real_column(block.kind) + 1, n_box))
        bounds = kernels.call(kernel_rows, "stage_bounds", block, n_box, speed, cap[rows],
                              backup, module="shields.compiled") if kernel_rows else None
        lo, hi, held = stage_bounds(block, n_box, speed, cap[rows], backup) \
            if bounds is None else bounds
        if d == 3:
            A = np.ascontiguousarray(block.A[:, keep])
        else:
            A = np.zeros((m, keep.stop - keep.start, 3))
            A[:, :, :d] = block.A[:, keep]
        problem = QPProblem(target.take(rows, axis=0), A, block.b[:, keep], lo, hi,
                            block.relax[:, keep])
        # a backup the speed box moves (a quadrotor faster than the box) no longer carries the
        # lemmas' promise for this agent's rows
        inside = block.h[:, keep] >= 0.0
        if not np.array_equal(held, backup):
            inside &= (row_max(np.abs(held - backup)) <= 1e-12)[:, None]
        soft = (block.kind[:, keep] == AGC) & soft_funnel
        return _Stage(rows, problem, fallback.take(rows, axis=0), soft, held, inside)

    def _solve(self, stage: _Stage) -> QPSolution:
        """A stage's QPs with every row hard but the landing funnel's (``docs/shield.md``,
        section 4). Where the hard problem is infeasible, each row the stage's backup command
        does not meet is loosened to what the backup achieves, and the problem is solved again
        with every row hard (feasible: the backup meets it). Status "relaxed": only rows the
        lemmas make no promise for were loosened: the funnel's (the floor row still keeps the
        body off every UGV), or a row whose set the state had already left (h < 0: the
        quadrotor's tube, or stale data on a lossy link; on the ideal link never for
        first-order agents, whose rows are exact); "fallback": a
        row whose set the state is in, and that the derivation says the backup meets, had to be
        loosened, or the solver failed (then the backup itself): a failure the tests and
        campaigns count. slack: the largest loosening."""
        config = self.config
        sol = solve(stage.problem, config.backend, slack_weight=config.slack_weight,
                    fallback=stage.fallback)
        bad = np.flatnonzero(sol.status == Status.RELAXED.value)
        if not len(bad):
            return sol
        problem = stage.problem.subset(bad)
        at_backup = np.einsum("mcd,md->mc", problem.A, stage.backup[bad]) + problem.b
        short = np.maximum(-at_backup, 0.0)
        loosened = QPProblem(problem.u_nom, problem.A, problem.b + short, problem.lo,
                             problem.hi, problem.relax)
        again = solve(loosened, config.backend, slack_weight=config.slack_weight,
                      fallback=stage.backup[bad])
        ok = again.status == Status.OPTIMAL.value
        loosened_rows = short > LOOSEN_TOL  # less is rounding at a degenerate vertex
        # the lemmas promise the backup meets a hard row whose set the state is in; a row the
        # state has already left (the quadrotor's tube) is loosened, but is no broken promise
        promised = ~stage.soft[bad] & stage.inside[bad]
        hard_held = ~np.any(loosened_rows & promised, axis=1)
        exact = ~loosened_rows.any(axis=1)
        u, status = sol.u.copy(), sol.status.copy()
        slack, active = sol.slack.copy(), sol.active.copy()
        u[bad] = np.where(ok[:, None], again.u, stage.backup[bad])
        status[bad] = np.where(ok & exact, Status.OPTIMAL,
                               np.where(ok & hard_held, Status.RELAXED, Status.FALLBACK))
        slack[bad] = short.max(axis=1, initial=0.0)
        real = np.abs(problem.A).sum(axis=2) > 0
        active[bad] = real & (np.einsum("mcd,md->mc", problem.A, u[bad]) + problem.b <= 1e-9)
        return QPSolution(u, status, slack, active)

    def normalized(self, u: Array) -> Array:
        """The env's commands (2P, 3) float32 for velocities u (2P, 3) m/s, UAVs first: what
        the shield hands the env (UGV rows: third entry 0)."""
        n, cfg = len(u) // 2, self.env_config
        return np.concatenate([_command(u[:n], cfg.v_max), _command(u[n:], cfg.v_ugv_max)])

    @staticmethod
    def env_velocity(u: Array, speed: float) -> Array:
        """The velocity (P, d) m/s the env applies when handed ``u`` (P, d) m/s as a float32
        command of one kind (``speed`` its per-axis limit): as :meth:`normalized`, then back
        as the env reads it."""
        return _command(u, speed).astype(float) * speed

    def _forecast(self, state: WorldState, ugv_u: Array, uav_nominal: Array) -> StepForecast:
        """Where every platform and docked UAV goes this step under the UGV commands ugv_u
        (P, 2) m/s as the env applies them (uav_nominal (P, 3) m/s): the env's own unicycle
        step, so exact; it comes with the step (``StepForecast.plan``) for the env to reuse."""
        cfg = self.env_config
        pose = np.asarray(state.ugv_pose)
        moved = ugv_step(pose, ugv_u, cfg)
        platform = np.zeros((state.n_pairs, 3))
        platform[:, :2] = moved.pose[:, :2] - state.ugv_pose[:, :2]
        turn = moved.pose[:, 2] - state.ugv_pose[:, 2]
        arm = state.uav_pos[:, :2] - state.ugv_pose[:, :2]
        c, s_ = np.cos(turn), np.sin(turn)
        docked = platform.copy()
        docked[:, 0] += c * arm[:, 0] - s_ * arm[:, 1] - arm[:, 0]
        docked[:, 1] += s_ * arm[:, 0] + c * arm[:, 1] - arm[:, 1]
        return StepForecast(platform, docked, uav_nominal, UgvPlan(pose, ugv_u, moved))


@dataclass(frozen=True)
class _Stage:
    """One kind's batched QP: rows (M,) in the world's agent order, the problem, fallback
    (M, 3)."""

    rows: Array
    problem: QPProblem
    fallback: Array
    soft: Array
    """(M, c) the rows that may give way (the landing funnel's)."""
    backup: Array
    """(M, 3) the command that meets every hard row (clipped into the bounds)."""
    inside: Array
    """(M, c) the state is in the row's set (h >= 0 at the shield's radii) and in its walls'
    (the bounds leave the backup as it is): the lemmas' promise holds for the row."""


@dataclass(frozen=True)
class _Stages:
    """Both kinds' QPs of a step, the UGVs' solution (solved first), the rows used and the
    UGVs' forecast step (None off the ideal link)."""

    uav: _Stage
    ugv: _Stage
    ugv_sol: QPSolution
    used: ConstraintSet
    plan: UgvPlan | None


def stage_bounds(block: RowBlock, n_box: int, speed: float, cap: Array,
                 backup: Array) -> tuple[Array, Array, Array]:
    """A stage's hard bounds on u: lo, hi (M, 3) from the block's ``n_box`` box rows, the speed
    box and the speed cap (M,) (:func:`box_bounds`), and the backup (M, 3) held in the speed
    box (M, 3); the bounds that exclude it collapse to it where the cap is finite, and all
    widen to hold it. A UGV block's (d = 2) third entries are 0. -> (lo, hi, held)."""
    m, _, d = block.A.shape
    if d == 3:
        lo, hi = box_bounds(block, speed, cap)
        held = np.minimum(np.maximum(backup, -speed), speed)
    else:  # a UGV's plane: the third entry stays 0
        lo, hi, held = np.zeros((m, 3)), np.zeros((m, 3)), np.zeros((m, 3))
        lo[:, :d], hi[:, :d] = box_bounds(block, speed, cap)
        held[:, :d] = np.minimum(np.maximum(backup[:, :d], -speed), speed)
    out = row_any(np.maximum(lo - held, held - hi) > 1e-12)
    # bounds that exclude the backup: a capacity cap (a fast quadrotor in a crowd of more
    # neighbours than its capacity: the backup meets every row, dropped ones included,
    # lemmas 2, 3, so the agent takes it), or a wall or ceiling whose set the state has
    # already left (the quadrotor's tube: the bound widens to the backup, so that the pair
    # rows stay hard; the wall is restored from inside the backup's reach)
    collapse = np.flatnonzero(out & np.isfinite(cap))
    lo[collapse], hi[collapse] = held[collapse], held[collapse]
    np.minimum(lo, held, out=lo)
    np.maximum(hi, held, out=hi)
    return lo, hi, held


def box_bounds(block: RowBlock, speed: float, cap: Array) -> tuple[Array, Array]:
    """Hard bounds (M, d) on u from a block's box rows (walls, ceiling, floor: ``s u_k >= -b``
    with one nonzero entry s), the speed box ``|u_k| <= speed`` and the capacity's speed cap
    (M,) (an inner box of the ball ``|u| <= cap``). Walls win over the cap; a wall that cannot be
    restored at its row's rate within the speed box gets the full speed back inside."""
    m, _, d = block.A.shape
    lo, hi = np.full((m, d), -np.inf), np.full((m, d), np.inf)
    n_box = _n_box(block)
    if n_box:
        grad = block.A[0, :n_box]
        axis = np.abs(grad).argmax(axis=1)
        sign = grad[np.arange(n_box), axis]
        bound = -block.b[:, :n_box] / sign
        for side, out, tighter in ((sign > 0, lo, np.maximum), (sign < 0, hi, np.minimum)):
            axes = axis[side]
            if len(set(axes.tolist())) == len(axes):  # a box: one row per axis and side
                out[:, axes] = bound[:, side]  # (each bound replaces the infinity there)
            else:
                for j in np.flatnonzero(side):
                    out[:, axis[j]] = tighter(out[:, axis[j]], bound[:, j])
    inner = np.minimum(speed, cap / np.sqrt(d))[:, None]
    lo_c, hi_c = np.maximum(lo, -inner), np.minimum(hi, inner)
    clash = lo_c > hi_c  # the cap would keep the agent outside a wall's rate: the wall wins
    if clash.any():
        lo_c, hi_c = np.where(clash, lo, lo_c), np.where(clash, hi, hi_c)
    for x in (lo_c, hi_c):  # new arrays: clipped in place
        np.minimum(np.maximum(x, -speed, out=x), speed, out=x)
    return lo_c, hi_c


def _command(u: Array, speed: float) -> Array:
    """Velocities u (P, d) m/s of one kind as the env's normalized float32 commands (P, d)."""
    return np.clip(u / speed, -1.0, 1.0).astype(np.float32)


def _broken_rows(stage: _Stage, sol: QPSolution) -> Array:
    """(M,) hard rows of a stage (all but the funnel's) that the solution's commands miss by
    more than ``LOOSEN_TOL`` (checked where the status is not "optimal" only)."""
    out = np.zeros(len(stage.rows), dtype=int)
    bad = np.flatnonzero(sol.status != Status.OPTIMAL.value)
    if len(bad):
        p = stage.problem.subset(bad)
        value = np.einsum("mcd,md->mc", p.A, sol.u[bad]) + p.b
        real = np.abs(p.A).sum(axis=2) > 0
        out[bad] = np.count_nonzero(real & ~stage.soft[bad] & (value < -LOOSEN_TOL), axis=1)
    return out


def _n_box(block: RowBlock) -> int:
    """Box rows per agent of a block (they come first)."""
    return int(np.count_nonzero(block.kind[0] == BOX)) if len(block.kind) else 0


def _last_real_column(kind: Array) -> int:
    """Index of the last column that is not padding for some agent (-1: none)."""
    if kind.size and kind[:, -1].any():  # the common case: blocks are as wide as they need
        return kind.shape[1] - 1
    real = np.flatnonzero(kind.any(axis=0)) if kind.size else np.zeros(0, dtype=int)  # PAD is 0
    return int(real[-1]) if len(real) else -1


def _pad_rows(x: Array, width: int) -> Array:
    """x (M, c, ...) padded with zero rows to (M, width, ...)."""
    pad = [(0, 0), (0, width - x.shape[1])] + [(0, 0)] * (x.ndim - 2)
    return np.pad(x, pad)
