"""The Watcher: paper's row counts, capacity handling, and exact (safe) pruning."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from aeroground_env import EnvConfig
from shields import ShieldConfig, Watcher
from shields.link import LinkConfig
from shields.qp import QPProblem, Status, solve
from shields.watcher import AA, AGC, AGO, BOX, GG, PAD


@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_full_row_counts_and_links_match_the_paper(n: int, make_state) -> None:
    cfg = EnvConfig(n_pairs=n)
    ws = make_state(cfg, np.random.default_rng(n))
    full = Watcher(cfg).select(ws, prune=False)
    assert full.full_rows_uav == 2 * n + 4 and full.full_rows_ugv == n + 3
    assert full.links_star == 2 * n and full.links_full == 2 * n * (2 * n - 1)
    # unpruned, every flying UAV has 5 box + 1 AGC + (N-1) AA + (N-1) AGO rows = 2N + 4
    np.testing.assert_array_equal(full.uav.n_active, 2 * n + 4)
    np.testing.assert_array_equal(full.ugv.n_active, n + 3)
    kinds = full.uav.kind
    assert np.all((kinds == BOX).sum(1) == 5) and np.all((kinds == AGC).sum(1) == 1)
    assert np.all((kinds == AA).sum(1) == n - 1) and np.all((kinds == AGO).sum(1) == n - 1)
    assert np.all((full.ugv.kind == GG).sum(1) == n - 1)


def test_pruned_rows_are_a_subset_ordered_and_padded(make_state) -> None:
    cfg = EnvConfig(n_pairs=40)
    ws = make_state(cfg, np.random.default_rng(0), spread=0.4)
    sel = Watcher(cfg).select(ws)
    assert sel.uav.A.shape == (40, 16, 3) and sel.ugv.A.shape == (40, 16, 2)
    real = sel.uav.kind != PAD
    assert np.all(sel.uav.A[~real] == 0) and np.all(sel.uav.b[~real] == 0)
    assert np.all(real[:, :6])
    # the own landing funnel row points at the pair's own UGV
    np.testing.assert_array_equal(sel.uav.other[:, 5], np.arange(40) + 40)
    # neighbour rows: lowest h first
    real_nb = sel.uav.kind[:, 6:] != PAD
    nb = np.where(real_nb, sel.uav.h[:, 6:], 1e9)
    assert np.all(np.diff(nb, axis=1) >= 0) and real_nb.sum() > 20
    assert sel.uav.n_active.mean() < sel.full_rows_uav


def test_overflow_keeps_the_most_critical(make_state) -> None:
    cfg = EnvConfig(n_pairs=30)
    ws = make_state(cfg, np.random.default_rng(1), spread=0.15)
    small = Watcher(cfg, ShieldConfig(capacity=8)).select(ws)
    full = Watcher(cfg).select(ws, prune=False)
    assert small.uav.overflow.sum() > 0
    for row in np.flatnonzero(small.uav.overflow):
        agent = small.uav.agents[row]
        kept = np.sort(small.uav.h[row, 6:])
        frow = np.flatnonzero(full.uav.agents == agent)[0]
        pair = (full.uav.kind[frow] == AA) | (full.uav.kind[frow] == AGO)
        np.testing.assert_allclose(kept, np.sort(full.uav.h[frow, pair])[: len(kept)])


def _solve(block, u_nom, limit):
    dim = block.A.shape[2]
    problem = QPProblem(u_nom, block.A, block.b, np.full(dim, -limit), np.full(dim, limit))
    return solve(problem, "fast")


@pytest.mark.parametrize("spread", [1.0, 0.5, 0.25])
@pytest.mark.parametrize("pairwise", ["shared", "paper"])
def test_pruning_is_safe_and_exact(spread: float, pairwise: str, make_state) -> None:
    """With Watcher-selected rows, the filtered action satisfies the full all-pairs set (and
    equals the all-pairs solution)."""
    cfg = EnvConfig(n_pairs=20)
    watcher = Watcher(cfg, ShieldConfig(pairwise=pairwise, capacity=64))
    rng = np.random.default_rng(int(spread * 100))
    checked = 0
    for _ in range(25):
        ws = make_state(cfg, rng, spread=spread, landed_share=0.2)
        pruned, full = watcher.select(ws), watcher.select(ws, prune=False)
        assert pruned.uav.overflow.sum() == 0 and pruned.ugv.overflow.sum() == 0
        for block, fblock, limit in ((pruned.uav, full.uav, cfg.v_max),
                                     (pruned.ugv, full.ugv, cfg.v_ugv_max)):
            dim = block.A.shape[2]
            u_nom = rng.uniform(-1, 1, (len(block.agents), dim)) * limit
            sol = _solve(block, u_nom, limit)
            fsol = _solve(fblock, u_nom, limit)
            ok = sol.status == Status.OPTIMAL
            slack = np.einsum("mcd,md->mc", fblock.A, sol.u) + fblock.b
            assert np.all(slack[ok] >= -1e-9)
            np.testing.assert_allclose(sol.u, fsol.u, atol=1e-9)
            np.testing.assert_array_equal(sol.status, fsol.status)
            checked += int(ok.sum())
    assert checked > 200  # filtered actions checked against every all-pairs row


def _linear(s: float, v: float, k: float = 5.0) -> float:
    return (v + np.sqrt(v * v + k * k * s * s)) / k


def test_activation_distance_bound() -> None:
    cfg = EnvConfig()
    s, own = cfg.s_a + 0.1, np.sqrt(3) * cfg.v_max
    paper = Watcher(cfg, ShieldConfig(pairwise="paper"))
    assert paper.activation_distance(AA, 0.2) == pytest.approx(_linear(s, own + 0.2))
    # a shared row has no neighbour-velocity term: redundant only once xi >= 4 d V_i
    shared = Watcher(cfg)
    assert shared.activation_distance(AA, 0.2) == pytest.approx(_linear(s, 2 * own))
    assert shared.activation_distance(AA, 3.0) == pytest.approx(_linear(s, own + 3.0))
    # a late link: the data is used up to design_age steps later, with inflated radii
    slow = Watcher(cfg, ShieldConfig(link=LinkConfig(period=3, age_margin=False)))
    horizon = 2 * cfg.dt
    assert slow.activation_distance(AA, 0.2) == pytest.approx(
        _linear(s, 2 * own) + 2 * own * horizon)
    margin = Watcher(cfg, ShieldConfig(link=LinkConfig(latency=2)))
    assert margin.activation_distance(AA, 0.2) == pytest.approx(
        _linear(s + own * horizon, 2 * own) + 2 * own * horizon)
    cubic = Watcher(cfg, ShieldConfig(class_k=lambda h: 5.0 * h**3))
    assert cubic.activation_distance(GG, 0.5) > cfg.s_g


def test_pruning_is_exact_with_neighbours_at_rest(make_state) -> None:
    """Shared rows need no neighbour velocity: a slow snapshot must not shrink the bound."""
    import dataclasses as dc

    cfg = EnvConfig(n_pairs=20)
    for pairwise in ("shared", "paper"):
        watcher = Watcher(cfg, ShieldConfig(pairwise=pairwise, capacity=64))
        rng = np.random.default_rng(7)
        for _ in range(10):
            ws = make_state(cfg, rng, spread=0.5)
            ws = dc.replace(ws, uav_vel=np.zeros((20, 3)), ugv_vel=np.zeros((20, 2)),
                            ugv_offset_vel=np.zeros((20, 2)), ugv_omega=np.zeros(20))
            pruned, full = watcher.select(ws), watcher.select(ws, prune=False)
            for block, fblock, limit in ((pruned.uav, full.uav, cfg.v_max),
                                         (pruned.ugv, full.ugv, cfg.v_ugv_max)):
                dim = block.A.shape[2]
                u_nom = rng.uniform(-1, 1, (len(block.agents), dim)) * limit
                np.testing.assert_allclose(_solve(block, u_nom, limit).u,
                                           _solve(fblock, u_nom, limit).u, atol=1e-9)


def test_a_shared_row_without_its_partner_takes_the_whole_barrier(make_state) -> None:
    cfg = EnvConfig(n_pairs=30)
    ws = make_state(cfg, np.random.default_rng(1), spread=0.15)
    sel = Watcher(cfg, ShieldConfig(capacity=8)).select(ws)
    data = sel.data
    rows = [(i, int(data.other[i, c]), bool(data.shared[i, c]))
            for i in range(60) for c in range(int(data.count[i]))
            if data.kind[i, c] in (AA, GG)]
    kept = {(i, j) for i, j, _ in rows}
    assert any(not shared for _, _, shared in rows)  # overflow left some rows one-sided
    for i, j, shared in rows:
        assert shared == ((j, i) in kept and (i < 30) == (j < 30) and (j >= 30 or
                                                                      not ws.landed[j]))


def test_invalid_shield_config_names_the_field() -> None:
    for changes, field in (({"kappa": 0.0}, "kappa"), ({"backend": "osqp"}, "backend"),
                           ({"capacity": 6}, "capacity"), ({"margin": -0.1}, "margin"),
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
