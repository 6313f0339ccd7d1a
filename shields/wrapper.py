"""``CBFShield``: a PettingZoo parallel wrapper that filters any policy's velocity actions.

The one-copy PettingZoo face of :class:`shields.step.ShieldStep` (the shielded step, which the
batched SB3 face :class:`shields.vec.ShieldedVecEnv` shares); the per-step math is
:class:`shields.filter.ShieldFilter` (``CBFShield.filter``), what it reports
:mod:`shields.infos` (``infos[agent]["shield"]``, ``cost``, ``clipped``) and
:mod:`shields.telemetry` (``last_report``, ``last_summary``). One step through the shield
(README "The shield"; what each row guarantees: docs/shield.md):

1. stack the policy's actions in ``possible_agents`` order (same checks and errors as the env);
2. the rows of every agent come from the Watcher's selection at the current state, computed at
   the end of the previous step (or at reset); with a non-ideal link
   (``ShieldConfig.link``) each agent instead builds them from the freshest data it has received,
   with its own current state, and past ``link.watchdog_age`` its command becomes the safe
   behaviour;
3. one batched QP per agent kind returns the closest safe velocity ``u*`` (``eq:qp``);
4. ``env.step`` with the safe actions (or, with ``enabled=False``, the policy's own actions);
5. the Watcher reads the new state: its rows serve the next step and its barrier values measure
   this step's outcome (violations, ``h_min``); the env's infos are extended at the level
   ``ShieldConfig.infos`` asks for, the intervention penalty is subtracted from the rewards,
   and ``last_report`` / ``last_summary`` hold the step's arrays and aggregate.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from aeroground_env.actions import stack_actions
from aeroground_env.env import AeroGroundEnv
from shields import telemetry
from shields.config import ShieldConfig
from shields.constraints import ConstraintSet
from shields.edge.transport import EdgeClient, EdgeConfig
from shields.filter import ShieldFilter, box_bounds
from shields.qp import QPProblem
from shields.step import ShieldStep
from shields.telemetry import INTERVENED_TOL, FilterResult, ShieldReport, ShieldSummary

__all__ = ["AeroGroundWrapper", "CBFShield", "box_bounds"]

Array = np.ndarray


class AeroGroundWrapper(BaseParallelWrapper):
    """A parallel wrapper over an AeroGround env (``_base``, set by the subclass: the chain's
    ``unwrapped``) that forwards the agent lists explicitly (no reliance on the wrapper's
    ``__getattr__``)."""

    _base: AeroGroundEnv

    @property
    def possible_agents(self) -> list[str]:  # type: ignore[override]
        return self._base.possible_agents

    @property
    def agents(self) -> list[str]:  # type: ignore[override]
        return self._base.agents


class CBFShield(AeroGroundWrapper):
    """Wrap an AeroGround parallel env so that every action goes through the CBF-QP filter.

    Parameters
    ----------
    env : an AeroGround parallel env (or a wrapper of one whose ``unwrapped`` is).
    config : the shield's parameters.
    edge : take the filters' data from a Watcher service over Zenoh (:mod:`shields.edge`)
        instead of the in-process Watcher; this wrapper then publishes the poses (the
        localization system) and hosts every agent's client. ``close()`` closes it.
    """

    def __init__(self, env: Any, config: ShieldConfig | None = None,
                 edge: EdgeConfig | None = None) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, AeroGroundEnv):
            raise TypeError(f"CBFShield needs an AeroGround env, got {type(base).__name__}")
        self._base: AeroGroundEnv = base
        self.config = config or ShieldConfig()
        client = None
        if edge is not None:
            edge.check_shield(self.config)
            client = EdgeClient(base.config, edge)
        self.edge = client
        """The edge transport's client (None: the in-process Watcher)."""
        self.shield = ShieldStep(base.config, self.config, edge=client)
        """The shielded step (:mod:`shields.step`) this wrapper drives."""
        self.watcher = self.shield.watcher
        self.link = self.shield.link
        self._summary_inputs: tuple | None = None
        self._summary_cache: ShieldSummary | None = None
        self._all_rows = np.arange(2 * base.config.n_pairs)
        self.last_report: ShieldReport | None = None
        """The last step's (or reset's) report as arrays (:class:`telemetry.ShieldReport`):
        what the infos are built from, for readers of many agents."""

    @property
    def filter(self) -> ShieldFilter:
        """The per-step filter math (:mod:`shields.filter`), on any world state."""
        return self.shield.filter

    @property
    def selection(self) -> ConstraintSet | None:
        """The Watcher's rows at the current state (used by the next step)."""
        return self.shield.selection

    @property
    def last_filter(self) -> FilterResult | None:
        """The filters' result of the last step (idle after a reset; None before)."""
        return None if self.last_report is None else self.last_report.result

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        self.shield.select(self._base.world_state(), send=False)
        self._summary_inputs, self._summary_cache = None, None
        self.shield.restart_link(seed)
        self.last_report = self.shield.idle_report()
        self._extend(infos, self.last_report)
        return obs, infos

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self.shield.selection is None:
            raise RuntimeError("call reset() before step()")
        base = self._base
        if not base.agents:
            raise RuntimeError("the episode is over (no active agents): call reset()")
        n = base.config.n_pairs
        batch = stack_actions(actions, base.agents, base.agent_index, n, base.agent_rows)
        t0 = time.perf_counter()
        self._refresh()
        filtered = self.shield.filter_actions(batch.uav, batch.ugv)
        qp_seconds = time.perf_counter() - t0
        commands, result = filtered.commands, filtered.result
        if self.env is base:  # no wrapper in between: hand the arrays (and the UGVs' step)
            obs, rewards, terminated, truncated, infos = base.step_arrays(
                commands[:n], commands[n:, :2], result.plan)
        else:
            env_actions = {}
            for name in base.agents:
                i = base.agent_index[name]
                env_actions[name] = commands[i, : 3 if i < n else 2]
            obs, rewards, terminated, truncated, infos = self.env.step(env_actions)
        t1 = time.perf_counter()
        after = self.shield.select(base.world_state())
        watcher_seconds = time.perf_counter() - t1
        report = self.shield.report(result, filtered.used, batch.clipped)
        self.last_report = report
        self._extend(infos, report)
        penalty = self.shield.penalty(result)
        if penalty is not None:
            values = penalty.tolist()
            for name in rewards:
                rewards[name] -= values[base.agent_index[name]]
        self._summary_inputs = (result, filtered.used, after, watcher_seconds, qp_seconds)
        self._summary_cache = None
        return obs, rewards, terminated, truncated, infos

    def agent_infos(self, names: Sequence[str]) -> dict[str, dict[str, Any]]:
        """The last step's info dicts of ``names``, any possible agents (finished ones too):
        the env's (:meth:`AeroGroundEnv.agent_infos`) extended from :attr:`last_report`. For
        vector envs that give every slot the same keys."""
        if self.last_report is None:
            raise RuntimeError("call reset() before agent_infos()")
        infos = self._base.agent_infos(names)
        self._extend(infos, self.last_report)
        return infos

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

    @property
    def last_h_min(self) -> Array | None:
        """(2N,) each agent's smallest barrier value after the last step, env radii (inf: no
        rows, e.g. docked); None before the first reset."""
        return None if self.last_report is None else self.last_report.values_after.h_min

    def close(self) -> None:
        if self.edge is not None:
            self.edge.close()
        super().close()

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
    def _refresh(self) -> None:
        """Reselect if the world changed behind the shield's back (e.g. ``env.unwrapped.reset``
        or ``trigger_landing``): the env's snapshot is one object per state, so this is free.
        A reset (back at step 0) also restarts the link: the old episode's data and messages
        would otherwise be used, with negative ages."""
        state = self._base.world_state()
        if self.shield.state is not state:
            self.shield.select(state, send=False)
            if state.step == 0:
                self.shield.restart_link(None)

    def _extend(self, infos: dict[str, dict[str, Any]], report: ShieldReport) -> None:
        """Add the shield's keys to the env's ``infos`` (agent -> dict), in place."""
        names = list(infos)
        rows = self._all_rows if names == self.possible_agents else [
            self._base.agent_index[a] for a in names]
        self.shield.extend_infos(list(infos.values()), rows, report)

    def qp_problem(self, actions: Mapping[str, Any]) -> tuple[Array, QPProblem, Array]:
        """The batched QP the filters would solve for ``actions`` at the current state:
        (agents (M,) rows in ``possible_agents``, the problem, fallback controls (M, 3)), the
        UAVs' rows built on the UGVs' filtered commands as in ``step`` (which solves the two
        kinds in turn). For benchmarks and analysis."""
        if self.shield.selection is None:
            raise RuntimeError("call reset() first")
        base = self._base
        batch = stack_actions(actions, base.agents, base.agent_index, base.config.n_pairs,
                              base.agent_rows)
        self._refresh()
        sel, age = self.shield.rows_in_use(deliver=False)
        u_nominal = self.filter.nominal(batch.uav, batch.ugv)
        return self.filter.qp_problem(self.shield.state, u_nominal, sel, age)
