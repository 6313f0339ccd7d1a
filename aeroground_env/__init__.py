"""AeroGround: N UAV-UGV pairs in a walled room, as a PettingZoo parallel environment.

>>> import aeroground_env
>>> env = aeroground_env.parallel_env(n_pairs=3, uav_model="kinematic")
>>> observations, infos = env.reset(seed=0)

:func:`vector_env` (``aeroground_env.vector``, needs the ``rl`` extra; imported on first use) is
a stable-baselines3 ``VecEnv`` of env copies with one slot per (copy, agent).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pettingzoo.utils.conversions import parallel_to_aec

from aeroground_env.config import EnvConfig, QuadrotorParams, RewardWeights
from aeroground_env.env import AeroGroundEnv, NonFiniteStateError, StepTelemetry
from aeroground_env.state import WorldState

if TYPE_CHECKING:
    from aeroground_env.vector import AeroGroundVecEnv, vector_env

__all__ = [
    "AeroGroundEnv",
    "AeroGroundVecEnv",
    "EnvConfig",
    "NonFiniteStateError",
    "QuadrotorParams",
    "RewardWeights",
    "StepTelemetry",
    "WorldState",
    "env",
    "parallel_env",
    "raw_env",
    "vector_env",
]


def parallel_env(**kwargs: Any) -> AeroGroundEnv:
    """The parallel env. Keywords: ``config=EnvConfig(...)``, ``render_mode=`` and any EnvConfig
    field (applied on top of ``config``)."""
    return AeroGroundEnv(**kwargs)


raw_env = parallel_env


def env(**kwargs: Any):
    """The AEC version (``parallel_to_aec`` of :func:`parallel_env`)."""
    return parallel_to_aec(parallel_env(**kwargs))


def __getattr__(name: str) -> Any:
    """``vector_env`` and ``AeroGroundVecEnv`` on first use: they import stable-baselines3 (and
    torch), which ``import aeroground_env`` must not."""
    if name in ("vector_env", "AeroGroundVecEnv"):
        from aeroground_env import vector

        return getattr(vector, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
