"""Reward scaling by the running standard deviation of the discounted return, the way SB3's
``VecNormalize(norm_reward=True)`` scales the SB3 path's rewards (``TrainConfig.normalize_reward``),
for the engines that have none of their own (:mod:`train.benchmarl_engine`).

Per slot (agent of a copy): ``R <- gamma R + r``; one running variance over every slot's R
(SB3's ``RunningMeanStd``); the reward becomes ``clip(r / sqrt(var + eps), -10, 10)``; R is
zeroed where the slot is done. The optimal policy is unchanged (a positive scale), the critic's
targets stay near unit size whatever the reward weights and N (tests: the same values as
VecNormalize on the same stream).
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd

__all__ = ["ReturnScaler"]

Array = np.ndarray


class ReturnScaler:
    """The running return scale of a stream of rewards of fixed shape (the slots).

    Parameters
    ----------
    gamma : the discount of the returns (the learner's).
    clip : scaled rewards are clipped to [-clip, clip] (SB3's ``clip_reward``).
    epsilon : added to the variance (SB3's).
    """

    def __init__(self, gamma: float, clip: float = 10.0, epsilon: float = 1e-8) -> None:
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        self.gamma, self.clip, self.epsilon = gamma, clip, epsilon
        self.stats = RunningMeanStd(shape=())
        self._returns: Array | None = None

    def __call__(self, rewards: Array, dones: Array) -> Array:
        """Scale one step's ``rewards`` (any shape, every step the same) and update the
        statistics; ``dones`` (same shape) ends the slots' returns after this step."""
        rewards = np.asarray(rewards, dtype=np.float64)
        if self._returns is None:
            self._returns = np.zeros_like(rewards)
        if self._returns.shape != rewards.shape:
            raise ValueError(f"rewards of shape {rewards.shape}, the stream's is "
                             f"{self._returns.shape}")
        self._returns = self._returns * self.gamma + rewards
        self.stats.update(self._returns.reshape(-1))
        scaled = np.clip(rewards / np.sqrt(self.stats.var + self.epsilon), -self.clip, self.clip)
        self._returns[np.asarray(dones, dtype=bool)] = 0.0
        return scaled
