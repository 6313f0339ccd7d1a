"""Infos built on first read (aeroground_env.infos): the same values as built at once, whenever
they are read, and a dict in every way a caller uses one."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

import aeroground_env
import aeroground_env.infos
from aeroground_env.env import ENV_INFO_KEYS, env_infos
from aeroground_env.infos import AgentInfos, LazyInfo, lazy_info
from agents import AdversarialPolicy, NominalPolicy
from shields import CBFShield, ShieldConfig


def _plain(value):
    """Nested infos as plain Python values (arrays as lists) for ==."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in dict.items(value)} if not isinstance(value, LazyInfo) \
            else _plain(value.copy())
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _episode(make, steps: int, read_now: bool, seed: int = 3) -> list[dict]:
    """Every step's infos of an episode (the nominal policy, an adversary on every other one of
    the first 30 steps), read after each step or only once the episode is over."""
    env = make()
    obs, infos = env.reset(seed=seed)
    nominal, attack = NominalPolicy(env), AdversarialPolicy(env)
    out = [infos if not read_now else _plain(infos)]
    for k in range(steps):
        if not env.agents:
            break
        act = attack.act(obs) if k < 30 and k % 2 else nominal.act(obs)
        obs, _, _, _, infos = env.step(act)
        out.append(infos if not read_now else _plain(infos))
    return [_plain(i) for i in out]


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("shielded", [False, True])
def test_infos_read_late_equal_infos_read_at_once(model: str, shielded: bool) -> None:
    """Kept unread over a whole episode (dockings, a landing signal, the shield's rows), every
    step's infos read at the end equal those read right after their step."""
    def make():
        env = aeroground_env.parallel_env(n_pairs=4, uav_model=model, landing_time=1.0,
                                          max_cycles=200)
        return CBFShield(env, ShieldConfig()) if shielded else env

    now, late = _episode(make, 200, True), _episode(make, 200, False)
    assert len(now) == len(late) > 50
    assert any(info["landed"] for step in now for info in step.values())
    assert now == late


def test_env_infos_are_the_eager_builders() -> None:
    env = aeroground_env.parallel_env(n_pairs=3)
    obs, _ = env.reset(seed=0)
    _, _, _, _, infos = env.step(NominalPolicy(env).act(obs))
    base, step = env.unwrapped, env.unwrapped.last_step
    eager = env_infos(base.agents, base.agent_index, 3, step.contacts.counts,
                      step.tracking_error, step.clipped, base.world.landed,
                      base.world.landed_at)
    assert all(isinstance(i, LazyInfo) for i in infos.values())
    assert {k: dict(v) for k, v in infos.items()} == eager
    assert list(infos["uav_0"]) == list(ENV_INFO_KEYS)


def test_shield_infos_through_another_wrapper_are_the_same() -> None:
    """Straight from the env the shield's keys join the lazy infos; through a wrapper in
    between (here a pass-through) they are added at once: the same values."""
    from pettingzoo.utils.wrappers import BaseParallelWrapper

    def run(wrap: bool) -> list[dict]:
        env = aeroground_env.parallel_env(n_pairs=3, landing_time=1.0)
        shield = CBFShield(BaseParallelWrapper(env) if wrap else env)
        obs, infos = shield.reset(seed=1)
        out = [_plain(infos)]
        policy = NominalPolicy(shield)
        for _ in range(40):
            obs, _, _, _, infos = shield.step(policy.act(obs))
            out.append(_plain(infos))
        return out

    assert run(False) == run(True)


def _source(calls: list[int]) -> AgentInfos:
    def build(agent: int) -> dict:
        calls.append(agent)
        return {"a": agent, "b": {"nested": agent}}

    return AgentInfos(build, frozenset({"a", "b"}))


def test_lazy_info_builds_on_first_read_of_its_own_agent_only() -> None:
    calls: list[int] = []
    step = _source(calls)
    first, second = lazy_info(step, 0), lazy_info(step, 1, {"own": 1})
    assert second.get("episode") is None and "own" in second and calls == []
    assert "a" in first and calls == []  # a known key: no build to answer
    assert first["a"] == 0 and calls == [0]
    assert first == {"a": 0, "b": {"nested": 0}} and calls == [0]
    assert dict(second) == {"own": 1, "a": 1, "b": {"nested": 1}} and calls == [0, 1]


def test_lazy_info_keys_set_before_the_read_win_and_dict_methods_fill() -> None:
    step = _source([])
    info = lazy_info(step, 2)
    info["a"] = "mine"
    assert info["a"] == "mine" and info["b"] == {"nested": 2}
    fresh = lazy_info(step, 3)
    assert fresh.setdefault("a", "default") == 3
    assert lazy_info(step, 4).pop("b") == {"nested": 4}
    gone = lazy_info(step, 5)
    del gone["a"]
    assert dict(gone) == {"b": {"nested": 5}}
    cleared = lazy_info(step, 6)
    cleared.clear()
    assert len(cleared) == 0 and dict(cleared) == {}
    assert sorted(lazy_info(step, 7).items()) == [("a", 7), ("b", {"nested": 7})]
    assert len(lazy_info(step, 8)) == 2 and "LazyInfo" in repr(lazy_info(step, 9))


def test_lazy_info_pickles_and_copies_as_the_plain_dict() -> None:
    env = CBFShield(aeroground_env.parallel_env(n_pairs=2))
    obs, _ = env.reset(seed=0)
    _, _, _, _, infos = env.step(NominalPolicy(env).act(obs))
    for clone in (pickle.loads(pickle.dumps(infos)), copy.deepcopy(infos)):
        assert all(type(v) is dict for v in clone.values())
        assert _plain(clone) == _plain(infos)
    assert type(infos["uav_0"].copy()) is dict and type(copy.copy(infos["uav_1"])) is dict


def test_lazy_info_operators_and_plain_copies() -> None:
    """The dict operations Python routes through the class see the whole info; for the C
    readers that do not (json's encoder), plain() gives plain dicts."""
    import json

    env = aeroground_env.parallel_env(n_pairs=2)
    obs, _ = env.reset(seed=0)
    _, _, _, _, infos = env.step(NominalPolicy(env).act(obs))
    full = {k: dict(v) for k, v in infos.items()}
    step = env.unwrapped.step_infos
    unequal = lazy_info(step, 0).__ne__  # an unread info against its own values
    assert unequal(full["uav_0"]) is False and unequal({}) is True
    assert (lazy_info(step, 1) | {}) == full["uav_1"]
    assert ({} | lazy_info(step, 1)) == full["uav_1"]
    assert list(reversed(lazy_info(step, 2))) == list(reversed(full["ugv_0"]))
    rebuilt = type(infos["uav_0"])({"a": 1})  # built by the constructor alone: a plain mapping
    assert rebuilt["a"] == 1 and dict(rebuilt) == {"a": 1}
    flat = aeroground_env.infos.plain(infos)
    assert all(type(v) is dict for v in flat.values()) and flat == full
    assert json.loads(json.dumps(flat)) == json.loads(json.dumps(full))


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
