"""``aeroground_env.vector_env``: the native SB3 vector env, against hand-stepped copies and
against the SuperSuit pipeline it replaces (``train.vec.make_vec_env``)."""

from __future__ import annotations

import subprocess
import sys
from functools import partial

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import aeroground_env
from aeroground_env import AeroGroundVecEnv, vector_env
from agents import NominalPolicy
from shields import CBFShield, ShieldConfig

PAIRS = 2
M = 2 * PAIRS  # slots per copy


def _steer(policy: NominalPolicy, obs: np.ndarray, rng: np.random.Generator,
           noise: float = 0.05) -> np.ndarray:
    """Nominal actions (the UAVs land: dead slots) with some noise, padded to (slots, 3); dead
    slots get garbage, which must be ignored."""
    actions = policy.act_matrix(obs) + noise * rng.standard_normal((len(obs), 3))
    return np.clip(actions, -1.0, 1.0).astype(np.float32)


def _copy(shield: ShieldConfig | None, **kwargs):
    env = aeroground_env.parallel_env(**kwargs)
    return env if shield is None else CBFShield(env, shield)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("shield", [ShieldConfig(), None], ids=["shield", "plain"])
def test_matches_hand_stepped_copies_across_docking_time_limit_and_auto_reset(
        model: str, shield: ShieldConfig | None) -> None:
    copies, seed, max_cycles = 2, 11, 44
    kwargs = dict(n_pairs=PAIRS, uav_model=model, landing_time=0.0, max_cycles=max_cycles)
    venv = vector_env(copies, shield=shield, seed=seed, **kwargs)
    hand = [_copy(shield, **kwargs) for _ in range(copies)]
    agents = hand[0].possible_agents
    policy, rng = NominalPolicy(hand[0]), np.random.default_rng(0)

    obs = venv.reset()
    for c, env in enumerate(hand):
        ref, infos = env.reset(seed=seed + c)
        np.testing.assert_array_equal(obs[c * M:(c + 1) * M], np.stack([ref[a] for a in agents]))
        for k, a in enumerate(agents):
            np.testing.assert_equal(venv.reset_infos[c * M + k], infos[a])
    seen = {"dead": 0, "truncated": 0, "ends": 0}
    for _ in range(max_cycles + 12):
        actions = _steer(policy, obs, rng)
        obs, rewards, dones, infos = venv.step(actions)
        assert obs.dtype == np.float32 and rewards.dtype == np.float32 and dones.dtype == bool
        for c, env in enumerate(hand):
            acting = list(env.agents)
            o, r, te, tr, inf = env.step(
                {a: actions[c * M + k, : env.action_space(a).shape[0]]
                 for k, a in enumerate(agents) if a in acting})
            over = not env.agents
            for k, a in enumerate(agents):
                slot = c * M + k
                assert dones[slot] == over
                info = infos[slot]
                if a not in acting:  # finished before this step: blacked out, the same keys
                    seen["dead"] += 1
                    assert rewards[slot] == 0.0
                    dead_info = env.agent_infos([a])[a]
                    assert dead_info.keys() == infos[c * M + M - 1].keys() - {
                        "final_info", "terminal_observation", "TimeLimit.truncated"}
                    if over:  # a termination, with its final info and a zero observation
                        assert "TimeLimit.truncated" not in info
                        np.testing.assert_equal(info["final_info"], dead_info)
                        assert not info["terminal_observation"].any()
                    else:
                        np.testing.assert_equal(info, dead_info)
                        assert not obs[slot].any()
                    continue
                assert rewards[slot] == np.float32(r[a])
                expected = inf[a]
                if over:
                    truncated = tr[a] and not te[a]
                    assert info.get("TimeLimit.truncated", False) == truncated
                    seen["truncated"] += truncated
                    np.testing.assert_array_equal(info["terminal_observation"], o[a])
                    final = dict(info["final_info"])
                    final.pop("TimeLimit.truncated", None)
                    np.testing.assert_equal(final, expected)
                else:
                    np.testing.assert_array_equal(obs[slot], o[a])
                    np.testing.assert_equal(info, expected)
                    if shield is not None:
                        assert "shield" in info
            if over:  # the copy was auto-reset: its rows are the new episode's start
                seen["ends"] += 1
                ref, reset_infos = env.reset()
                np.testing.assert_array_equal(obs[c * M:(c + 1) * M],
                                              np.stack([ref[a] for a in agents]))
                assert all(venv.reset_infos[c * M + k].keys() == reset_infos[a].keys()
                           for k, a in enumerate(agents))
    assert seen["dead"] > 0 and seen["truncated"] > 0 and seen["ends"] >= copies


