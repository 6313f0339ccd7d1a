"""The one policy interface: ``actions = policy.act(observations)``.

Every policy (nominal controller, learned PPO, random, adversarial) maps the env's observation dict
(agent -> float32 vector, see :mod:`aeroground_env.observations`) to an action dict (agent ->
normalized velocity command in [-1, 1]) for the agents present in the dict. Policies work on the
stacked matrix so that they are vectorized over agents.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np

from aeroground_env.observations import LAYOUT

Array = np.ndarray

UAV_DIM, UGV_DIM = 3, 2


@runtime_checkable
class Policy(Protocol):
    """Anything with ``act(observations) -> actions`` and ``reset(seed)``."""

    def act(self, observations: Mapping[str, Array]) -> dict[str, Array]: ...

    def reset(self, seed: int | None = None) -> None: ...


class MatrixPolicy:
    """Base of the vectorized policies: ``act`` stacks the observations, calls
    :meth:`act_matrix` once for all agents and hands each agent its slice."""

    def reset(self, seed: int | None = None) -> None:
        """Stateless by default: nothing to reset."""

    def act(self, observations: Mapping[str, Array]) -> dict[str, Array]:
        names, obs = stack_observations(observations)
        if not names:
            return {}
        return split_actions(names, obs, self.act_matrix(obs))

    def act_matrix(self, obs: Array) -> Array:
        """Normalized actions (n, 3) for stacked observations (n, D); UGV rows use 2 columns."""
        raise NotImplementedError


def stack_observations(observations: Mapping[str, Array]) -> tuple[list[str], Array]:
    """Agent names and the (n, D) float64 matrix of their observations."""
    names = list(observations)
    if not names:
        return names, np.zeros((0, 0))
    return names, np.stack([np.asarray(observations[a], dtype=float) for a in names])


def split_actions(names: list[str], obs: Array, actions: Array) -> dict[str, Array]:
    """Per-agent float32 actions from an (n, 3) matrix: UAVs (``is_uav`` slot 1) keep 3
    components, UGVs the first 2."""
    out = {}
    for name, row, is_uav in zip(names, actions, obs[:, LAYOUT.is_uav] > 0.5, strict=True):
        out[name] = row[: UAV_DIM if is_uav else UGV_DIM].astype(np.float32)
    return out
