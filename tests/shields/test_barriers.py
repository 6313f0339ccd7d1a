"""Finite-difference checks of every barrier family: dh/dx and dh/dt at random states; the
Watcher's rows are the library's."""

from __future__ import annotations

import numpy as np
import pytest

from aeroground_env import EnvConfig
from shields import ShieldConfig, Watcher, barriers, funnel, split
from shields.constraints import AA, AGC, AGC_ROWS, AGO, BOX, GG, UAV_BOX_ROWS

RNG = np.random.default_rng(42)
H = 1e-6


def _fd_grad(fn, x: np.ndarray) -> np.ndarray:
    """Central differences of a (P,)-valued fn of x (P, d), column by column."""
    grad = np.zeros_like(x)
    for k in range(x.shape[1]):
        e = np.zeros(x.shape[1])
        e[k] = H
        grad[:, k] = (fn(x + e) - fn(x - e)) / (2 * H)
    return grad


@pytest.mark.parametrize("dim", [2, 3])
def test_sphere_gradient_and_time_derivative(dim: int) -> None:
    own, other = RNG.normal(size=(200, dim)), RNG.normal(size=(200, dim))
    other_vel, s = RNG.normal(size=(200, dim)), 0.7
    bar = barriers.sphere(own - other, other_vel, s)
    grad = _fd_grad(lambda p: barriers.sphere(p - other, other_vel, s).h, own)
    np.testing.assert_allclose(bar.grad, grad, atol=1e-6)
    # dh/dt: the other agent moves with other_vel, the filtered one stands still
    dt_num = (barriers.sphere(own - (other + H * other_vel), other_vel, s).h
              - barriers.sphere(own - (other - H * other_vel), other_vel, s).h) / (2 * H)
    np.testing.assert_allclose(bar.dh_dt, dt_num, atol=1e-6)


def test_landing_funnel_gradient_and_time_derivative() -> None:
    alpha, beta, gamma = 4.0, 1.5, 0.2
    uav = RNG.uniform(-1.0, 1.0, (300, 3))
    ugv = np.column_stack([RNG.uniform(-1.0, 1.0, (300, 2)), np.full(300, 0.25)])
    ugv_vel = RNG.normal(size=(300, 2))
    bar = barriers.landing_funnel(uav - ugv, ugv_vel, alpha, beta, gamma)

    def h_of_uav(p: np.ndarray) -> np.ndarray:
        return barriers.landing_funnel(p - ugv, ugv_vel, alpha, beta, gamma).h

    np.testing.assert_allclose(bar.grad, _fd_grad(h_of_uav, uav), atol=1e-6)
    np.testing.assert_allclose(bar.grad[:, 2], 1.0)
    v3 = np.column_stack([ugv_vel, np.zeros(300)])
    dt_num = (barriers.landing_funnel(uav - (ugv + H * v3), ugv_vel, alpha, beta, gamma).h
              - barriers.landing_funnel(uav - (ugv - H * v3), ugv_vel, alpha, beta, gamma).h) / (
                  2 * H)
    np.testing.assert_allclose(bar.dh_dt, dt_num, atol=1e-6)
    # the paper's closed form: k = 2 beta alpha (alpha l - 1) exp(-alpha l)
    r = uav - ugv
    l = r[:, 0] ** 2 + r[:, 1] ** 2
    k = 2 * beta * alpha * (alpha * l - 1) * np.exp(-alpha * l)
    np.testing.assert_allclose(bar.grad[:, :2], k[:, None] * r[:, :2])
    # over the platform centre the funnel keeps the UAV exactly gamma above it
    centre = barriers.landing_funnel(np.array([[0.0, 0.0, gamma]]), np.zeros((1, 2)), alpha,
                                     beta, gamma)
    assert centre.h[0] == pytest.approx(0.0)


def test_box_rows() -> None:
    x = RNG.uniform(0.0, 5.0, (50, 3))
    lower, upper = np.array([0.5, 0.5, -np.inf]), np.array([4.5, 4.5, 2.8])
    bar = barriers.box(x, lower, upper)
    assert bar.h.shape == (50, 5) and bar.grad.shape == (5, 3)  # no floor row
    for k in range(5):
        grad = _fd_grad(lambda p, k=k: barriers.box(p, lower, upper).h[:, k], x)
        np.testing.assert_allclose(grad, np.broadcast_to(bar.grad[k], grad.shape), atol=1e-8)
    np.testing.assert_array_equal(bar.dh_dt, 0.0)
    np.testing.assert_allclose(bar.h[:, 0], 4.5 - x[:, 0])
    ugv = barriers.box(x[:, :2], lower[:2], upper[:2])
    assert ugv.h.shape == (50, 4)


