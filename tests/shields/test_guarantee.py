"""The shield's guarantee for the system as simulated: refused configurations, no divergence, hard
walls under any link, and the backends agreeing on the new rows (docs/shield.md)."""

from __future__ import annotations

import numpy as np
import pytest

import aeroground_env
from aeroground_env import EnvConfig, NonFiniteStateError, QuadrotorParams
from agents import AdversarialPolicy, NominalPolicy, RandomPolicy
from shields import CBFShield, ShieldConfig
from shields.link import LinkConfig
from shields.qp import solve
from shields.watcher import uav_floor


@pytest.mark.parametrize("dt", [0.18, 0.2])
def test_a_step_the_quadrotor_integrator_cannot_resolve_is_refused(dt: float) -> None:
    """dt = 0.18 and 0.2 were accepted and the state went NaN (then cKDTree raised)."""
    with pytest.raises(ValueError, match=r"dt=0\.(18|2).*quad\.n_substeps >= \d+"):
        EnvConfig(dt=dt)
    EnvConfig(dt=dt, uav_model="kinematic")  # p' = u has no integrator to destabilize
    EnvConfig(dt=dt, quad=QuadrotorParams(n_substeps=12))  # ... and enough sub-steps work


@pytest.mark.parametrize(("changes", "field"), [
    ({"quad": QuadrotorParams(k_vel=2.0)}, "quad.k_vel"),
    ({"quad": QuadrotorParams(max_tilt=0.15)}, "max_tilt"),
    ({"v_max": 3.0}, "v_max"),
])
def test_a_quadrotor_the_shield_cannot_keep_safe_is_refused(changes, field) -> None:
    env = aeroground_env.parallel_env(n_pairs=2, **changes)  # the env alone is fine
    with pytest.raises(ValueError, match=field):
        CBFShield(env, ShieldConfig())
    kinematic = aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic", **changes)
    CBFShield(kinematic, ShieldConfig())  # the quadrotor checks are for the quadrotor only


def test_a_capacity_without_room_for_a_neighbour_is_refused() -> None:
    with pytest.raises(ValueError, match="capacity must be an integer >= 11"):
        ShieldConfig(capacity=7)


def test_a_non_finite_state_raises_at_once_naming_the_agent(monkeypatch) -> None:
    from aeroground_env import dynamics

    real = dynamics.step_quadrotor

    def diverging(state, u, params, dt):
        out = real(state, u, params, dt)
        out.vel[1] = np.nan
        return out

    env = aeroground_env.parallel_env(n_pairs=3)
    obs, _ = env.reset(seed=0)
    monkeypatch.setattr(dynamics, "step_quadrotor", diverging)
    with pytest.raises(NonFiniteStateError, match=r"step 1 .*uav_1"):
        env.step(NominalPolicy(env).act(obs))


def _crossings(env) -> int:
    """Bodies through a wall, the ceiling or the floor, from geometry."""
    cfg, ws = env.unwrapped.config, env.unwrapped.world_state()
    lx, ly = cfg.room_extent
    r_a, r_g = cfg.uav_radius, cfg.ugv_radius
    p = ws.uav_pos
    uav = ((p[:, 0] < r_a) | (p[:, 0] > lx - r_a) | (p[:, 1] < r_a) | (p[:, 1] > ly - r_a)
           | (p[:, 2] < r_a) | (p[:, 2] > cfg.room_height - r_a))
    g = ws.ugv_pose
    ugv = (g[:, 0] < r_g) | (g[:, 0] > lx - r_g) | (g[:, 1] < r_g) | (g[:, 1] > ly - r_g)
    return int(uav.sum() + ugv.sum())


@pytest.mark.slow
@pytest.mark.parametrize(("latency", "loss"), [(20, 0.9), (10, 0.7)])
def test_walls_floor_and_ceiling_hold_under_any_link(latency: int, loss: float) -> None:
    """Box, ceiling and floor rows use the agent's own state: no crossing however stale the
    Watcher's data (they were relaxed with the pair rows and a UAV reached z = 4.5 m)."""
    link = LinkConfig(latency=latency, loss=loss, jitter=1, seed=3)
    floor_gap = np.inf
    for policy, seed in ((AdversarialPolicy(), 0), (RandomPolicy(seed=1), 1)):
        env = CBFShield(aeroground_env.parallel_env(n_pairs=5, uav_model="kinematic",
                                                    landing_time=4.0, max_cycles=200),
                        ShieldConfig(link=link))
        obs, _ = env.reset(seed=seed)
        while env.agents:
            obs, *_ = env.step(policy.act(obs))
            assert _crossings(env) == 0
            ws = env.unwrapped.world_state()
            flying = ~ws.landed
            if flying.any():
                floor_gap = min(floor_gap, float(ws.uav_pos[flying, 2].min()))
    assert floor_gap >= uav_floor(env.unwrapped.config) - 1e-6


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_fast_matches_cvxpy_and_clarabel_on_the_shields_own_problems(model: str) -> None:
    """The new rows (funnel curvature rows, second-order rows, bounds from the walls) solved by
    the three backends: the same filtered velocities, from attacked states."""
    env = CBFShield(aeroground_env.parallel_env(n_pairs=4, uav_model=model, landing_time=0.0))
    policy = AdversarialPolicy(include_partner=True)
    obs, _ = env.reset(seed=2)
    compared = 0
    for step in range(60):
        actions = policy.act(obs)
        if step % 6 == 5:
            _, problem, fallback = env.qp_problem(actions)
            fast = solve(problem, "fast", fallback=fallback)
            for backend, tol in (("cvxpy", 1e-6), ("clarabel", 1e-5)):
                other = solve(problem, backend, fallback=fallback)
                np.testing.assert_array_equal(fast.status, other.status)
                np.testing.assert_allclose(fast.u, other.u, atol=tol)
            compared += int((np.abs(fast.u - problem.u_nom).max(axis=1) > 1e-6).sum())
        obs, *_ = env.step(actions)
        if not env.agents:
            break
    assert compared > 5  # the filter was correcting agents in the problems compared
