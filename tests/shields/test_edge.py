"""The Watcher as an edge service over Zenoh (shields.edge): the message schema, the lock-step
clock's trajectories against the in-process shield, and faults on the real transport (the
Watcher killed and restarted, one client killed, drops, duplicates and delays), every case
judged from geometry."""

from __future__ import annotations

import contextlib
import itertools
import socket
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

import aeroground_env
from agents import NominalPolicy
from shields import CBFShield, ShieldConfig
from shields.edge import EdgeConfig, EdgeFaults, schema, spawn_watcher
from shields.link import Link, LinkConfig
from train.attacks import geometric_contacts

LATE = ShieldConfig(link=LinkConfig(latency=1, max_age=5))
"""Rows robust to the data's age (a late link's), watchdog past 5 steps."""


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _contacts(env: Any) -> int:
    found = geometric_contacts(env.unwrapped.world_state(), env.unwrapped.config)
    return sum(int(np.count_nonzero(v)) for v in found.values())


class _Watcher:
    """A Watcher process for a test: ``kill()`` it (the edge node fails), ``start()`` it again."""

    def __init__(self, env: Any, edge: EdgeConfig) -> None:
        self.env, self.edge = env, edge
        self.start()

    def start(self) -> None:
        self.proc = spawn_watcher(self.env.unwrapped.config, self.env.config, self.edge)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


@contextlib.contextmanager
def _through_watcher(edge: EdgeConfig, shield: ShieldConfig, **env_kw: Any
                     ) -> Iterator[tuple[CBFShield, _Watcher]]:
    """A shielded env taking its data from a Watcher process; both closed after."""
    env = CBFShield(aeroground_env.parallel_env(**env_kw), shield, edge=edge)
    watcher = _Watcher(env, edge)
    try:
        yield env, watcher
    finally:
        env.close()
        watcher.kill()


@pytest.fixture
def zenoh_available() -> None:
    pytest.importorskip("zenoh")


def _episode_states(model: str, n: int = 5, steps: int = 60) -> list[Any]:
    env = CBFShield(aeroground_env.parallel_env(n_pairs=n, uav_model=model, landing_time=0.5))
    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=1)
    out = [env.unwrapped.world_state()]
    for _ in range(steps):
        obs, *_ = env.step(policy.act(obs))
        out.append(env.unwrapped.world_state())
        if not env.agents:
            break
    return [env, out]


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_messages_carry_poses_and_data_bit_for_bit(model: str) -> None:
    """Poses decode to the same snapshot, and data to the same ConstraintData (dtypes and
    shapes too), in any arrival order, docked UAVs included."""
    env, states = _episode_states(model)
    height = env.unwrapped.config.platform_height
    assert states[-1].landed.any()
    for state in states:
        back = schema.decode_poses(schema.encode_poses(state, 7)[::-1], height)
        for name in ("uav_pos", "uav_vel", "uav_att", "ugv_pose", "ugv_vel", "ugv_omega",
                     "ugv_offset_pos", "ugv_offset_vel", "landed"):
            assert np.array_equal(getattr(back, name), getattr(state, name)), name
        assert (back.t, back.step, back.landing_signal) == (state.t, state.step,
                                                            state.landing_signal)
        data = env.watcher.select_data(state)
        agents, _, got = schema.decode_data(schema.encode_data(data, 7)[::-1], len(data.count))
        assert sorted(agents.tolist()) == list(range(len(data.count)))
        for name in data.__dataclass_fields__:
            a, b = getattr(data, name), getattr(got, name)
            assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name


def test_bad_messages_are_refused_by_name() -> None:
    env, states = _episode_states("kinematic", steps=2)
    pose = schema.encode_poses(states[0], 1)[0]
    data = schema.encode_data(env.watcher.select_data(states[0]), 1)[0]
    with pytest.raises(ValueError, match="magic"):
        schema.pose_header(b"XXXX" + pose[4:])
    with pytest.raises(ValueError, match="schema version 9"):
        schema.pose_header(pose[:4] + (9).to_bytes(2, "little") + pose[6:])
    with pytest.raises(ValueError, match="length"):
        schema.decode_data([data + b"\0"], 10)
    with pytest.raises(ValueError, match="one pose per agent"):
        schema.decode_poses([pose], 0.3)
    with pytest.raises(ValueError, match=r"EdgeConfig\.run"):
        EdgeConfig(run="a/b")
    with pytest.raises(ValueError, match=r"EdgeConfig\.clock"):
        EdgeConfig(clock="fast")
    with pytest.raises(ValueError, match=r"EdgeFaults\.drop"):
        EdgeFaults(drop=1.0)
    with pytest.raises(ValueError, match=r"ShieldConfig\.link"):
        EdgeConfig(clock="realtime").check_shield(ShieldConfig())


def test_without_zenoh_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "zenoh", None)
    with pytest.raises(ImportError, match=r"aeroground\[edge\]"):
        CBFShield(aeroground_env.parallel_env(n_pairs=2), edge=EdgeConfig(endpoint=_endpoint()))


