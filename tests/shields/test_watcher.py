"""The Watcher: paper's row counts, capacity handling, and exact (safe) pruning."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from aeroground_env import EnvConfig
from shields import ShieldConfig, Watcher
from shields.constraints import AA, AGC, AGC_ROWS, AGO, BOX, GG, PAD, UAV_BOX_ROWS
from shields.link import LinkConfig
from shields.qp import QPProblem, Status, solve


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_full_row_counts_and_links_match_the_paper(n: int, model: str, make_state) -> None:
    cfg = EnvConfig(n_pairs=n, uav_model=model)
    ws = make_state(cfg, np.random.default_rng(n))
    full = Watcher(cfg).select(ws, prune=False)
    assert full.full_rows_uav == 2 * n + 4 and full.full_rows_ugv == n + 3
    assert full.links_star == 2 * n and full.links_full == 2 * n * (2 * n - 1)
    # unpruned, every flying UAV has the paper's 5 box + 1 AGC + (N-1) AA + (N-1) AGO rows,
    # plus the shield's floor row and (kinematic) 3 rows bounding the funnel's curvature
    kinds = full.uav.kind
    # the funnel's row, and where it is convex within a step's reach its curvature rows
    # (kinematic: 3 chord rows; dynamic: the horizontal speed row)
    funnel = (kinds == AGC).sum(1)
    assert set(funnel) <= ({1, 2} if model == "dynamic" else {1, AGC_ROWS})
    assert UAV_BOX_ROWS == 6 and np.all((kinds == BOX).sum(1) == UAV_BOX_ROWS)
    assert np.all((kinds == AA).sum(1) == n - 1) and np.all((kinds == AGO).sum(1) == n - 1)
    np.testing.assert_array_equal(full.uav.n_active, 2 * n + 4 + 1 + (funnel - 1))
    np.testing.assert_array_equal(full.ugv.n_active, n + 3)
    assert np.all((full.ugv.kind == GG).sum(1) == n - 1)


def test_pruned_rows_are_a_subset_ordered_and_padded(make_state) -> None:
    cfg = EnvConfig(n_pairs=40, uav_model="kinematic")
    ws = make_state(cfg, np.random.default_rng(0), spread=0.4)
    sel = Watcher(cfg).select(ws)
    # padded to the most rows any agent of the block has (box, the funnel's 4 rows, its data
    # slots), at most the capacity (20); the data to the most slots any agent fills
    count = sel.data.count
    assert sel.uav.A.shape == (40, 6 + 3 + count[:40].max(), 3)
    assert sel.ugv.A.shape == (40, 4 + count[40:].max(), 2)
    assert sel.uav.A.shape[1] <= 20 and sel.ugv.A.shape[1] <= 20
    assert sel.data.kind.shape[1] == count.max() > 0
    real = sel.uav.kind != PAD
    assert np.all(sel.uav.A[~real] == 0) and np.all(sel.uav.b[~real] == 0)
    assert np.all(real[:, :6]) and np.all(sel.uav.kind[:, :6] == BOX)
    # the own landing funnel's main row points at the pair's own UGV (its curvature rows before)
    main = UAV_BOX_ROWS + AGC_ROWS - 1
    np.testing.assert_array_equal(sel.uav.other[:, main], np.arange(40) + 40)
    assert np.all(sel.uav.kind[:, main] == AGC)
    # neighbour rows: most urgent first (the speed up to which the row holds for any command)
    real_nb = sel.uav.kind[:, main + 1:] != PAD
    assert real_nb.sum() > 20
    watcher = Watcher(cfg)
    for row in range(40):
        cols = np.flatnonzero(real_nb[row]) + main + 1
        other = sel.uav.other[row, cols]
        kinds = sel.uav.kind[row, cols]
        point = np.where((kinds == AA)[:, None], ws.uav_pos[other % 40], np.column_stack(
            [ws.ugv_pose[other % 40, :2], np.full(len(cols), cfg.platform_height)]))
        own = np.repeat(ws.uav_pos[row][None], len(cols), axis=0)
        slots = slice(1, len(cols) + 1)
        urgency = watcher._speed_cap(own, point, kinds, sel.data.shared[row, slots],
                                     sel.data.escape[row, slots])
        assert np.all(np.diff(urgency) >= -1e-12)
    assert sel.uav.n_active.mean() < sel.full_rows_uav


def test_overflow_keeps_the_most_critical_and_caps_the_speed(make_state) -> None:
    cfg = EnvConfig(n_pairs=30, uav_model="kinematic")
    ws = make_state(cfg, np.random.default_rng(1), spread=0.15)
    small = Watcher(cfg, ShieldConfig(capacity=12)).select(ws)
    assert small.uav.overflow.sum() > 0
    assert small.data.count[:30].max() <= 12 - UAV_BOX_ROWS - (AGC_ROWS - 1)
    capped = np.isfinite(small.data.speed_cap)
    np.testing.assert_array_equal(capped, small.data.overflow > 0)


def _solve(block, u_nom, limit):
    dim = block.A.shape[2]
    problem = QPProblem(u_nom, block.A, block.b, np.full(dim, -limit), np.full(dim, limit))
    return solve(problem, "fast")


@pytest.mark.parametrize("spread", [1.0, 0.5, 0.25])
@pytest.mark.parametrize("pairwise", ["shared", "paper"])
def test_pruning_is_safe_and_exact(spread: float, pairwise: str, make_state) -> None:
    """With Watcher-selected rows, the filtered actions satisfy every all-pairs condition: each
    row against an agent that does not avoid this one, and for two filtered agents the pair's
    condition, which the two shared rows split between them (by how freely each can move apart,
    so a far pair's split rows need not be redundant on their own). With the paper's unsplit
    rows the pruned solution equals the all-pairs one."""
    cfg = EnvConfig(n_pairs=20, uav_model="kinematic")
    watcher = Watcher(cfg, ShieldConfig(pairwise=pairwise, capacity=64))
    rng = np.random.default_rng(int(spread * 100))
    checked = 0
    for _ in range(25):
        ws = make_state(cfg, rng, spread=spread, landed_share=0.2)
        pruned, full = watcher.select(ws), watcher.select(ws, prune=False)
        assert pruned.uav.overflow.sum() == 0 and pruned.ugv.overflow.sum() == 0
        u, ok = _solve_pruned(pruned, full, cfg, rng, exact=pairwise == "paper")
        checked += _check_all_pairs(full, u, ok, watcher, ws, pairwise == "shared")
    assert checked > 200  # filtered actions checked against every all-pairs condition


def _solve_pruned(pruned, full, cfg, rng, exact: bool) -> tuple[np.ndarray, np.ndarray]:
    """Filter random nominal commands with the pruned rows: u (2N, 3) and ok (2N,) (optimal).
    ``exact``: the full rows must give the same solution (the paper's unsplit rows)."""
    n2 = 2 * cfg.n_pairs
    u, ok = np.zeros((n2, 3)), np.zeros(n2, dtype=bool)
    for block, fblock, limit in ((pruned.uav, full.uav, cfg.v_max),
                                 (pruned.ugv, full.ugv, cfg.v_ugv_max)):
        dim = block.A.shape[2]
        u_nom = rng.uniform(-1, 1, (len(block.agents), dim)) * limit
        sol = _solve(block, u_nom, limit)
        u[block.agents, :dim], ok[block.agents] = sol.u, sol.status == Status.OPTIMAL
        if exact:
            fsol = _solve(fblock, u_nom, limit)
            np.testing.assert_allclose(sol.u, fsol.u, atol=1e-9)
            np.testing.assert_array_equal(sol.status, fsol.status)
    return u, ok


def _check_all_pairs(full, u, ok, watcher, ws, split: bool) -> int:
    """Every all-pairs row holds at u (2N, 3); with split rows, a pair of filtered agents is
    checked on its whole condition 2 r.(u_i - u_j) + xi(h) >= 0. -> agents checked."""
    n = ws.n_pairs
    for block in (full.uav, full.ugv):
        d = block.A.shape[2]
        own = u[block.agents, :d]
        values = np.einsum("mcd,md->mc", block.A, own) + block.b
        for row, agent in enumerate(block.agents):
            if not ok[agent]:
                continue
            for col in np.flatnonzero(block.kind[row] != PAD):
                j = block.other[row, col]
                pair = split and block.kind[row, col] in (AA, GG) and not (
                    block.kind[row, col] == AA and ws.landed[j % n])
                if not pair:
                    assert values[row, col] >= -1e-9, (agent, col)
                elif ok[j]:
                    whole = block.A[row, col] @ (own[row] - u[j, :d]) + watcher.xi(
                        block.h[row, col])
                    assert whole >= -1e-9, (agent, j)
    return int(ok.sum())


def _linear(s: float, v: float, k: float = 5.0) -> float:  # the redundancy distance
    return (v + np.sqrt(v * v + k * k * s * s)) / k


def test_activation_distance_bound() -> None:
    cfg = EnvConfig(uav_model="kinematic")
    s, own = cfg.s_a + 0.1, np.sqrt(3) * cfg.v_max
    paper = Watcher(cfg, ShieldConfig(pairwise="paper"))
    docked = paper.docked_speed  # a docked UAV rides its (turning) platform
    assert paper.activation_distance(AA, 0.2) == pytest.approx(_linear(s, own + docked))
    assert paper.activation_distance(AA, 3.0) == pytest.approx(_linear(s, own + 3.0))
    # a shared row has no neighbour-velocity term: redundant only once xi >= 4 d V_i
    shared = Watcher(cfg)
    assert shared.activation_distance(AA, 0.2) == pytest.approx(_linear(s, 2 * own))
    # UGVs choose this step's command before the UAVs: their worst speed, not the snapshot's
    s_ag = cfg.s_ag + 0.1
    assert shared.activation_distance(AGO, 0.0) == pytest.approx(
        _linear(s_ag, own + shared.platform_speed))
    # a late link: the data may be used until the watchdog's max_age, with inflated radii
    slow = Watcher(cfg, ShieldConfig(link=LinkConfig(period=3, age_margin=False, max_age=4,
                                                          unsafe_without_age_margin=True)))
    horizon = 4 * cfg.dt
    assert slow.activation_distance(AA, 0.2) == pytest.approx(
        _linear(s, own + own) + 2 * own * horizon)
    # ... and the late rows (lemma 5): half of the budget, 2 rho more for the reach's term
    margin = Watcher(cfg, ShieldConfig(link=LinkConfig(latency=2, max_age=4)))
    rho = own * horizon
    assert margin.activation_distance(AA, 0.2) == pytest.approx(
        _linear(s + rho, 2 * own) + 2 * own * horizon + 2 * rho)
    rho_ag = margin.platform_speed * horizon
    assert margin.activation_distance(AGO, 0.0) == pytest.approx(
        _linear(s_ag + rho_ag, 2 * own) + 2 * own * horizon + 2 * rho_ag)
    saturating = Watcher(cfg, ShieldConfig(class_k=lambda h: np.where(h < 1.0, 5.0 * h, 4.0 + h),
                                           class_k_slope=5.0))
    assert saturating.activation_distance(GG, 0.5) > cfg.s_g
    # the quadrotor's second-order rows: h' + rate h >= 0 for any velocity, plus one step
    dyn = Watcher(EnvConfig(), ShieldConfig())
    rate = ShieldConfig().dynamic_rate
    assert dyn.activation_distance(AA, 0.2) == pytest.approx(
        _linear(s, 2 * own, rate) + 2 * own * cfg.dt)


def test_dynamic_pruning_keeps_the_first_order_condition(make_state) -> None:
    """Beyond the quadrotor's activation distance, h' + rate h >= 0 holds for any velocities, so a
    row that starts once a neighbour comes closer starts inside its second-order safe set."""
    cfg = EnvConfig(n_pairs=20)
    watcher = Watcher(cfg)
    rate, own = watcher.rate, watcher.uav_speed
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(10):
        ws = make_state(cfg, rng, spread=0.5)
        pruned = watcher.select(ws)
        reach = watcher.activation_distance(AA, 0.0) - 2 * own * cfg.dt
        pos = ws.uav_pos
        for i in range(20):
            if ws.landed[i] or pruned.data.overflow[i]:
                continue
            kept = set(pruned.uav.other[pruned.uav.agents == i].ravel().tolist())
            for j in range(20):
                r = pos[i] - pos[j]
                d = np.linalg.norm(r)
                if j == i or j in kept:
                    continue
                assert d > reach
                h = d * d - (cfg.s_a + 0.1) ** 2
                assert -2 * d * 2 * own + rate * h >= 0  # worst relative velocity
                checked += 1
    assert checked > 100


def test_speed_cap_keeps_every_dropped_row(make_state) -> None:
    """Capacity drops the least critical rows; the agent's speed box then shrinks to a speed at
    which each dropped row holds for every command (its neighbour keeps its own half)."""
    cfg = EnvConfig(n_pairs=30, uav_model="kinematic")
    ws = make_state(cfg, np.random.default_rng(1), spread=0.15)
    small = Watcher(cfg, ShieldConfig(capacity=12)).select(ws)
    full = Watcher(cfg, ShieldConfig(capacity=64)).select(ws)
    cap = small.data.speed_cap
    rng = np.random.default_rng(0)
    checked = 0
    for block_s, block_f, dim in ((small.uav, full.uav, 3), (small.ugv, full.ugv, 2)):
        for row, agent in enumerate(block_s.agents):
            if not 0 < cap[agent] < np.inf:  # 0: some dropped row was already violated
                continue
            frow = np.flatnonzero(block_f.agents == agent)[0]
            kept = set(block_s.other[row].tolist())
            pair = np.isin(block_f.kind[frow], (AA, AGO, GG))
            dropped = pair & ~np.isin(block_f.other[frow], list(kept))
            u = rng.uniform(-1, 1, (200, dim))
            u *= cap[agent] / np.sqrt(dim) / np.abs(u).max(axis=1, keepdims=True)
            values = u @ block_f.A[frow, dropped].T + block_f.b[frow, dropped]
            assert np.all(values >= -1e-9)  # the least urgent rows went; each holds at the cap
            checked += int(dropped.sum())
    assert checked > 20


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("shield", [
    ShieldConfig(capacity=12), ShieldConfig(capacity=12, pairwise="paper"),
    ShieldConfig(capacity=12, class_k=lambda h: np.where(h < 1.0, 5.0 * h, 4.0 + h),
                 class_k_slope=5.0),
    ShieldConfig(capacity=12, link=LinkConfig(latency=1, loss=0.2))],
    ids=["shared", "paper", "class-k", "late-link"])
def test_the_dropped_rows_caps_are_their_speed_caps_bit_for_bit(model, shield, make_state,
                                                                monkeypatch) -> None:
    """Where the rows' urgency is read for the caps of those capacity dropped (no late link's
    margin), the caps are what computing them again gives, bit for bit."""
    cfg = EnvConfig(n_pairs=30, uav_model=model)
    ws = make_state(cfg, np.random.default_rng(1), spread=0.15)
    watcher = Watcher(cfg, shield)
    got = watcher.select(ws).data.speed_cap
    monkeypatch.setattr(watcher, "dropped_caps", lambda dropped, own, point, kind, shared,
                        escape, urgency: watcher._speed_cap(own[dropped], point[dropped],
                                                            kind[dropped], shared[dropped],
                                                            escape[dropped]))
    want = watcher.select(ws).data.speed_cap
    assert np.isfinite(want).sum() > 5
    np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))