def test_rows_are_the_papers_form() -> None:
    bar = barriers.sphere(np.array([[1.0, 0.0]]), np.array([[0.5, 0.0]]), 0.5)
    A, b = bar.rows(barriers.linear_class_k(2.0))
    np.testing.assert_allclose(A, [[2.0, 0.0]])
    np.testing.assert_allclose(b, [2.0 * 0.75 - 2.0 * 0.5])


@pytest.mark.parametrize("pairwise", ["shared", "paper"])
def test_the_watchers_rows_are_the_barrier_librarys(pairwise: str, make_state) -> None:
    """The rows the Watcher hands the filters (first-order agents) are, to the bit, the
    library's: box rows ``Barrier.rows``, neighbour rows ``pairwise_rows`` (the paper's form
    against agents that do not avoid this one, the shared pairwise form between two filtered
    agents), the funnel ``funnel_rows``, which is ``Barrier.rows`` plus its curvature term."""
    cfg = EnvConfig(n_pairs=16, uav_model="kinematic")
    shield = ShieldConfig(pairwise=pairwise)
    watcher = Watcher(cfg, shield)
    ws = make_state(cfg, np.random.default_rng(3), spread=0.4, landed_share=0.25)
    sel = watcher.select(ws)
    xi, margin = shield.xi, shield.margin
    radius = {AA: cfg.s_a + margin, AGO: cfg.s_ag + margin, GG: cfg.s_g + margin}
    flying = sel.uav.agents
    shared_seen = []
    for block, own, walls, n_fun in ((sel.uav, ws.uav_pos[flying], watcher.uav_box, AGC_ROWS - 1),
                                     (sel.ugv, ws.ugv_offset_pos, watcher.ugv_box, 0)):
        A, b = walls.of(own).rows(xi)
        n_box = len(A)
        assert np.all(block.kind[:, :n_box] == BOX)
        np.testing.assert_array_equal(block.A[:, :n_box], np.broadcast_to(A, (len(own), *A.shape)))
        np.testing.assert_array_equal(block.b[:, :n_box], b)
        row, col = np.nonzero(np.isin(block.kind, [AA, AGO, GG]))
        agent, slot, d = block.agents[row], col - n_box - n_fun, own.shape[1]
        rel = own[row] - sel.data.point[agent, slot, :d]
        bar = barriers.sphere(rel, sel.data.vel[agent, slot, :d],
                              np.array([radius[k] for k in block.kind[row, col]]))
        shared = sel.data.shared[agent, slot] & (pairwise == "shared")
        part = split.first_order_part(sel.data.escape[agent, slot], np.linalg.norm(rel, axis=1))
        A, b = barriers.pairwise_rows(bar, xi, shared, part)
        np.testing.assert_array_equal(block.A[row, col], A)
        np.testing.assert_array_equal(block.b[row, col], b)
        np.testing.assert_array_equal(block.h[row, col], bar.h)
        shared_seen.append(shared)
    shared = np.concatenate(shared_seen)
    assert (~shared).sum() > 20 and (shared.sum() > 20) == (pairwise == "shared")
    # the funnel: slot 0 of every flying UAV's data, its main row after the curvature rows
    rel = ws.uav_pos[flying] - sel.data.point[flying, 0]
    platform_vel = sel.data.vel[flying, 0]
    gamma = cfg.gamma + shield.landing_margin
    args = dict(xi=xi, alpha=cfg.alpha, beta=cfg.beta, gamma=gamma, v_max=cfg.v_max, dt=cfg.dt)
    rows = funnel.funnel_rows(rel, platform_vel, None, convexity=watcher.convexity, **args)
    main = UAV_BOX_ROWS + AGC_ROWS - 1
    assert np.all(sel.uav.kind[:, main] == AGC)
    np.testing.assert_array_equal(sel.uav.A[:, main], rows.grad[:, 0])
    np.testing.assert_array_equal(sel.uav.b[:, main], rows.b[:, 0])
    extra = slice(UAV_BOX_ROWS, main)
    np.testing.assert_array_equal(sel.uav.A[:, extra], np.where(
        rows.real[:, 1:, None], rows.grad[:, 1:], 0.0))
    np.testing.assert_array_equal(sel.uav.b[:, extra], np.where(rows.real[:, 1:], rows.b[:, 1:],
                                                                0.0))
    # without curvature the four funnel rows are the paper's row of the funnel barrier
    flat = barriers.ConvexityTable(0.005, np.zeros(1))
    plain = funnel.funnel_rows(rel, platform_vel, None, convexity=flat, **args)
    A, b = barriers.landing_funnel(rel, platform_vel[:, :2], cfg.alpha, cfg.beta, gamma).rows(xi)
    np.testing.assert_array_equal(plain.grad, np.repeat(A[:, None], AGC_ROWS, axis=1))
    np.testing.assert_array_equal(plain.b, np.repeat(b[:, None], AGC_ROWS, axis=1))


