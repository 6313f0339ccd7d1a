"""Shielded PPO training: SuperSuit fixes, telemetry, a training smoke run, its checkpoints.

The checkpoint tests that need no training run (the shipped policy, load errors, layouts) are in
``tests/agents/test_checkpoints.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("supersuit")

import aeroground_env
from agents import AdversarialPolicy, NominalPolicy, PPOPolicy
from shields import CBFShield, ShieldConfig
from train.ppo import (
    EPISODE_KEY,
    STEP_KEY,
    TrainConfig,
    TrainingStats,
    add_arguments,
    command_line,
    config_from_args,
    make_env,
    train,
    training_vec_env,
)
from train.rollout import run_episode
from train.vec import BlackDeath, PadActions, make_vec_env

SMOKE = TrainConfig(pairs=2, timesteps=400, n_envs=2, n_steps=32, batch_size=64, n_epochs=2,
                    max_cycles=30, landing_time=0.5, landing_time_jitter=0.25,
                    checkpoint_every=128, eval_episodes=1, progress_bar=False)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory):
    """One in-process training run of a few hundred timesteps with the shield on."""
    out = tmp_path_factory.mktemp("ppo")
    return train(dataclasses.replace(SMOKE, out=str(out)))


def _observations(n_pairs: int = 2, seed: int = 3, **overrides):
    env = CBFShield(aeroground_env.parallel_env(n_pairs=n_pairs, **overrides))
    obs, _ = env.reset(seed=seed)
    return env, obs


# ---- training ------------------------------------------------------------------------------------
def test_smoke_training_with_the_shield_trains_logs_and_checkpoints(trained) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    assert trained.timesteps >= SMOKE.timesteps
    assert trained.env_steps * 2 * SMOKE.pairs == trained.timesteps
    assert trained.episodes >= 1
    assert trained.collisions_total == 0  # shielded exploration
    assert set(trained.collisions) == {"AA", "AG", "GG", "wall"}
    assert Path(trained.model_path).is_file()
    assert len(trained.checkpoints) >= 2 and all(Path(p).is_file() for p in trained.checkpoints)
    saved = json.loads((Path(trained.config.out) / "train_result.json").read_text())
    assert saved == json.loads(json.dumps(trained.as_dict()))
    assert trained.evaluation is not None and trained.evaluation.summary.uavs == SMOKE.pairs

    events = list(Path(trained.tensorboard_dir).rglob("events.out.tfevents.*"))
    assert events
    accumulator = EventAccumulator(str(events[0]))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    assert {"aeroground/collisions/total", "aeroground/episode/return",
            "aeroground/episode/landing_rate", "aeroground/shield/intervened_share",
            "aeroground/shield/active_rows_mean"} <= tags


@pytest.mark.slow
def test_the_default_recipe_explores_without_contacts_where_it_collides_unshielded(
        tmp_path) -> None:
    """The first rollouts of ``aeroground train``'s defaults (the from-scratch recipe, 64
    copies of N = 3), shield on and off, same seed, into the first episodes' second half (where
    the untrained policy's drift reaches walls and other bodies): the shield explores with no
    contact, counted from the env's geometry (``new_contacts``), where the same policy's
    exploration collides (18 events in these 10 rollouts, about 1 000 in the run's 6M steps)."""
    defaults = TrainConfig()
    assert (defaults.shield, defaults.pretrain_steps, defaults.pairs) == (True, 0, 3)
    rollout = defaults.n_envs * 2 * defaults.pairs * defaults.n_steps
    totals = {}
    for shield in (True, False):
        run = dataclasses.replace(defaults, shield=shield, timesteps=10 * rollout,
                                  checkpoint_every=0, eval_episodes=0, tensorboard=False,
                                  progress_bar=False, out=str(tmp_path / str(shield)))
        totals[shield] = train(run).collisions_total
    assert totals[True] == 0
    assert totals[False] >= 10


def test_training_without_tensorboard_leaves_no_sb3_folder(tmp_path, monkeypatch) -> None:
    import tempfile

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3's default logger would write
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    result = train(dataclasses.replace(SMOKE, out=str(tmp_path / "out"), timesteps=64,
                                       checkpoint_every=0, eval_episodes=0, tensorboard=False))
    assert result.timesteps >= 64 and result.tensorboard_dir is None
    assert [p.name for p in scratch.iterdir() if p.name.startswith("SB3-")] == []


@pytest.mark.parametrize("shield", [
    pytest.param({"intervention_penalty": 0.1}, id="shield-on-penalty"),
    pytest.param({"shield": False}, id="shield-off"),
])
def test_batched_and_per_copy_vector_envs_train_the_same_policy(shield, tmp_path) -> None:
    """The default batched world and one make_env object per copy give the same run: the same
    weights and observation statistics to the bit, the same training totals and episodes
    (returns included: the batched env sums a step's rewards in slot order, as TeamTelemetry)."""
    from aeroground_env.vector import AeroGroundVecEnv
    from shields.vec import ShieldedVecEnv
    from train.resume import read_state

    config = dataclasses.replace(SMOKE, **shield, timesteps=512, seed=3, checkpoint_every=0,
                                 eval_episodes=0, tensorboard=False)
    assert config.vec_backend == "batched"
    runs = {}
    for backend, kind in (("batched", ShieldedVecEnv), ("per_copy", AeroGroundVecEnv)):
        run = dataclasses.replace(config, vec_backend=backend, out=str(tmp_path / backend))
        assert isinstance(training_vec_env(run, seed=0), kind)
        result = train(run)
        runs[backend] = (result, PPOPolicy.load(result.model_path),
                         read_state(run.out, "sb3").progress["stats"])
    (batched, policy, stats), (per_copy, reference, expected) = runs["batched"], runs["per_copy"]
    weights, ref_weights = policy.model.policy.state_dict(), reference.model.policy.state_dict()
    assert weights.keys() == ref_weights.keys()
    for name, value in weights.items():
        assert value.equal(ref_weights[name]), name
    np.testing.assert_array_equal(policy.scaling.mean, reference.scaling.mean)
    np.testing.assert_array_equal(policy.scaling.var, reference.scaling.var)
    assert batched.timesteps == per_copy.timesteps >= config.timesteps
    assert (batched.env_steps, batched.episodes, batched.collisions) == (
        per_copy.env_steps, per_copy.episodes, per_copy.collisions)
    assert batched.episodes >= 2
    assert stats == expected


def test_a_lossy_shield_link_trains_on_one_env_object_per_copy(monkeypatch) -> None:
    from aeroground_env.vector import AeroGroundVecEnv
    from shields.link import LinkConfig
    from shields.vec import ShieldedVecEnv

    lossy = ShieldConfig(link=LinkConfig(loss=0.1))
    monkeypatch.setattr(TrainConfig, "shield_config", lambda self: lossy)
    with pytest.warns(UserWarning, match="ideal shield link"):
        venv = training_vec_env(SMOKE, seed=0)
    assert isinstance(venv, AeroGroundVecEnv) and not isinstance(venv, ShieldedVecEnv)
    assert all(telemetry.shield.link is not None for telemetry in venv.get_attr("env"))
    assert venv.reset().shape[0] == venv.num_envs


def test_train_result_summary_names_the_model_and_the_evaluation(trained) -> None:
    text = trained.summary()
    assert trained.model_path in text and "landing rate" in text
    e = trained.evaluation.summary
    assert f"{e.landed}/{e.uavs} UAVs landed" in text


def test_train_without_the_rl_extra_is_a_one_line_error(monkeypatch, capsys) -> None:
    import importlib.util

    from train import cli

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "stable_baselines3" else real(name, *a))
    assert cli.main(["train", "--timesteps", "64", "--out", "unused"]) == 2
    err = capsys.readouterr().err
    assert "needs the 'rl' extra" in err and "stable_baselines3" in err