def test_pruning_is_exact_with_neighbours_at_rest(make_state) -> None:
    """Shared rows need no neighbour velocity: a slow snapshot must not shrink the bound."""
    import dataclasses as dc

    cfg = EnvConfig(n_pairs=20, uav_model="kinematic")
    for pairwise in ("shared", "paper"):
        watcher = Watcher(cfg, ShieldConfig(pairwise=pairwise, capacity=64))
        rng = np.random.default_rng(7)
        for _ in range(10):
            ws = make_state(cfg, rng, spread=0.5)
            ws = dc.replace(ws, uav_vel=np.zeros((20, 3)), ugv_vel=np.zeros((20, 2)),
                            ugv_offset_vel=np.zeros((20, 2)), ugv_omega=np.zeros(20))
            pruned, full = watcher.select(ws), watcher.select(ws, prune=False)
            u, ok = _solve_pruned(pruned, full, cfg, rng, exact=pairwise == "paper")
            _check_all_pairs(full, u, ok, watcher, ws, pairwise == "shared")


def test_invalid_shield_config_names_the_field() -> None:
    for changes, field in (({"kappa": 0.0}, "kappa"), ({"backend": "osqp"}, "backend"),
                           ({"capacity": 10}, "capacity"), ({"margin": -0.1}, "margin"),
                           ({"pairwise": "x"}, "pairwise")):
        with pytest.raises(ValueError, match=field):
            dataclasses.replace(ShieldConfig(), **changes)
    with pytest.raises(ValueError, match=r"link\.period"):
        LinkConfig(period=0)
    with pytest.raises(ValueError, match=r"link\.loss"):
        LinkConfig(loss=1.0)
    with pytest.raises(ValueError, match="kappa"):
        Watcher(EnvConfig(), ShieldConfig(kappa=30.0))
    with pytest.raises(ValueError, match="landing_margin"):
        Watcher(EnvConfig(), ShieldConfig(landing_margin=0.2))
    with pytest.raises(ValueError, match=r"margin=1\.5"):
        Watcher(EnvConfig(n_pairs=1), ShieldConfig(margin=1.5))


