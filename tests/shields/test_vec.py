"""The shield's SB3 face is its PettingZoo face, copy for copy: the batched shielded vector env
against the per-copy one (``AeroGroundVecEnv`` of ``CBFShield(parallel_env(...))``), same seeds,
same actions, through dockings, time limits and auto-resets, on both UAV models; and its infos
are plain dicts with the same keys in every slot every step."""

from __future__ import annotations

import json
from functools import partial

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import VecMonitor

import aeroground_env
from aeroground_env import AeroGroundEnv, EnvConfig
from aeroground_env.vector import AeroGroundVecEnv
from agents.nominal import NominalPolicy
from shields import CBFShield, ShieldConfig
from shields.infos import TEAM_EPISODE_KEY, TEAM_KEY
from shields.link import LinkConfig
from shields.vec import ShieldedVecEnv
from tests.aeroground_env.test_batched import same

TEAM = (TEAM_KEY, TEAM_EPISODE_KEY)


def _pair(model: str, shield: ShieldConfig, copies: int = 3, seed: int = 40):
    config = EnvConfig(n_pairs=3, uav_model=model, landing_time=0.5, max_cycles=160)
    batched = ShieldedVecEnv(config, copies, shield, seed=seed)
    reference = AeroGroundVecEnv(partial(lambda: CBFShield(AeroGroundEnv(config), shield)),
                                 copies, seed=seed)
    return config, batched, reference


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_every_copy_reproduces_the_shielded_parallel_env(model: str) -> None:
    """Observations, rewards, dones, every info key of every slot (the shield's, finished
    agents' slots and terminal observations included) and the filter's arrays are identical,
    step for step, over 400 steps: docked UAVs, copies that end at different steps (landing or
    time limit) and their auto-resets included."""
    config, batched, reference = _pair(model, ShieldConfig(intervention_penalty=0.1))
    policy = NominalPolicy(AeroGroundEnv(config))
    rng = np.random.default_rng(3)
    obs, ref_obs = batched.reset(), reference.reset()
    np.testing.assert_array_equal(obs, ref_obs)
    for slot, (info, ref) in enumerate(zip(batched.reset_infos, reference.reset_infos,
                                           strict=True)):
        same(info, ref, f"reset slot {slot}")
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
            same(info, ref, f"step {t} slot {slot}")
        for slot, (info, ref) in enumerate(zip(batched.reset_infos, reference.reset_infos,
                                               strict=True)):  # the reset copies' new ones
            same(info, ref, f"step {t} reset slot {slot}")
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
        docked += sum(1 for i in infos if i["landed"])
    assert ended >= 3 and docked > 0  # the test went through resets and dockings


def test_a_step_measures_the_selection_once_and_builds_only_the_reset_copies_infos(
        monkeypatch) -> None:
    """Copies that end at different steps: each step (and the reset) measures the Watcher's
    new selection once, the reset copies' report reusing the step's values, and builds the
    info dicts of the slots it returns and of the reset copies' slots, not of every agent
    again."""
    import aeroground_env.batched as batched
    import shields.step as step

    measured, built = [0], [0]
    agent_values, env_infos = step.agent_values, batched.env_infos

    def counted_values(*args):
        measured[0] += 1
        return agent_values(*args)

    def counted_infos(arrays, agents):
        built[0] += len(agents)
        return env_infos(arrays, agents)

    monkeypatch.setattr(step, "agent_values", counted_values)
    monkeypatch.setattr(batched, "env_infos", counted_infos)
    config, venv, _ = _pair("kinematic", ShieldConfig(infos="summary"), copies=4)
    policy = NominalPolicy(AeroGroundEnv(config))
    rng = np.random.default_rng(2)
    obs = venv.reset()
    m = venv.slots_per_copy
    assert (measured[0], built[0]) == (1, 4 * m)
    reset_slots, steps = 0, 160
    for t in range(steps):
        noise = rng.normal(0.0, 0.3 if t < 40 else 0.0, (len(obs), 3))
        obs, _, dones, _ = venv.step(policy.act_matrix(obs.astype(float)) + noise)
        reset_slots += int(dones.sum())
    assert 0 < reset_slots < steps * 4 * m // 4  # some copies ended, not all at once
    assert measured[0] == 1 + steps
    assert built[0] == 4 * m * (1 + steps) + reset_slots


