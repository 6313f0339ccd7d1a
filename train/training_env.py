"""The training env of both engines and its telemetry: ``make_env(TrainConfig)``, and the SB3
training vector env of its copies, ``training_vec_env(TrainConfig, seed)``.

:class:`TeamTelemetry` adds one env-level record per env step (and one per episode) to the infos,
which the SB3 statistics (:class:`train.ppo_stats.TrainingStats`) and the RLlib callback
(:mod:`train.rllib_metrics`) read; :class:`RandomLandingTime` draws each episode's signal time.
:func:`training_vec_env` steps the copies as one array world
(:class:`shields.vec.ShieldedVecEnv`, which writes the same records itself) or, with
``vec_backend="per_copy"``, as ``make_env`` objects in an
:class:`aeroground_env.vector.AeroGroundVecEnv`.
"""

from __future__ import annotations

import dataclasses
import warnings
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

import aeroground_env
from aeroground_env.collisions import KINDS
from shields import CBFShield
from shields.infos import TEAM_EPISODE_KEY, TEAM_KEY, team_records
from train.ppo_config import TrainConfig

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv

Array = np.ndarray

STEP_KEY = TEAM_KEY
"""Info key of the per-step team record (:data:`shields.infos.TEAM_KEY`)."""
EPISODE_KEY = TEAM_EPISODE_KEY
"""Info key of the per-episode team record (:data:`shields.infos.TEAM_EPISODE_KEY`)."""


class TeamTelemetry(BaseParallelWrapper):
    """Add env-level records to the infos, once per env step, for the training stats.

    On every step the info of every agent of the step gets ``info["team"]``, one dict shared by
    them: :func:`shields.infos.team_records` of the step (the records the batched env writes):
    ``collisions`` (4,) new contact events by kind (AA, AG, GG, wall); ``agents`` filtered;
    ``intervened`` those the shield corrected; ``intervention`` the summed correction norms
    (m/s); ``rows`` the summed active constraint rows; ``relaxed`` and ``fallback`` QP
    statuses. On the episode's last step they also get ``info["team_episode"]``: ``return``
    (all agents' rewards summed), ``length`` (steps), ``landed`` UAVs, ``n_pairs`` and
    ``collisions`` (events). :meth:`agent_infos` adds the same to a finished agent's info.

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
        self._keys: dict[str, Any] = {}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        self._collisions = np.zeros(len(KINDS), dtype=np.int64)
        self._return, self._length = 0.0, 0
        self._keys = {}
        return self.shield.reset(seed=seed, options=options)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        obs, rewards, terminated, truncated, infos = self.shield.step(actions)
        base, report = self.shield.unwrapped, self.shield.last_report
        assert base.last_step is not None and report is not None
        contacts = base.last_step.new_contacts.astype(np.int64)
        record = team_records(report, np.zeros(2 * base.config.n_pairs, dtype=np.intp), 1,
                              contacts[None])[0]
        self._collisions += contacts
        self._return += float(sum(rewards.values()))
        self._length += 1
        self._keys = {STEP_KEY: record}
        if not self.shield.agents:
            self._keys[EPISODE_KEY] = {
                "return": self._return,
                "length": self._length,
                "landed": int(base.world_state().landed.sum()),
                "n_pairs": base.config.n_pairs,
                "collisions": int(self._collisions.sum()),
            }
        for info in infos.values():
            info.update(self._keys)
        return obs, rewards, terminated, truncated, infos

    def agent_infos(self, names: list[str]) -> dict[str, dict[str, Any]]:
        """The shield's :meth:`~shields.wrapper.CBFShield.agent_infos` with the last step's
        records."""
        infos = self.shield.agent_infos(names)
        for info in infos.values():
            info.update(self._keys)
        return infos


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


def landing_window(config: TrainConfig) -> tuple[float, float] | None:
    """The range ``(low, high)`` s each training episode draws its signal time from:
    ``landing_time`` -/+ ``landing_time_jitter`` (low clipped at 0); None without jitter."""
    if config.landing_time_jitter == 0:
        return None
    return (max(0.0, config.landing_time - config.landing_time_jitter),
            config.landing_time + config.landing_time_jitter)


def make_env(config: TrainConfig, infos: str | None = None) -> BaseParallelWrapper:
    """One training env: ``TeamTelemetry(CBFShield(parallel_env(config.env_config())))``, in a
    :class:`RandomLandingTime` over :func:`landing_window` when ``landing_time_jitter > 0``.
    ``infos``: the shield's info level (default ``config.shield_config()``'s, "none")."""
    env = aeroground_env.parallel_env(config=config.env_config())
    shield = config.shield_config()
    if infos is not None:
        shield = dataclasses.replace(shield, infos=infos)
    telemetry = TeamTelemetry(CBFShield(env, shield))
    window = landing_window(config)
    return telemetry if window is None else RandomLandingTime(telemetry, *window)


def training_vec_env(config: TrainConfig, seed: int | None) -> VecEnv:
    """The SB3 vector env ``aeroground train`` samples from: ``config.n_envs`` copies of
    :func:`make_env`'s env, copy i reset with ``seed + i`` first; with ``more_pairs``, a
    :class:`ConcatVecEnv` of one such vector env per crowd size (``config.crowds``), the j-th
    seeded from ``seed + j * n_envs``.

    ``vec_backend="batched"``: a :class:`shields.vec.ShieldedVecEnv` (every copy one
    slice of one array world, shielded in one call) with the training records and the signal
    time of :func:`landing_window`; ``"per_copy"``: an
    :class:`aeroground_env.vector.AeroGroundVecEnv` of :func:`make_env` objects. Both give the
    same observations, rewards, dones and infos, so the same run (tests/train/test_ppo.py trains
    both and compares the weights); of the records, only the episode ``return`` may differ, by
    a rounding error (the batched env adds a step's rewards in another order). The batched
    world has no lossy link, so a shield link that is not ideal falls back to ``"per_copy"``
    with a ``UserWarning``.
    """
    if config.more_pairs:
        from train.concat_vec import ConcatVecEnv

        return ConcatVecEnv([
            training_vec_env(dataclasses.replace(config, pairs=n, more_pairs=()),
                             None if seed is None else seed + j * config.n_envs)
            for j, n in enumerate(config.crowds)])
    from aeroground_env.vector import AeroGroundVecEnv

    shield = config.shield_config()
    if config.vec_backend == "batched" and not shield.link.ideal:
        warnings.warn("the batched training env needs an ideal shield link; this run steps "
                      "one env object per copy (vec_backend 'per_copy')", UserWarning,
                      stacklevel=2)
    elif config.vec_backend == "batched":
        from shields.vec import ShieldedVecEnv

        return ShieldedVecEnv(config.env_config(), config.n_envs, shield, seed=seed,
                              landing_window=landing_window(config), team=True)
    return AeroGroundVecEnv(partial(make_env, config), config.n_envs, seed=seed)
