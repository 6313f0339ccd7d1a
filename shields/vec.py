"""The shield's SB3 face: :class:`ShieldedVecEnv`, B copies of the env as one array world
filtered by one :class:`~shields.step.ShieldStep` (one Watcher call and one QP call per agent
kind across all copies; rows never join two copies), and :func:`vector_env`.

With the same seeds and actions every copy reproduces ``CBFShield(parallel_env(...))`` step for
step: observations, rewards, dones and infos (tests/shields/test_vec.py). Every slot's info has
the env's keys and the shield's at ``ShieldConfig.infos`` (:mod:`shields.infos`), finished
agents' slots included (a docked UAV is not filtered: intervention 0, "optimal"); with
``team=True`` every slot of a copy also holds the copy's training record
(:data:`shields.infos.TEAM_KEY`, one dict shared by the copy's slots) and, on its last step,
:data:`shields.infos.TEAM_EPISODE_KEY`.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv

from aeroground_env.actions import ActionBatch
from aeroground_env.batched import BatchedVecEnv, LastStep, StepOutcome
from aeroground_env.config import EnvConfig
from aeroground_env.dynamics import UgvPlan
from aeroground_env.env import AeroGroundEnv
from aeroground_env.vector import AeroGroundVecEnv
from shields import telemetry
from shields.config import ShieldConfig
from shields.infos import TEAM_EPISODE_KEY, TEAM_KEY, team_records
from shields.step import Filtered, ShieldStep
from shields.telemetry import FilterResult, ShieldReport
from shields.wrapper import CBFShield

__all__ = ["ShieldedVecEnv", "vector_env"]

Array = np.ndarray


class ShieldedVecEnv(BatchedVecEnv):
    """SB3 ``VecEnv`` of B shielded AeroGround copies stepped as one world (module docstring).

    Parameters
    ----------
    config : the scenario of every copy.
    num_envs : B >= 1 copies; SB3's ``num_envs`` is B * 2N slots.
    shield : the filter of every agent; its link must be ideal.
    seed, landing_window : as :class:`aeroground_env.batched.BatchedVecEnv`.
    team : add the training records :data:`TEAM_KEY` and :data:`TEAM_EPISODE_KEY` to the
        infos (``aeroground train`` does; :class:`train.ppo_stats.TrainingStats` reads them).
    """

    def __init__(self, config: EnvConfig, num_envs: int, shield: ShieldConfig | None = None,
                 seed: int | None = None, landing_window: tuple[float, float] | None = None,
                 team: bool = False) -> None:
        shield = ShieldConfig() if shield is None else shield
        if not shield.link.ideal:
            raise ValueError("the batched vector env needs an ideal link (ShieldConfig.link); "
                             "use AeroGroundVecEnv for a lossy one (vector_env picks it)")
        self.shield_config, self.team = shield, team
        self.shield = ShieldStep(config, shield, self.check_copies(num_envs))
        """The shielded step of the world (:mod:`shields.step`)."""
        self.watcher, self.filter = self.shield.watcher, self.shield.filter
        self._filtered: Filtered | None = None
        self._policy_clipped: Array | None = None
        self.last_report: ShieldReport | None = None
        """The last step's (or reset's) report as arrays, every agent of the world."""
        super().__init__(config, num_envs, seed=seed, landing_window=landing_window)

    @property
    def last_filter(self) -> FilterResult | None:
        """The filters' result of the last step (None before the first)."""
        return None if self._filtered is None else self._filtered.result

    # ---------------------------------------------------------------------------------------------
    def _commands(self, policy: ActionBatch) -> tuple[Array, UgvPlan | None, Array]:
        """The filtered commands (float32, as ``CBFShield`` hands them to the env); the env's
        own clip flag is False behind a shield (the policy-side clip is reported)."""
        self._filtered = filtered = self.shield.filter_actions(policy.uav, policy.ugv)
        self._policy_clipped = policy.clipped
        return (filtered.commands, filtered.result.plan,
                np.zeros(len(policy.clipped), dtype=bool))

    def _shape_rewards(self, rewards: Array) -> Array:
        assert self._filtered is not None
        penalty = self.shield.penalty(self._filtered.result)
        return rewards if penalty is None else rewards - penalty

    def _after_reset(self) -> None:
        self.shield.select(self.world.world_state())
        self._filtered, self.last_report = None, None

    def _after_step(self, last: LastStep | None) -> None:
        self.shield.select(self.world.world_state())
        values = None
        if last is not None:  # the ended copies' barrier values: their last state's rows
            assert self.shield.selection is not None
            local = telemetry.agent_values(self.watcher.select(last.state), len(last.agents))
            values = self.shield.values(self.shield.selection).replace(last.agents, local)
        assert self._filtered is not None
        self.last_report = self.shield.report(self._filtered.result, self._filtered.used,
                                              self._policy_clipped, values)

    def _extend_infos(self, infos: list[dict[str, Any]], agents: Array,
                      outcome: StepOutcome | None) -> None:
        report = self.shield.idle_report() if outcome is None else self.last_report
        assert report is not None
        self.shield.extend_infos(infos, agents, report)

    def _builds_infos(self) -> bool:
        return self.shield_config.infos != "none"

    def _copy_keys(self, outcome: StepOutcome) -> list[dict[str, Any]] | None:
        if not self.team:
            return None
        assert self.last_report is not None
        records = team_records(self.last_report, self.world.copy_of_agent, self.n_copies,
                               outcome.new_contacts)
        keys: list[dict[str, Any]] = [{TEAM_KEY: record} for record in records]
        last = outcome.last
        if last is not None:
            n = self.world.n
            landed = outcome.arrays.landed
            for i, c in enumerate(last.copies.tolist()):
                keys[c][TEAM_EPISODE_KEY] = {
                    "return": float(outcome.returns[c]), "length": int(last.length[i]),
                    "landed": int(landed[c * n:(c + 1) * n].sum()), "n_pairs": n,
                    "collisions": int(outcome.collisions[c])}
        return keys


