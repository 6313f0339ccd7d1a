"""The row reductions give NumPy's own values exactly, for every width, layout and NaN."""

import numpy as np
import pytest

from aeroground_env.rowwise import (
    NARROW,
    row_all,
    row_any,
    row_count,
    row_max,
    row_min,
    row_sum,
    row_take,
)


def _layouts(x):
    """x itself, a strided view of it, and a transposed copy's view (not C-contiguous)."""
    yield x
    yield x[::2]
    yield np.asfortranarray(x)


@pytest.mark.parametrize("width", [0, 1, 2, 3, 6, 7, 8, 11, NARROW, NARROW + 1, 300])
def test_row_reductions_match_numpy(width):
    rng = np.random.default_rng(width)
    base = rng.normal(size=(40, width))
    if width:
        base[3, width // 2] = np.nan  # min and max carry a NaN through
        base[5] = -0.0
    for x in _layouts(base):
        for initial in (None, np.inf, -np.inf, 0.25):
            if width == 0 and initial is None:
                continue
            kwargs = {} if initial is None else {"initial": initial}
            np.testing.assert_array_equal(row_min(x, initial), x.min(axis=1, **kwargs))
            np.testing.assert_array_equal(row_max(x, initial), x.max(axis=1, **kwargs))
        wide = x * rng.choice([1e-8, 1.0, 1e8], size=x.shape)  # rounding shows the order
        np.testing.assert_array_equal(row_sum(wide), wide.sum(axis=1))
        mask = x > 0.2
        assert row_count(mask).dtype == np.intp
        np.testing.assert_array_equal(row_count(mask), np.count_nonzero(mask, axis=1))
        np.testing.assert_array_equal(row_any(mask), mask.any(axis=1))
        np.testing.assert_array_equal(row_all(mask), mask.all(axis=1))


def test_row_count_of_broadcast_and_strided_masks():
    mask = np.random.default_rng(0).random((30, 8)) > 0.5
    for view in (mask[:, ::2], np.broadcast_to(mask[:, :1], (30, 4)), mask[::3]):
        np.testing.assert_array_equal(row_count(view), np.count_nonzero(view, axis=1))


def test_empty_rows_without_initial_are_refused_like_numpy():
    with pytest.raises(ValueError):
        row_min(np.zeros((4, 0)))


@pytest.mark.parametrize(("width", "taken"), [(1, 1), (6, 4), (12, 12), (12, 3), (5, 9)])
def test_row_take_is_take_along_axis(width, taken):
    rng = np.random.default_rng(width * 100 + taken)
    base = rng.normal(size=(30, width))
    order = rng.integers(0, width, size=(30, taken))
    for x in _layouts(base):
        rows = order[: len(x)]
        np.testing.assert_array_equal(row_take(x, rows), np.take_along_axis(x, rows, axis=1))
    ints = rng.integers(-5, 5, size=(30, width))
    np.testing.assert_array_equal(row_take(ints, order), np.take_along_axis(ints, order, axis=1))
    assert row_take(ints, order).dtype == ints.dtype
    with pytest.raises(ValueError, match="rows of order"):
        row_take(base, order[:-1])
