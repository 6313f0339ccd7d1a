"""``CBFShield``: a PettingZoo parallel wrapper that filters any policy's velocity actions.

This module is the filter's control flow; what it reports is :mod:`shields.telemetry` (the
``infos[agent]["shield"]`` table, ``cost``, ``clipped``, ``last_summary``) and the reward term it
adds is :func:`aeroground_env.rewards.intervention_penalty`. One step through the shield (README
"The shield"; what each row guarantees: docs/shield.md):

1. stack the policy's actions in ``possible_agents`` order (same checks and errors as the env);
2. the rows of every agent come from the Watcher's selection at the current state, computed at
   the end of the previous step (or at reset); with a non-ideal link
   (``ShieldConfig.link``) each agent instead builds them from the freshest data it has received,
   with its own current state, and past ``max_age`` its command becomes the safe behaviour;
3. one batched QP per agent kind returns the closest safe velocity ``u*`` (``eq:qp``);
4. ``env.step`` with the safe actions (or, with ``enabled=False``, the policy's own actions);
5. the Watcher reads the new state: its rows serve the next step and its barrier values measure
   this step's outcome (violations, ``h_min``); the env's infos are extended
   (``infos[agent]["shield"]``, ``cost``, ``clipped``), the intervention penalty is subtracted
   from the rewards, and ``last_summary`` holds the step's aggregate for loggers.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from aeroground_env.actions import stack_actions
from aeroground_env.dynamics import step_ugv
from aeroground_env.env import AeroGroundEnv
from aeroground_env.rewards import intervention_penalty
from aeroground_env.state import WorldState
from shields import telemetry
from shields.config import ShieldConfig
from shields.fallback import fallback_velocity
from shields.link import Link
from shields.qp import QPProblem, QPSolution, solve
from shields.telemetry import INTERVENED_TOL, FilterResult, ShieldSummary
from shields.watcher import BOX, PAD, ConstraintSet, RowBlock, StepForecast, Watcher

__all__ = ["CBFShield", "box_bounds"]

Array = np.ndarray


class CBFShield(BaseParallelWrapper):
    """Wrap an AeroGround parallel env so that every action goes through the CBF-QP filter.

    Parameters
    ----------
    env : an AeroGround parallel env (or a wrapper of one whose ``unwrapped`` is).
    config : the shield's parameters.
    """

    def __init__(self, env: Any, config: ShieldConfig | None = None) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, AeroGroundEnv):
            raise TypeError(f"CBFShield needs an AeroGround env, got {type(base).__name__}")
        self._base: AeroGroundEnv = base
        self.config = config or ShieldConfig()
        self.watcher = Watcher(base.config, self.config)
        self._summary_inputs: tuple | None = None
        self._summary_cache: ShieldSummary | None = None
        self.last_h_min: Array | None = None
        """(2N,) each agent's smallest barrier value after the last step, env radii (inf: no
        rows, e.g. docked)."""
        self.last_filter: FilterResult | None = None
        self._selection: ConstraintSet | None = None
        self._state: WorldState | None = None
        n = base.config.n_pairs
        self.link = None if self.config.link.ideal else Link(self.config.link, 2 * n)
        self._agent_rows = telemetry.AgentRowsCache(2 * n)
        self._v_scale = np.concatenate([np.full(n, base.config.v_max),
                                        np.full(n, base.config.v_ugv_max)])

    # explicit forwards (no reliance on the wrapper's __getattr__)
    @property
    def possible_agents(self) -> list[str]:  # type: ignore[override]
        return self._base.possible_agents

    @property
    def agents(self) -> list[str]:  # type: ignore[override]
        return self._base.agents

    @property
    def selection(self) -> ConstraintSet | None:
        """The Watcher's rows at the current state (used by the next step)."""
        return self._selection

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        self._selection = self._select()
        self._summary_inputs, self._summary_cache = None, None
        if self.link is not None:
            self.link.reset(self._selection.data, seed)
        idle = FilterResult.idle(2 * self._base.config.n_pairs)
        self.last_filter = idle
        self._report(infos, idle, self._selection, policy_clipped=None)
        return obs, infos

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self._selection is None:
            raise RuntimeError("call reset() before step()")
        base = self._base
        if not base.agents:
            raise RuntimeError("the episode is over (no active agents): call reset()")
        n = base.config.n_pairs
        batch = stack_actions(actions, base.agents, base.agent_index, n)
        t0 = time.perf_counter()
        self._refresh()
        before, age = self._rows_in_use()
        result, before = self._filter(self._nominal(batch.uav, batch.ugv), before, age)
        qp_seconds = time.perf_counter() - t0
        applied = result.u_safe if self.config.enabled else result.u_nominal
        normalized = np.clip(applied / self._v_scale[:, None], -1.0, 1.0).astype(np.float32)
        if self.env is base:  # no wrapper in between: hand the arrays over directly
            obs, rewards, terminated, truncated, infos = base.step_arrays(normalized[:n],
                                                                          normalized[n:, :2])
        else:
            env_actions = {}
            for name in base.agents:
                i = base.agent_index[name]
                env_actions[name] = normalized[i, : 3 if i < n else 2]
            obs, rewards, terminated, truncated, infos = self.env.step(env_actions)
        t1 = time.perf_counter()
        self._selection = self._select()
        if self.link is not None and self.link.due(self._selection.step):
            self.link.send(self._selection.data, self._selection.step)
        watcher_seconds = time.perf_counter() - t1
        self.last_filter = result
        self._report(infos, result, before, policy_clipped=batch.clipped)
        if self.config.intervention_penalty > 0:
            penalty = intervention_penalty(self.config.intervention_penalty,
                                           result.intervention).tolist()
            for name in rewards:
                rewards[name] -= penalty[base.agent_index[name]]
        self._summary_inputs = (result, before, self._selection, watcher_seconds, qp_seconds)
        self._summary_cache = None
        return obs, rewards, terminated, truncated, infos

    @property
    def last_rows(self) -> ConstraintSet | None:
        """The rows the filters used on the last step (None before the first step)."""
        return None if self._summary_inputs is None else self._summary_inputs[1]

    @property
    def last_summary(self) -> ShieldSummary | None:
        """Aggregate of the last step (computed on first access)."""
        if self._summary_cache is None and self._summary_inputs is not None:
            self._summary_cache = telemetry.step_summary(*self._summary_inputs)
        return self._summary_cache

    def render(self) -> Array | None:
        """The env's frame with the agents the shield is correcting marked (None without a
        render_mode, or in "human" mode where it is shown)."""
        if self._base.render_mode is None:
            return self._base.render()
        highlight = None
        if self.last_filter is not None:
            highlight = self.last_filter.intervention > INTERVENED_TOL
        frame = self._base.render_frame(highlight=highlight)
        return frame if self._base.render_mode == "rgb_array" else None

    # ---------------------------------------------------------------------------------------------
    def _select(self) -> ConstraintSet:
        self._state = self._base.world_state()
        return self.watcher.select(self._state)

    def _refresh(self) -> None:
        """Reselect if the world changed behind the shield's back (e.g. ``env.unwrapped.reset``
        or ``trigger_landing``): the env's snapshot is one object per state, so this is free.
        A reset (back at step 0) also restarts the link: the old episode's data and messages
        would otherwise be used, with negative ages."""
        if self._state is not self._base.world_state():
            self._selection = self._select()
            if self.link is not None and self._state.step == 0:
                self.link.reset(self._selection.data, None)

    def _report(self, infos: dict[str, dict[str, Any]], result: FilterResult,
                before: ConstraintSet, policy_clipped: Array | None) -> None:
        """Extend the env's ``infos`` with the shield's telemetry (:mod:`shields.telemetry`):
        ``before`` is the set the filters used, the current selection the one after the step.
        ``policy_clipped`` (2N,) the policy's actions clipped to [-1, 1] by ``stack_actions``
        (None at reset): the env's own flag is always False here, since it gets the filtered,
        already normalized commands."""
        assert self._selection is not None
        base = self._base
        rows_before = self._agent_rows(before)
        rows_after = self._agent_rows(self._selection)
        self.last_h_min = rows_after.h_min
        shield = telemetry.agent_infos(infos, base.agent_index, base.config.n_pairs, result,
                                       before, rows_before, rows_after)
        telemetry.extend_env_infos(infos, shield, base.agent_index, policy_clipped)

    def _rows_in_use(self, deliver: bool = True) -> tuple[ConstraintSet, Array]:
        """The rows each agent's filter has now, and the age (2N,) of the data behind them;
        ``deliver`` first hands over the messages due (False: look without changing the
        link)."""
        assert self._selection is not None
        n2 = 2 * self._base.config.n_pairs
        if self.link is None:
            return self._selection, np.zeros(n2, dtype=int)
        state = self._state
        held = self.link.deliver(state.step)[0] if deliver else self.link.held
        age = state.step - held.stamp  # type: ignore[attr-defined]
        rows = self.watcher.rows(state, held, age, self.config.link.age_margin)  # type: ignore[arg-type]
        return rows, age

    def qp_problem(self, actions: Mapping[str, Any]) -> tuple[Array, QPProblem, Array]:
        """The batched QP the filters would solve for ``actions`` at the current state:
        (agents (M,) rows in ``possible_agents``, the problem, fallback controls (M, 3)), the
        UAVs' rows built on the UGVs' filtered commands as in ``step`` (which solves the two
        kinds in turn). For benchmarks and analysis."""
        if self._selection is None:
            raise RuntimeError("call reset() first")
        base = self._base
        batch = stack_actions(actions, base.agents, base.agent_index, base.config.n_pairs)
        self._refresh()
        sel, age = self._rows_in_use(deliver=False)
        stages = self._stages(self._nominal(batch.uav, batch.ugv), sel, age)
        uav, ugv = stages.uav, stages.ugv
        width = max(uav.problem.n_rows, ugv.problem.n_rows)
        rows = np.concatenate([uav.rows, ugv.rows])
        parts = [(uav.problem, 3), (ugv.problem, 3)]
        A = np.concatenate([_pad_rows(p.A, width) for p, _ in parts])
        b = np.concatenate([_pad_rows(p.b, width) for p, _ in parts])
        relax = np.concatenate([_pad_rows(p.relax - 1.0, width) + 1.0 for p, _ in parts])
        problem = QPProblem(np.concatenate([uav.problem.u_nom, ugv.problem.u_nom]), A, b,
                            np.concatenate([uav.problem.lo, ugv.problem.lo]),
                            np.concatenate([uav.problem.hi, ugv.problem.hi]), relax)
        return rows, problem, np.concatenate([uav.fallback, ugv.fallback])

    def _nominal(self, uav: Array, ugv: Array) -> Array:
        """Normalized actions -> nominal velocities (2N, 3) in m/s (UGV rows: third entry 0)."""
        cfg = self._base.config
        n = cfg.n_pairs
        u_nominal = np.zeros((2 * n, 3))
        u_nominal[:n], u_nominal[n:, :2] = uav * cfg.v_max, ugv * cfg.v_ugv_max
        return u_nominal

    def _targets(self, u_nominal: Array, age: Array) -> tuple[Array, Array]:
        """What each filter projects (2N, 3): the nominal, or the safe behaviour for agents whose
        data is older than the watchdog's limit; and the fallback controls (2N, 3)."""
        cfg = self._base.config
        fallback = np.zeros_like(u_nominal)
        fallback[: cfg.n_pairs] = fallback_velocity(self._state.uav_pos, cfg, self.config.margin)
        return np.where(self._watchdog(age)[:, None], fallback, u_nominal), fallback

    def _stage(self, block: RowBlock, target: Array, fallback: Array, speed: float,
               cap: Array) -> _Stage:
        """One kind's batched QP: its box rows become hard bounds on u (with the speed box and
        the capacity's speed cap), the other rows (pairs, funnel) soft ones (``shields.qp``
        relaxes only those); columns that are padding for every agent are left out."""
        rows = block.agents
        m, _, d = block.A.shape
        n_box = _n_box(block)
        keep = slice(n_box, max(_last_real_column(block.kind) + 1, n_box))
        lo, hi = np.zeros((m, 3)), np.zeros((m, 3))
        lo[:, :d], hi[:, :d] = box_bounds(block, speed, cap[rows])
        A = np.zeros((m, keep.stop - keep.start, 3))
        A[:, :, :d] = block.A[:, keep]
        problem = QPProblem(target[rows], A, block.b[:, keep], lo, hi, block.relax[:, keep])
        return _Stage(rows, problem, fallback[rows])

    def _stages(self, u_nominal: Array, sel: ConstraintSet, age: Array) -> _Stages:
        """UGVs first (they avoid UGVs only), then the UAVs, whose rows know where every UGV's
        platform goes this step (exact on the ideal link: the same unicycle step as the env)."""
        cfg = self._base.config
        n = cfg.n_pairs
        target, fallback = self._targets(u_nominal, age)
        cap = sel.data.speed_cap
        ugv = self._stage(sel.ugv, target, fallback, cfg.v_ugv_max, cap)
        ugv_sol = solve(ugv.problem, self.config.backend, slack_weight=self.config.slack_weight,
                        fallback=ugv.fallback)
        forecast = None
        if self.link is None:
            applied = ugv_sol.u if self.config.enabled else u_nominal[n:]
            forecast = self._forecast(applied[:, :2], u_nominal[:n])
        uav_block = self.watcher.uav_rows(self._state, sel.data, age,
                                          self.config.link.age_margin, forecast)
        uav = self._stage(uav_block, target, fallback, cfg.v_max, cap)
        used = ConstraintSet(uav_block, sel.ugv, sel.data, sel.step, sel.n_pairs)
        return _Stages(uav, ugv, ugv_sol, used)

    def _forecast(self, ugv_u: Array, uav_nominal: Array) -> StepForecast:
        """Where every platform and docked UAV goes this step under the UGV commands ugv_u
        (N, 2) m/s: the env's own unicycle step (pure), so exact."""
        cfg, state = self._base.config, self._state
        moved = step_ugv(np.asarray(state.ugv_pose), ugv_u, offset=cfg.offset,
                         half_track=cfg.half_track, wheel_speed_max=cfg.wheel_speed_max,
                         omega_max=cfg.omega_max, dt=cfg.dt, n_substeps=cfg.ugv_substeps)
        n = cfg.n_pairs
        platform = np.zeros((n, 3))
        platform[:, :2] = moved.pose[:, :2] - state.ugv_pose[:, :2]
        turn = moved.pose[:, 2] - state.ugv_pose[:, 2]
        arm = state.uav_pos[:, :2] - state.ugv_pose[:, :2]
        c, s_ = np.cos(turn), np.sin(turn)
        docked = platform.copy()
        docked[:, 0] += c * arm[:, 0] - s_ * arm[:, 1] - arm[:, 0]
        docked[:, 1] += s_ * arm[:, 0] + c * arm[:, 1] - arm[:, 1]
        return StepForecast(platform, docked, uav_nominal)

    def _filter(self, u_nominal: Array, sel: ConstraintSet,
                age: Array) -> tuple[FilterResult, ConstraintSet]:
        """Every filtered agent's QP, one batched call per kind. u_nominal (2N, 3) m/s. Returns
        the result and the rows that were used."""
        n2 = len(u_nominal)
        stages = self._stages(u_nominal, sel, age)
        u_safe = u_nominal.copy()
        status = np.zeros(n2, dtype=np.int8)
        slack = np.zeros(n2)
        binding = np.zeros(n2, dtype=int)
        filtered = np.zeros(n2, dtype=bool)
        uav_sol = solve(stages.uav.problem, self.config.backend,
                        slack_weight=self.config.slack_weight, fallback=stages.uav.fallback)
        for stage, sol in ((stages.uav, uav_sol), (stages.ugv, stages.ugv_sol)):
            rows = stage.rows
            u_safe[rows], status[rows], slack[rows] = sol.u, sol.status, sol.slack
            on_bound = ((np.abs(sol.u - stage.problem.lo) < 1e-9)
                        | (np.abs(sol.u - stage.problem.hi) < 1e-9)) & (stage.problem.hi
                                                                        > stage.problem.lo)
            binding[rows] = sol.active.sum(axis=1) + on_bound.sum(axis=1)
            filtered[rows] = True
        intervention = np.linalg.norm(u_safe - u_nominal, axis=1)
        return FilterResult(u_nominal, u_safe, intervention, status, slack, binding, filtered,
                            age, self._watchdog(age)), stages.used

    def _watchdog(self, age: Array) -> Array:
        """Agents whose data is too old to follow their policy (2N,) bool."""
        return age > self.config.link.max_age


