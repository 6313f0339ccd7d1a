"""Per-agent shaped rewards (pure, vectorized over all 2N agents in ``possible_agents`` order).

| agent | before the landing signal      | after the landing signal                          |
|-------|--------------------------------|---------------------------------------------------|
| UAV   | -track * tracking error        | -approach * distance to its landing point, and     |
|       |                                | +landing_bonus once, on the step it docks          |
| UGV   | -track * tracking error        | -track * tracking error (it keeps doing its task)  |

Every agent also gets ``-collision_penalty`` per body it overlaps on the step (walls included).
Tracking error is the distance from the agent's controlled point to its setpoint (a UAV's
setpoint after the signal is its landing point gamma above its moving platform).

Behind a ``shields.CBFShield`` with ``ShieldConfig.intervention_penalty`` lambda > 0 every agent
also gets ``-lambda * |u_safe - u_nominal|^2`` (m/s), :func:`intervention_penalty`: the wrapper
subtracts it from the env's rewards and shapes nothing else.
"""

from __future__ import annotations

import numpy as np

from aeroground_env.config import RewardWeights

Array = np.ndarray


def compute_rewards(
    weights: RewardWeights,
    tracking_error: Array,
    is_uav: Array,
    landing_signal: bool | Array,
    just_docked: Array,
    collisions: Array,
) -> Array:
    """Rewards (2N,) from tracking_error (2N,), is_uav (2N,) bool, landing_signal (one value, or
    (2N,) per agent in a batched world), just_docked (2N,) bool (only UAV rows can be True) and
    collisions (2N,) the number of bodies each agent overlaps."""
    if isinstance(landing_signal, np.ndarray):
        uav_weight = np.where(landing_signal, weights.approach, weights.track)
    else:
        uav_weight = weights.approach if landing_signal else weights.track
    weight = np.where(is_uav, uav_weight, weights.track)
    return (
        -weight * tracking_error
        + weights.landing_bonus * just_docked
        - weights.collision_penalty * collisions
    )


def intervention_penalty(weight: float, intervention: Array) -> Array:
    """The shield's reward term (2N,) >= 0, to subtract: ``weight * intervention**2`` from
    intervention (2N,) = abs(u_safe - u_nominal) in m/s. ``float_power`` is libm's pow, as
    Python's ``x ** 2`` (``np.square`` rounds differently in the last bit)."""
    return weight * np.float_power(intervention, 2)
