"""The batched world is the PettingZoo env, copy for copy: the bare batched vector env against
the per-copy one (``AeroGroundVecEnv`` of ``parallel_env(...)``), same seeds, same actions,
through dockings, time limits and auto-resets. The shielded one: tests/shields/test_vec.py."""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import partial
from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import aeroground_env
from aeroground_env import AeroGroundEnv, EnvConfig
from aeroground_env.batched import BatchedVecEnv
from aeroground_env.infos import ENV_INFO_KEYS
from aeroground_env.vector import AeroGroundVecEnv


def same(a: Any, b: Any, where: str) -> None:
    """Deep equality of info values (dicts, arrays, numbers, NaN == NaN)."""
    if isinstance(a, Mapping) or isinstance(b, Mapping):
        assert isinstance(a, Mapping) and isinstance(b, Mapping), where
        assert set(a) == set(b), f"{where}: keys {sorted(set(a) ^ set(b))}"
        for key in a:
            same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True), where
    elif isinstance(a, float) and isinstance(b, float) and np.isnan(a):
        assert np.isnan(b), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _pair(model: str, copies: int = 2, seed: int = 40):
    config = EnvConfig(n_pairs=3, uav_model=model, landing_time=0.5, max_cycles=160)
    batched = BatchedVecEnv(config, copies, seed=seed)
    reference = AeroGroundVecEnv(partial(AeroGroundEnv, config), copies, seed=seed)
    return config, batched, reference


def test_unshielded_copies_reproduce_the_parallel_env() -> None:
    """Observations, rewards, dones and every info (finished agents' slots and episode ends
    included) are identical, step for step, and every slot has the env's keys every step."""
    _, batched, reference = _pair("dynamic")
    rng = np.random.default_rng(0)
    obs, ref_obs = batched.reset(), reference.reset()
    for t in range(200):
        actions = rng.uniform(-1.3, 1.3, (batched.num_envs, 3)).astype(np.float32)
        actions[rng.random(len(actions)) < 0.5] *= 0.05  # slow enough that some UAVs dock
        obs, rewards, dones, infos = batched.step(actions)
        ref_obs, ref_rewards, ref_dones, ref_infos = reference.step(actions)
        np.testing.assert_array_equal(obs, ref_obs, err_msg=f"step {t}")
        np.testing.assert_array_equal(rewards, ref_rewards, err_msg=f"step {t}")
        np.testing.assert_array_equal(dones, ref_dones)
        for slot, (info, ref) in enumerate(zip(infos, ref_infos, strict=True)):
            same(info, ref, f"step {t} slot {slot}")
            assert set(ENV_INFO_KEYS) <= set(info), f"step {t} slot {slot}"
    assert dones.any() or t == 199


def test_vector_env_is_the_bare_batched_world_without_a_shield() -> None:
    venv = aeroground_env.vector_env(2, n_pairs=2, seed=0)
    assert type(venv) is BatchedVecEnv
    with pytest.raises(TypeError, match="shield must be a ShieldConfig"):
        aeroground_env.vector_env(2, shield="on", n_pairs=2)


