"""The reference policies (nominal, random, adversarial) and the registry, by public names."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import aeroground_env
from aeroground_env.observations import LAYOUT
from agents import AdversarialPolicy, NominalGains, NominalPolicy, Policy, RandomPolicy
from agents.registry import (
    BUILTIN,
    NOMINAL_PREFIX,
    RLLIB_PREFIX,
    SHIPPED_CHECKPOINT,
    SHIPPED_CHECKPOINTS,
    make_policy,
)
from shields import CBFShield
from train.rollout import run_episode


def _env(**overrides):
    return CBFShield(aeroground_env.parallel_env(**{"n_pairs": 2, **overrides}))


def _check_actions(env, obs, actions) -> None:
    assert set(actions) == set(obs)
    for agent, action in actions.items():
        assert action.dtype == np.float32
        assert env.action_space(agent).contains(action), (agent, action)


def _matrix(rows: int, n_neighbors: int = 1) -> np.ndarray:
    """Zero observations (rows, D) of UAVs far from every wall."""
    obs = np.zeros((rows, LAYOUT.dim(n_neighbors)))
    obs[:, LAYOUT.is_uav] = 1.0
    obs[:, LAYOUT.box_dist] = 5.0
    return obs


@pytest.mark.parametrize("policy", [NominalPolicy, RandomPolicy, AdversarialPolicy])
def test_every_policy_acts_for_the_agents_it_is_given(policy) -> None:
    env = _env()
    obs, _ = env.reset(seed=0)
    p = policy(env)
    assert isinstance(p, Policy)
    p.reset(seed=1)
    _check_actions(env, obs, p.act(obs))
    some = {a: obs[a] for a in ("uav_1", "ugv_0")}
    _check_actions(env, some, p.act(some))
    assert p.act({}) == {}


def test_the_matrix_policies_dicts_convert_exactly_and_name_a_bad_observation() -> None:
    """``MatrixPolicy.act`` converts the observation dict in one go and hands out rows of one
    float32 copy: the same values as converting agent by agent, actions that do not alias the
    policy's matrix or each other, and a bad observation named by its agent."""
    from agents.base import split_actions, stack_observations

    env = _env(n_pairs=3)
    obs, _ = env.reset(seed=0)
    names, matrix = stack_observations(obs)
    assert names == list(obs) and matrix.dtype == np.float64
    np.testing.assert_array_equal(matrix, np.stack([np.asarray(obs[a], dtype=float)
                                                    for a in names]))
    raw = np.random.default_rng(0).uniform(-1, 1, (len(names), 3))
    actions = split_actions(names, matrix, raw)
    for k, name in enumerate(names):
        width = 3 if name.startswith("uav") else 2
        assert actions[name].dtype == np.float32 and actions[name].shape == (width,)
        np.testing.assert_array_equal(actions[name], raw[k, :width].astype(np.float32))
    actions[names[0]][:] = 7.0  # one agent's array is its own: not the matrix, not the others'
    assert raw[0, 0] != 7.0 and not (actions[names[1]] == 7.0).any()
    with pytest.raises(ValueError, match=r"observation of 'ugv_1' has shape \(3,\)"):
        stack_observations({**obs, "ugv_1": np.zeros(3)})
    with pytest.raises(ValueError, match="observation of 'uav_2' is not numeric"):
        stack_observations({**obs, "uav_2": "far"})
    nominal = NominalPolicy(env)
    nominal.act({**obs, "uav_0": obs["uav_0"].tolist()})  # a list converts like the arrays


def test_nominal_lands_every_uav_under_the_shield() -> None:
    env = _env(uav_model="kinematic", landing_time=1.0, max_cycles=400)
    metrics = run_episode(env, NominalPolicy(env), seed=0)
    assert metrics.landed == 2 and sum(metrics.collisions.values()) == 0


def test_nominal_tracks_the_setpoint_and_needs_an_aeroground_env() -> None:
    env = _env()
    obs = _matrix(1)
    obs[:, LAYOUT.setpoint_rel] = [0.1, -0.2, 0.05]
    u = NominalPolicy(env).act_matrix(obs)
    assert np.all(np.sign(u[0]) == np.sign([0.1, -0.2, 0.05]))
    with pytest.raises(TypeError, match="AeroGround"):
        NominalPolicy(SimpleNamespace(unwrapped=SimpleNamespace(config={"n_pairs": 2})))