def test_funnel_rows_read_their_own_uavs_nominal_when_another_uav_is_docked(make_state) -> None:
    """With uav_0 docked, the flying UAVs' block starts at uav_1: the funnel rows of uav_1 must
    use uav_1's nominal velocity, not that of the block's row 0 (uav_0's). A regression: the
    batched world's equivalence test found it (a UAV of another copy docked first)."""
    from shields.constraints import StepForecast

    config = EnvConfig(n_pairs=3, uav_model="kinematic")
    watcher = Watcher(config, ShieldConfig())
    state = make_state(config, np.random.default_rng(2), spread=0.3)
    landed = np.array([True, False, False])
    state = dataclasses.replace(state, landed=landed)
    sel = watcher.select(state)
    zeros = np.zeros((3, 3))
    blocks = []
    for wild in ([2.0, 2.0, 0.0], [-2.0, 0.5, 0.0]):  # only uav_0's (docked) nominal differs
        nominal = np.array([wild, [0.3, -0.2, -0.4], [-0.1, 0.4, -0.3]])
        forecast = StepForecast(zeros, zeros, nominal)
        blocks.append(watcher.uav_rows(state, sel.data, np.zeros(6), False, forecast))
    assert list(blocks[0].agents) == [1, 2]
    assert (blocks[0].kind == AGC).any()
    np.testing.assert_array_equal(blocks[0].A, blocks[1].A)
    np.testing.assert_array_equal(blocks[0].b, blocks[1].b)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_escape_speeds_of_both_orders_are_computed_once_and_mirrored_exactly(
        make_state, model: str) -> None:
    """The Watcher computes a shared pair's escape speeds once and reads the reverse order
    swapped: bit for bit what each order computes on its own (split.escape_speeds), also for
    rows without their reverse and for pairs of two kinds."""
    from shields import split
    from shields.watcher import _points

    cfg = EnvConfig(n_pairs=30, uav_model=model)
    ws = make_state(cfg, np.random.default_rng(4), spread=0.3)
    watcher = Watcher(cfg)
    data = watcher.select(ws).data
    rows, cols = np.nonzero(data.shared)
    assert len(rows) > 10
    agent, other = rows, data.other[rows, cols]
    extra = np.array([[0, 30], [30, 0], [1, 2]])  # a UAV-UGV pair both ways, a lone order
    agent, other = np.concatenate([agent, extra[:, 0]]), np.concatenate([other, extra[:, 1]])
    kind = np.concatenate([data.kind[rows, cols], [AGO, GG, AA]])
    points = _points(ws, cfg.platform_height)
    own, point = points.own(agent), points.of(other, kind)[0]
    got = watcher.escape_speeds(ws, agent, other, own, point)
    want = split.escape_speeds(watcher.escape_limits, ws, agent, other, own, point)
    np.testing.assert_array_equal(got, want)


