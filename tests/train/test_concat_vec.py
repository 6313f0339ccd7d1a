"""Training on several crowd sizes at once (``aeroground train --more-pairs``): the vector env of
one part per N (``train.concat_vec.ConcatVecEnv``) steps each part as it would step alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv

from train.concat_vec import ConcatVecEnv
from train.ppo import TrainConfig, training_vec_env

CONFIG = TrainConfig(pairs=2, more_pairs=(3,), n_envs=2, max_cycles=25, landing_time=0.4,
                     landing_time_jitter=0.2)


def _step_all(venv, steps: int, seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    out = [(venv.reset(),)]
    for _ in range(steps):
        actions = rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32)
        obs, rewards, dones, _ = venv.step(actions)
        out.append((actions, obs, rewards, dones))
    return out


def test_each_part_steps_as_it_would_alone() -> None:
    """Slots of N = 2 then N = 3, seeded past the first part's copies; the same actions give
    each part's observations, rewards and dones bit for bit (25 steps: episodes end and
    restart)."""
    mixed = training_vec_env(CONFIG, seed=7)
    assert isinstance(mixed, ConcatVecEnv)
    assert mixed.offsets == [0, 2 * 4, 2 * 4 + 2 * 6]
    alone = [training_vec_env(dataclasses.replace(CONFIG, pairs=n, more_pairs=()), seed=s)
             for n, s in ((2, 7), (3, 9))]
    record = _step_all(mixed, 30)
    np.testing.assert_array_equal(record[0][0][:8], alone[0].reset())
    np.testing.assert_array_equal(record[0][0][8:], alone[1].reset())
    assert any(d.any() for *_, d in record[1:]), "no episode ended: the test checks no restart"
    for actions, obs, rewards, dones in record[1:]:
        for part, (a, b) in zip(alone, ((0, 8), (8, 20)), strict=True):
            o, r, d, _ = part.step(actions[a:b])
            np.testing.assert_array_equal(obs[a:b], o)
            np.testing.assert_array_equal(rewards[a:b], r)
            np.testing.assert_array_equal(dones[a:b], d)


def test_seeds_attributes_and_spaces() -> None:
    mixed = training_vec_env(CONFIG, seed=0)
    seeds = mixed.seed(100)
    assert sorted(set(seeds)) == [100, 101, 102, 103]  # 2 copies of each N, one seed each
    assert [c.n_pairs for c in mixed.get_attr("config", [0, 8, -1])] == [2, 3, 3]
    # the observation box holds both rooms' (the larger room's bound is wider)
    high = max(p.observation_space.high.max() for p in mixed.parts)
    assert mixed.observation_space.high.max() == high


def test_parts_that_do_not_match_are_refused() -> None:
    import gymnasium

    class _Env(gymnasium.Env):
        def __init__(self, dim: int) -> None:
            self.observation_space = gymnasium.spaces.Box(-1, 1, (dim,), np.float32)
            self.action_space = gymnasium.spaces.Box(-1, 1, (3,), np.float32)

    with pytest.raises(ValueError, match="part 1 observes"):
        ConcatVecEnv([DummyVecEnv([lambda: _Env(4)]), DummyVecEnv([lambda: _Env(5)])])
    with pytest.raises(ValueError, match="at least one"):
        ConcatVecEnv([])


def test_other_engines_refuse_more_pairs(capsys) -> None:
    from train.cli import main

    assert main(["train", "--engine", "rllib", "--more-pairs", "10"]) == 2
    assert "--more-pairs trains one SB3 policy" in capsys.readouterr().err