def test_matches_the_supersuit_pipeline_with_the_training_env() -> None:
    """Same env_fn (train's telemetry env), seed and actions as ``train.vec.make_vec_env``:
    identical obs, rewards, dones, time-limit flags and terminal observations, and the same
    training statistics from the infos."""
    pytest.importorskip("supersuit")
    from train.ppo import TrainConfig, TrainingStats, make_env
    from train.vec import make_vec_env

    config = TrainConfig(pairs=PAIRS, max_cycles=60, landing_time=0.2, landing_time_jitter=0.1,
                         uav_model="kinematic")
    env_fn = partial(make_env, config)
    mine, theirs = AeroGroundVecEnv(env_fn, 2, seed=4), make_vec_env(env_fn, 2, seed=4)
    assert mine.num_envs == theirs.num_envs == 2 * M
    assert mine.observation_space == theirs.observation_space
    assert mine.action_space == theirs.action_space
    obs = mine.reset()
    np.testing.assert_array_equal(obs, theirs.reset())
    policy, rng = NominalPolicy(mine.envs[0]), np.random.default_rng(1)
    stats = [TrainingStats(), TrainingStats()]
    ends = dead = 0
    for _ in range(130):
        actions = _steer(policy, obs, rng)
        obs, rewards, dones, infos = mine.step(actions)
        obs_ss, rewards_ss, dones_ss, infos_ss = theirs.step(actions)
        np.testing.assert_array_equal(obs, obs_ss)
        np.testing.assert_array_equal(rewards, rewards_ss)
        np.testing.assert_array_equal(dones, dones_ss)
        for info, info_ss in zip(infos, infos_ss, strict=True):
            assert info.get("TimeLimit.truncated") == info_ss.get("TimeLimit.truncated")
            np.testing.assert_array_equal(info.get("terminal_observation"),
                                          info_ss.get("terminal_observation"))
        stats[0].update(infos, dones)
        stats[1].update(infos_ss, dones_ss)
        ends += int(dones.sum()) // M
        dead += sum(M - len(env.agents) for env in mine.envs)
    assert ends >= 2 and dead > 0
    assert stats[0].episodes == stats[1].episodes == ends
    assert stats[0].state() == stats[1].state() and stats[0].env_steps == 130 * 2


def test_trains_with_ppo_under_vec_monitor() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(vector_env(2, n_pairs=2, max_cycles=20, seed=0))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    episodes = list(model.ep_info_buffer)
    assert len(episodes) == venv.num_envs and all(e["l"] == 20 for e in episodes)
    assert all(np.isfinite(e["r"]) for e in episodes)


