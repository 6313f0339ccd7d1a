"""The shield's guarantee for the system as simulated: refused configurations, no divergence, hard
walls under any link, and the backends agreeing on the new rows (docs/shield.md)."""

from __future__ import annotations

import dataclasses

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


# --- the accepted region is the derivation's assumptions (docs/shield.md, section 8) ----------
@pytest.mark.parametrize(("kwargs", "message"), [
    ({"class_k": lambda h: 5.0 * h}, "class_k needs class_k_slope"),
    ({"class_k": lambda h: -h, "class_k_slope": 5.0}, "not increasing"),
    ({"class_k": lambda h: 5.0 * h + 1.0, "class_k_slope": 5.0}, r"xi\(0\)"),
    ({"class_k": lambda h: 5.0 * h**3, "class_k_slope": 5.0}, "reaches"),
    ({"class_k": "5 h", "class_k_slope": 5.0}, "callable"),
    ({"class_k_slope": 5.0}, "set class_k too"),
])
def test_a_class_k_function_without_a_declared_slope_is_refused(kwargs, message) -> None:
    """Any callable was accepted, skipping kappa dt <= 1: lambda h: 50 h gave 3 cm deep wall
    and ceiling contacts, and even lambda h: -h ran."""
    with pytest.raises(ValueError, match=message):
        ShieldConfig(**kwargs)


def test_a_class_k_slope_too_steep_for_the_step_is_refused() -> None:
    steep = ShieldConfig(class_k=lambda h: 50.0 * h, class_k_slope=50.0)  # valid on its own
    env = aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic")
    with pytest.raises(ValueError, match=r"class_k_slope \* dt must be <= 1"):
        CBFShield(env, steep)
    CBFShield(env, ShieldConfig(class_k=lambda h: np.where(h < 1.0, 5.0 * h, 4.0 + h),
                                class_k_slope=5.0))


def test_switching_the_age_margin_off_needs_the_loud_opt_in() -> None:
    with pytest.raises(ValueError, match="unsafe_without_age_margin"):
        LinkConfig(latency=5, age_margin=False)
    LinkConfig(latency=5, age_margin=False, unsafe_without_age_margin=True)


@pytest.mark.parametrize(("changes", "field"), [
    ({"quad": QuadrotorParams(att_freq=12.0)}, "quad.att_freq"),
    ({"gamma": 0.17}, "gamma - uav_radius"),
])
def test_a_quadrotor_outside_the_rows_assumptions_is_refused(changes, field) -> None:
    """att_freq = 12 gave UAV-UAV, own-UGV and wall contacts; a gamma close to uav_radius left
    the floor row no room for the quadrotor's vertical tube (own-UGV touches)."""
    env = aeroground_env.parallel_env(n_pairs=2, **changes)
    with pytest.raises(ValueError, match=field):
        CBFShield(env, ShieldConfig())
    CBFShield(aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic", **changes),
              ShieldConfig())


def test_the_quadrotor_needs_a_margin_for_its_tube() -> None:
    env = aeroground_env.parallel_env(n_pairs=2)
    with pytest.raises(ValueError, match=r"margin=0\.0 is below"):
        CBFShield(env, ShieldConfig(margin=0.0))
    kinematic = aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic", wall_margin=0.0)
    CBFShield(kinematic, ShieldConfig(margin=0.0))  # exact rows: no tube to cover


@pytest.mark.parametrize("changes", [{"land_tol_xy": 0.3}, {"s_ag": 0.6}])
def test_a_geometry_where_docked_uavs_could_touch_is_refused(changes) -> None:
    """A docked UAV is part of its platform's body: the UGV-UGV radius must keep two docked
    UAVs (land_tol_xy + uav_radius from their UGVs' axes) apart, and the UAV-vs-UGV radius must
    hold a docked UAV (two UGVs carrying docked UAVs, reversing back to back, overlapped the
    UAVs by 1.8-4.8 cm in accepted geometries)."""
    with pytest.raises(ValueError, match="docked UAV counts as part of its platform"):
        EnvConfig(**changes)


