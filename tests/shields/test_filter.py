"""ShieldFilter: the shield's per-step math on an explicit world state, and CBFShield's
delegation to it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import aeroground_env
from aeroground_env.actions import stack_actions
from shields import CBFShield, ShieldConfig
from shields.filter import ShieldFilter
from shields.telemetry import FilterResult
from shields.watcher import Watcher

MODELS = ["kinematic", "dynamic"]


def _random_actions(env, rng, drift=0.0):
    """Uniform random actions, shifted by ``drift`` (then clipped): a drift towards the room's
    far corner makes the walls bind within a few steps."""
    return {a: np.clip(rng.uniform(-1.0, 1.0, env.action_space(a).shape) + drift,
                       -1.0, 1.0).astype(np.float32) for a in env.agents}


def _assert_same_result(got: FilterResult, want: FilterResult) -> None:
    for field in dataclasses.fields(FilterResult):
        mine, theirs = getattr(got, field.name), getattr(want, field.name)
        if field.name == "plan":  # the UGVs' forecast step: its inputs and its result
            assert (mine is None) == (theirs is None)
            if mine is None:
                continue
            for part, value in zip((mine.pose, mine.u, *dataclasses.astuple(mine.step)),
                                   (theirs.pose, theirs.u, *dataclasses.astuple(theirs.step)),
                                   strict=True):
                np.testing.assert_array_equal(part, value, err_msg=field.name)
            continue
        np.testing.assert_array_equal(mine, theirs, err_msg=field.name)


def _independent_filter(shield: CBFShield) -> ShieldFilter:
    """A ShieldFilter of its own (own Watcher) whose EnvConfig claims a single pair, room size
    pinned: the filter may take the number of pairs only from the state."""
    cfg = shield.unwrapped.config
    lone = dataclasses.replace(cfg, n_pairs=1, room_size=cfg.room_extent)
    return ShieldFilter(lone, shield.config, Watcher(lone, shield.config))


@pytest.mark.parametrize("model", MODELS)
def test_filter_on_the_env_state_reproduces_the_shields_step(model: str) -> None:
    shield = CBFShield(aeroground_env.parallel_env(n_pairs=3, uav_model=model))
    base = shield.unwrapped
    own = _independent_filter(shield)
    rng = np.random.default_rng(0)
    shield.reset(seed=1)
    corrected = 0
    for _ in range(40):
        if not shield.agents:
            break
        actions = _random_actions(shield, rng, drift=0.7)
        batch = stack_actions(actions, base.agents, base.agent_index, base.config.n_pairs)
        state, sel = base.world_state(), shield.selection
        want, want_rows = own.filter(state, own.nominal(batch.uav, batch.ugv), sel,
                                     np.zeros(6, dtype=int))
        _, _, _, _, infos = shield.step(actions)
        _assert_same_result(shield.last_filter, want)
        np.testing.assert_array_equal(shield.last_rows.uav.A, want_rows.uav.A)
        np.testing.assert_array_equal(shield.last_rows.uav.b, want_rows.uav.b)
        for name, info in infos.items():
            i = base.agent_index[name]
            np.testing.assert_array_equal(info["shield"]["u_safe"],
                                          want.u_safe[i, : 3 if i < 3 else 2])
        corrected += int(np.count_nonzero(want.intervention > 0))
    assert corrected > 0  # the filter did change commands: the comparison is not the identity


@pytest.mark.parametrize("model", MODELS)
def test_qp_problem_is_the_filters(model: str) -> None:
    shield = CBFShield(aeroground_env.parallel_env(n_pairs=3, uav_model=model),
                       ShieldConfig(backend="fast"))
    base = shield.unwrapped
    own = _independent_filter(shield)
    rng = np.random.default_rng(2)
    shield.reset(seed=3)
    for _ in range(5):
        actions = _random_actions(shield, rng)
        batch = stack_actions(actions, base.agents, base.agent_index, base.config.n_pairs)
        got = shield.qp_problem(actions)
        want = own.qp_problem(base.world_state(), own.nominal(batch.uav, batch.ugv),
                              shield.selection, np.zeros(6, dtype=int))
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[2], want[2])
        for field in dataclasses.fields(got[1]):
            np.testing.assert_array_equal(getattr(got[1], field.name),
                                          getattr(want[1], field.name), err_msg=field.name)
        shield.step(actions)


class _Spy:
    """Forwards to a ShieldFilter and records what its filter returned."""

    def __init__(self, inner: ShieldFilter) -> None:
        self.inner, self.calls = inner, []

    def nominal(self, uav, ugv):
        return self.inner.nominal(uav, ugv)

    def normalized(self, u):
        return self.inner.normalized(u)

    def filter(self, state, u_nominal, sel, age):
        out = self.inner.filter(state, u_nominal, sel, age)
        self.calls.append((state, out))
        return out


def test_the_shield_steps_through_its_filter_attribute() -> None:
    shield = CBFShield(aeroground_env.parallel_env(n_pairs=3))
    spy = _Spy(shield.filter)
    shield.shield.filter = spy  # the shielded step's filter (shields.step.ShieldStep)
    rng = np.random.default_rng(4)
    shield.reset(seed=5)
    for k in range(3):
        state = shield.unwrapped.world_state()
        shield.step(_random_actions(shield, rng))
        assert len(spy.calls) == k + 1 and spy.calls[-1][0] is state
        result, used = spy.calls[-1][1]
        assert shield.last_filter is result and shield.last_rows is used


def test_nominal_takes_the_number_of_pairs_from_the_actions() -> None:
    cfg = aeroground_env.EnvConfig(n_pairs=2)
    sf = ShieldFilter(cfg, ShieldConfig(), Watcher(cfg, ShieldConfig()))
    rng = np.random.default_rng(6)
    uav, ugv = rng.uniform(-1, 1, (5, 3)), rng.uniform(-1, 1, (5, 2))
    u = sf.nominal(uav, ugv)
    assert u.shape == (10, 3)
    np.testing.assert_array_equal(u[:5], uav * cfg.v_max)
    np.testing.assert_array_equal(u[5:, :2], ugv * cfg.v_ugv_max)
    np.testing.assert_array_equal(u[5:, 2], 0.0)
    np.testing.assert_array_equal(sf.watchdog(np.array([0, 10**9])), [False, True])
