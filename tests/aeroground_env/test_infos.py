"""Infos are plain dicts of Python values (aeroground_env.infos, shields.infos): json, pickle,
deepcopy and torch's pytree read them whole, at every detail level of the shield, and the
levels change nothing but the ``"shield"`` table."""

from __future__ import annotations

import copy
import json
import pickle

import numpy as np
import pytest

import aeroground_env
from aeroground_env.infos import ENV_INFO_KEYS
from agents import AdversarialPolicy, NominalPolicy
from shields import CBFShield, ShieldConfig

FULL_KEYS = {"n_active", "active", "n_full", "overflow", "binding", "intervention", "h_min",
             "violations", "status", "slack", "u_nominal", "u_safe", "age", "watchdog",
             "speed_cap"}
SUMMARY_KEYS = {"intervention", "status", "n_active", "h_min"}
PLAIN = (dict, list, str, int, float, bool, type(None))


def _only_plain(value, where: str) -> int:
    """Assert ``value`` is made of dicts, lists and Python scalars; -> its number of leaves."""
    assert type(value) in PLAIN, f"{where}: {type(value).__name__}"
    if isinstance(value, dict):
        return sum(_only_plain(v, f"{where}[{k!r}]") for k, v in value.items())
    if isinstance(value, list):
        return sum(_only_plain(v, f"{where}[{i}]") for i, v in enumerate(value))
    return 1


def _episode(level: str | None, model: str = "kinematic", steps: int = 120):
    """Every step's (rewards, infos) of an episode: the nominal policy, an adversary on every
    other one of the first 30 steps, some actions out of [-1, 1]."""
    env = aeroground_env.parallel_env(n_pairs=4, uav_model=model, landing_time=1.0,
                                      max_cycles=steps)
    if level is not None:
        env = CBFShield(env, ShieldConfig(infos=level))
    obs, infos = env.reset(seed=3)
    nominal, attack = NominalPolicy(env), AdversarialPolicy(env)
    out = [({}, infos)]
    for k in range(steps):
        if not env.agents:
            break
        act = attack.act(obs) if k < 30 and k % 2 else nominal.act(obs)
        act = {a: 1.5 * v if k % 7 == 0 else v for a, v in act.items()}
        obs, rewards, _, _, infos = env.step(act)
        out.append((rewards, infos))
    return out


@pytest.mark.parametrize("level", [None, "full", "summary", "off"])
def test_infos_are_plain_and_json_reads_them_whole(level: str | None) -> None:
    steps = _episode(level)
    landed = 0
    for t, (_, infos) in enumerate(steps):
        assert set(infos) == set(steps[0][1]) or t > 0
        for agent, info in infos.items():
            leaves = _only_plain(info, f"step {t} {agent}")
            assert json.loads(json.dumps(info)) == info
            assert set(ENV_INFO_KEYS) <= set(info)
            assert ("shield" in info) == (level in ("full", "summary"))
            if level in ("full", "summary"):
                assert set(info["shield"]) == (FULL_KEYS if level == "full" else SUMMARY_KEYS)
            assert leaves >= 9
            landed += info["landed"]
    assert landed > 0


def test_torch_pytree_pickle_and_deepcopy_see_every_leaf() -> None:
    pytree = pytest.importorskip("torch.utils._pytree")
    _, infos = _episode("full", steps=10)[-1]
    leaves = pytree.tree_leaves(infos)
    assert len(leaves) == sum(_only_plain(i, a) for a, i in infos.items())
    for clone in (pickle.loads(pickle.dumps(infos)), copy.deepcopy(infos)):
        assert clone == infos


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_the_levels_change_only_the_shield_table(model: str) -> None:
    """Rewards, ``cost`` (contacts plus violations), ``clipped`` (the policy-side clip) and the
    env's keys are the same at every level; the summary is the full table's subset."""
    runs = {level: _episode(level, model) for level in ("full", "summary", "off")}
    full = runs["full"]
    assert any(i["clipped"] for _, infos in full for i in infos.values())
    for level, run in runs.items():
        assert len(run) == len(full)
        for (rewards, infos), (ref_rewards, ref_infos) in zip(run, full, strict=True):
            assert rewards == ref_rewards
            for agent, info in infos.items():
                ref = ref_infos[agent]
                assert {k: v for k, v in info.items() if k != "shield"} == \
                    {k: v for k, v in ref.items() if k != "shield"}, level
                if level == "summary":
                    assert info["shield"] == {k: ref["shield"][k] for k in SUMMARY_KEYS}


def test_the_none_level_leaves_every_info_empty() -> None:
    """``infos="none"``: an empty dict per agent (the env's keys too), the arrays unchanged."""
    none, full = _episode("none", steps=40), _episode("full", steps=40)
    assert len(none) == len(full)
    for (rewards, infos), (ref_rewards, ref_infos) in zip(none, full, strict=True):
        assert rewards == ref_rewards and set(infos) == set(ref_infos)
        assert all(info == {} for info in infos.values())


