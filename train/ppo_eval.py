"""Evaluation of a trained policy: one :func:`train.rollout.run_episode` per seed under the
shield, pooled by :func:`train.metrics.summarize` into an :class:`EvalSummary` (the final
evaluation of :func:`train.ppo.train`; the figures have the names of every other report)."""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import aeroground_env
from aeroground_env.config import EnvConfig
from agents.base import Policy
from shields import CBFShield, ShieldConfig
from train.metrics import Summary, json_ready, summarize
from train.rollout import run_episode


@dataclass(frozen=True)
class EvalSummary:
    """A policy run for one episode per seed through the shield: the settings, the pooled
    :class:`train.metrics.Summary` (``summary``: every figure and count), landed_per_episode,
    collision_free_episodes and the wall time."""

    n_pairs: int
    uav_model: str
    shield: bool
    landing_time: float
    max_cycles: int
    seeds: tuple[int, ...]
    summary: Summary
    landed_per_episode: tuple[int, ...]
    collision_free_episodes: int
    wall_seconds: float

    def as_dict(self) -> dict[str, Any]:
        """The settings and every field of the summary, flat (JSON-friendly, NaN as None)."""
        return json_ready({
            "n_pairs": self.n_pairs, "uav_model": self.uav_model, "shield": self.shield,
            "landing_time": self.landing_time, "max_cycles": self.max_cycles,
            "seeds": list(self.seeds), "landed_per_episode": list(self.landed_per_episode),
            "collision_free_episodes": self.collision_free_episodes,
            "wall_seconds": self.wall_seconds, **self.summary.as_dict()})


def evaluate(policy: Policy, env_config: EnvConfig, seeds: Iterable[int],
             shield: bool = True) -> EvalSummary:
    """Run ``policy`` for one episode per seed in ``CBFShield(parallel_env(env_config))``."""
    seeds = tuple(seeds)
    if not seeds:
        raise ValueError("evaluate needs at least one seed")
    env = CBFShield(aeroground_env.parallel_env(config=env_config), ShieldConfig(enabled=shield))
    t0 = time.perf_counter()
    episodes = [run_episode(env, policy, seed) for seed in seeds]
    wall = time.perf_counter() - t0
    env.close()
    return EvalSummary(
        n_pairs=env_config.n_pairs, uav_model=env_config.uav_model, shield=shield,
        landing_time=env_config.landing_time, max_cycles=env_config.max_cycles, seeds=seeds,
        summary=summarize(episodes), landed_per_episode=tuple(m.landed for m in episodes),
        collision_free_episodes=sum(not any(m.collisions.values()) for m in episodes),
        wall_seconds=wall,
    )