def _dock_and_ride(env, arm: float, rides: int) -> tuple[np.ndarray, int]:
    """Dock env's UAV ``arm`` m off its platform's centre across the heading, then drive the
    UGV ``rides`` steps by the corner action under which the docked UAV moves fastest: the
    UAV's positions after each step (T, 3), and the index of the first docked one."""
    cfg = env.config
    track = []
    for _ in range(400):
        ws = env.world_state()
        c, s = np.cos(ws.ugv_pose[0, 2]), np.sin(ws.ugv_pose[0, 2])
        target = np.r_[ws.ugv_pose[0, :2] + arm * np.r_[-s, c], cfg.platform_height + cfg.gamma]
        u = np.clip(np.r_[ws.ugv_vel[0], 0.0] - 2.0 * (ws.uav_pos[0] - target), -1, 1)
        env.step({"uav_0": u, "ugv_0": np.zeros(2)})
        track.append(env.world_state().uav_pos[0].copy())
        if env.world_state().landed[0]:
            break
    ws = env.world_state()
    assert ws.landed[0] and np.linalg.norm(ws.uav_pos[0, :2] - ws.ugv_pose[0, :2]) > 0.05
    docked = len(track) - 1
    corners = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    for _ in range(rides):  # the corner action under which the docked UAV moves fastest now
        ws = env.world_state()
        c, s = np.cos(ws.ugv_pose[0, 2]), np.sin(ws.ugv_pose[0, 2])
        offset = ws.uav_pos[0, :2] - ws.ugv_pose[0, :2]
        w = corners * cfg.v_ugv_max
        vel = (w @ np.r_[c, s])[:, None] * np.r_[c, s] \
            + (w @ np.r_[-s, c] / cfg.offset)[:, None] * np.r_[-offset[1], offset[0]]
        env.step({"ugv_0": corners[np.argmax(np.linalg.norm(vel, axis=1))]})
        track.append(env.world_state().uav_pos[0].copy())
    return np.array(track), docked