def test_ppo_policy_save_load_round_trip_gives_identical_actions(trained, tmp_path) -> None:
    env, obs = _observations()
    policy = PPOPolicy.load(trained.model_path, env=env)
    actions = policy.act(obs)
    assert set(actions) == set(obs)
    assert actions["uav_0"].shape == (3,) and actions["ugv_0"].shape == (2,)
    assert all(np.all(np.abs(a) <= 1.0) for a in actions.values())

    copy = policy.save(tmp_path / "copy")
    assert copy.suffix == ".zip"
    again = PPOPolicy.load(copy)
    for name, action in again.act(obs).items():
        np.testing.assert_array_equal(action, actions[name])
    np.testing.assert_array_equal(again.scaling.mean, policy.scaling.mean)
    assert again.metadata["command"] == command_line(trained.config)
    # the normalization really is applied (VecNormalize statistics travelled with the model)
    assert not np.allclose(policy.scaling.var, 1.0)


def test_ppo_policy_runs_in_the_evaluation_loop(trained) -> None:
    env = CBFShield(aeroground_env.parallel_env(n_pairs=3, max_cycles=20))
    metrics = run_episode(env, PPOPolicy.load(trained.model_path), seed=0)
    assert metrics.steps == 20 and metrics.n_pairs == 3