@pytest.mark.usefixtures("zenoh_available")
def test_no_watcher_is_a_timeout_naming_the_endpoint() -> None:
    edge = EdgeConfig(endpoint=_endpoint(), start_timeout_s=0.3)
    env = CBFShield(aeroground_env.parallel_env(n_pairs=2), edge=edge)
    try:
        with pytest.raises(TimeoutError, match=edge.endpoint):
            env.reset(seed=0)
    finally:
        env.close()


@pytest.mark.usefixtures("zenoh_available")
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_lockstep_gives_the_in_process_trajectories(model: str) -> None:
    """A whole episode through a Watcher process: the same observations and infos, step for
    step, as the in-process shield (the ideal link)."""
    kw = {"n_pairs": 4, "uav_model": model, "landing_time": 1.0}
    edge = EdgeConfig(endpoint=_endpoint(), run="lockstep", timeout_s=20.0)
    local = CBFShield(aeroground_env.parallel_env(**kw))
    with _through_watcher(edge, ShieldConfig(), **kw) as (remote, _):
        policy = NominalPolicy(local)
        obs, _ = local.reset(seed=2)
        obs_r, _ = remote.reset(seed=2)
        steps = 0
        while local.agents:
            actions = policy.act(obs)
            obs, _, _, _, infos = local.step(actions)
            obs_r, _, _, _, infos_r = remote.step(actions)
            assert obs.keys() == obs_r.keys()
            assert all(np.array_equal(obs[a], obs_r[a]) for a in obs), steps
            assert infos == infos_r, steps
            steps += 1
        assert steps > 50 and not remote.agents
        assert remote.edge is not None and remote.edge.stats.timeouts == 0


@pytest.mark.usefixtures("zenoh_available")
def test_watcher_killed_then_restarted() -> None:
    """Kill the Watcher mid-episode: every agent's data ages and its watchdog takes over past
    max_age, no contact; restart it: the data is fresh again and the pairs land."""
    edge = EdgeConfig(endpoint=_endpoint(), run="kill", timeout_s=0.2)
    # kinematic UAVs (the quadrotor's late-link landing has its own test:
    # tests/shields/test_guarantee.py::test_on_a_late_link_the_nominal_lands_every_quadrotor)
    with _through_watcher(edge, LATE, n_pairs=4, uav_model="kinematic",
                          landing_time=1.0) as (env, watcher):
        policy = NominalPolicy(env)
        obs, _ = env.reset(seed=4)
        ages, watchdog, contacts = [], [], 0
        for t in range(200):
            if t == 15:
                watcher.kill()
            if t == 35:
                watcher.start()
            obs, _, _, _, infos = env.step(policy.act(obs))
            contacts += _contacts(env)
            ages.append(max(i["shield"]["age"] for i in infos.values()))
            watchdog.append(all(i["shield"]["watchdog"] for i in infos.values()))
            if not env.agents:
                break
        assert contacts == 0
        assert max(ages[:15]) == 0
        down = watchdog[15:35]
        assert not any(down[:5]) and all(down[6:])  # within max_age + 1 steps of the kill
        assert ages[40] == 0 and not watchdog[40]  # resumed
        assert env.unwrapped.world_state().landed.all()


@pytest.mark.usefixtures("zenoh_available")
def test_one_client_killed_leaves_the_others_alone() -> None:
    edge = EdgeConfig(endpoint=_endpoint(), run="client", timeout_s=2.0)
    with _through_watcher(edge, LATE, n_pairs=3, landing_time=1.0) as (env, _):
        policy = NominalPolicy(env)
        obs, _ = env.reset(seed=5)
        assert env.edge is not None
        env.edge.kill_agent(3)  # ugv_0
        contacts = 0
        for _ in range(20):
            obs, _, _, _, infos = env.step(policy.act(obs))
            contacts += _contacts(env)
        assert contacts == 0 and env.edge.stats.timeouts == 0
        assert infos["ugv_0"]["shield"]["watchdog"] and infos["ugv_0"]["shield"]["age"] == 19
        others = [i for a, i in infos.items() if a != "ugv_0"]
        assert all(i["shield"]["age"] == 0 and not i["shield"]["watchdog"] for i in others)