def _one_pair_env():
    import aeroground_env

    env = aeroground_env.parallel_env(n_pairs=1, uav_model="kinematic", landing_time=0.0,
                                      stop_when_landed=False)
    env.reset(seed=0)
    return env


def test_a_docked_neighbours_reach_bounds_its_ride_on_a_turning_platform() -> None:
    """``Watcher.reach`` for a UAV docked in the data (lemma 5): docked off its platform's
    centre, on a UGV driven each step to move it fastest (turns included), the UAV's
    displacement over every window of up to 3 s stays within the bound, which its centre's
    worst travel alone would not give, and the bound is nearly reached."""
    env = _one_pair_env()
    track, docked = _dock_and_ride(env, 0.09, 60)
    track = track[docked:]
    cfg = env.config
    w = Watcher(cfg, ShieldConfig(link=LinkConfig(latency=5)))
    worst, beyond_centre = 0.0, 0.0
    for lag in range(1, len(track)):
        moved = np.linalg.norm(track[lag:] - track[:-lag], axis=1)
        bound = float(w.reach(np.array([AA]), np.array([True]), lag * cfg.dt)[0])
        assert np.all(moved <= bound + 1e-9), (lag, moved.max(), bound)
        assert bound <= w.reach_speed[AA] * lag * cfg.dt
        worst = max(worst, float(moved.max()) / bound)
        beyond_centre = max(beyond_centre, float(moved.max()) - w.platform_speed * lag * cfg.dt)
    assert worst > 0.5 and beyond_centre > 0.005  # the turn's chord counts


