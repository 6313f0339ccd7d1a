"""FlatInfos: fixed keys per agent kind, numeric values, the same figures as the nested infos."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import pytest
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test
from pettingzoo.utils.wrappers import BaseParallelWrapper

import aeroground_env
from agents import AdversarialPolicy, NominalPolicy, RandomPolicy
from shields import CBFShield, FlatInfos, ShieldConfig
from shields.flat import ENV_KEYS, SHIELD_SCALAR_KEYS, flat_keys

N_PAIRS = 3
AXES = ("x", "y", "z")
STATUS_CODES = {"optimal": 0, "relaxed": 1, "fallback": 2}


class _Recorder(BaseParallelWrapper):
    """Keeps the nested infos of the last reset or step, to compare with the flat ones."""

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.nested: dict[str, dict[str, Any]] = {}

    @property
    def agents(self) -> list[str]:  # type: ignore[override]
        return self.env.agents

    def reset(self, seed=None, options=None):
        obs, self.nested = self.env.reset(seed=seed, options=options)
        return obs, self.nested

    def step(self, actions):
        *out, self.nested = self.env.step(actions)
        return (*out, self.nested)


class _Other(ParallelEnv):
    """Some other parallel env."""

    possible_agents: ClassVar[list[str]] = ["a_0"]


def _make(shielded: bool, **overrides: Any) -> tuple[FlatInfos, _Recorder]:
    env: Any = aeroground_env.parallel_env(n_pairs=N_PAIRS, uav_model="kinematic", **overrides)
    if shielded:
        env = CBFShield(env, ShieldConfig(backend="fast"))
    recorder = _Recorder(env)
    return FlatInfos(recorder), recorder


def _expected(nested: dict[str, Any]) -> dict[str, Any]:
    """The flat form of one nested info dict, derived leaf by leaf (independent of the module):
    paths joined with "_", arrays split into x/y/z, None as NaN, bools as 0/1, the status string
    as its code plus one 0/1 key per status."""
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for key, item in value.items():
                walk(f"{prefix}{key}_", item)
            return
        key = prefix.rstrip("_")
        if isinstance(value, list):  # a velocity: x, y (, z)
            for axis, component in zip(AXES, value, strict=False):
                out[f"{key}_{axis}"] = component
        elif isinstance(value, str):
            out[key] = STATUS_CODES[value]
            for name, code in STATUS_CODES.items():
                out[f"{key}_{name}"] = int(code == STATUS_CODES[value])
        elif value is None:
            out[key] = math.nan
        else:
            out[key] = int(value) if isinstance(value, bool) else value

    walk("", nested)
    return out


def _check_step(env: FlatInfos, nested: dict, flat: dict, seen: dict[bool, set]) -> None:
    n = N_PAIRS
    assert set(flat) == set(nested)
    for name, info in flat.items():
        is_uav = env.unwrapped.agent_index[name] < n
        assert tuple(info) == env.info_keys(name) == flat_keys(is_uav, env.shielded), name
        seen[is_uav].add(tuple(info))
        expected = _expected(nested[name])
        assert set(info) == set(expected), name
        for key, value in info.items():
            assert isinstance(value, (int, float, np.integer, np.floating)), (name, key)
            assert not isinstance(value, (bool, np.bool_)), (name, key)
            assert math.isfinite(value) or math.isnan(value)
            want = expected[key]
            if isinstance(want, float) and math.isnan(want):
                assert math.isnan(value), (name, key)  # None in the nested infos
            else:
                assert value == want, (name, key, value, want)


@pytest.mark.parametrize("shielded", [True, False], ids=["shielded", "plain"])
@pytest.mark.parametrize("policy", ["nominal", "adversarial", "random"])
def test_flat_keys_fixed_values_numeric_and_equal_to_nested(shielded: bool, policy: str) -> None:
    """Reset and every step until the episode ends (nominal: every UAV docks, so landing_time
    goes from None to a number and agents leave mid-episode; adversarial: the shield works)."""
    env, recorder = _make(shielded, landing_time=0.5, max_cycles=120)
    actor = {"nominal": NominalPolicy(env), "adversarial": AdversarialPolicy(),
             "random": RandomPolicy(seed=1)}[policy]
    seen: dict[bool, set] = {True: set(), False: set()}
    obs, infos = env.reset(seed=0)
    _check_step(env, recorder.nested, infos, seen)
    intervention = 0.0
    landing_times = set()
    while env.agents:
        obs, _, _, _, infos = env.step(actor.act(obs))
        _check_step(env, recorder.nested, infos, seen)
        if shielded:
            intervention = max([intervention, *(i["shield_intervention"] for i in infos.values())])
        landing_times |= {math.isnan(i["landing_time"]) for i in infos.values()}
    assert len(seen[True]) == len(seen[False]) == 1  # one key set per kind, reset included
    if shielded and policy == "adversarial":
        assert intervention > 0
    if policy == "nominal":
        assert landing_times == {True, False}  # None (NaN) before docking, a time after


def test_key_sets_per_env() -> None:
    shielded, _ = _make(True)
    plain, _ = _make(False)
    assert plain.info_keys("uav_0") == plain.info_keys("ugv_0") == ENV_KEYS  # no shield_* keys
    uav, ugv = shielded.info_keys("uav_1"), shielded.info_keys("ugv_1")
    assert uav[:-6] == ugv[:-4] == ENV_KEYS + SHIELD_SCALAR_KEYS
    assert uav[-6:] == tuple(f"shield_{v}_{a}" for v in ("u_nominal", "u_safe") for a in AXES)
    assert ugv[-4:] == tuple(f"shield_{v}_{a}" for v in ("u_nominal", "u_safe") for a in "xy")
    assert len(set(uav)) == len(uav) and {"collisions_AA", "shield_active_AGO"} <= set(uav)


def test_nested_infos_stay_the_default() -> None:
    env = CBFShield(aeroground_env.parallel_env(n_pairs=2))
    _, infos = env.reset(seed=0)
    assert isinstance(infos["uav_0"]["shield"], dict)
    assert isinstance(infos["uav_0"]["collisions"], dict)


def test_bad_chains_are_refused() -> None:
    env, _ = _make(True)
    with pytest.raises(TypeError, match="twice"):
        FlatInfos(env)
    with pytest.raises(TypeError, match="AeroGround"):
        FlatInfos(_Other())
    summary = CBFShield(aeroground_env.parallel_env(n_pairs=2), ShieldConfig(infos="summary"))
    with pytest.raises(ValueError, match=r"ShieldConfig\.infos='summary'"):
        FlatInfos(summary)


@pytest.mark.parametrize("shielded", [True, False], ids=["shielded", "plain"])
def test_parallel_api(shielded: bool) -> None:
    env, _ = _make(shielded, landing_time=5.0)
    parallel_api_test(env, num_cycles=300)
