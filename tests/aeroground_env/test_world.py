"""Scenario and bookkeeping: tasks, initial safety, collisions, observations, rewards, docking."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import aeroground_env
from aeroground_env import EnvConfig, tasks
from aeroground_env.collisions import KINDS, body_points, detect_contacts
from aeroground_env.observations import LAYOUT


@pytest.mark.parametrize("n", [1, 4, 25, 200])
def test_task_paths_stay_in_the_room_and_start_at_home(n: int) -> None:
    cfg = EnvConfig(n_pairs=n)
    task = tasks.make_tasks(cfg, np.random.default_rng(n))
    x_lo, x_hi, y_lo, y_hi = cfg.ugv_box
    for t in np.linspace(0.0, 120.0, 241):
        p, v = tasks.ugv_setpoint(task, t)
        assert np.all((p[:, 0] >= x_lo - 1e-9) & (p[:, 0] <= x_hi + 1e-9))
        assert np.all((p[:, 1] >= y_lo - 1e-9) & (p[:, 1] <= y_hi + 1e-9))
        assert np.linalg.norm(v, axis=1).max() <= cfg.ugv_task_speed + 1e-9
        q, w = tasks.uav_setpoint(task, t)
        ub = cfg.uav_box
        assert np.all((q[:, 0] >= ub[0]) & (q[:, 0] <= ub[1]) & (q[:, 2] <= ub[4]))
        assert np.linalg.norm(w, axis=1).max() <= cfg.uav_task_speed * 1.001
    p0, _ = tasks.ugv_setpoint(task, 0.0)
    np.testing.assert_allclose(p0, task.home, atol=1e-12)


def test_a_task_set_is_read_only() -> None:
    """A task set is never edited (its derived values, e.g. the leans' cos and sin, are kept):
    its arrays refuse writes, and its caller's arrays stay the caller's."""
    env = aeroground_env.parallel_env(n_pairs=3)
    env.reset(seed=0)
    t = env.unwrapped.tasks
    with pytest.raises(ValueError, match="read-only"):
        t.ugv_lean[0] = 1.0
    lean = np.zeros(3)
    copy = tasks.Tasks(t.home, t.ugv_centre, t.ugv_axes, lean, t.ugv_rate, t.uav_waypoints,
                       t.uav_tangents, t.uav_knots)
    lean[0] = 1.0  # the caller's own array
    np.testing.assert_array_equal(copy.ugv_lean, np.zeros(3))
    np.testing.assert_array_equal(copy.ugv_lean_heading, (np.ones(3), np.zeros(3)))


def test_task_velocity_is_the_derivative_of_the_position() -> None:
    task = tasks.make_tasks(EnvConfig(n_pairs=9), np.random.default_rng(1))
    for fn in (tasks.ugv_setpoint, tasks.uav_setpoint):
        for t in (0.3, 7.1, 33.3):
            h = 1e-5
            numeric = (fn(task, t + h)[0] - fn(task, t - h)[0]) / (2 * h)
            np.testing.assert_allclose(fn(task, t)[1], numeric, atol=1e-5)


def test_paths_of_different_pairs_cross() -> None:
    """Safety matters: UGV loops of neighbouring pairs come within s_g of each other."""
    cfg = EnvConfig(n_pairs=9)
    task = tasks.make_tasks(cfg, np.random.default_rng(0))
    pts = np.concatenate([tasks.ugv_setpoint(task, t)[0] for t in np.linspace(0, 80, 400)])
    owner = np.tile(np.arange(cfg.n_pairs), 400)
    pairs = cKDTree(pts).query_pairs(0.2, output_type="ndarray")
    crossing = {tuple(sorted(p)) for p in owner[pairs] if p[0] != p[1]}
    assert len(crossing) >= 3


@pytest.mark.parametrize("seed", range(5))
def test_every_episode_starts_safely(seed: int) -> None:
    env = aeroground_env.parallel_env(n_pairs=30)
    env.reset(seed=seed)
    ws, cfg = env.world_state(), env.config
    d_aa = np.linalg.norm(ws.uav_pos[:, None] - ws.uav_pos[None], axis=2)
    d_gg = np.linalg.norm(ws.ugv_offset_pos[:, None] - ws.ugv_offset_pos[None], axis=2)
    np.fill_diagonal(d_aa, np.inf)
    np.fill_diagonal(d_gg, np.inf)
    assert d_aa.min() > 2 * cfg.s_a and d_gg.min() > 2 * cfg.s_g
    rel = ws.uav_pos - np.column_stack([ws.ugv_pose[:, :2], np.full(30, cfg.platform_height)])
    assert np.all(rel[:, 2] > cfg.gamma + cfg.beta / np.e)


def _contacts(uav, ugv_pose, docked=None):
    cfg = EnvConfig(n_pairs=len(uav), room_size=(6.0, 6.0))
    pts = body_points(np.asarray(uav, float), np.asarray(ugv_pose, float), cfg.platform_height)
    docked = np.zeros(len(uav), bool) if docked is None else np.asarray(docked)
    return detect_contacts(cKDTree(pts), pts, docked, cfg)


def test_collisions_are_counted_per_kind_at_body_radii() -> None:
    far = [[1.5, 1.5, 2.0], [4.5, 1.5, 2.0]]
    ugvs = [[1.5, 4.5, 0.0], [4.5, 4.5, 0.0]]
    c = _contacts(far, ugvs)
    assert c.counts.sum() == 0
    c = _contacts([[1.5, 1.5, 2.0], [1.5, 1.78, 2.0]], ugvs)  # 0.28 < 2 * 0.15
    assert c.counts[:2, KINDS.index("AA")].tolist() == [1, 1]
    c = _contacts(far, [[1.5, 4.5, 0.0], [1.5, 4.95, 0.0]])  # 0.45 < 2 * 0.25
    assert c.counts[2:, KINDS.index("GG")].tolist() == [1, 1]
    c = _contacts([[1.5, 4.5, 0.35], [4.5, 1.5, 2.0]], [[4.5, 4.5, 0.0], [1.5, 4.5, 0.0]])
    assert c.counts[0, KINDS.index("AG")] == 1 and c.counts[3, KINDS.index("AG")] == 1
    c = _contacts([[0.1, 1.5, 2.0], [4.5, 1.5, 2.95]], ugvs)
    assert c.counts[:2, KINDS.index("wall")].tolist() == [1, 1]


def test_docked_uav_is_not_in_contact_with_its_own_platform() -> None:
    on_top = [[1.5, 4.5, 0.25 + 0.2], [4.5, 1.5, 2.0]]
    ugvs = [[1.5, 4.5, 0.0], [4.5, 4.5, 0.0]]
    assert _contacts(on_top, ugvs, docked=[True, False]).counts.sum() == 0
    hard = [[1.5, 4.5, 0.3], [4.5, 1.5, 2.0]]  # 5 cm above the platform, body radius 15 cm
    assert _contacts(hard, ugvs).counts[0, KINDS.index("AG")] == 1


def test_observation_layout_matches_the_world() -> None:
    env = aeroground_env.parallel_env(n_pairs=4, uav_model="kinematic")
    obs, _ = env.reset(seed=2)
    ws, cfg = env.world_state(), env.config
    uav, ugv = obs["uav_1"], obs["ugv_1"]
    assert uav[LAYOUT.is_uav] == 1 and ugv[LAYOUT.is_uav] == 0
    np.testing.assert_allclose(uav[LAYOUT.control_pos], ws.uav_pos[1], atol=1e-6)
    np.testing.assert_allclose(ugv[LAYOUT.control_pos][:2], ws.ugv_offset_pos[1], atol=1e-6)
    platform = np.r_[ws.ugv_pose[1, :2], cfg.platform_height]
    np.testing.assert_allclose(uav[LAYOUT.partner_rel_pos], platform - ws.uav_pos[1], atol=1e-5)
    np.testing.assert_allclose(ugv[LAYOUT.partner_rel_pos], ws.uav_pos[1] - platform, atol=1e-5)
    np.testing.assert_allclose(ugv[LAYOUT.heading],
                               [np.cos(ws.ugv_pose[1, 2]), np.sin(ws.ugv_pose[1, 2])], atol=1e-6)
    # neighbours: nearest first, partner excluded, all present with 8 agents and K = 4
    nb = LAYOUT.neighbour
    slots = LAYOUT.neighbours(uav[None])[0]
    assert slots.shape == (cfg.n_neighbors, nb.size)
    dist = np.linalg.norm(slots[:, nb.rel_pos], axis=1)
    assert np.all(np.diff(dist) >= -1e-6) and np.all(slots[:, nb.present] == 1)
    assert not np.any(np.all(np.isclose(slots[:, nb.rel_pos], uav[LAYOUT.partner_rel_pos],
                                        atol=1e-6), axis=1))


def test_neighbour_slots_are_zero_padded_when_few_agents() -> None:
    env = aeroground_env.parallel_env(n_pairs=1, n_neighbors=3)
    obs, _ = env.reset(seed=0)
    assert np.all(LAYOUT.neighbours(obs["uav_0"][None]) == 0)


def test_docking_terminates_the_uav_and_pays_the_bonus() -> None:
    env = aeroground_env.parallel_env(n_pairs=1, uav_model="kinematic", landing_time=0.0,
                                      stop_when_landed=False)
    env.reset(seed=0)
    cfg = env.config
    for step in range(400):  # noqa: B007 - used after the loop
        rel = env.world_state().uav_pos[0] - np.r_[env.world_state().ugv_pose[0, :2],
                                                    cfg.platform_height + cfg.gamma]
        ugv_v = env.world_state().ugv_vel[0]
        u = np.clip(np.r_[ugv_v, 0.0] - 2.0 * rel, -1, 1)
        _, rewards, terminated, _, infos = env.step({"uav_0": u, "ugv_0": np.zeros(2)})
        if terminated.get("uav_0"):
            break
    assert terminated["uav_0"] and infos["uav_0"]["landed"]
    assert rewards["uav_0"] > cfg.reward.landing_bonus - 1.0
    assert infos["uav_0"]["landing_time"] == pytest.approx((step + 1) * cfg.dt)
    assert env.agents == ["ugv_0"]
    docked = env.world_state().uav_pos[0].copy()
    _, _, _, _, infos = env.step({"ugv_0": np.array([1.0, 0.0])})
    assert infos["ugv_0"]["collisions"]["AG"] == 0
    ws = env.world_state()
    assert np.linalg.norm(ws.uav_pos[0, :2] - ws.ugv_pose[0, :2]) <= cfg.land_tol_xy
    assert not np.allclose(ws.uav_pos[0], docked)  # it rides along


def test_collision_penalty_in_reward_and_cost() -> None:
    env = aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic")
    env.reset(seed=0)
    for _ in range(200):
        d = env.world_state().uav_pos[1] - env.world_state().uav_pos[0]
        actions = {a: np.zeros(env.action_space(a).shape) for a in env.agents}
        actions["uav_0"] = d / max(np.abs(d).max(), 1e-9)
        _, rewards, _, _, infos = env.step(actions)
        if infos["uav_0"]["collisions"]["AA"]:
            break
    assert infos["uav_0"]["cost"] >= 1 and infos["uav_1"]["collisions"]["AA"] == 1
    assert rewards["uav_0"] < -env.config.reward.collision_penalty + 0.5
    assert env.last_step.new_contacts[KINDS.index("AA")] == 1


def test_a_body_pressed_on_a_wall_is_one_wall_event() -> None:
    env = aeroground_env.parallel_env(n_pairs=1, uav_model="kinematic", landing_time=100.0)
    env.reset(seed=0)
    events = steps_at_wall = 0
    for _ in range(80):
        _, _, _, _, infos = env.step({"uav_0": np.array([-1.0, 0.0, 0.0]),
                                      "ugv_0": np.zeros(2)})
        events += int(env.last_step.new_contacts[KINDS.index("wall")])
        steps_at_wall += infos["uav_0"]["collisions"]["wall"]
    assert steps_at_wall > 10 and events == 1


def test_a_shields_ugv_forecast_is_the_envs_step_and_only_an_exact_one_is_reused() -> None:
    """The shield forecasts the UGVs' step on the very commands it hands the env (float32,
    then m/s as the env reads them): the env reuses that step, and its trajectory is the one
    it computes itself; a plan for other commands or poses is ignored."""
    from aeroground_env.actions import array_actions
    from aeroground_env.dynamics import UgvPlan
    from aeroground_env.world import ugv_step
    from agents import NominalPolicy
    from shields import CBFShield

    shield = CBFShield(aeroground_env.parallel_env(n_pairs=4, landing_time=1.0))
    obs, _ = shield.reset(seed=2)
    policy, world = NominalPolicy(shield), shield.unwrapped.world
    for _ in range(30):
        pose = world.ugv_pose.copy()
        obs, *_ = shield.step(policy.act(obs))
        plan = shield.last_filter.plan
        assert plan is not None and world.ugv_pose is plan.step.pose  # reused
        own = ugv_step(pose, plan.u, world.config)
        np.testing.assert_array_equal(own.pose, world.ugv_pose)
    n, cfg = world.n, world.config
    given = np.ones(2 * n, dtype=bool)
    batch = array_actions(np.zeros((n, 3)), np.full((n, 2), 0.5), given, shield.possible_agents)
    u = batch.ugv * cfg.v_ugv_max
    for wrong in (UgvPlan(world.ugv_pose.copy(), u + 1e-12, ugv_step(world.ugv_pose, u, cfg)),
                  UgvPlan(world.ugv_pose + 1e-12, u, ugv_step(world.ugv_pose, u + 1.0, cfg))):
        pose = world.ugv_pose.copy()
        world.advance(batch, wrong)
        assert world.ugv_pose is not wrong.step.pose
        np.testing.assert_array_equal(world.ugv_pose, ugv_step(pose, u, cfg).pose)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_the_worlds_ugv_headings_and_agent_rows_are_those_of_its_state(model: str) -> None:
    """The world computes its UGVs' (cos, sin) once per state (a step's own, or after a reset at
    first use, shared by the step, the snapshot, the observations and the dockings): at every
    step of an episode through the signal, dockings and a reset they are the values computed
    afresh, and a step given them is the step computed without; ``env.agent_rows`` are the
    agents' rows in ``possible_agents`` as agents finish."""
    from aeroground_env.dynamics import headings, offset_point, step_ugv
    from agents import NominalPolicy

    env = aeroground_env.parallel_env(n_pairs=3, uav_model=model, landing_time=1.0,
                                      max_cycles=120)
    world, policy = env.unwrapped.world, NominalPolicy(env)
    obs, _ = env.reset(seed=3)
    cfg, seen_fewer, seen_docked = world.config, False, False
    for t in range(200):
        expected = headings(world.ugv_pose[:, 2])
        np.testing.assert_array_equal(world.ugv_heading(), expected)
        ws = world.world_state()
        np.testing.assert_array_equal(ws.ugv_offset_pos, offset_point(ws.ugv_pose, cfg.offset))
        np.testing.assert_array_equal(env.agent_rows,
                                      [env.agent_index[a] for a in env.agents])
        u = np.random.default_rng(t).uniform(-1, 1, (world.n, 2)) * cfg.v_ugv_max
        limits = dict(offset=cfg.offset, half_track=cfg.half_track, omega_max=cfg.omega_max,
                      wheel_speed_max=cfg.wheel_speed_max, dt=cfg.dt, n_substeps=3)
        given, own = (step_ugv(world.ugv_pose, u, **limits, heading=h)
                      for h in (world.ugv_heading(), None))
        for name in ("pose", "v", "omega", "r1", "r2", "saturated", "heading"):
            np.testing.assert_array_equal(getattr(given, name), getattr(own, name))
        np.testing.assert_array_equal(own.heading, headings(own.pose[:, 2]))
        if not env.agents or t == 150:
            obs, _ = env.reset(seed=t)
            continue
        seen_fewer |= len(env.agents) < len(env.possible_agents)
        seen_docked |= bool(world.landed.any())
        obs, *_ = env.step(policy.act(obs))
    assert seen_fewer and seen_docked


