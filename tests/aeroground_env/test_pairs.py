"""aeroground_env.pairs: the kept lists (PairList, NearestList) answer exactly what a fresh k-d tree
query does."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from aeroground_env import pairs as pairs_module
from aeroground_env.pairs import NearestList, PairList, nearest_by_distance


def _set(pairs: np.ndarray) -> set[tuple[int, int]]:
    return set(map(tuple, pairs.tolist()))


@pytest.mark.parametrize("dims", [3, 4])
def test_pair_list_finds_every_pair_a_fresh_query_finds(dims: int) -> None:
    rng = np.random.default_rng(dims)
    points = rng.uniform(0.0, 12.0, size=(300, dims))
    pairs = PairList(skin=0.4)
    for step in range(60):
        # mostly small moves, some faster than the skin allows, and a teleport now and then
        scale = 0.02 if step % 7 else 0.5
        points = points + rng.normal(scale=scale, size=points.shape)
        if step % 17 == 16:
            points[rng.integers(len(points))] = rng.uniform(0.0, 12.0, size=dims)
        radius = rng.uniform(0.5, 1.6)
        tree = cKDTree(points)
        got = pairs.within(tree, points, radius)
        want = _set(tree.query_pairs(radius, output_type="ndarray"))
        found = _set(got)
        assert want <= found, f"step {step}: {len(want - found)} pairs missed"
        gap = points[got[:, 0]] - points[got[:, 1]]
        assert np.all(np.sqrt((gap**2).sum(axis=1)) <= radius * (1 + 1e-8))  # nothing far
        assert np.all(got[:, 0] < got[:, 1])
    assert 1 < pairs.built < 60  # kept over steps, and built again when the points moved


def test_pair_list_rebuilds_for_a_new_world_and_refuses_a_bad_skin() -> None:
    pairs = PairList(skin=0.5)
    small = np.zeros((4, 3))
    pairs.within(cKDTree(small), small, 1.0)
    larger = np.zeros((6, 3))
    assert len(pairs.within(cKDTree(larger), larger, 1.0)) == 15
    assert pairs.built == 2
    for skin in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="skin"):
            PairList(skin=skin)


def test_pair_list_keeps_one_list_per_recent_shape() -> None:
    """A batched world's every step, and now and then its ended copies alone: the full world's
    list survives the other shape's calls."""
    rng = np.random.default_rng(3)
    full = rng.uniform(0.0, 10.0, size=(200, 3))
    pairs = PairList(skin=0.5)
    tree = cKDTree(full)
    for size in (10, 20, 30):
        assert _set(pairs.within(tree, full, 1.0)) == _set(tree.query_pairs(1.0,
                                                                            output_type="ndarray"))
        part = full[:size]
        part_tree = cKDTree(part)
        assert _set(pairs.within(part_tree, part, 1.0)) == _set(
            part_tree.query_pairs(1.0, output_type="ndarray"))
    assert pairs.built == 4  # the full world once, each of the three parts once
    with pytest.raises(ValueError, match="shapes"):
        PairList(skin=0.5, shapes=0)


