"""The behaviour-cloning warm start (train.pretrain) and the landing-rate curve of a run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from agents.nominal import NominalGains
from shields.vec import ShieldedVecEnv
from train.ppo import train
from train.ppo_config import TrainConfig
from train.pretrain import clone, demonstrations


def _model(config: TrainConfig):
    raw = ShieldedVecEnv(config.env_config(), config.n_envs, config.shield_config(), seed=0)
    venv = VecNormalize(raw, norm_obs=True, norm_reward=False)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32, 32]})
    return venv, model


def _actor_mse(model, venv, raw: np.ndarray, target: np.ndarray) -> float:
    import torch

    with torch.no_grad():
        obs = torch.as_tensor(venv.normalize_obs(raw), dtype=torch.float32)
        mean = model.policy.get_distribution(obs).distribution.mean.numpy()
    return float(np.mean((mean - target) ** 2))


def test_warm_start_fits_the_actor_to_the_nominal_controller() -> None:
    config = TrainConfig(pairs=2, n_envs=3, max_cycles=60, landing_time=1.0)
    venv, model = _model(config)
    raw, target = demonstrations(venv, config.env_config(), 40)
    assert raw.shape == (len(target), venv.observation_space.shape[0]) and target.shape[1] == 3
    assert len(target) <= 40 * venv.num_envs and np.all(np.abs(target) <= 1.0)
    before = _actor_mse(model, venv, raw, target)
    value_before = {k: v.clone() for k, v in model.policy.state_dict().items()
                    if k.startswith("value_net") or k == "log_std"}
    report = clone(model, venv, config.env_config(), steps=40, epochs=60, batch_size=256)
    assert report.steps == 40 and report.epochs == 60 and report.samples > 0
    after = _actor_mse(model, venv, raw, target)
    assert after < 0.3 * before and report.mse < 0.3 * before
    for key, value in value_before.items():  # the critic and the noise are PPO's to learn
        assert value.equal(model.policy.state_dict()[key]), key


def test_the_warm_start_imitates_the_controller_of_the_gains_it_is_given() -> None:
    config = TrainConfig(pairs=2, n_envs=2, max_cycles=40, landing_time=0.5)
    venv, _ = _model(config)
    _, base = demonstrations(venv, config.env_config(), 30)
    _, other = demonstrations(venv, config.env_config(), 30, NominalGains(k_land_z=3.0))
    # the same rollout until a landing UAV's action differs (the vertical gain), then apart
    assert base.shape[1] == other.shape[1] == 3 and not np.array_equal(base[:len(other)],
                                                                       other[:len(base)])
    with pytest.raises(ValueError, match=r"pretrain_gains must be NAME=VALUE items.*k_land_z"):
        dataclasses.replace(config, pretrain_gains="k_land_z=-1")
    with pytest.raises(ValueError, match="pretrain_gains must be NAME=VALUE items"):
        dataclasses.replace(config, pretrain_gains=0.4)


def test_training_with_a_warm_start_records_it_and_writes_the_curve(tmp_path) -> None:
    config = TrainConfig(pairs=2, timesteps=600, n_envs=2, n_steps=50, batch_size=100,
                         n_epochs=1, pretrain_steps=10, pretrain_epochs=2, max_cycles=40,
                         eval_episodes=0, checkpoint_every=0, progress_bar=False,
                         tensorboard=False, out=str(tmp_path / "run"))
    result = train(config)
    assert result.pretrain is not None and result.pretrain["steps"] == 10
    assert result.as_dict()["pretrain"]["samples"] > 0
    rows = np.genfromtxt(tmp_path / "run" / "curve.csv", delimiter=",", names=True)
    assert list(rows["timesteps"]) == [400, 800]  # one row per rollout of 50 x 2 x 4 slots
    assert np.all(np.diff(rows["wall_s"]) > 0) and (tmp_path / "run" / "curve.png").exists()
    with pytest.raises(ValueError, match="pretrain_steps must be an integer >= 0"):
        dataclasses.replace(config, pretrain_steps=-1)