def test_the_floor_row_clears_every_platform_by_gamma_minus_the_radius() -> None:
    cfg = EnvConfig()
    assert uav_floor(cfg) - cfg.uav_radius - cfg.platform_height == pytest.approx(
        cfg.gamma - cfg.uav_radius)
    assert uav_floor(cfg) < cfg.platform_height + cfg.gamma + ShieldConfig().landing_margin


# --- lemmas 1-3 on sampled states (train/sampled.py; the campaign: docs/shield.md) -------
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("scene", ["crowd", "platforms"])
def test_the_backup_meets_every_hard_row_on_sampled_states(model, scene) -> None:
    """Crowds pinned at the bounds, UAVs on other platforms' spheres while those UGVs ram them,
    docked UAVs: one command (stop, or the quadrotor's partial brake) meets every hard row of
    every agent, every hard QP is solved, and (kinematic) the successor stays in the set."""
    from train.sampled import run

    report = run(model, 1500, 12, seed=1, scene=scene)
    assert report.agent_states >= 1500
    assert report.failures == 0, report.line()
    if scene == "crowd":  # no platform near: nothing may give way
        assert report.relaxed == 0, report.line()


def test_without_the_platform_caps_the_sampled_check_finds_rammed_uavs(monkeypatch) -> None:
    """The check can fail: UGVs that do not yield leave the UAVs' backup short of their rows
    against platforms and docked UAVs."""
    from shields.filter import ShieldFilter
    from train.sampled import run

    monkeypatch.setattr(ShieldFilter, "platform_caps",
                        lambda self, state, sel, age: np.full(2 * state.n_pairs, np.inf))
    report = run("kinematic", 1500, 12, seed=1, scene="platforms")
    assert report.backup_failures > 0 and "row" in report.failures_by_kind


# --- lemma 5: first-order agents on a late link (data of any age up to max_age) ---------------
@pytest.mark.parametrize("age", [1, 5, 20])
@pytest.mark.parametrize("scene", ["crowd", "platforms"])
def test_late_data_keeps_the_first_order_lemmas_on_sampled_states(age, scene) -> None:
    """Every agent's data taken ``age`` steps before, at a past state from which everyone moved
    at up to its worst speed: stop still meets every hard row, every hard QP is solved, and the
    true successor stays in the shield's set (UAV-UAV, docked UAVs, other platforms, UGV-UGV,
    the box)."""
    from train.sampled import run

    # 6 pairs: every neighbour fits the default capacity, at any age (a row dropped for capacity
    # on a late link is the open case: docs/shield.md, section 7)
    report = run("kinematic", 1500, 6, seed=2, scene=scene, age=age)
    assert report.agent_states >= 1500 and report.overflow_samples == 0
    assert report.failures == 0, report.line()


@pytest.mark.parametrize("age", [5, 20])
@pytest.mark.parametrize("scene", ["crowd", "platforms"])
def test_on_a_late_link_the_quadrotors_brake_meets_every_row_on_sampled_states(age,
                                                                               scene) -> None:
    """The quadrotor's late rows (docs/shield.md, section 7): its partial brake meets every
    hard row of every agent at any data age, so no hard QP gives way. (A pair row past the
    boundary of its lower bound once asked to recover faster than the brake can: 406 misses in
    3 023 agent-states, platforms, age 5.)"""
    from train.sampled import run

    report = run("dynamic", 1500, 16, seed=9, scene=scene, age=age)
    assert report.backup_failures == 0 and report.fallback == 0, report.line()
    assert report.charge_failures == 0, report.line()