def test_pairwise_rows_split_only_shared_rows() -> None:
    bar = barriers.sphere(np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([[0.5, 0.0], [0.0, 1.0]]),
                          0.5)
    xi = barriers.linear_class_k(2.0)
    A, b = barriers.pairwise_rows(bar, xi, np.array([False, True]), lambda q: 0.5 * q)
    np.testing.assert_array_equal(A, bar.grad)
    np.testing.assert_allclose(b, [2.0 * 0.75 - 2.0 * 0.5, 0.5 * 2.0 * 3.75])
    # the two parts of a shared barrier add up to the pair's budget, whatever the escape speeds
    escape = RNG.uniform(-1.0, 1.0, (50, 3))
    escape[:, 2] = RNG.uniform(0.0, 1.0, 50)
    budget, dist = RNG.uniform(-1.0, 3.0, 50), RNG.uniform(0.3, 2.0, 50)
    mine = split.first_order_part(escape, dist)(budget)
    theirs = split.first_order_part(escape[:, [1, 0, 2]], dist)(budget)
    np.testing.assert_allclose(mine + theirs, budget, atol=1e-12)


@pytest.mark.parametrize("kappa", [1.0, 5.0, 20.0])
def test_redundancy_distance_closed_form_and_meaning(kappa: float) -> None:
    s, v = 0.6, 2.5
    d = barriers.redundancy_distance(s, v, barriers.linear_class_k(kappa))
    assert d == pytest.approx((v + np.sqrt(v * v + kappa * kappa * s * s)) / kappa, abs=1e-8)
    # at that distance the worst admissible approach exactly meets the row
    assert kappa * (d * d - s * s) == pytest.approx(2 * d * v, rel=1e-7)
    cubic = barriers.redundancy_distance(s, v, lambda h: kappa * h**3)
    assert kappa * (cubic**2 - s * s) ** 3 == pytest.approx(2 * cubic * v, rel=1e-6)


@pytest.mark.parametrize("d", [2, 3])
def test_uncertain_rows_imply_the_condition_for_every_point_within_reach(d: int) -> None:
    """A command meeting the 2^d rows meets ``2 r_true.u >= -q`` for every true point within
    ``reach`` of the known one; stop meets them; with no reach they are the plain row."""
    rng = np.random.default_rng(d)
    p = 4000
    rel, reach, q = rng.normal(size=(p, d)), rng.uniform(0.0, 1.0, p), rng.uniform(0.0, 2.0, p)
    rows = barriers.uncertain_rows(rel, reach)
    assert rows.shape == (p, 2**d, d)
    u = rng.normal(size=(p, d)) * rng.uniform(0.0, 2.0, (p, 1))
    meets = (np.einsum("psd,pd->ps", rows, u) >= -q[:, None]).all(axis=1)
    assert 0.2 * p < meets.sum() < p
    shift = rng.normal(size=(p, d))
    shift *= (reach * rng.uniform(0.0, 1.0, p) / np.linalg.norm(shift, axis=1))[:, None]
    true_rel = rel + shift  # where the other may really be
    assert np.all(2.0 * np.einsum("pd,pd->p", true_rel[meets], u[meets]) >= -q[meets] - 1e-12)
    worst = 2.0 * np.einsum("pd,pd->p", rel, u) - 2.0 * reach * np.linalg.norm(u, axis=1)
    assert np.all(worst[meets] >= -q[meets] - 1e-12)
    np.testing.assert_allclose(barriers.uncertain_rows(rel, np.zeros(p)),
                               np.repeat(2.0 * rel[:, None], 2**d, axis=1))