@dataclass(frozen=True)
class _Stage:
    """One kind's batched QP: rows (M,) in ``possible_agents``, the problem, fallback (M, 3)."""

    rows: Array
    problem: QPProblem
    fallback: Array


@dataclass(frozen=True)
class _Stages:
    """Both kinds' QPs of a step, the UGVs' solution (solved first) and the rows used."""

    uav: _Stage
    ugv: _Stage
    ugv_sol: QPSolution
    used: ConstraintSet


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
        for j in range(n_box):
            if sign[j] > 0:
                lo[:, axis[j]] = np.maximum(lo[:, axis[j]], bound[:, j])
            else:
                hi[:, axis[j]] = np.minimum(hi[:, axis[j]], bound[:, j])
    inner = np.minimum(speed, cap / np.sqrt(d))[:, None]
    lo_c, hi_c = np.maximum(lo, -inner), np.minimum(hi, inner)
    clash = lo_c > hi_c  # the cap would keep the agent outside a wall's rate: the wall wins
    lo_c, hi_c = np.where(clash, lo, lo_c), np.where(clash, hi, hi_c)
    return np.clip(lo_c, -speed, speed), np.clip(hi_c, -speed, speed)


def _n_box(block: RowBlock) -> int:
    """Box rows per agent of a block (they come first)."""
    return int(np.count_nonzero(block.kind[0] == BOX)) if len(block.kind) else 0


def _last_real_column(kind: Array) -> int:
    """Index of the last column that is not padding for some agent (-1: none)."""
    real = np.flatnonzero((kind != PAD).any(axis=0)) if kind.size else np.zeros(0, dtype=int)
    return int(real[-1]) if len(real) else -1


def _pad_rows(x: Array, width: int) -> Array:
    """x (M, c, ...) padded with zero rows to (M, width, ...)."""
    pad = [(0, 0), (0, width - x.shape[1])] + [(0, 0)] * (x.ndim - 2)
    return np.pad(x, pad)
