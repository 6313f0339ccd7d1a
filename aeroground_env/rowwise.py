"""Reductions of short rows: x (M, C) -> (M,), for the hot paths' per-agent blocks (and
:func:`row_take`, a gather within rows).

NumPy's own reductions along a short last axis (``x.min(axis=1)``, ``mask.any(axis=1)``,
``mask.sum(axis=1)``) cost 20-40 us for M = 1000 rows of C <= 11 entries (NumPy 2.4, this
project's blocks: the shield's rows per agent, the box's walls); the same taken column by
column, or as a product with a vector of ones, 5-15 us. Every function here gives exactly
NumPy's values (minimum and maximum are exact, NaN included; counts are integers; a sum adds
in NumPy's order); rows wider than :data:`NARROW` take NumPy's own reduction.
"""

from __future__ import annotations

import numpy as np

__all__ = ["NARROW", "row_all", "row_any", "row_count", "row_max", "row_min", "row_sum",
           "row_take"]

Array = np.ndarray

NARROW = 16
"""Widest rows reduced column by column (wider ones: NumPy's reduction)."""


def row_count(mask: Array) -> Array:
    """True entries per row: mask (M, C) bool -> (M,) intp (``np.count_nonzero(mask,
    axis=1)``)."""
    c = mask.shape[1]
    if c >= 256:
        return np.count_nonzero(mask, axis=1)
    return (mask.view(np.uint8) @ np.ones(c, dtype=np.uint8)).astype(np.intp)


def row_any(mask: Array) -> Array:
    """mask (M, C) bool -> (M,) bool: any entry of the row (``mask.any(axis=1)``)."""
    return row_count(mask) > 0


def row_all(mask: Array) -> Array:
    """mask (M, C) bool -> (M,) bool: every entry of the row (``mask.all(axis=1)``)."""
    return row_count(mask) == mask.shape[1]


def row_min(x: Array, initial: float | None = None) -> Array:
    """x (M, C) -> (M,) the least entry of each row (``x.min(axis=1, initial=initial)``; with
    no columns, ``initial``, which must then be given)."""
    return _reduce(np.minimum, x, initial)


def row_max(x: Array, initial: float | None = None) -> Array:
    """x (M, C) -> (M,) the largest entry of each row (``x.max(axis=1, initial=initial)``)."""
    return _reduce(np.maximum, x, initial)


def row_sum(x: Array) -> Array:
    """x (M, C) float -> (M,) each row's sum, bit for bit ``x.sum(axis=1)``: NumPy adds rows
    shorter than 8 from left to right (longer ones pairwise, by blocks of 8: NumPy's own
    reduction then)."""
    c = x.shape[1]
    if c >= 8 or c == 0:
        return x.sum(axis=1)
    out = x[:, 0] + x[:, 1] if c > 1 else x[:, 0].copy()
    for k in range(2, c):
        np.add(out, x[:, k], out=out)
    return out


def row_take(x: Array, order: Array) -> Array:
    """x (M, C), order (M, K) integers in [0, C) -> (M, K): ``out[i, j] = x[i, order[i, j]]``,
    ``np.take_along_axis(x, order, axis=1)`` as one flat ``take`` (3x faster at M = 2000 rows
    of 12: NumPy's version builds an index array per axis)."""
    m, c = x.shape
    if order.shape[0] != m:
        raise ValueError(f"row_take: {order.shape[0]} rows of order for {m} rows of x")
    flat = order + (np.arange(m, dtype=np.intp) * c)[:, None]
    return x.take(flat)


def _reduce(op: np.ufunc, x: Array, initial: float | None) -> Array:
    c = x.shape[1]
    if c > NARROW or (c == 0 and initial is None):
        kwargs = {} if initial is None else {"initial": initial}
        return op.reduce(x, axis=1, **kwargs)
    if c == 0:
        return np.full(len(x), initial, dtype=x.dtype)
    out = op(x[:, 0], x[:, 1]) if c > 1 else x[:, 0].copy()
    for k in range(2, c):
        op(out, x[:, k], out=out)
    if initial is not None:
        op(out, initial, out=out)
    return out
