"""aeroground_env.pairs.PairList: the kept list answers exactly what a fresh k-d tree query does."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from aeroground_env.pairs import PairList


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