@pytest.mark.parametrize(("level", "link"), [("full", None), ("summary", None), ("off", None),
                                             ("none", None),
                                             ("full", LinkConfig(latency=1, loss=0.1)),
                                             ("none", LinkConfig(latency=1, loss=0.1))],
                         ids=["full", "summary", "off", "none", "full-per-copy",
                              "none-per-copy"])
def test_every_slot_has_the_same_plain_keys_every_step(level: str, link) -> None:
    """Docked UAVs' slots and episode ends included, on the batched world and (a lossy link)
    the per-copy one: the keys of a slot never change (besides SB3's episode-end keys), json
    reads every info whole, and VecMonitor's info_keywords work for the keys the issue
    named."""
    shield = ShieldConfig(infos=level) if link is None else ShieldConfig(infos=level, link=link)
    venv = aeroground_env.vector_env(2, shield=shield, seed=1, n_pairs=2,
                                     uav_model="kinematic", landing_time=0.2, max_cycles=120)
    assert isinstance(venv, ShieldedVecEnv if link is None else AeroGroundVecEnv)
    keywords = {"full": ("cost", "landed", "shield"), "summary": ("cost", "landed", "shield"),
                "off": ("cost", "landed"), "none": ()}[level]
    monitored = VecMonitor(venv, info_keywords=keywords)
    policy = NominalPolicy(AeroGroundEnv(EnvConfig(n_pairs=2, uav_model="kinematic")))
    obs = monitored.reset()
    keys = None
    docked = episodes = 0
    for _ in range(300):
        obs, _, _, infos = monitored.step(policy.act_matrix(obs.astype(float)))
        for info in infos:
            json.dumps(info, default=lambda a: a.tolist())  # arrays only at episode ends
            base = {k for k in info if k not in ("final_info", "terminal_observation",
                                                 "TimeLimit.truncated", "episode")}
            keys = base if keys is None else keys
            assert base == keys
            assert ("shield" in info) == (level in ("full", "summary"))
            assert (base == set()) == (level == "none")
            docked += info.get("landed", 0)
        episodes += int(sum("episode" in i for i in infos))
    assert (docked > 0 or level == "none") and episodes > 0


def test_team_records_are_one_dict_per_copy_in_every_slot() -> None:
    config = EnvConfig(n_pairs=3, uav_model="kinematic", max_cycles=40)
    batched = ShieldedVecEnv(config, 4, ShieldConfig(), seed=0, team=True)
    batched.reset()
    m = batched.slots_per_copy
    lengths = []
    for _ in range(config.max_cycles + 5):
        _, _, dones, infos = batched.step(np.zeros((batched.num_envs, 3), np.float32))
        for c in range(batched.n_copies):
            records = {id(i[TEAM_KEY]) for i in infos[c * m:(c + 1) * m]}
            assert len(records) == 1
            if dones[c * m]:
                assert all(TEAM_EPISODE_KEY in i for i in infos[c * m:(c + 1) * m])
                lengths.append(infos[c * m][TEAM_EPISODE_KEY]["length"])
    assert lengths == [config.max_cycles] * 4  # standing still: every copy runs to the limit


def test_a_lossy_link_is_refused_by_the_batched_world_and_served_per_copy() -> None:
    config = EnvConfig(n_pairs=2)
    with pytest.raises(ValueError, match="ideal link"):
        ShieldedVecEnv(config, 2, ShieldConfig(link=LinkConfig(loss=0.1)))
    venv = aeroground_env.vector_env(2, shield=ShieldConfig(link=LinkConfig(loss=0.1)),
                                     n_pairs=2)
    assert isinstance(venv, AeroGroundVecEnv)
    assert type(aeroground_env.vector_env(2, shield=ShieldConfig(), n_pairs=2)) is ShieldedVecEnv
