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
    """Agent names and the (n, D) float64 matrix of their observations (one conversion of the
    whole dict: a tenth of converting each agent's vector and stacking them at N = 1000). An
    observation that is not numeric or not of the first one's shape raises ``ValueError``
    naming its agent."""
    names = list(observations)
    if not names:
        return names, np.zeros((0, 0))
    values = list(observations.values())
    try:
        return names, np.array(values, dtype=float)
    except (TypeError, ValueError):
        pass
    first = np.shape(values[0])
    for name, value in zip(names, values, strict=True):  # find the culprit
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as err:
            raise ValueError(f"observation of {name!r} is not numeric") from err
        if arr.shape != first:
            raise ValueError(f"observation of {name!r} has shape {arr.shape}, the first agent's "
                             f"({names[0]!r}) {first}")
    raise AssertionError("unreachable: every observation converts and has the first's shape")


def split_actions(names: list[str], obs: Array, actions: Array) -> dict[str, Array]:
    """Per-agent float32 actions from an (n, 3) matrix: UAVs (``is_uav``, slot 0) keep 3
    components, UGVs the first 2. Each agent's action is its row of one new float32 copy of
    ``actions`` (the agents' arrays share it, never the policy's matrix)."""
    rows = np.array(actions, dtype=np.float32)
    uav = (obs[:, LAYOUT.is_uav] > 0.5).tolist()
    return {name: row[:UAV_DIM] if is_uav else row[:UGV_DIM]
            for name, row, is_uav in zip(names, rows, uav, strict=True)}