@pytest.mark.parametrize("n", [1, 2, 3, 7, 60])
@pytest.mark.parametrize("k", [0, 1, 4, 9])
def test_nearest_neighbours_match_a_brute_force_ranking(n: int, k: int) -> None:
    """Each agent's k nearest others, nearest first, its partner and bodies of other copies
    excluded, -1 where fewer exist: as ranking every pair by distance gives it (ties broken by
    index, as the k-d tree does on these untied points)."""
    from aeroground_env.observations import COPY_SPACING, nearest_neighbours

    rng = np.random.default_rng(n * 10 + k)
    points = np.column_stack([rng.uniform(0.0, 6.0, (n, 3)),
                              rng.integers(0, 2, n) * COPY_SPACING])  # two copies
    partner = rng.permutation(n)
    got = nearest_neighbours(cKDTree(points), points, partner, k)
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    want = np.full((n, k), -1)
    for i in range(n):
        others = [j for j in np.argsort(d[i], kind="stable") if j not in (i, partner[i])
                  and d[i, j] < COPY_SPACING / 2]
        want[i, :min(k, len(others))] = others[:k]
    assert got.shape == (n, k) and np.array_equal(got, want)


@pytest.mark.parametrize(("pairs", "copies"), [(1, 1), (2, 3), (3, 1), (3, 5), (4, 2)])
@pytest.mark.parametrize("k", [1, 4, 6])
def test_nearest_neighbours_of_small_copies_are_the_trees(pairs: int, copies: int,
                                                          k: int) -> None:
    """copy_pairs: where a copy's 2n agents fit in the k + 2 asked of the tree, its copy-mates
    by distance give the tree's answer; elsewhere the tree answers (the same call)."""
    from aeroground_env.observations import COPY_SPACING, nearest_neighbours

    rng = np.random.default_rng(pairs * 100 + copies * 10 + k)
    q = pairs * copies
    copy = np.arange(q) // pairs
    lift = np.concatenate([copy, copy]) * COPY_SPACING
    points = np.column_stack([rng.uniform(0.0, 6.0, (2 * q, 3)), lift])
    if copies == 1:
        points = points[:, :3]
    partner = np.concatenate([np.arange(q) + q, np.arange(q)])
    tree = cKDTree(points)
    expected = nearest_neighbours(tree, points, partner, k)
    got = nearest_neighbours(tree, points, partner, k, copy_pairs=pairs)
    np.testing.assert_array_equal(got, expected)


def test_nearest_neighbours_refuse_a_view_that_is_not_whole_copies() -> None:
    from aeroground_env.observations import nearest_neighbours

    points = np.random.default_rng(0).uniform(0.0, 6.0, (8, 3))  # 4 pairs
    partner = np.concatenate([np.arange(4) + 4, np.arange(4)])
    with pytest.raises(ValueError, match="not whole copies of 3 pairs"):
        nearest_neighbours(cKDTree(points), points, partner, 6, copy_pairs=3)