@pytest.mark.usefixtures("zenoh_available")
@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_drops_duplicates_and_delays(clock: str) -> None:
    """Faults injected on the receiving side: the held data never goes back in time
    (duplicates and reordered messages are discarded), late data ages, no contact. Lock-step
    sends a missing pose again up to 4 times within its timeout, so data is late only when
    all 5 tries are lost: drop 0.6 there (a message in 13) makes that certain within the
    episode; at 0.3 (one in 400) a run could end with no late data at all."""
    drop = 0.6 if clock == "lockstep" else 0.3
    faults = EdgeFaults(drop=drop, duplicate=0.3, jitter_s=0.06, seed=3)
    edge = EdgeConfig(endpoint=_endpoint(), run=f"faults-{clock}", clock=clock, timeout_s=0.1,
                      faults=faults)
    with _through_watcher(edge, LATE, n_pairs=3, landing_time=0.5) as (env, _):
        policy = NominalPolicy(env)
        obs, _ = env.reset(seed=6)
        assert env.edge is not None
        contacts, ages, stamps = 0, [], []
        for _ in range(60):
            obs, _, _, _, infos = env.step(policy.act(obs))
            contacts += _contacts(env)
            ages.append(max(i["shield"]["age"] for i in infos.values()))
            stamps.append(env.edge.held_stamp.copy())
            if not env.agents:
                break
        stats = env.edge.stats
        assert contacts == 0
        assert stats.dropped > 0 and stats.duplicated > 0 and stats.discarded >= stats.duplicated
        assert all((b >= a).all() for a, b in itertools.pairwise(stamps))
        assert max(ages) >= 1


def test_a_trace_is_replayed_message_by_message() -> None:
    """``LinkConfig.from_trace``: each message takes the next measured delay (s -> steps, at
    least the next step), None is a loss; the link then delivers exactly so."""
    config = LinkConfig.from_trace([0.01, None, 0.12, 0.05], dt=0.05)
    assert config.trace == (1, -1, 3, 1) and not config.ideal and config.design_age == 3
    link = Link(config, 2)
    link.reset(_Tagged(np.zeros(2)), seed=0)
    link.send(_Tagged(np.full(2, 1.0)), step=0)  # agent 0: 1 step; agent 1: lost
    link.send(_Tagged(np.full(2, 2.0)), step=1)  # agent 0: 3 steps; agent 1: 1 step
    held = [link.deliver(step)[0].value.tolist() for step in range(5)]
    assert held == [[0, 0], [1, 0], [1, 2], [1, 2], [2, 2]]
    with pytest.raises(ValueError, match="replaces latency"):
        LinkConfig(trace=(1,), latency=2)
    with pytest.raises(ValueError, match="lost message"):
        LinkConfig(trace=(-2,))


class _Tagged:
    """A payload whose rows are one number per agent (Link's ``take`` protocol)."""

    def __init__(self, value: np.ndarray) -> None:
        self.value = value

    def take(self, rows: np.ndarray, source: _Tagged) -> _Tagged:
        out = self.value.copy()
        out[rows] = source.value[rows]
        return _Tagged(out)


@pytest.mark.usefixtures("zenoh_available")
def test_the_real_transports_trace_replays_in_process() -> None:
    """Measure the real-time clock's delays over Zenoh, replay them in the in-process link
    model: the episode's data ages follow the trace, and no contact."""
    edge = EdgeConfig(endpoint=_endpoint(), run="trace", clock="realtime", timeout_s=2.0)
    with _through_watcher(edge, LATE, n_pairs=3, landing_time=0.5) as (env, _):
        policy = NominalPolicy(env)
        obs, _ = env.reset(seed=7)
        for _ in range(30):
            obs, *_ = env.step(policy.act(obs))
            if not env.agents:
                break
        assert env.edge is not None
        trace = env.edge.stats.trace()
    assert len(trace) >= 20 * 6 and sum(d is not None for d in trace) > 0.9 * len(trace)
    link = LinkConfig.from_trace(trace, dt=env.unwrapped.config.dt, max_age=5)
    replay = CBFShield(aeroground_env.parallel_env(n_pairs=3, landing_time=0.5),
                       ShieldConfig(link=link))
    obs, _ = replay.reset(seed=7)
    ages, contacts = [], 0
    policy = NominalPolicy(replay)
    for _ in range(60):
        obs, _, _, _, infos = replay.step(policy.act(obs))
        contacts += _contacts(replay)
        ages += [i["shield"]["age"] for i in infos.values()]
        if not replay.agents:  # every pair landed
            break
    assert contacts == 0
    assert 1 <= np.median(ages) <= max(link.trace) + 1


@pytest.mark.usefixtures("zenoh_available")
def test_the_edge_command(capsys: pytest.CaptureFixture[str]) -> None:
    from train.cli import main

    endpoint = _endpoint()
    assert main(["edge", "run", "--pairs", "2", "--model", "kinematic", "--endpoint",
                 endpoint]) == 0
    out = capsys.readouterr().out
    assert "landed 2/2, body contacts 0" in out and "timeouts 0" in out
    assert main(["edge", "bench", "--pairs", "2", "--steps", "5", "--endpoint", endpoint,
                 "--mesh-messages", "3"]) == 0
    out = capsys.readouterr().out
    assert "full mesh" in out and "(scaled from 1 of 4 senders)" in out
    assert main(["edge", "run", "--clock", "realtime", "--endpoint", endpoint]) == 2
    assert "ShieldConfig.link" in capsys.readouterr().err
