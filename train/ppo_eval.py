"""Evaluation of a trained policy: one :func:`train.rollout.run_episode` per seed under the
shield, summed into an :class:`EvalSummary` (the final evaluation of :func:`train.ppo.train`)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

import aeroground_env
from aeroground_env.collisions import KINDS
from aeroground_env.config import EnvConfig
from agents.base import Policy
from shields import CBFShield, ShieldConfig
from train.rollout import EpisodeMetrics, run_episode


@dataclass(frozen=True)
class EvalSummary:
    """A policy run for one episode per seed through the shield (``run_episode``).

    landed of uavs (= episodes x N) UAVs docked; landed_per_episode; collisions (events) by kind
    over all episodes and collision_free_episodes; time_to_land mean over the landed UAVs, s after
    the signal (NaN if none); tracking_error the mean task tracking error, m (UGVs all episode,
    UAVs before the signal); intervention_mean the shield's mean correction, m/s.
    """

    n_pairs: int
    uav_model: str
    shield: bool
    landing_time: float
    max_cycles: int
    seeds: tuple[int, ...]
    landed: int
    uavs: int
    landed_per_episode: tuple[int, ...]
    collisions: dict[str, int]
    collision_free_episodes: int
    time_to_land: float
    tracking_error: float
    intervention_mean: float
    wall_seconds: float

    @property
    def landing_rate(self) -> float:
        return self.landed / max(self.uavs, 1)

    @property
    def collisions_total(self) -> int:
        return sum(self.collisions.values())

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["seeds"] = list(self.seeds)
        out["landed_per_episode"] = list(self.landed_per_episode)
        out["landing_rate"] = self.landing_rate
        out["collisions_total"] = self.collisions_total
        out["time_to_land"] = None if math.isnan(self.time_to_land) else self.time_to_land
        return out


def evaluate(policy: Policy, env_config: EnvConfig, seeds: Iterable[int],
             shield: bool = True) -> EvalSummary:
    """Run ``policy`` for one episode per seed in ``CBFShield(parallel_env(env_config))``."""
    seeds = tuple(seeds)
    env = CBFShield(aeroground_env.parallel_env(config=env_config), ShieldConfig(enabled=shield))
    t0 = time.perf_counter()
    episodes: list[EpisodeMetrics] = [run_episode(env, policy, seed) for seed in seeds]
    wall = time.perf_counter() - t0
    env.close()
    collisions = {k: sum(m.collisions[k] for m in episodes) for k in KINDS}
    times = [m.time_to_land for m in episodes if m.landed]
    weights = [m.landed for m in episodes if m.landed]
    return EvalSummary(
        n_pairs=env_config.n_pairs, uav_model=env_config.uav_model, shield=shield,
        landing_time=env_config.landing_time, max_cycles=env_config.max_cycles, seeds=seeds,
        landed=sum(m.landed for m in episodes), uavs=len(episodes) * env_config.n_pairs,
        landed_per_episode=tuple(m.landed for m in episodes), collisions=collisions,
        collision_free_episodes=sum(not any(m.collisions.values()) for m in episodes),
        time_to_land=float(np.average(times, weights=weights)) if times else float("nan"),
        tracking_error=float(np.mean([m.tracking_error for m in episodes])) if episodes else 0.0,
        intervention_mean=float(np.mean([m.intervention_mean for m in episodes]))
        if episodes else 0.0,
        wall_seconds=wall,
    )