def test_a_docked_uavs_speed_stays_below_its_top_speed_on_a_turning_platform() -> None:
    """``Watcher.docked_top_speed`` (the quadrotor's late rows): a UAV docked off its
    platform's centre, on a UGV driven each step to move it fastest, never moves faster, and
    comes within 20 % of it (the looser ``docked_speed``, 1.67 m/s by default, is 50 % above)."""
    env = _one_pair_env()
    track, docked = _dock_and_ride(env, env.config.land_tol_xy - 1e-3, 60)
    speed = np.linalg.norm(np.diff(track[docked:], axis=0), axis=1) / env.config.dt
    w = Watcher(env.config, ShieldConfig(link=LinkConfig(latency=5)))
    assert speed.max() <= w.docked_top_speed + 1e-9
    assert speed.max() >= 0.8 * w.docked_top_speed and w.docked_speed > 1.4 * w.docked_top_speed


def test_a_flying_kinematic_neighbours_box_bounds_its_flight_and_ride() -> None:
    """``Watcher.box_reach`` (lemma 5): a kinematic UAV flown at full speed on every axis, then
    docking and riding its platform as fast as it can go, stays within the box of ``v_max``
    per axis widened by ``extra`` over every window, and its full-speed flight reaches the
    box's corner (a box any smaller fails)."""
    env = _one_pair_env()
    cfg = env.config
    flight = [env.world_state().uav_pos[0].copy()]
    for k in range(30):  # a corner of the box, then another
        env.step({"uav_0": np.array([1.0, -1.0, 1.0 if k < 15 else -1.0]), "ugv_0": np.zeros(2)})
        flight.append(env.world_state().uav_pos[0].copy())
    track = np.concatenate([np.array(flight), _dock_and_ride(env, 0.09, 40)[0]])
    w = Watcher(cfg, ShieldConfig(link=LinkConfig(latency=5)))
    for lag in range(1, len(track)):
        moved = np.abs(track[lag:] - track[:-lag])
        half, extra = w.box_reach(np.array([lag * cfg.dt]))
        gap = np.linalg.norm(np.maximum(moved - half[0], 0.0), axis=1)
        assert np.all(gap <= extra[0] + 1e-9), (lag, gap.max(), extra[0])
        if lag <= 15:  # windows of the flight alone: the box itself, reached on every axis
            alone = moved[: len(flight) - lag]
            assert np.all(alone <= half[0] + 1e-12)
            assert alone.min(axis=1).max() >= half[0] - 1e-12