def test_bad_input_is_refused_with_the_slot_and_agent_named() -> None:
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        vector_env(0, n_pairs=2)
    with pytest.raises(TypeError, match="unknown EnvConfig field"):
        vector_env(1, n_pairs=2, pairs=3)
    with pytest.raises(ValueError, match="uav_model"):
        vector_env(1, n_pairs=2, uav_model="jet")
    with pytest.raises(TypeError, match="ShieldConfig or None"):
        vector_env(1, shield={"kappa": 1.0}, n_pairs=2)
    venv = vector_env(2, shield=None, n_pairs=2, seed=0)
    zeros = np.zeros((venv.num_envs, 3), np.float32)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(zeros)
    venv.reset()
    with pytest.raises(ValueError, match=r"shape \(8, 3\).*got \(8, 2\)"):
        venv.step(zeros[:, :2])
    with pytest.raises(ValueError, match=r"shape \(8, 3\).*got \(4, 3\)"):
        venv.step(zeros[:4])
    bad = zeros.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match=r"slot 5 \(copy 1, agent 'uav_1'\) is not finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="numeric"):
        venv.step([["a"] * 3] * 8)
    ignored = zeros.copy()
    ignored[[2, 7], 2] = np.inf  # a UGV's third column is padding: never read
    obs, _, dones, infos = venv.step(ignored)
    assert not dones.any() and not any(info["clipped"] for info in infos)
    kept = obs.copy()
    venv.step(zeros + 0.5)  # returned arrays are the caller's: the next step leaves them alone
    np.testing.assert_array_equal(obs, kept)


def test_seeds_attributes_and_methods_per_copy() -> None:
    venv = vector_env(3, n_pairs=2, shield=None, seed=5)
    first = venv.reset()
    assert venv.seed(5) == [5 + slot // M for slot in range(3 * M)]
    np.testing.assert_array_equal(venv.reset(), first)
    np.testing.assert_array_equal(vector_env(3, n_pairs=2, shield=None, seed=5).reset(), first)
    assert not np.array_equal(first[:M], first[M:2 * M])  # copies seeded apart
    again = venv.reset()  # no seed: each copy's stream goes on
    assert not np.array_equal(again, first)

    assert venv.get_attr("max_cycles", indices=[0, M, -1]) == [800] * 3
    assert venv.get_attr("agents", indices=0)[0] == venv.envs[0].agents
    states = venv.env_method("state", indices=range(M, 2 * M + 1))
    reference = aeroground_env.parallel_env(n_pairs=2)
    for _ in range(2):  # copy 1's second episode since seed 5 + 1
        reference.reset(seed=6 if _ == 0 else None)
    np.testing.assert_array_equal(states[0], reference.state())
    with pytest.raises(IndexError):
        venv.get_attr("agents", indices=3 * M)

    # the per-copy vector env (a lossy link, a render mode): its copies are env objects
    venv = AeroGroundVecEnv(partial(aeroground_env.parallel_env, n_pairs=2), 3, seed=5)
    venv.reset()
    assert venv.get_attr("agents", indices=0)[0] is venv.envs[0].agents
    venv.set_attr("render_fps_hint", 7, indices=[M, M + 1])
    assert [getattr(e, "render_fps_hint", None) for e in venv.envs] == [None, 7, None]
    states = venv.env_method("state", indices=range(M, 2 * M + 1))
    assert len(states) == M + 1 and states[0] is states[M - 1]
    np.testing.assert_array_equal(states[0], venv.envs[1].state())
    with pytest.raises(IndexError):
        venv.get_attr("agents", indices=3 * M)
    shielded = AeroGroundVecEnv(partial(_copy, ShieldConfig(), n_pairs=2), 1)
    assert shielded.env_is_wrapped(CBFShield) == [True] * M
    assert vector_env(1, n_pairs=2).env_is_wrapped(CBFShield) == [False] * M  # one world
    assert venv.env_is_wrapped(CBFShield) == [False] * (3 * M)
    assert shielded.env_is_wrapped(aeroground_env.AeroGroundEnv, indices=1) == [True]
    with pytest.warns(UserWarning, match="render_mode"):
        assert venv.render() is None
    venv.close()


def test_vector_env_is_imported_on_first_use_only() -> None:
    """``import aeroground_env`` stays free of stable-baselines3 and torch."""
    code = ("import sys, aeroground_env; "
            "assert not {'stable_baselines3', 'torch'} & set(sys.modules), 'eager import'")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert aeroground_env.vector_env is vector_env
    assert "vector_env" in aeroground_env.__all__
    with pytest.raises(AttributeError, match="no attribute 'vectr_env'"):
        aeroground_env.vectr_env  # noqa: B018