def test_nominal_gains_parse_from_text_and_refuse_bad_values_by_name() -> None:
    gains = NominalGains.parse("clearance=0.4:clearance_radius=0.8")
    assert gains == NominalGains(clearance=0.4, clearance_radius=0.8)
    assert NominalGains.parse(gains.spec()) == gains and NominalGains.parse("") == NominalGains()
    assert NominalGains().spec() == "" and NominalGains(clearance=0.0).clearance == 0.0
    for text, match in [("k_land=1", "name one of"), ("clearance", "name one of"),
                        ("clearance=a", "clearance must be a number"),
                        ("k_uav=1:k_uav=2", "k_uav given twice"),
                        ("k_land_z=0", r"k_land_z must be a finite number > 0"),
                        ("clearance=-0.1", r"clearance must be a finite number >= 0"),
                        ("clearance_radius=inf", "clearance_radius must be a finite number")]:
        with pytest.raises(ValueError, match=match):
            NominalGains.parse(text)
    with pytest.raises(ValueError, match="k_ugv"):
        NominalGains(k_ugv=float("nan"))
    with pytest.raises(ValueError, match="clearance must be a finite number"):
        NominalGains(clearance="0.4")  # type: ignore[arg-type]


def test_nominal_gains_change_the_landing_approach_only() -> None:
    env = _env()
    obs = _matrix(2)
    obs[:, LAYOUT.setpoint_rel] = [0.1, -0.2, 0.05]
    obs[1, LAYOUT.landing_signal] = 1.0
    obs[1, LAYOUT.partner_rel_pos] = [0.5, 0.0, -1.0]  # platform 0.5 m away, 1 m below
    base = NominalPolicy(env).act_matrix(obs)
    other = make_policy(f"{NOMINAL_PREFIX}clearance=0.4:k_land_z=2", env).act_matrix(obs)
    np.testing.assert_array_equal(other[0], base[0])  # the task, before the signal: the same
    assert other[1, 2] > base[1, 2] and other[1, 0] == base[1, 0]  # higher clearance, same xy
    with pytest.raises(ValueError, match="name one of"):
        make_policy(f"{NOMINAL_PREFIX}gain=2", env)


def test_random_policy_is_seeded_by_reset() -> None:
    policy, obs = RandomPolicy(seed=3), _matrix(5)
    first = policy.act_matrix(obs)
    policy.reset(seed=3)
    np.testing.assert_array_equal(policy.act_matrix(obs), first)
    assert first.shape == (5, 3) and np.all(np.abs(first) <= 1.0)


def test_adversarial_drives_at_the_nearest_neighbour_or_the_nearest_wall() -> None:
    obs = _matrix(2, n_neighbors=2)
    blocks, nb = LAYOUT.neighbours(obs), LAYOUT.neighbour
    blocks[0, 0, nb.rel_pos], blocks[0, 0, nb.present] = [2.0, 0.0, 0.0], 1.0
    blocks[0, 1, nb.rel_pos], blocks[0, 1, nb.present] = [0.0, -1.0, 0.0], 1.0
    obs[:, LAYOUT.base_dim:] = blocks.reshape(2, -1)
    obs[1, LAYOUT.box_dist] = [5.0, 5.0, 5.0, 0.5, 5.0]  # row 1: no neighbour, y_hi wall near
    np.testing.assert_allclose(AdversarialPolicy().act_matrix(obs), [[0, -1, 0], [0, 1, 0]])
    obs[:, LAYOUT.partner_rel_pos] = [0.0, 0.0, -0.5]  # the own UGV, nearer still
    np.testing.assert_allclose(AdversarialPolicy(include_partner=True).act_matrix(obs)[0],
                               [0, 0, -1])


def test_the_registry_builds_each_builtin_by_name() -> None:
    env = _env()
    assert set(BUILTIN) == {"nominal", "random", "adversarial", "ppo"}
    assert isinstance(make_policy("nominal", env), NominalPolicy)
    assert isinstance(make_policy("random", env, seed=0), RandomPolicy)
    assert isinstance(make_policy("adversarial", env), AdversarialPolicy)
    with pytest.raises(ValueError, match="unknown policy 'greedy'"):
        make_policy("greedy", env)
    with pytest.raises(FileNotFoundError, match=r"nowhere\.zip"):
        make_policy("nowhere.zip", env)


def test_the_registry_refuses_a_missing_rllib_checkpoint(tmp_path) -> None:
    pytest.importorskip("ray")
    with pytest.raises(FileNotFoundError, match="no RLlib checkpoint"):
        make_policy(f"{RLLIB_PREFIX}{tmp_path / 'nowhere'}", _env())


@pytest.mark.parametrize("model", ["dynamic", "kinematic"])
def test_the_registry_loads_the_shipped_ppo_checkpoint_of_the_env_model(model: str) -> None:
    pytest.importorskip("stable_baselines3")
    from agents import PPOPolicy

    assert SHIPPED_CHECKPOINTS[model].is_file()
    env = _env(n_pairs=3, uav_model=model)
    policy = make_policy("ppo", env)
    assert isinstance(policy, PPOPolicy)
    assert policy.metadata["train_config"]["uav_model"] == model
    obs, _ = env.reset(seed=0)
    _check_actions(env, obs, policy.act(obs))
    assert SHIPPED_CHECKPOINTS["dynamic"] == SHIPPED_CHECKPOINT