def test_platforms_faster_than_the_quadrotors_late_rows_charge_fail_the_sampled_check(
        monkeypatch) -> None:
    """The check can fail: UGV caps twice what the quadrotors' late rows charge their
    platforms for. (The previous rows charged the cap at the data's distance, not at the
    true distance's bound ``|r| + rho``: 1 213 short rows in 3 018 agent-states, platforms,
    16 pairs, age 5, seed 9.)"""
    from shields.filter import ShieldFilter
    from train.sampled import run

    caps = ShieldFilter.platform_caps
    monkeypatch.setattr(ShieldFilter, "platform_caps",
                        lambda self, state, sel, age: 2.0 * caps(self, state, sel, age))
    report = run("dynamic", 1500, 16, seed=9, scene="platforms", age=5)
    assert report.charge_failures > 0, report.line()


@pytest.mark.parametrize("seed", [1, 2])
def test_on_a_late_link_the_nominal_lands_every_quadrotor(seed) -> None:
    """Latency 10 (0.5 s) with 70 % loss, 4 quadrotors, landing signal at 2 s: every pair lands
    within 15 s, no body contact (from geometry). (Before the platforms and the UAVs' rows
    split the budget, each UAV's row against a platform or a docked UAV was charged all of it:
    1 and 2 of the 4 landed.)"""
    from train.attacks import geometric_contacts

    link = LinkConfig(latency=10, loss=0.7, jitter=1)
    env = CBFShield(aeroground_env.parallel_env(n_pairs=4, uav_model="dynamic", landing_time=2.0,
                                                max_cycles=300), ShieldConfig(link=link))
    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=seed)
    contacts = 0
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
        found = geometric_contacts(env.unwrapped.world_state(), env.unwrapped.config)
        contacts += sum(int(np.count_nonzero(v)) for v in found.values())
    assert env.unwrapped.world_state().landed.all()
    assert contacts == 0


def test_late_data_that_overflows_the_capacity_keeps_the_lemmas_on_sampled_states() -> None:
    """16 pairs, data 20 steps old, the ideal link's capacity (20): most agents' data drops rows
    for capacity. Each dropped row still holds: the agent's speed cap keeps its own side, and
    the platforms yield to the rows against them (``constraints.with_yield_rows``)."""
    from train.sampled import run

    report = run("kinematic", 5000, 16, seed=9, scene="platforms", age=20, capacity=20)
    assert report.overflow_samples > 0
    assert report.failures == 0, report.line()


def test_without_the_yield_rows_overflowing_late_data_lets_platforms_ram(monkeypatch) -> None:
    """The check can fail: a UAV that dropped its row against a platform stops (its speed cap),
    and the platform, which never saw the row, drives into it."""
    import shields.constraints
    from train.sampled import run

    monkeypatch.setattr(shields.constraints, "with_yield_rows", lambda data, *_: data)
    report = run("kinematic", 5000, 16, seed=9, scene="platforms", age=20, capacity=20)
    assert report.overflow_successor_failures > 0, report.line()


def test_the_previous_late_link_rows_fail_the_sampled_check(monkeypatch) -> None:
    """The check can fail: the previous release's late-link rows (a radius inflated by the
    neighbour's reach, the escape split, the platforms' stale velocities) leave stop short of
    its rows and let successors out of the set."""
    from shields.watcher import Watcher
    from train.sampled import run

    monkeypatch.setattr(Watcher, "age_robust", lambda self, age_margin: False)
    report = run("kinematic", 1500, 12, seed=2, scene="platforms", age=5)
    assert report.backup_failures > 0 and report.successor_failures > 0, report.line()


# --- lemma 6: on a late link each UGV yields to its own UAV's funnel --------------------------
@pytest.mark.parametrize("age", [5, 20])
def test_on_a_late_link_the_kinematic_funnel_is_hard_on_sampled_states(age) -> None:
    """UAVs just above their own funnel (on it, 1 mm above, a few cm above) while their UGVs
    flee or drive at them, among rammed and docked neighbours, data ``age`` steps old: stop
    meets every row, the funnel's included, no QP gives way, and the true successor stays
    above the shield's funnel."""
    from train.sampled import run

    report = run("kinematic", 1500, 6, seed=3, scene="platforms", age=age)
    assert report.agent_states >= 1500 and report.overflow_samples == 0
    assert report.failures == 0 and report.relaxed == 0, report.line()


