"""``CBFShield``: a PettingZoo parallel wrapper that filters any policy's velocity actions.

This module is the filter's control flow; the per-step math, a pure function of the world
state, is :class:`shields.filter.ShieldFilter` (``CBFShield.filter``); what it reports is
:mod:`shields.telemetry` (the ``infos[agent]["shield"]`` table, ``cost``, ``clipped``,
``last_summary``) and the reward term it adds is
:func:`aeroground_env.rewards.intervention_penalty`. One step through the shield (README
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
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from aeroground_env.actions import stack_actions
from aeroground_env.env import AeroGroundEnv
from aeroground_env.rewards import intervention_penalty
from aeroground_env.state import WorldState
from shields import telemetry
from shields.config import ShieldConfig
from shields.constraints import ConstraintSet
from shields.filter import ShieldFilter, box_bounds
from shields.link import Link
from shields.qp import QPProblem
from shields.telemetry import INTERVENED_TOL, FilterResult, ShieldSummary
from shields.watcher import Watcher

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
        self.filter = ShieldFilter(base.config, self.config, self.watcher)
        """The per-step filter math (:mod:`shields.filter`), on any world state."""
        self._summary_inputs: tuple | None = None
        self._summary_cache: ShieldSummary | None = None
        self._layer: telemetry.ShieldInfos | None = None
        self.last_filter: FilterResult | None = None
        self._selection: ConstraintSet | None = None
        self._state: WorldState | None = None
        n = base.config.n_pairs
        self.link = None if self.config.link.ideal else Link(self.config.link, 2 * n)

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
        u_nominal = self.filter.nominal(batch.uav, batch.ugv)
        result, before = self.filter.filter(self._state, u_nominal, before, age)
        qp_seconds = time.perf_counter() - t0
        applied = result.u_safe if self.config.enabled else result.u_nominal
        normalized = self.filter.normalized(applied)
        if self.env is base:  # no wrapper in between: hand the arrays (and the UGVs' step)
            obs, rewards, terminated, truncated, infos = base.step_arrays(
                normalized[:n], normalized[n:, :2], result.plan)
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
        """Extend the env's ``infos`` with the shield's telemetry (:class:`telemetry.ShieldInfos`):
        ``before`` is the set the filters used, the current selection the one after the step.
        ``policy_clipped`` (2N,) the policy's actions clipped to [-1, 1] by ``stack_actions``
        (None at reset): the env's own flag is always False here, since it gets the filtered,
        already normalized commands. Straight from the env, its infos are not built yet: the
        shield's keys join them, built on first read; through another wrapper, now."""
        assert self._selection is not None
        base = self._base
        layer = telemetry.ShieldInfos(base.config.n_pairs, result, before, self._selection,
                                      policy_clipped)
        self._layer = layer
        if self.env is base and base.step_infos is not None:
            base.step_infos.extend(layer)
            return
        for name, info in infos.items():
            layer.extend(base.agent_index[name], info)

    @property
    def last_h_min(self) -> Array | None:
        """(2N,) each agent's smallest barrier value after the last step, env radii (inf: no
        rows, e.g. docked); None before the first reset."""
        return None if self._layer is None else self._layer.rows_after.h_min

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
        u_nominal = self.filter.nominal(batch.uav, batch.ugv)
        return self.filter.qp_problem(self._state, u_nominal, sel, age)