# ---- the vector-env pipeline (SuperSuit 3.11 fixes) ----------------------------------------------
def test_pad_actions_gives_every_agent_the_uav_box_and_slices_for_ugvs() -> None:
    env = PadActions(aeroground_env.parallel_env(n_pairs=2))
    padded = env.action_space("uav_0")
    assert padded.shape == (3,)
    assert all(env.action_space(a) is padded for a in env.possible_agents)
    env.reset(seed=0)  # the env itself rejects a 3-vector for a UGV: PadActions slices it
    _, _, _, _, infos = env.step({a: np.full(3, 0.5, np.float32) for a in env.agents})
    assert not any(info["clipped"] for info in infos.values())


def test_black_death_keeps_docked_agents_until_the_real_last_step() -> None:
    inner = CBFShield(aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic",
                                                  landing_time=0.0, max_cycles=400))
    env = BlackDeath(inner)
    policy = NominalPolicy(inner)
    obs, _ = env.reset(seed=1)
    steps, dead_seen = 0, False
    while env.agents:
        dead = [a for a in env.possible_agents if a not in inner.agents]
        live = {a: obs[a] for a in inner.agents}
        obs, rewards, terms, truncs, infos = env.step(
            policy.act(live) | {a: np.zeros(3, np.float32) for a in dead})
        steps += 1
        assert set(obs) == set(env.possible_agents)
        for a in dead:  # docked before this step: blacked out
            dead_seen = True
            assert not obs[a].any() and rewards[a] == 0.0 and infos[a].keys() <= {"final_info"}
        if inner.agents:  # the episode goes on: nobody is done yet
            assert not any(terms.values()) and not any(truncs.values())
        else:  # the real last step: everyone done, all landed so terminated, final infos kept
            assert all(terms.values()) and not any(truncs.values())
            assert all("final_info" in infos[a] for a in env.possible_agents)
            assert not any("TimeLimit.truncated" in info for info in infos.values())
    assert dead_seen and steps < 400 and inner.unwrapped.world_state().landed.all()


def test_time_limit_is_a_truncation_on_the_last_real_step_with_final_infos() -> None:
    config = dataclasses.replace(SMOKE, max_cycles=12, landing_time=100.0)
    venv = make_vec_env(lambda: make_env(config), n_copies=2, seed=5)
    obs = venv.reset()
    assert obs.shape == (2 * 2 * config.pairs, 63)
    assert not np.allclose(obs[0], obs[2 * config.pairs])  # copies seeded differently
    zeros = np.zeros((venv.num_envs, 3), np.float32)
    for step in range(1, config.max_cycles + 1):
        _, _, dones, infos = venv.step(zeros)
        assert dones.all() == (step == config.max_cycles)
        assert dones.any() == dones.all()
    assert all(info["TimeLimit.truncated"] and "terminal_observation" in info for info in infos)
    finals = [info["final_info"] for info in infos]
    assert all(set(f) == {STEP_KEY, EPISODE_KEY, "TimeLimit.truncated"} for f in finals)
    assert all(STEP_KEY in f and EPISODE_KEY in f for f in finals)
    assert len({id(f[STEP_KEY]) for f in finals}) == 2  # one record per copy, in all its slots
    first = make_vec_env(lambda: make_env(config), n_copies=2, seed=5).reset()
    np.testing.assert_array_equal(make_vec_env(lambda: make_env(config), 2, 5).reset(), first)


def test_team_telemetry_counts_each_collision_event_once() -> None:
    """Unshielded adversarial agents collide; the training count equals run_episode's."""
    config = TrainConfig(pairs=2, shield=False, max_cycles=40, landing_time=100.0,
                         landing_time_jitter=0.0)
    env = make_env(config)
    policy = AdversarialPolicy()
    obs, _ = env.reset(seed=0)
    stats = TrainingStats()
    while env.agents:
        obs, _, _, _, infos = env.step(policy.act(obs))
        assert len({id(info[STEP_KEY]) for info in infos.values()}) == 1  # one, in every info
        done = not env.agents
        stats.update(list(infos.values()), np.full(len(infos), done))
    reference = run_episode(CBFShield(aeroground_env.parallel_env(config=config.env_config()),
                                      ShieldConfig(enabled=False)), policy, seed=0)
    assert stats.collisions_by_kind() == reference.collisions
    assert sum(reference.collisions.values()) > 0
    assert stats.episodes == 1 and stats.landing_rate == reference.landing_rate