def _copies(points: np.ndarray, size: int) -> np.ndarray:
    """A batched world's tree points: a fourth coordinate of copy index times 1e6."""
    return np.column_stack([points, np.repeat(np.arange(len(points) // size), size) * 1e6])


@pytest.mark.parametrize(("n", "k", "copies"), [(400, 6, 0), (6, 6, 0), (9, 6, 0), (60, 6, 6),
                                                (80, 1, 0), (120, 6, 20)])
def test_nearest_list_gives_the_trees_answer_bit_for_bit(n: int, k: int, copies: int) -> None:
    """Slow and fast moves, teleports, every shape the env asks for (fewer points than
    candidates, a batched world's copies): indices and distances as ``tree.query(points, k)``,
    with fewer points queried than a query per step would."""
    rng = np.random.default_rng(n + k)
    points = rng.uniform(0.0, 15.0, size=(n, 3))
    kept = NearestList()
    for step in range(80):
        points = points + rng.normal(scale=0.02 if step % 9 else 0.6, size=points.shape)
        if step % 13 == 12:
            points[rng.integers(n, size=3)] = rng.uniform(0.0, 15.0, size=(3, 3))
        tree_points = _copies(points, copies) if copies else points
        tree = cKDTree(tree_points, balanced_tree=False)
        want_d, want_i = (a.reshape(n, k) for a in tree.query(tree_points, k=k))
        got_d, got_i = kept.query(tree, tree_points, k)
        np.testing.assert_array_equal(got_i, want_i, err_msg=f"step {step}")
        np.testing.assert_array_equal(got_d, want_d, err_msg=f"step {step}")
    assert kept.queried < 0.6 * 80 * n


def test_nearest_list_queries_again_only_when_a_stranger_may_have_come() -> None:
    """Two clusters far apart: small moves are answered from the lists; a point that jumps to
    the other cluster moves farther than any list reaches, so every point is queried again."""
    rng = np.random.default_rng(5)
    points = np.concatenate([rng.uniform(0, 3, (50, 3)), rng.uniform(100, 103, (50, 3))])
    kept = NearestList(spare=4)
    kept.query(cKDTree(points), points, 5)
    assert kept.queried == 100
    points = points + rng.normal(scale=1e-3, size=points.shape)
    kept.query(cKDTree(points), points, 5)
    assert kept.queried == 100  # nobody can have come near anybody new
    points[0] = [101.0, 101.0, 101.0]  # a teleport: every list's reach shrinks by its size
    tree = cKDTree(points)
    got_d, got_i = kept.query(tree, points, 5)
    want_d, want_i = tree.query(points, k=5)
    np.testing.assert_array_equal(got_i, want_i)
    np.testing.assert_array_equal(got_d, want_d)
    assert kept.queried == 200


def test_nearest_list_keeps_one_list_per_shape_and_refuses_bad_settings() -> None:
    rng = np.random.default_rng(7)
    full = rng.uniform(0.0, 10.0, size=(90, 3))
    kept = NearestList()
    for size in (10, 20, 10):
        part = full[:size]
        for pts in (full, part):
            tree = cKDTree(pts)
            np.testing.assert_array_equal(kept.query(tree, pts, 4)[1], tree.query(pts, k=4)[1])
    assert kept.queried == 90 + 10 + 20 + 10  # the full world's list outlived the parts'
    for name in ("spare", "shapes"):
        for bad in (0, -1, 1.5, True):
            with pytest.raises(ValueError, match=name):
                NearestList(**{name: bad})


@pytest.mark.parametrize("dims", [3, 4])
@pytest.mark.parametrize(("n", "c"), [(1, 1), (5, 5), (40, 12), (300, 12)])
def test_nearest_by_distance_is_the_trees_query_bit_for_bit(dims: int, n: int, c: int) -> None:
    """The points queried again without the tree get the tree's answer: the same indices and
    the same distances bit for bit (3-D points and a batched world's 4-D ones), any rows."""
    rng = np.random.default_rng(n * dims + c)
    for trial in range(5):
        points = rng.uniform(0.0, 15.0, size=(n, dims)) * 10.0 ** rng.integers(-3, 3)
        if dims == 4:
            points[:, 3] = rng.integers(0, 3, n) * 1e6
        rows = rng.choice(n, size=min(n, 1 + trial * 3), replace=False)
        want_d, want_i = (a.reshape(len(rows), c) for a in cKDTree(points).query(points[rows],
                                                                                 k=c))
        got_d, got_i = nearest_by_distance(points, rows, c)
        np.testing.assert_array_equal(got_i, want_i)
        np.testing.assert_array_equal(got_d.view(np.uint64), want_d.view(np.uint64))


def test_the_lists_build_the_tree_only_when_they_query_it() -> None:
    """Given the function that gives the tree, the lists call it only to build a list or to
    query more points again than they answer by distance; a step in which few points may
    have met a stranger builds no tree, and the answers are still the tree's."""
    rng = np.random.default_rng(11)
    points = rng.uniform(0.0, 20.0, size=(400, 3))
    near, close, built = NearestList(), PairList(skin=0.5), []

    def source(pts: np.ndarray):
        def tree() -> cKDTree:
            built.append(len(pts))
            return cKDTree(pts)
        return tree

    few_again = 0
    for step in range(40):
        points = points + rng.normal(scale=0.01, size=points.shape)
        before, queried = len(built), near.queried
        got_d, got_i = near.query(source(points), points, 6)
        got_pairs = close.within(source(points), points, 1.0)
        tree = cKDTree(points)
        want_d, want_i = tree.query(points, k=6)
        np.testing.assert_array_equal(got_i, want_i)
        np.testing.assert_array_equal(got_d, want_d)
        assert _set(got_pairs) >= _set(tree.query_pairs(1.0, output_type="ndarray"))
        again = near.queried - queried
        if step and 0 < again <= pairs_module.BRUTE_FORCE_MAX:
            few_again += 1
        if step and again <= pairs_module.BRUTE_FORCE_MAX and close.built == 1:
            assert len(built) == before  # no tree this step
    assert few_again > 0 and len(built) < 40  # a tree in some steps, not in every one


def test_nearest_by_distance_breaks_ties_by_index() -> None:
    """On a lattice (many exactly equal distances) each row's c nearest are the c smallest
    distances, ordered by distance, then by index (the tree leaves that order open; this one
    is fixed); which of the points at the c-th distance are chosen stays open."""
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    rows = np.array([0, 21, 63, 5])
    dist, idx = nearest_by_distance(grid, rows, 9)
    for r, d, i in zip(rows, dist, idx, strict=True):
        squared = ((grid - grid[r]) ** 2).sum(axis=1)
        np.testing.assert_array_equal(d, np.sqrt(np.sort(squared)[:9]))
        np.testing.assert_array_equal(d, np.sqrt(squared[i]))
        assert len(set(i.tolist())) == 9
        assert all((a, x) < (b, y) for a, b, x, y in zip(d, d[1:], i, i[1:], strict=False))
