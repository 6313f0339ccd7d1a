"""The training env of both engines and its telemetry: ``make_env(TrainConfig)``.

:class:`TeamTelemetry` adds one env-level record per env step (and one per episode) to the infos,
which the SB3 statistics (:class:`train.ppo_stats.TrainingStats`) and the RLlib callback
(:mod:`train.rllib_metrics`) read; :class:`RandomLandingTime` draws each episode's signal time.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

import aeroground_env
from aeroground_env.collisions import KINDS
from shields import CBFShield
from shields.qp import Status
from train.ppo_config import TrainConfig
from train.rollout import step_counts

Array = np.ndarray

STEP_KEY = "team"
"""Info key of the per-step team record (in the info of the first agent that acted)."""
EPISODE_KEY = "team_episode"
"""Info key of the per-episode team record (added on the episode's last step)."""


class TeamTelemetry(BaseParallelWrapper):
    """Add env-level records to the infos, exactly once per env step, for the training stats.

    On every step the info of the first agent that acted gets ``info["team"]``, the step's
    :func:`train.rollout.step_counts` (the counts ``run_episode`` adds up): ``collisions``
    (4,) new contact events by kind (AA, AG, GG, wall); ``agents`` filtered; ``intervened``
    those the shield corrected; ``intervention`` the summed correction norms (m/s); ``rows``
    the summed active constraint rows; ``relaxed`` and ``fallback`` QP statuses. On the
    episode's last step it also gets ``info["team_episode"]``: ``return`` (all agents' rewards
    summed), ``length`` (steps), ``landed`` UAVs, ``n_pairs`` and ``collisions`` (events).

    Parameters
    ----------
    env : the shielded env (enabled or not).
    """

    def __init__(self, env: CBFShield) -> None:
        super().__init__(env)
        self.shield = env
        self._collisions = np.zeros(len(KINDS), dtype=np.int64)
        self._return = 0.0
        self._length = 0

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        self._collisions = np.zeros(len(KINDS), dtype=np.int64)
        self._return, self._length = 0.0, 0
        return self.shield.reset(seed=seed, options=options)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        acting = list(self.shield.agents)
        obs, rewards, terminated, truncated, infos = self.shield.step(actions)
        base = self.shield.unwrapped
        assert base.last_step is not None
        counts = step_counts(self.shield)
        self._collisions += counts.new_contacts
        self._return += float(sum(rewards.values()))
        self._length += 1
        first = infos[acting[0]]
        first[STEP_KEY] = {
            "collisions": counts.new_contacts,
            "agents": counts.agents,
            "intervened": counts.intervened,
            "intervention": counts.intervention,
            "rows": counts.rows,
            "relaxed": int(counts.statuses[Status.RELAXED]),
            "fallback": int(counts.statuses[Status.FALLBACK]),
        }
        if not self.shield.agents:
            first[EPISODE_KEY] = {
                "return": self._return,
                "length": self._length,
                "landed": int(base.world_state().landed.sum()),
                "n_pairs": base.config.n_pairs,
                "collisions": int(self._collisions.sum()),
            }
        return obs, rewards, terminated, truncated, infos


class RandomLandingTime(BaseParallelWrapper):
    """Give each episode a landing-signal time drawn uniformly from ``[low, high]`` s (passed as
    the ``"landing_time"`` reset option). The draws come from this wrapper's own generator,
    reseeded by ``reset(seed=...)``."""

    def __init__(self, env: TeamTelemetry, low: float, high: float) -> None:
        super().__init__(env)
        if not 0.0 <= low <= high:
            raise ValueError(f"need 0 <= low <= high, got [{low}, {high}]")
        self.low, self.high = low, high
        self._rng = np.random.default_rng()

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = {**(options or {}), "landing_time": float(self._rng.uniform(self.low,
                                                                              self.high))}
        return self.env.reset(seed=seed, options=options)


def make_env(config: TrainConfig) -> BaseParallelWrapper:
    """One training env: ``TeamTelemetry(CBFShield(parallel_env(config.env_config())))``, in a
    :class:`RandomLandingTime` when ``landing_time_jitter > 0``."""
    env = aeroground_env.parallel_env(config=config.env_config())
    telemetry = TeamTelemetry(CBFShield(env, config.shield_config()))
    if config.landing_time_jitter == 0:
        return telemetry
    return RandomLandingTime(telemetry, max(0.0, config.landing_time - config.landing_time_jitter),
                             config.landing_time + config.landing_time_jitter)
