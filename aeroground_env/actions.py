"""Action checking and stacking, shared by the env and every wrapper that edits actions.

Actions are normalized commanded velocities in [-1, 1] per axis: a UAV's 3-D velocity divided by
``v_max``, a UGV's 2-D NID offset-point velocity divided by ``v_ugv_max``. Values outside [-1, 1]
are clipped (and flagged); anything else that is wrong raises ``ValueError`` naming the agent.
Actions for agents that already finished this episode (docked or done) are ignored, so that the
usual loop ``env.step(policy.act(observations))`` works on the step after an agent leaves.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroground_env.rowwise import row_any

Array = np.ndarray


@dataclass(frozen=True)
class ActionBatch:
    """Actions stacked in ``possible_agents`` order.

    uav (N, 3) and ugv (N, 2) normalized actions after clipping (rows of agents without an
    action are 0); given (2N,) bool which agents acted; clipped (2N,) bool which were clipped.
    """

    uav: Array
    ugv: Array
    given: Array
    clipped: Array


def agent_names(n_pairs: int) -> list[str]:
    """``possible_agents``: uav_0..uav_{N-1}, then ugv_0..ugv_{N-1}."""
    return [f"uav_{i}" for i in range(n_pairs)] + [f"ugv_{i}" for i in range(n_pairs)]


def stack_actions(
    actions: Mapping[str, Any],
    live: Sequence[str],
    index: Mapping[str, int],
    n_pairs: int,
    live_rows: Array | None = None,
) -> ActionBatch:
    """Check and stack a parallel-env action dict.

    Parameters
    ----------
    actions : agent name -> array-like action.
    live : the agents that must act this step (``env.agents``).
    index : agent name -> row in ``possible_agents``.
    live_rows : ``[index[a] for a in live]`` (len(live),) if the caller knows it
        (``env.agent_rows``): spares the lookups of a dict whose keys are ``live`` in order.
    """
    if not isinstance(actions, Mapping):
        raise ValueError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
    names = list(actions)
    groups = _live_groups(names, index, n_pairs, live_rows) if names == list(live) else None
    if groups is None:
        groups = _checked_groups(actions, live, index, n_pairs)
    raw = np.zeros((2 * n_pairs, 3))
    given = np.zeros(2 * n_pairs, dtype=bool)
    for rows, group, dim in groups:
        raw[rows, :dim] = _stack_checked([actions[a] for a in group], group, dim)
        given[rows] = True
    clipped = row_any(np.abs(raw) > 1.0)
    raw = np.clip(raw, -1.0, 1.0)
    return ActionBatch(raw[:n_pairs], raw[n_pairs:, :2], given, clipped)


Group = tuple[Array, list[str], int]
"""(rows (k,), names, width) of the acting agents of one kind."""


def _checked_groups(actions: Mapping[str, Any], live: Sequence[str], index: Mapping[str, int],
                    n_pairs: int) -> list[Group]:
    """The UAVs' and the UGVs' groups of any action dict: unknown agents and live agents
    without an action raise ``ValueError``; actions of agents not live are ignored."""
    live_set = set(live)
    for name in actions:
        if name not in index:
            raise ValueError(f"unknown agent {name!r} in actions; agents are {list(index)[:4]}...")
    missing = [name for name in live if name not in actions]
    if missing:
        raise ValueError(f"missing actions for active agents: {missing[:8]}")
    groups = []
    for is_uav, dim in ((True, 3), (False, 2)):
        names = [a for a in actions if a in live_set and (index[a] < n_pairs) == is_uav]
        if names:
            rows = np.fromiter((index[a] for a in names), dtype=np.intp, count=len(names))
            groups.append((rows, names, dim))
    return groups


def _live_groups(names: list[str], index: Mapping[str, int], n_pairs: int,
                 live_rows: Array | None) -> list[Group] | None:
    """The groups of a dict whose keys are the live agents in their order (``names``): every
    name is known and none is missing. None unless its UAVs come first (``possible_agents``
    order), which the general path then sorts out."""
    if live_rows is not None and len(live_rows) == len(names):
        rows = live_rows
    else:
        rows = np.fromiter(map(index.__getitem__, names), dtype=np.intp, count=len(names))
    uav = rows < n_pairs
    k = int(np.count_nonzero(uav))
    if not uav[:k].all():  # then the rest are all UGVs
        return None
    return [(rows[part], names[part], dim)
            for part, dim in ((slice(0, k), 3), (slice(k, len(rows)), 2))
            if part.stop > part.start]


def _stack_checked(values: list[Any], names: list[str], dim: int) -> Array:
    """(k, dim) float array of the agents' actions; a ValueError naming the first bad agent."""
    stacked = _stack_fast(values, dim)
    if stacked is None:
        try:
            stacked = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            stacked = None
    if stacked is None or stacked.shape != (len(values), dim):
        for name, value in zip(names, values, strict=True):  # find the culprit
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError) as err:
                raise ValueError(f"action of {name!r} is not numeric: {value!r}") from err
            if arr.shape != (dim,):
                raise ValueError(f"action of {name!r} must have shape ({dim},), got {arr.shape}")
        raise AssertionError("unreachable: every action has the right shape")
    if not np.isfinite(stacked).all():
        k = int(np.argmax(~np.isfinite(stacked).all(axis=1)))
        raise ValueError(f"action of {names[k]!r} is not finite: {stacked[k]}")
    return stacked


def _stack_fast(values: list[Any], dim: int) -> Array | None:
    """The actions (k, dim) as ``np.asarray(values, dtype=float)`` gives them, by one
    concatenation (a third of its time for 1000 arrays); None where that is not sure to give
    the same (a value that is not a flat sequence of ``dim`` real numbers)."""
    try:
        if set(map(len, values)) != {dim}:
            return None
        flat = np.concatenate(values)
    except (TypeError, ValueError):
        return None
    if flat.ndim != 1 or flat.dtype.kind not in "biuf":
        return None
    return flat.astype(float).reshape(len(values), dim)


def array_actions(uav: Array, ugv: Array, given: Array, names: Sequence[str]) -> ActionBatch:
    """Check and clip actions given as arrays: uav (P, 3), ugv (P, 2) normalized commands,
    given (2P,) bool the agents that act (the other rows are ignored), names (2P,) the agents'
    names for the errors. A non-finite row of an acting agent raises ``ValueError`` naming it;
    entries outside [-1, 1] are clipped and flagged (``clipped``)."""
    p = len(given) // 2
    uav, ugv = np.asarray(uav, dtype=float), np.asarray(ugv, dtype=float)
    if uav.shape != (p, 3) or ugv.shape != (p, 2):
        raise ValueError(f"step_arrays needs uav ({p}, 3) and ugv ({p}, 2), got "
                         f"{uav.shape} and {ugv.shape}")
    raw = np.zeros((2 * p, 3))
    raw[:p], raw[p:, :2] = uav, ugv
    raw[~given] = 0.0
    bad = ~np.isfinite(raw).all(axis=1)
    if bad.any():
        name = names[int(np.argmax(bad))]
        raise ValueError(f"action of {name!r} is not finite: {raw[bad][0]}")
    clipped = np.any(np.abs(raw) > 1.0, axis=1)
    raw = np.clip(raw, -1.0, 1.0)
    return ActionBatch(raw[:p], raw[p:, :2], given, clipped)
