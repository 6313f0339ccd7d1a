"""The batched world is the PettingZoo env, copy for copy: the batched vector env against the
per-copy one (``AeroGroundVecEnv`` of ``CBFShield(parallel_env(...))``), same seeds, same actions,
through dockings, time limits and auto-resets, on both UAV models."""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from aeroground_env import AeroGroundEnv, EnvConfig
from aeroground_env.batched import BatchedVecEnv
from aeroground_env.env import TEAM_EPISODE_KEY, TEAM_KEY
from aeroground_env.infos import LazyInfo
from aeroground_env.vector import AeroGroundVecEnv
from agents.nominal import NominalPolicy
from shields import CBFShield, ShieldConfig
from shields.link import LinkConfig


def _same(a: Any, b: Any, where: str) -> None:
    """Deep equality of info values (dicts, LazyInfos, arrays, numbers, NaN == NaN)."""
    if isinstance(a, Mapping) or isinstance(b, Mapping):
        assert isinstance(a, Mapping) and isinstance(b, Mapping), where
        assert set(a) == set(b), f"{where}: keys {sorted(set(a) ^ set(b))}"
        for key in a:
            _same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True), where
    elif isinstance(a, float) and isinstance(b, float) and np.isnan(a):
        assert np.isnan(b), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _shielded(config: EnvConfig, shield: ShieldConfig | None) -> Any:
    env = AeroGroundEnv(config)
    return env if shield is None else CBFShield(env, shield)


def _pair(model: str, shield: ShieldConfig | None, copies: int = 3, seed: int = 40):
    config = EnvConfig(n_pairs=3, uav_model=model, landing_time=0.5, max_cycles=160)
    batched = BatchedVecEnv(config, copies, shield, seed=seed)
    reference = AeroGroundVecEnv(partial(_shielded, config, shield), copies, seed=seed)
    return config, batched, reference


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_every_copy_reproduces_the_shielded_parallel_env(model: str) -> None:
    """Observations, rewards, dones, every info key (shield's included, terminal observations)
    and the filter's arrays are identical, step for step, over 400 steps: docked UAVs, copies
    that end at different steps (landing or time limit) and their auto-resets included."""
    config, batched, reference = _pair(model, ShieldConfig(intervention_penalty=0.1))
    policy = NominalPolicy(AeroGroundEnv(config))
    rng = np.random.default_rng(3)
    obs, ref_obs = batched.reset(), reference.reset()
    np.testing.assert_array_equal(obs, ref_obs)
    m, n, p = batched.slots_per_copy, config.n_pairs, batched.world.n_total
    ended = docked = 0
    for t in range(400):
        actions = policy.act_matrix(obs.astype(float)) + rng.normal(0.0, 0.1, (len(obs), 3))
        actions[rng.random(len(obs)) < 0.05] *= 3.0  # some clipped
        obs, rewards, dones, infos = batched.step(actions)
        ref_obs, ref_rewards, ref_dones, ref_infos = reference.step(actions)
        np.testing.assert_array_equal(obs, ref_obs, err_msg=f"step {t}")
        np.testing.assert_array_equal(rewards, ref_rewards, err_msg=f"step {t}")
        np.testing.assert_array_equal(dones, ref_dones, err_msg=f"step {t}")
        for slot, (info, ref) in enumerate(zip(infos, ref_infos, strict=True)):
            ref = {k: v for k, v in ref.items() if k not in (TEAM_KEY, TEAM_EPISODE_KEY)}
            mine = {k: v for k, v in dict(info).items() if k not in (TEAM_KEY, TEAM_EPISODE_KEY)}
            if "final_info" in mine:
                mine["final_info"] = {k: v for k, v in dict(mine["final_info"]).items()
                                      if k not in (TEAM_KEY, TEAM_EPISODE_KEY)}
            _same(mine, ref, f"step {t} slot {slot}")
        for c, copy in enumerate(reference.envs):
            if dones[c * m]:  # the copy was reset (its filter idle); its infos were compared
                continue
            filt = copy.last_filter
            world_rows = np.r_[c * n:(c + 1) * n, p + c * n:p + (c + 1) * n]
            for name in ("u_nominal", "u_safe", "intervention", "status", "slack", "binding",
                         "filtered"):
                np.testing.assert_array_equal(getattr(batched.last_filter, name)[world_rows],
                                              getattr(filt, name),
                                              err_msg=f"step {t} copy {c} {name}")
        ended += int(dones.reshape(-1, m)[:, 0].sum())
        docked += sum(1 for i in infos if isinstance(i, LazyInfo) and i.get("landed"))
    assert ended >= 3 and docked > 0  # the test went through resets and dockings


def test_unshielded_copies_reproduce_the_parallel_env() -> None:
    _, batched, reference = _pair("dynamic", None, copies=2)
    rng = np.random.default_rng(0)
    obs, ref_obs = batched.reset(), reference.reset()
    for t in range(120):
        actions = rng.uniform(-1.3, 1.3, (batched.num_envs, 3)).astype(np.float32)
        obs, rewards, dones, infos = batched.step(actions)
        ref_obs, ref_rewards, ref_dones, ref_infos = reference.step(actions)
        np.testing.assert_array_equal(obs, ref_obs, err_msg=f"step {t}")
        np.testing.assert_array_equal(rewards, ref_rewards, err_msg=f"step {t}")
        np.testing.assert_array_equal(dones, ref_dones)
        for slot, (info, ref) in enumerate(zip(infos, ref_infos, strict=True)):
            if "final_info" not in ref:
                _same({k: v for k, v in dict(info).items() if k != TEAM_KEY}, ref,
                      f"step {t} slot {slot}")
    assert dones.any() or t == 119


def test_team_records_count_each_copy_once_per_step() -> None:
    config, _, _ = _pair("kinematic", ShieldConfig())
    batched = BatchedVecEnv(config, 4, ShieldConfig(), seed=0, team=True)
    batched.reset()
    m = batched.slots_per_copy
    lengths = []
    for _ in range(config.max_cycles + 5):
        _, _, dones, infos = batched.step(np.zeros((batched.num_envs, 3), np.float32))
        for c in range(batched.n_copies):
            records = [i for i in infos[c * m:(c + 1) * m] if TEAM_KEY in i]
            assert len(records) == 1
            if dones[c * m]:
                lengths.append(records[0][TEAM_EPISODE_KEY]["length"])
    assert lengths == [config.max_cycles] * 4  # standing still: every copy runs to the limit


def test_bad_actions_name_the_slot_and_a_lossy_link_is_refused() -> None:
    config, batched, _ = _pair("kinematic", ShieldConfig(), copies=2)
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
    with pytest.raises(ValueError, match="ideal link"):
        BatchedVecEnv(config, 2, ShieldConfig(link=LinkConfig(loss=0.1)))