def test_infos_none_steps_alike_with_empty_dicts_and_the_arrays_behind_them() -> None:
    """``vector_env(B, infos="none")``: the same observations, rewards and dones as the default;
    each slot's dict is empty but for the keys of its copy's end (``final_info``,
    ``terminal_observation``, ``TimeLimit.truncated``, as the default has them), and the step's
    arrays (``last_outcome``) rebuild the default's env infos exactly."""
    from aeroground_env.infos import env_infos

    kwargs = dict(n_pairs=3, uav_model="kinematic", landing_time=0.5, max_cycles=60, seed=3)
    full, bare = aeroground_env.vector_env(2, **kwargs), aeroground_env.vector_env(
        2, infos="none", **kwargs)
    assert bare.last_outcome is None
    rng = np.random.default_rng(1)
    full.reset(), bare.reset()
    ends = 0
    for t in range(130):
        actions = rng.uniform(-1.0, 1.0, (full.num_envs, 3)).astype(np.float32)
        obs, rewards, dones, infos = full.step(actions)
        obs_b, rewards_b, dones_b, infos_b = bare.step(actions)
        np.testing.assert_array_equal(obs, obs_b, err_msg=f"step {t}")
        np.testing.assert_array_equal(rewards, rewards_b, err_msg=f"step {t}")
        np.testing.assert_array_equal(dones, dones_b, err_msg=f"step {t}")
        rebuilt = env_infos(bare.last_outcome.arrays, bare._slot_agent)
        for slot, (info, info_b) in enumerate(zip(infos, infos_b, strict=True)):
            end_keys = {"final_info", "terminal_observation", "TimeLimit.truncated"}
            assert set(info_b) == set(info) & end_keys, f"step {t} slot {slot}"
            same({k: info[k] for k in ENV_INFO_KEYS}, rebuilt[slot], f"step {t} slot {slot}")
            if "terminal_observation" in info_b:
                same(info_b["terminal_observation"], info["terminal_observation"], f"{t} {slot}")
        ends += int(dones.any())
    assert ends >= 2  # both copies' time limits came, with their end keys
    with pytest.raises(ValueError, match="infos must be one of"):
        aeroground_env.vector_env(2, infos="summary", n_pairs=2)
    from shields import ShieldConfig

    with pytest.raises(ValueError, match=r"ShieldConfig\.infos"):
        aeroground_env.vector_env(2, infos="none", shield=ShieldConfig(), n_pairs=2)
    with pytest.raises(ValueError, match=r"ShieldConfig\.infos \(None\)"):  # not a config at all
        aeroground_env.vector_env(2, infos="none", shield="on", n_pairs=2)
    with pytest.raises(ValueError, match="render_mode"):
        aeroground_env.vector_env(2, infos="none", render_mode="rgb_array", n_pairs=2)


def test_episode_returns_sum_each_step_in_slot_order_to_the_bit() -> None:
    """``last_outcome.returns`` (what the shield's ``episode`` info reports) is each copy's
    running sum of its slots' rewards, a step's summed left to right from 0 as
    ``TeamTelemetry`` sums ``rewards.values()``: float addition is not associative, and NumPy's
    own sum of 8 or more terms (here 10 slots a copy) is pairwise."""

    class Rewards(BatchedVecEnv):  # the float64 rewards (2P,) of each step, world numbering
        def _shape_rewards(self, rewards):
            self.seen = np.where(self._acting, rewards, 0.0)
            return rewards

    n, b = 5, 3
    venv = Rewards(EnvConfig(n_pairs=n, uav_model="kinematic", landing_time=0.5, max_cycles=40),
                   b, seed=7, infos="none")
    venv.reset()
    rng = np.random.default_rng(2)
    p, m = n * b, 2 * n
    slots = [[c * n + k for k in range(n)] + [p + c * n + k for k in range(n)] for c in range(b)]
    expected, ends = [0.0] * b, 0
    for t in range(90):
        _, _, dones, _ = venv.step(rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32))
        seen = venv.seen.tolist()
        for c in range(b):
            expected[c] += sum(seen[a] for a in slots[c])
            got = float(venv.last_outcome.returns[c])
            assert (got, math.copysign(1.0, got)) == (expected[c], math.copysign(
                1.0, expected[c])), (t, c)  # the sign of a zero too
            if dones[c * m]:
                expected[c], ends = 0.0, ends + 1
    assert ends >= 3


def test_bad_actions_name_the_slot() -> None:
    _, batched, _ = _pair("kinematic")
    batched.reset()
    actions = np.zeros((batched.num_envs, 3), np.float32)
    actions[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"slot 7 \(copy 1, agent 'uav_1'\)"):
        batched.step(actions)
    actions[7, 1] = 0.0
    actions[5, 2] = np.nan  # a UGV's unused third column is ignored
    batched.step(actions)
    with pytest.raises(ValueError, match="shape"):
        batched.step(np.zeros((3, 3)))