URGENCY_CASES = {  # case: (agents, rows, whether the radix path answers)
    "distinct": (300, 5000, True), "ties_across_owners": (300, 5000, True),
    "largest_radix_agents": (1 << 16, 5000, True), "ties_within_owners": (300, 5000, False),
    "nan_and_signed_zero": (300, 5000, False), "too_many_agents": ((1 << 16) + 1, 5000, False),
    "no_rows": (300, 0, False), "one_row": (300, 1, False), "few_rows": (300, 1023, False)}


@pytest.mark.parametrize("case", sorted(URGENCY_CASES))
def test_urgency_order_is_lexsorts_permutation(case: str, monkeypatch) -> None:
    """The rows' order by owner, urgency and neighbour (``constraints.urgency_order``, which
    sorts urgency and then the owners by radix) is ``np.lexsort``'s to the index: with distinct
    urgencies, with equal ones on different owners (a shared row's two agents), the largest
    owner the radix path takes, and where lexsort answers (owners holding equal urgencies, NaN
    and -0.0 beside 0, more agents than the radix path takes, fewer rows than it is worth);
    the radix cases are answered without lexsort."""
    from shields.constraints import RADIX_ROWS, urgency_order

    n_agents, rows, radix = URGENCY_CASES[case]
    rng = np.random.default_rng(7)
    agent = rng.integers(0, n_agents, rows)
    other = rng.integers(0, n_agents, rows)
    h = rng.normal(size=rows)
    if case == "ties_across_owners":
        h[1::2] = h[::2]
        agent[1::2] = (agent[::2] + 1) % n_agents
    elif case == "largest_radix_agents":
        agent[:10] = n_agents - 1
    elif case == "ties_within_owners":
        h = np.round(h, 1)
    elif case == "nan_and_signed_zero":
        h[rng.choice(rows, 300, replace=False)] = np.nan
        h[rng.choice(rows, 300, replace=False)] = 0.0
        h[rng.choice(rows, 300, replace=False)] = -0.0
    assert (rows >= RADIX_ROWS) == (case not in ("no_rows", "one_row", "few_rows"))
    expected = np.lexsort((other, h, agent))
    if radix:
        monkeypatch.setattr(np, "lexsort", lambda *a: pytest.fail("lexsort was called"))
    np.testing.assert_array_equal(urgency_order(agent, h, other, n_agents), expected)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_least_climb_is_each_uavs_own_funnel(make_state, model: str) -> None:
    """The funnel's least climb that escape speeds gather per row (``split.least_climb``) is,
    for every UAV, the climb of its own funnel against its own platform at the walls' rate
    (-inf once docked), evaluated on that UAV alone."""
    from shields import split
    from shields.barriers import landing_funnel

    cfg = EnvConfig(n_pairs=12, uav_model=model)
    ws = make_state(cfg, np.random.default_rng(5), spread=0.3)
    ws = dataclasses.replace(ws, landed=np.arange(12) % 4 == 0)
    limits = Watcher(cfg).escape_limits
    climb = split.least_climb(limits, ws, limits.kappa)
    assert climb.shape == (12,)
    for i in range(12):
        rel = ws.uav_pos[i] - np.array([*ws.ugv_pose[i, :2], limits.platform_height])
        fun = landing_funnel(rel[None], np.zeros((1, 2)), limits.alpha, limits.beta,
                             limits.gamma)
        own = -limits.kappa * fun.h[0] + np.hypot(*fun.grad[0, :2]) * limits.platform_speed
        assert climb[i] == (-np.inf if ws.landed[i] else pytest.approx(own, abs=1e-12)), i