def test_the_shield_reports_arrays_for_many_agents() -> None:
    """``last_report`` holds what the dicts are built from, at any level."""
    env = CBFShield(aeroground_env.parallel_env(n_pairs=3), ShieldConfig(infos="off"))
    obs, _ = env.reset(seed=0)
    _, _, _, _, infos = env.step(NominalPolicy(env).act(obs))
    report = env.last_report
    index = env.unwrapped.agent_index
    for agent, info in infos.items():
        i = index[agent]
        assert info["cost"] == env.unwrapped.last_step.contacts.counts[i].sum() \
            + report.violations[i]
    assert report.h_min.shape == (6,) and np.isfinite(report.h_min).all()


def test_shield_infos_through_another_wrapper_are_the_same() -> None:
    from pettingzoo.utils.wrappers import BaseParallelWrapper

    def run(wrap: bool) -> list[dict]:
        env = aeroground_env.parallel_env(n_pairs=3, landing_time=1.0)
        shield = CBFShield(BaseParallelWrapper(env) if wrap else env)
        obs, infos = shield.reset(seed=1)
        out = [infos]
        policy = NominalPolicy(shield)
        for _ in range(40):
            obs, _, _, _, infos = shield.step(policy.act(obs))
            out.append(infos)
        return out

    assert run(False) == run(True)


def test_finished_agents_get_infos_with_the_same_keys() -> None:
    """``agent_infos`` gives any possible agent's info of the last step: the acting ones equal
    what the step returned."""
    env = CBFShield(aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic",
                                                landing_time=0.2))
    obs, _ = env.reset(seed=0)
    policy = NominalPolicy(env)
    while len(env.agents) == 4:
        obs, _, _, _, infos = env.step(policy.act(obs))
    docked = [a for a in env.possible_agents if a not in env.agents]
    assert docked
    every = env.agent_infos(env.possible_agents)
    assert {a: every[a] for a in infos} == infos
    for a in docked:
        assert set(every[a]) == set(infos[a if a in infos else "ugv_0"]) and every[a]["landed"]


def test_a_bad_level_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="infos must be one of"):
        ShieldConfig(infos="some")


def test_constraint_sets_copy_and_pickle_with_their_uav_block() -> None:
    shield = CBFShield(aeroground_env.parallel_env(n_pairs=3))
    obs, _ = shield.reset(seed=0)
    shield.step(NominalPolicy(shield).act(obs))
    for rows in (shield.selection, shield.last_rows):
        for clone in (copy.copy(rows), copy.deepcopy(rows), pickle.loads(pickle.dumps(rows))):
            np.testing.assert_array_equal(clone.uav.A, rows.uav.A)
            np.testing.assert_array_equal(clone.ugv.b, rows.ugv.b)
            assert clone.step == rows.step and clone.n_pairs == rows.n_pairs
    copy.deepcopy(shield)


def test_env_infos_are_those_of_their_arrays_key_for_key() -> None:
    """``env_infos`` (copies of one blank dict, then each agent's own values) gives every agent
    the dict the table of aeroground_env.infos describes, in ENV_INFO_KEYS order, values of
    the Python types, and dicts of their own (nested ones too): on random arrays with clipped,
    landed, docked-at and touching agents, for every agent and for a subset in any order."""
    from aeroground_env.collisions import KINDS
    from aeroground_env.infos import EnvInfoArrays, env_infos

    rng = np.random.default_rng(5)
    for trial in range(30):
        p = int(rng.integers(1, 9))
        counts = rng.integers(0, 3, (2 * p, len(KINDS))) * (rng.random((2 * p, 1)) < 0.3)
        landed = rng.random(p) < 0.5
        landed_at = np.where(landed | (rng.random(p) < 0.1), rng.random(p) * 9, np.nan)
        arrays = EnvInfoArrays(counts, rng.random(2 * p), rng.random(2 * p) < 0.3, landed,
                               landed_at)
        rows = np.arange(2 * p) if trial % 2 else rng.permutation(2 * p)[:max(1, p)]
        got = env_infos(arrays, rows)
        for info, r in zip(got, rows.tolist(), strict=True):
            pair, c = r % p, counts[r].tolist()
            expected = {"collisions": dict(zip(KINDS, c, strict=True)), "cost": float(sum(c)),
                        "clipped": bool(arrays.clipped[r]),
                        "tracking_error": float(arrays.tracking_error[r]),
                        "landed": bool(landed[pair]),
                        "landing_time": None if np.isnan(landed_at[pair])
                        else float(landed_at[pair])}
            assert list(info) == list(ENV_INFO_KEYS)
            assert info == expected
            assert [type(v) for v in info.values()] == [type(v) for v in expected.values()]
        assert len({id(i) for i in got} | {id(i["collisions"]) for i in got}) == 2 * len(got)
