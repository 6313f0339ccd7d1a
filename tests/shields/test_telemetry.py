"""shields.telemetry and shields.infos: pure report, info and summary builders; the env's cost
and clipped extended."""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

import aeroground_env
from aeroground_env import EnvConfig
from aeroground_env.actions import agent_names
from aeroground_env.rewards import intervention_penalty
from shields import CBFShield, ShieldConfig, Watcher, telemetry
from shields.constraints import PAD
from shields.infos import shield_tables


def test_cost_and_clipped_extend_what_the_env_reports() -> None:
    base = aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic")
    seen: dict[str, tuple[float, bool]] = {}  # the env's own cost and clipped, before the shield
    env_step = base.step

    def recording_step(actions: dict[str, Any]):
        *out, infos = env_step(actions)
        seen.update({a: (i["cost"], i["clipped"]) for a, i in infos.items()})
        return (*out, infos)

    base.step = recording_step  # an inner wrapper makes the shield go through env.step
    env = CBFShield(BaseParallelWrapper(base), ShieldConfig(enabled=False))  # hits the wall
    env.reset(seed=1)
    collided = violated = 0
    for _ in range(60):
        x = env.unwrapped.world_state().uav_pos[0, 0]
        actions = {a: np.zeros(env.action_space(a).shape) for a in env.agents}
        actions["uav_0"] = np.array([-1.5 if x < 3 else 1.5, 0.0, 0.0])  # out of range
        *_, infos = env.step(actions)
        for name, info in infos.items():
            env_cost, env_clipped = seen[name]
            assert info["cost"] == env_cost + info["shield"]["violations"]
            assert not env_clipped  # the env only ever gets commands inside [-1, 1]
            assert info["clipped"] is (name == "uav_0")
            collided += env_cost > 0
            violated += info["shield"]["violations"] > 0
    assert collided and violated


def test_the_penalty_is_the_rewards_module_term() -> None:
    x = np.random.default_rng(0).random(10_000) * 3
    np.testing.assert_array_equal(intervention_penalty(0.3, x), [0.3 * v ** 2 for v in x])
    plain, taxed = (CBFShield(aeroground_env.parallel_env(n_pairs=3, uav_model="kinematic"),
                              ShieldConfig(intervention_penalty=lam)) for lam in (0.0, 0.5))
    rng = np.random.default_rng(1)
    for env in (plain, taxed):
        env.reset(seed=0)
    for _ in range(20):
        actions = {a: rng.uniform(-1, 1, plain.action_space(a).shape) for a in plain.agents}
        _, r0, *_ = plain.step(actions)
        _, r1, *_ = taxed.step(actions)
        pen = intervention_penalty(0.5, taxed.last_filter.intervention)
        for name, r in r1.items():
            assert r == r0[name] - pen[plain.unwrapped.agent_index[name]]


def _selection(make_state, n=4):
    config = EnvConfig(n_pairs=n, uav_model="kinematic")
    state = make_state(config, np.random.default_rng(3), spread=0.4)
    return config, Watcher(config, ShieldConfig()).select(state)


def test_agent_rows_scatter_every_block(make_state) -> None:
    config, sel = _selection(make_state)
    rows = telemetry.agent_rows(sel, 2 * config.n_pairs)
    for block in (sel.uav, sel.ugv):
        real = block.kind != PAD
        np.testing.assert_array_equal(rows.n_active[block.agents], real.sum(axis=1))
        np.testing.assert_array_equal(rows.per_kind[block.agents].sum(axis=1),
                                      block.kind.shape[1])
        np.testing.assert_array_equal(rows.h_min[block.agents],
                                      np.where(real, block.h_true, np.inf).min(axis=1))
    values = telemetry.agent_values(sel, 2 * config.n_pairs)
    np.testing.assert_array_equal(values.h_min, rows.h_min)
    np.testing.assert_array_equal(values.violations, rows.violations)


def test_infos_and_summary_of_an_idle_step(make_state) -> None:
    config, sel = _selection(make_state)
    n2 = 2 * config.n_pairs
    idle = telemetry.FilterResult.idle(n2)
    rows = telemetry.agent_rows(sel, n2)
    report = telemetry.ShieldReport(idle, sel, sel, telemetry.agent_values(sel, n2))
    tables = shield_tables(report, np.arange(n2), "full")
    assert len(tables) == len(agent_names(config.n_pairs))
    for i, info in enumerate(tables):
        assert info["status"] == "optimal" and info["intervention"] == 0.0
        assert info["n_active"] == rows.n_active[i] == sum(info["active"].values())
        assert info["violations"] == rows.violations[i]
    summary = telemetry.step_summary(idle, sel, sel, 0.0, 0.0)
    assert summary.n_filtered == 0 and summary.intervention_max == 0.0
    assert set(summary.h_min) == set(telemetry.FAMILIES) == set(summary.violations)
    assert sum(summary.violations.values()) == rows.violations.sum()


def test_barrier_values_without_the_uav_block_equal_the_blocks(make_state) -> None:
    """A fresh selection reports the UAVs' barrier values (h_min, violations) without building
    their rows: exactly the values the block holds, on dense states of both models, with
    docked UAVs, violations and capacity overflow."""
    rng = np.random.default_rng(11)
    seen_violations = 0
    for model in ("kinematic", "dynamic"):
        for n, spread in ((6, 0.15), (12, 0.3), (30, 0.5)):
            config = EnvConfig(n_pairs=n, uav_model=model)
            watcher = Watcher(config, ShieldConfig(capacity=12))
            for _ in range(4):
                state = make_state(config, rng, spread=spread, landed_share=0.25)
                sel = watcher.select(state)
                fast = sel.uav_values()
                built = sel.uav  # now from the block
                slow = sel.uav_values()
                assert len(built.agents) == len(fast[0])
                for a, b in zip(fast, slow, strict=True):
                    np.testing.assert_array_equal(a, b)
                seen_violations += int(fast[2].sum())
    assert seen_violations > 0