def test_training_episodes_draw_their_signal_time_from_the_jitter_range() -> None:
    env = make_env(TrainConfig(pairs=2, landing_time=1.0, landing_time_jitter=0.5))

    def signal_time(seed: int | None) -> float:
        env.reset(seed=seed)
        while np.isnan(env.unwrapped.signal_time):
            env.step({a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents})
        return env.unwrapped.signal_time

    first, second = signal_time(0), signal_time(None)
    assert 0.5 <= first <= 1.5 + 0.05 and 0.5 <= second <= 1.5 + 0.05 and first != second
    assert signal_time(0) == first


# ---- configuration and command line ----------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aeroground train")
    add_arguments(parser)
    return parser


def test_command_line_round_trips_the_config() -> None:
    config = TrainConfig(pairs=4, uav_model="dynamic", shield=False, intervention_penalty=0.5,
                         timesteps=1234, seed=9, out="a dir/x", net_arch=(32, 16),
                         more_pairs=(10, 2))
    argv = command_line(config).split(" ", 2)[2]
    assert config_from_args(_parser().parse_args(shlex.split(argv))) == config
    assert config_from_args(_parser().parse_args([])) == TrainConfig()
    default = command_line(TrainConfig())
    assert "--more-pairs" not in default
    assert config_from_args(_parser().parse_args(shlex.split(default)[2:])) == TrainConfig()


@pytest.mark.parametrize(("argv", "message"), [
    (["--shield", "maybe"], "--shield: expected on or off"),
    (["--pairs", "0"], "--pairs: pairs must be an integer >= 1, got 0"),
    (["--intervention-penalty", "-1"], "intervention_penalty must be a finite number >= 0"),
    (["--timesteps", "lots"], "--timesteps: expected int"),
    (["--uav-model", "rocket"], "--uav-model: invalid choice"),
    (["--more-pairs", "0"], "--more-pairs: more_pairs must be a tuple of distinct integers >= 1"),
])
def test_bad_options_are_one_line_parser_errors(argv, message, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        _parser().parse_args(argv)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("aeroground train: error:") and message in error


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="gamma"):
        TrainConfig(gamma=1.5)
    with pytest.raises(ValueError, match="net_arch"):
        TrainConfig(net_arch=())
    with pytest.raises(ValueError, match="landing_time_jitter"):
        TrainConfig(landing_time_jitter=-1.0)
    with pytest.raises(ValueError, match=r"vec_backend must be one of \('batched', 'per_copy'\)"):
        TrainConfig(vec_backend="gpu")
    with pytest.raises(ValueError, match=r"more_pairs \(10, 3\) repeats pairs \(3\)"):
        TrainConfig(more_pairs=(10, 3))
    with pytest.raises(ValueError, match="more_pairs must be a tuple of distinct integers"):
        TrainConfig(more_pairs=(10, 10))
    # a run saved before the field existed trains on its pairs only
    old = {k: v for k, v in TrainConfig(pairs=5).as_dict().items() if k != "more_pairs"}
    assert TrainConfig.from_dict(old).crowds == (5,)


def test_training_does_not_need_supersuit(tmp_path) -> None:
    """``aeroground train`` samples from the batched world: the SuperSuit pipeline
    (``train.vec``) is the reference it is tested against, not a dependency of training."""
    code = ("import sys; sys.modules['supersuit'] = None; "
            "from train.ppo import TrainConfig, train; "
            "train(TrainConfig(pairs=2, timesteps=64, n_envs=2, n_steps=32, batch_size=64, "
            "n_epochs=1, max_cycles=30, landing_time=0.5, checkpoint_every=0, eval_episodes=0, "
            f"tensorboard=False, progress_bar=False, out={str(tmp_path)!r})); "
            "assert 'train.vec' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_importing_agents_and_the_config_does_not_import_torch() -> None:
    code = ("import sys, agents, train.ppo; "
            "assert 'torch' not in sys.modules and 'stable_baselines3' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
