"""AeroGround: N UAV-UGV pairs in a walled room, as a PettingZoo parallel environment.

>>> import aeroground_env
>>> env = aeroground_env.parallel_env(n_pairs=3, uav_model="kinematic")
>>> observations, infos = env.reset(seed=0)
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec

from aeroground_env.config import EnvConfig, QuadrotorParams, RewardWeights
from aeroground_env.env import AeroGroundEnv, NonFiniteStateError, StepTelemetry
from aeroground_env.state import WorldState

__all__ = [
    "AeroGroundEnv",
    "EnvConfig",
    "NonFiniteStateError",
    "QuadrotorParams",
    "RewardWeights",
    "StepTelemetry",
    "WorldState",
    "env",
    "parallel_env",
    "raw_env",
]


def parallel_env(**kwargs: Any) -> AeroGroundEnv:
    """The parallel env. Keywords: ``config=EnvConfig(...)``, ``render_mode=`` and any EnvConfig
    field (applied on top of ``config``)."""
    return AeroGroundEnv(**kwargs)


raw_env = parallel_env


def env(**kwargs: Any):
    """The AEC version (``parallel_to_aec`` of :func:`parallel_env`)."""
    return parallel_to_aec(parallel_env(**kwargs))