def _make_copy(shield: ShieldConfig, env_kwargs: dict[str, Any]) -> ParallelEnv:
    return CBFShield(AeroGroundEnv(**env_kwargs), shield)


def vector_env(num_envs: int, *, shield: ShieldConfig | None = None, seed: int | None = None,
               **env_kwargs: Any) -> VecEnv:
    """SB3 vector env of ``num_envs`` shielded AeroGround copies, one slot per (copy, agent).

    Parameters
    ----------
    num_envs : B, the number of env copies (>= 1); the result has B * 2N slots.
    shield : the filter of every copy (None: ``ShieldConfig()``).
    seed : copy i is reset with ``seed + i`` at the first ``reset()`` (None: a random base).
    env_kwargs : EnvConfig fields and/or ``config=EnvConfig(...)`` (and ``render_mode``), as for
        :func:`aeroground_env.parallel_env`; bad ones raise the env's own error.

    Returns the batched world (:class:`ShieldedVecEnv`: all copies as arrays, one Watcher and
    QP call per step) unless the shield's link is lossy or a ``render_mode`` is asked for; then
    :class:`aeroground_env.vector.AeroGroundVecEnv` of ``CBFShield`` copies. Both give the same
    observations, rewards, dones and infos (tests/shields/test_vec.py).
    """
    shield = ShieldConfig() if shield is None else shield
    if not isinstance(shield, ShieldConfig):
        raise TypeError(f"shield must be a ShieldConfig or None, got {type(shield).__name__}")
    if env_kwargs.get("render_mode") is None and shield.link.ideal:
        config = AeroGroundEnv(**{k: v for k, v in env_kwargs.items()
                                  if k != "render_mode"}).config
        return ShieldedVecEnv(config, num_envs, shield, seed=seed)
    return AeroGroundVecEnv(partial(_make_copy, shield, dict(env_kwargs)), num_envs, seed=seed)
