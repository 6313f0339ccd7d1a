"""Config validation and bad inputs: every error names the field or the agent."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import aeroground_env
from aeroground_env import EnvConfig, QuadrotorParams, RewardWeights
from aeroground_env.observations import LAYOUT


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"n_pairs": 0}, "n_pairs"),
        ({"n_pairs": 2.5}, "n_pairs"),
        ({"dt": -0.05}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"uav_model": "helicopter"}, "uav_model"),
        ({"s_a": 0.8}, "s_ag must exceed s_a"),  # paper Assumption 1
        ({"s_g": 0.9}, "s_g - 2*offset must exceed s_ag"),  # Assumption 1 in offset space
        ({"v_ugv_max": 0.9}, "v_ugv_max"),  # paper Assumption 2
        ({"uav_radius": 0.3}, "s_a"),  # the radius no longer covers the bodies
        ({"gamma": 0.1}, "gamma"),
        ({"room_size": (3.0, 3.0), "n_pairs": 4}, "room_size"),
        ({"cell_size": 1.5}, "cell_size"),
        ({"uav_altitude": (0.5, 1.0)}, "uav_altitude"),
        ({"landing_time": -1.0}, "landing_time"),
        ({"offset": 0.0}, "offset"),
    ],
)
def test_invalid_config_names_the_field(changes: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field.replace("*", r"\*")):
        dataclasses.replace(EnvConfig(), **changes)


def test_nested_configs_are_validated() -> None:
    with pytest.raises(ValueError, match=r"quad\.mass"):
        QuadrotorParams(mass=-1.0)
    with pytest.raises(ValueError, match=r"quad\.max_thrust"):
        QuadrotorParams(max_thrust=0.9)
    with pytest.raises(ValueError, match=r"reward\.landing_bonus"):
        RewardWeights(landing_bonus=-1.0)


def test_unknown_keyword_is_a_type_error_listing_the_fields() -> None:
    with pytest.raises(TypeError, match="n_pairz"):
        aeroground_env.parallel_env(n_pairz=3)
    with pytest.raises(ValueError, match="render_mode"):
        aeroground_env.parallel_env(render_mode="ascii")


def test_config_keyword_and_overrides_combine() -> None:
    cfg = EnvConfig(n_pairs=2, uav_model="kinematic")
    env = aeroground_env.parallel_env(config=cfg, max_cycles=7)
    assert env.config.n_pairs == 2 and env.config.max_cycles == 7 and cfg.max_cycles != 7


@pytest.mark.parametrize("n", [1, 2, 7, 50, 1000])
def test_room_grows_with_n_at_constant_density(n: int) -> None:
    cfg = EnvConfig(n_pairs=n)
    lx, ly = cfg.room_extent
    cols, rows = cfg.grid_shape
    assert cols * rows >= n
    assert lx * ly <= (n + cols) * cfg.cell_size**2  # at most one partly empty row


def _env(**kw):
    env = aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic", **kw)
    env.reset(seed=0)
    return env


def _zero_actions(env):
    return {a: np.zeros(env.action_space(a).shape) for a in env.agents}


@pytest.mark.parametrize(
    ("agent", "value", "message"),
    [
        ("uav_0", [np.nan, 0.0, 0.0], "uav_0.*not finite"),
        ("ugv_1", [np.inf, 0.0], "ugv_1.*not finite"),
        ("uav_1", [0.0, 0.0], r"uav_1.*shape \(3,\)"),
        ("ugv_0", [0.0, 0.0, 0.0], r"ugv_0.*shape \(2,\)"),
        ("uav_0", "fast", "uav_0.*not numeric"),
    ],
)
def test_bad_action_raises_naming_the_agent(agent: str, value, message: str) -> None:
    env = _env()
    actions = _zero_actions(env)
    actions[agent] = value
    with pytest.raises(ValueError, match=message):
        env.step(actions)


def test_unknown_and_missing_agents() -> None:
    env = _env()
    actions = _zero_actions(env)
    actions["uav_9"] = np.zeros(3)
    with pytest.raises(ValueError, match="uav_9"):
        env.step(actions)
    actions = _zero_actions(env)
    del actions["ugv_1"]
    with pytest.raises(ValueError, match="ugv_1"):
        env.step(actions)
    with pytest.raises(ValueError, match="dict"):
        env.step([np.zeros(3)])


def test_out_of_range_actions_are_clipped_and_flagged() -> None:
    env = _env()
    actions = _zero_actions(env)
    actions["uav_0"] = np.array([5.0, 0.0, 0.0])
    before = env.world_state().uav_pos[0].copy()
    _, _, _, _, infos = env.step(actions)
    assert infos["uav_0"]["clipped"] and not infos["uav_1"]["clipped"]
    moved = env.world_state().uav_pos[0] - before
    np.testing.assert_allclose(moved, [env.config.v_max * env.config.dt, 0, 0])


def test_step_before_reset_and_after_the_end() -> None:
    env = aeroground_env.parallel_env(n_pairs=1, max_cycles=2, uav_model="kinematic")
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    for _ in range(2):
        env.step(_zero_actions(env))
    assert env.agents == []
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step({})


def test_actions_of_finished_agents_are_ignored() -> None:
    env = _env(landing_time=0.0)
    env.step(_zero_actions(env))
    # pretend uav_0 docked: finished agents may still appear in a policy's output
    env.agents.remove("uav_0")
    env.step({**_zero_actions(env), "uav_0": np.zeros(3)})


def test_reset_options_landing() -> None:
    env = aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic", landing_time=100.0)
    obs, _ = env.reset(seed=0, options={"landing_time": 0.1})
    assert obs["uav_0"][LAYOUT.landing_signal] == 0.0
    obs, *_ = env.step(_zero_actions(env))
    obs, *_ = env.step(_zero_actions(env))
    assert obs["uav_0"][LAYOUT.landing_signal] == 1.0 and obs["ugv_1"][LAYOUT.landing_signal] == 1.0
    obs, _ = env.reset(seed=0, options={"landing_signal": True})
    assert obs["uav_0"][LAYOUT.landing_signal] == 1.0
    env.reset(seed=0)
    env.trigger_landing()
    obs, *_ = env.step(_zero_actions(env))
    assert obs["uav_0"][LAYOUT.landing_signal] == 1.0
    with pytest.raises(ValueError, match="landing_time"):
        env.reset(options={"landing_time": -2})
    with pytest.raises(ValueError, match="landing_time"):
        env.reset(options={"landing_time": "soon"})
    with pytest.raises(ValueError, match="landing_signal"):
        env.reset(options={"landing_signal": "no"})
    with pytest.raises(ValueError, match="landing_time"):
        env.reset(options={"landing_time": True})
    for value in (np.float32(2.5), np.int64(2)):  # NumPy scalars are numbers too
        env.reset(seed=0, options={"landing_time": value})
        while not np.isfinite(env.signal_time):  # the signal comes on the first step past it
            env.step(_zero_actions(env))
        assert float(value) <= env.signal_time < float(value) + env.config.dt


def test_step_arrays_is_step_with_arrays() -> None:
    a, b = (aeroground_env.parallel_env(n_pairs=3, uav_model="dynamic") for _ in range(2))
    a.reset(seed=4)
    b.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        uav, ugv = rng.uniform(-1.5, 1.5, (3, 3)), rng.uniform(-1.5, 1.5, (3, 2))
        out_a = a.step({**{f"uav_{i}": uav[i] for i in range(3)},
                        **{f"ugv_{i}": ugv[i] for i in range(3)}})
        out_b = b.step_arrays(uav, ugv)
        np.testing.assert_array_equal(a.state(), b.state())
        assert out_a[1] == out_b[1] and out_a[2] == out_b[2]
        assert [i["clipped"] for i in out_a[4].values()] == [
            i["clipped"] for i in out_b[4].values()]
    with pytest.raises(ValueError, match="step_arrays"):
        b.step_arrays(np.zeros((2, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="ugv_1"):
        b.step_arrays(np.zeros((3, 3)), np.array([[0, 0], [np.nan, 0], [0, 0]]))


@pytest.mark.parametrize("value", [
    np.array([0.5, -2.0, 0.25], dtype=np.float32), [1, 0, -1], (True, False, True),
    np.array([[0.1], [0.2], [0.3]]), np.array([[0.1, 0.2, 0.3]]), "abc", [0.1, 0.2],
    np.array([1.0 + 2.0j, 0.0, 0.0]), [np.float16(0.3), 2, 0.1], np.array([np.nan, 0, 0]),
])
def test_the_live_order_fast_path_stacks_as_the_general_one(value) -> None:
    """A policy's dict over env.agents, in their order, takes the fast path (one concatenation
    per kind); the same dict in another order the general one: the same batch, or the same
    error, for every kind of value."""
    import warnings

    from aeroground_env.actions import _live_groups, stack_actions

    env = _env()
    live = {a: np.zeros(env.action_space(a).shape) for a in env.agents}
    live["uav_1"] = value
    shuffled = dict(reversed(list(live.items())))
    n = env.config.n_pairs
    assert _live_groups(list(live), env.agent_index, n, None) is not None
    assert _live_groups(list(shuffled), env.agent_index, n, None) is None
    outcomes = []
    for actions, rows in ((live, None), (live, env.agent_rows), (shuffled, None),
                          (shuffled, env.agent_rows)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the complex value's cast, alike on both paths
            try:
                batch = stack_actions(actions, env.agents, env.agent_index, env.config.n_pairs,
                                      rows)
                outcomes.append((batch.uav.tobytes(), batch.ugv.tobytes(),
                                 batch.clipped.tobytes(), batch.given.tobytes()))
            except ValueError as err:
                outcomes.append(str(err))
    assert len(set(outcomes)) == 1
