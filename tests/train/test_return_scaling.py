"""train.return_scaling: the same scaled rewards as SB3's VecNormalize(norm_reward=True) on the
same stream of rewards and dones (what the SB3 path trains on), and its errors."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from train.return_scaling import ReturnScaler


class _Replay(VecEnv):
    """A VecEnv that replays given rewards and dones (observations zero)."""

    def __init__(self, rewards: np.ndarray, dones: np.ndarray) -> None:
        self.rewards, self.dones, self.t = rewards, dones, 0
        space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        super().__init__(rewards.shape[1], space, space)

    def reset(self) -> np.ndarray:
        return np.zeros((self.num_envs, 1), dtype=np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        pass

    def step_wait(self) -> Any:
        t, self.t = self.t, self.t + 1
        return (self.reset(), self.rewards[t], self.dones[t],
                [{} for _ in range(self.num_envs)])

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [None] * self.num_envs

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        pass

    def env_method(self, method_name: str, *args: Any, indices: Any = None,
                   **kwargs: Any) -> list[Any]:
        return [None] * self.num_envs

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs


def test_the_same_rewards_as_vecnormalize() -> None:
    rng = np.random.default_rng(0)
    steps, slots = 300, 6
    rewards = rng.normal(-3.0, 2.0, (steps, slots)) + 30.0 * (rng.random((steps, slots)) < 0.01)
    dones = rng.random((steps, slots)) < 0.02
    sb3 = VecNormalize(_Replay(rewards.astype(np.float32), dones), norm_obs=False,
                       norm_reward=True, gamma=0.97)
    sb3.reset()
    ours = ReturnScaler(0.97)
    for t in range(steps):
        sb3.step_async(np.zeros((slots, 1)))
        expected = sb3.step_wait()[1]
        got = ours(rewards[t].astype(np.float32), dones[t])
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7)
    assert ours.stats.var == pytest.approx(sb3.ret_rms.var, rel=1e-9)


def test_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        ReturnScaler(0.0)
    scaler = ReturnScaler(0.99)
    scaler(np.zeros((2, 3)), np.zeros((2, 3), dtype=bool))
    with pytest.raises(ValueError, match=r"rewards of shape \(4,\), the stream's is \(2, 3\)"):
        scaler(np.zeros(4), np.zeros(4, dtype=bool))
