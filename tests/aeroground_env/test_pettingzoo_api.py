"""PettingZoo's own conformance tests, plus a long same-seed determinism check."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
)

import aeroground_env


@pytest.mark.parametrize("uav_model", ["kinematic", "dynamic"])
def test_parallel_api(uav_model: str) -> None:
    parallel_api_test(aeroground_env.parallel_env(n_pairs=3, uav_model=uav_model), num_cycles=300)


def test_parallel_api_until_everyone_lands() -> None:
    """Agents leave mid-episode (docking) and the episode ends when all have landed."""
    from agents import NominalPolicy

    env = aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic", landing_time=2.0)
    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=3)
    ended_at: dict[str, int] = {}
    step = 0
    while env.agents:
        before = set(env.agents)
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
        step += 1
        assert set(terminated) == before
        ended_at.update({a: step for a in before if terminated[a]})
        assert not any(truncated.values())
    assert set(ended_at) == set(env.possible_agents)
    # the UGVs stop on the step the last UAV docks, not before
    assert max(ended_at["uav_0"], ended_at["uav_1"]) == ended_at["ugv_0"] == ended_at["ugv_1"]


def test_parallel_seed() -> None:
    parallel_seed_test(lambda: aeroground_env.parallel_env(n_pairs=3, uav_model="dynamic"))


def test_max_cycles() -> None:
    max_cycles_test(aeroground_env)


def test_render() -> None:
    render_test(lambda render_mode=None: aeroground_env.env(n_pairs=2, render_mode=render_mode))


def test_aec_api_with_warnings_as_errors() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # pettingzoo >= 1.28 warns about heterogeneous action spaces, which this env has by
        # design (UAV (3,), UGV (2,)); that one warning only stays a warning
        warnings.filterwarnings("ignore", "Agents have different action space sizes",
                                UserWarning)
        api_test(aeroground_env.env(n_pairs=2, uav_model="kinematic"), num_cycles=200)


def _rollout(seed: int, steps: int) -> list[np.ndarray]:
    env = aeroground_env.parallel_env(n_pairs=3, uav_model="dynamic", landing_time=10.0)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            env.reset(seed=seed + 1)
        actions = {a: rng.uniform(-1, 1, env.action_space(a).shape) for a in env.agents}
        _, rewards, *_ = env.step(actions)
        trace.append(np.concatenate([env.state(), [sum(rewards.values())]]))
    return trace


def test_same_seed_same_500_steps() -> None:
    first, second = _rollout(7, 500), _rollout(7, 500)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    other = _rollout(8, 50)
    assert not np.array_equal(first[10], other[10])


def test_spaces_are_the_same_objects_and_shared_layout() -> None:
    env = aeroground_env.parallel_env(n_pairs=2)
    assert env.observation_space("uav_0") is env.observation_space("uav_0")
    assert env.observation_space("uav_0") == env.observation_space("ugv_1")
    assert env.action_space("uav_1").shape == (3,)
    assert env.action_space("ugv_1").shape == (2,)
    assert env.possible_agents == ["uav_0", "uav_1", "ugv_0", "ugv_1"]
    obs, _ = env.reset(seed=0)
    assert all(o.dtype == np.float32 and env.observation_space(a).contains(o)
               for a, o in obs.items())
    assert env.state().shape == env.state_space.shape


def _first_dock_step(env, seed: int) -> int:
    from agents import NominalPolicy

    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=seed, options={"landing_signal": True})
    while env.agents:
        obs, _, terminated, _, _ = env.step(policy.act(obs))
        if any(terminated[a] for a in terminated if a.startswith("uav")):
            return env.unwrapped.world_state().step
    raise AssertionError("no UAV docked")


def test_time_limit_truncates_everyone_also_an_agent_docking_on_that_step() -> None:
    """On the step that reaches max_cycles every agent still running is truncated, also one that
    terminates (docks) on that very step: RLlib ends an episode only when all agents are
    truncated (or all terminated), TorchRL reads the time limit from the flags."""
    from agents import NominalPolicy

    kw = dict(n_pairs=2, uav_model="kinematic", stop_when_landed=False)
    last = _first_dock_step(aeroground_env.parallel_env(**kw), seed=1)
    env = aeroground_env.parallel_env(**kw, max_cycles=last)
    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=1, options={"landing_signal": True})
    for _ in range(last):
        acting = list(env.agents)
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
    docked = [a for a in acting if a.startswith("uav") and terminated[a]]
    assert docked, "the scenario must dock a UAV on the last step"
    assert all(truncated[a] for a in acting)  # the docking one included
    assert not env.agents