def test_without_the_funnel_caps_the_sampled_check_finds_uavs_left_behind(monkeypatch) -> None:
    """The check can fail: a UGV that does not yield to its UAV's funnel leaves the UAV's stop
    short of its funnel rows."""
    import shields.filter
    from train.sampled import run

    monkeypatch.setattr(shields.filter, "platform_speed_caps",
                        lambda rel, **_: np.full(len(rel), np.inf))
    report = run("kinematic", 1500, 6, seed=3, scene="platforms", age=5)
    assert report.backup_failures > 0, report.line()


def test_the_funnel_cap_keeps_a_still_uav_inside_its_funnel() -> None:
    """``platform_speed_caps``: a platform that moves at its cap, in any direction, leaves a
    still UAV's funnel at ``h+ >= (1 - kappa dt) h`` (exact funnel, no rows); below the funnel
    the platform stops; high above it, it is free."""
    from shields.barriers import landing_funnel
    from shields.funnel import platform_speed_caps
    from shields.watcher import Watcher

    cfg = EnvConfig(n_pairs=1, uav_model="kinematic")
    shield = ShieldConfig(link=LinkConfig(latency=5))
    w = Watcher(cfg, shield)
    rng = np.random.default_rng(0)
    p = 20_000
    rel = np.column_stack([rng.normal(size=(p, 2)) * 0.5, np.zeros(p)])
    l2 = rel[:, 0] ** 2 + rel[:, 1] ** 2
    rel[:, 2] = (cfg.beta * cfg.alpha * l2 * np.exp(-cfg.alpha * l2) + w.gamma
                 + rng.choice([0.0, 1e-3, 0.02, 0.2], p))
    kwargs = dict(convexity=w.convexity, xi=w.xi, alpha=cfg.alpha, beta=cfg.beta,
                  gamma=w.gamma, dt=cfg.dt)
    cap = np.minimum(platform_speed_caps(rel, **kwargs), w.platform_speed)
    angle = rng.uniform(0.0, 2.0 * np.pi, p)
    delta = cap[:, None] * cfg.dt * np.column_stack([np.cos(angle), np.sin(angle)])
    zero = np.zeros((p, 2))
    h = landing_funnel(rel, zero, cfg.alpha, cfg.beta, w.gamma).h
    moved = rel - np.column_stack([delta, np.zeros(p)])
    after = landing_funnel(moved, zero, cfg.alpha, cfg.beta, w.gamma).h
    assert np.all(after >= (1.0 - shield.kappa * cfg.dt) * h - 1e-12)
    assert np.any(cap < 0.1) and np.any(cap >= w.platform_speed)  # it binds, and not always
    below = rel.copy()
    below[:, 2] -= 0.01 + (h - h.min())
    assert np.all(platform_speed_caps(below, **kwargs) == 0.0)


def test_on_a_late_link_a_uav_lands_on_what_its_pair_measures() -> None:
    """The own platform is the pair's own measurement: a UAV's funnel rows on a late link are
    taken at its UGV's current platform, not at the Watcher's snapshot."""
    from shields.constraints import AGC
    from shields.watcher import Watcher

    cfg = EnvConfig(n_pairs=3, uav_model="kinematic")
    late = Watcher(cfg, ShieldConfig(link=LinkConfig(latency=4)))
    state = aeroground_env.parallel_env(config=cfg).unwrapped
    state.reset(seed=3)
    now = state.world_state()
    data = late.select(now).data
    moved = dataclasses.replace(now, ugv_pose=now.ugv_pose + np.array([0.3, -0.2, 0.0]))
    fresh = late.own_platform_now(moved, data)
    own = data.kind[:3] == AGC
    np.testing.assert_allclose(fresh.point[:3][own][:, :2], moved.ugv_pose[:, :2])
    assert not np.allclose(data.point[:3][own][:, :2], moved.ugv_pose[:, :2])
