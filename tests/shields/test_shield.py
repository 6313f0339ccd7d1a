"""CBFShield end to end: API conformance, telemetry, options, and safety invariants."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import aeroground_env
from agents import AdversarialPolicy, NominalPolicy, RandomPolicy
from shields import CBFShield, ShieldConfig

SHIELD_KEYS = {"n_active", "active", "n_full", "overflow", "binding", "intervention", "h_min",
               "violations", "status", "slack", "u_nominal", "u_safe", "age", "watchdog",
               "speed_cap"}


def _shielded(n=3, model="kinematic", config=None, **kw):
    return CBFShield(aeroground_env.parallel_env(n_pairs=n, uav_model=model, **kw), config)


def test_parallel_api_on_the_wrapped_env() -> None:
    parallel_api_test(_shielded(3, landing_time=5.0), num_cycles=300)


def test_info_telemetry_keys_and_counts() -> None:
    env = _shielded(4)
    obs, infos = env.reset(seed=0)
    assert set(infos["uav_0"]["shield"]) >= SHIELD_KEYS
    obs, _, _, _, infos = env.step(NominalPolicy(env).act(obs))
    uav, ugv = infos["uav_2"]["shield"], infos["ugv_2"]["shield"]
    assert uav["n_full"] == 2 * 4 + 4 and ugv["n_full"] == 4 + 3
    # the paper's 5 box rows and the floor; the funnel's row (and, where it is convex within a
    # step's reach, 3 rows bounding its curvature)
    assert uav["active"]["box"] == 6 and uav["active"]["AGC"] in (1, 4)
    assert ugv["active"]["box"] == 4 and uav["speed_cap"] is None
    assert uav["n_active"] == sum(uav["active"].values())
    assert uav["status"] in {"optimal", "relaxed", "fallback"} and uav["age"] == 0
    assert len(uav["u_safe"]) == 3 and len(ugv["u_nominal"]) == 2  # lists: json reads them
    assert infos["uav_2"]["cost"] == 0.0
    s = env.last_summary
    assert s.full_rows_uav == 12 and s.n_filtered == 8 and s.watcher_seconds > 0


def test_safe_nominal_action_passes_unchanged() -> None:
    """Far from everything the filter is the identity: intervention exactly 0."""
    env = _shielded(4, "dynamic")
    _obs, _ = env.reset(seed=0)
    actions = {a: 0.1 * np.ones(env.action_space(a).shape, dtype=np.float32) for a in env.agents}
    _, _, _, _, infos = env.step(actions)
    for name, info in infos.items():
        assert info["shield"]["intervention"] == 0.0, name
        np.testing.assert_array_equal(info["shield"]["u_safe"], info["shield"]["u_nominal"])
        scale = env.unwrapped.config.v_max if name.startswith("uav") else \
            env.unwrapped.config.v_ugv_max
        np.testing.assert_allclose(info["shield"]["u_nominal"], 0.1 * scale, rtol=1e-6)


def _dive_at_wall(env):
    """uav_0 full speed at the nearest wall: the box barrier must intervene."""
    ws = env.unwrapped.world_state()
    actions = {a: np.zeros(env.action_space(a).shape, dtype=np.float32) for a in env.agents}
    actions["uav_0"] = np.array([-1.0, 0.0, 0.0], dtype=np.float32) if ws.uav_pos[0, 0] < 3 \
        else np.array([1.0, 0.0, 0.0], dtype=np.float32)
    return actions


def test_box_barrier_intervenes_and_disabled_shield_passes_through() -> None:
    on, off = _shielded(2), _shielded(2, config=ShieldConfig(enabled=False))
    for env in (on, off):
        env.reset(seed=1)
    seen_on = seen_off = 0.0
    for _ in range(60):
        _, _, _, _, i_on = on.step(_dive_at_wall(on))
        _, _, _, _, i_off = off.step(_dive_at_wall(off))
        seen_on = max(seen_on, i_on["uav_0"]["shield"]["intervention"])
        seen_off = max(seen_off, i_off["uav_0"]["shield"]["intervention"])
    assert seen_on > 0.5 and seen_off > 0.5  # both report what the filter does / would do
    assert on.unwrapped.last_step.contacts.counts[0, 3] == 0  # shielded: no wall contact
    assert off.unwrapped.last_step.contacts.counts[0, 3] == 1  # unshielded: through the wall
    assert i_off["uav_0"]["cost"] >= 1


def test_intervention_penalty_is_subtracted() -> None:
    plain, taxed = _shielded(2), _shielded(2, config=ShieldConfig(intervention_penalty=2.0))
    for env in (plain, taxed):
        env.reset(seed=1)
    for _ in range(40):
        _, r0, _, _, i0 = plain.step(_dive_at_wall(plain))
        _, r1, _, _, _ = taxed.step(_dive_at_wall(taxed))
        expected = r0["uav_0"] - 2.0 * i0["uav_0"]["shield"]["intervention"] ** 2
        assert r1["uav_0"] == pytest.approx(expected)


def test_needs_an_aeroground_env() -> None:
    from pettingzoo.test.example_envs import generated_agents_parallel_v0

    with pytest.raises(TypeError, match="AeroGround"):
        CBFShield(generated_agents_parallel_v0.parallel_env())


def test_bad_actions_are_reported_by_the_shield_like_the_env() -> None:
    env = _shielded(2)
    env.reset(seed=0)
    actions = {a: np.zeros(env.action_space(a).shape) for a in env.agents}
    actions["ugv_1"] = np.array([np.nan, 0.0])
    with pytest.raises(ValueError, match="ugv_1"):
        env.step(actions)


def test_backends_agree_inside_the_wrapper() -> None:
    results = {}
    for backend in ("fast", "clarabel", "cvxpy"):
        env = _shielded(3, config=ShieldConfig(backend=backend))
        env.reset(seed=4)
        policy = AdversarialPolicy()
        obs, _ = env.reset(seed=4)
        trace = []
        for _ in range(15):
            obs, *_ = env.step(policy.act(obs))
            trace.append(env.last_filter.u_safe.copy())
        results[backend] = np.array(trace)
    np.testing.assert_allclose(results["fast"], results["cvxpy"], atol=1e-5)
    np.testing.assert_allclose(results["fast"], results["clarabel"], atol=1e-4)


def _invariant_rollout(n, model, policy_name, seed, steps=250):
    env = _shielded(n, model, landing_time=6.0)
    policy = {"random": RandomPolicy(seed=seed), "adversarial": AdversarialPolicy()}[policy_name]
    obs, _ = env.reset(seed=seed)
    h_min, collisions = np.inf, 0
    for _ in range(steps):
        if not env.agents:
            break
        obs, *_ = env.step(policy.act(obs))
        full = env.watcher.select(env.unwrapped.world_state(), prune=False)
        for block in (full.uav, full.ugv):
            real = block.kind != 0
            if real.any():
                h_min = min(h_min, float(block.h_true[real].min()))
        collisions += int(env.unwrapped.last_step.contacts.counts.sum())
    return h_min, collisions


@pytest.mark.slow
@pytest.mark.parametrize("n", [2, 5, 10])
@pytest.mark.parametrize("policy_name", ["random", "adversarial"])
def test_kinematic_rollouts_never_leave_the_safe_set(n: int, policy_name: str) -> None:
    for seed in range(2):
        h_min, collisions = _invariant_rollout(n, "kinematic", policy_name, seed)
        assert h_min >= -1e-6, (seed, h_min)
        assert collisions == 0


@pytest.mark.slow
@pytest.mark.parametrize("n", [2, 5, 10])
@pytest.mark.parametrize("policy_name", ["random", "adversarial"])
def test_dynamic_rollouts_never_collide(n: int, policy_name: str) -> None:
    for seed in range(2):
        _, collisions = _invariant_rollout(n, "dynamic", policy_name, seed)
        assert collisions == 0


def test_an_inner_wrapper_changes_nothing() -> None:
    """Through another PettingZoo wrapper the shield takes the dict path: same outcome."""
    from pettingzoo.utils.wrappers import BaseParallelWrapper

    direct = _shielded(3)
    wrapped = CBFShield(BaseParallelWrapper(aeroground_env.parallel_env(n_pairs=3,
                                                                        uav_model="kinematic")))
    policy = AdversarialPolicy()
    obs_a, _ = direct.reset(seed=2)
    obs_b, _ = wrapped.reset(seed=2)
    for _ in range(30):
        obs_a, r_a, *_ = direct.step(policy.act(obs_a))
        obs_b, r_b, *_ = wrapped.step(policy.act(obs_b))
        assert r_a == r_b
    np.testing.assert_array_equal(direct.unwrapped.state(), wrapped.unwrapped.state())


def test_the_shield_follows_a_reset_behind_its_back() -> None:
    env = _shielded(3)
    obs, _ = env.reset(seed=0)
    policy = AdversarialPolicy()
    for _ in range(5):
        obs, *_ = env.step(policy.act(obs))
    obs, _ = env.unwrapped.reset(seed=1)  # not through the wrapper
    env.step(policy.act(obs))
    assert env.selection.step == 1
    fresh = CBFShield(aeroground_env.parallel_env(n_pairs=3, uav_model="kinematic"))
    obs_f, _ = fresh.reset(seed=1)
    fresh.step(policy.act(obs_f))
    np.testing.assert_array_equal(env.last_filter.u_safe, fresh.last_filter.u_safe)


def test_render_without_a_mode_draws_nothing() -> None:
    env = _shielded(2)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="without a render_mode"):
        assert env.render() is None
    drawn = CBFShield(aeroground_env.parallel_env(n_pairs=2, render_mode="rgb_array"))
    drawn.reset(seed=0)
    frame = drawn.render()
    assert frame.ndim == 3 and frame.dtype == np.uint8
