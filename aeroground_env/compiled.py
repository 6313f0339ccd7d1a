"""The env's hot loops compiled with numba: the same values as the NumPy reference, bit for bit.

- :func:`observations`: :func:`aeroground_env.observations.build_observations`, one pass over
  the rows instead of some twenty strided NumPy writes;
- :func:`sort_by_distance`: each point's candidates by their squared distance, what
  :func:`aeroground_env.pairs.sort_by_distance` gives (a stable sort; the squares summed
  coordinate by coordinate, as the k-d tree sums them).

Only exact operations: copies, differences, products, sums in NumPy's order and float32
rounding of float64 values, so every output bit is the reference's
(``tests/aeroground_env/test_kernels.py`` holds them to it, ``np.array_equal`` on the bits).
Which one runs is :mod:`aeroground_env.kernels`' decision. Compiling takes a few seconds; numba
keeps the machine code (``cache=True``) and :func:`load_cached` loads it without ever
compiling. ``python -m aeroground_env.compiled`` compiles them into the cache.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numba
import numpy as np

from aeroground_env.observations import LAYOUT, ObservationInputs
from aeroground_env.observations import _span as _field_span

__all__ = ["compile_in_background", "load_cached", "observations", "sort_by_distance"]

Array = np.ndarray

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


def observations(inp: ObservationInputs, neighbours: Array) -> Array:
    """:func:`aeroground_env.observations.build_observations`: the matrix (2N, 31 + 8K)
    float32 of ``inp`` and ``neighbours`` (2N, K) (-1: an empty slot)."""
    n, k, at = len(inp.is_uav), neighbours.shape[1], LAYOUT
    obs = np.empty((n, at.dim(k)), dtype=np.float32)
    _observations(obs, _AT, _NB_AT, _ro(inp.is_uav, bool), _ro(_per_row(inp.landing_signal, n)),
                  *(_ro(x) for x in (inp.control_pos, inp.control_vel, inp.heading,
                                     inp.setpoint_pos, inp.setpoint_vel)),
                  _ro(inp.partner, np.intp), _ro(inp.body_pos), _ro(inp.body_vel),
                  _ro(inp.docked, bool), _ro(inp.box_dist), _ro(_per_row(inp.progress, n)),
                  _ro(neighbours, np.intp))
    return obs


def sort_by_distance(points: Array, candidates: Array) -> tuple[Array, Array]:
    """:func:`aeroground_env.pairs.sort_by_distance`: the squared distances (P, c) of each of
    ``points`` (P, d) to its ``candidates`` (P, c), ascending, and the candidates in that
    order."""
    squared = np.empty(candidates.shape)
    order = np.array(candidates, dtype=np.intp)
    _sort_by_distance(_ro(points), order, squared)
    return squared, order


def _per_row(value: bool | float | Array, n: int) -> Array:
    """A scalar or (n,) field as (n,) float64."""
    return np.full(n, float(value)) if np.ndim(value) == 0 else np.asarray(value, dtype=float)


def _ro(x: Array, dtype: type = np.float64) -> Array:
    """``x`` as a read-only C-contiguous array of ``dtype`` (a view where it is one): the
    kernels' only signature, whatever the caller's flags."""
    view = np.ascontiguousarray(x, dtype=dtype).view()
    view.setflags(write=False)
    return view


_AT = np.array([_field_span(getattr(LAYOUT, name))[0] for name in (
    "is_uav", "landing_signal", "control_pos", "control_vel", "heading", "setpoint_rel",
    "setpoint_vel", "partner_rel_pos", "partner_vel", "partner_heading", "docked", "box_dist",
    "progress")] + [LAYOUT.base_dim], dtype=np.int64)
"""Where the kernel writes each base field (LAYOUT's order) and the neighbour part."""
_NB_AT = np.array([_field_span(getattr(LAYOUT.neighbour, name))[0] for name in (
    "rel_pos", "rel_vel", "is_uav", "present")] + [LAYOUT.neighbour.size], dtype=np.int64)
"""Where the kernel writes each field of a neighbour block, and the block's size."""


@_jit
def _observations(obs, at, nb_at, is_uav, signal, control_pos, control_vel, heading,
                  setpoint_pos, setpoint_vel, partner, body_pos, body_vel, docked, box_dist,
                  progress, neighbours):  # pragma: no cover - compiled
    n, k = neighbours.shape
    everyone = True  # the reference multiplies empty slots' differences by 0 only if one is empty
    for i in range(n):
        for s in range(k):
            if neighbours[i, s] < 0:
                everyone = False
    for i in range(n):
        row = obs[i]
        row[at[0]] = 1.0 if is_uav[i] else 0.0
        row[at[1]] = signal[i]
        p = partner[i]
        for d in range(3):
            row[at[2] + d] = control_pos[i, d]
            row[at[3] + d] = control_vel[i, d]
            row[at[5] + d] = setpoint_pos[i, d] - control_pos[i, d]
            row[at[6] + d] = setpoint_vel[i, d]
            row[at[7] + d] = body_pos[p, d] - body_pos[i, d]
            row[at[8] + d] = body_vel[p, d]
        for d in range(2):
            row[at[4] + d] = heading[i, d]
            row[at[9] + d] = heading[p, d]
        row[at[10]] = 1.0 if docked[i] else 0.0
        for d in range(box_dist.shape[1]):
            row[at[11] + d] = box_dist[i, d]
        row[at[12]] = progress[i]
        for s in range(k):
            base = at[13] + s * nb_at[4]
            j = neighbours[i, s]
            present = j >= 0
            jj = j if present else 0
            for d in range(3):
                dp = body_pos[jj, d] - body_pos[i, d]
                dv = body_vel[jj, d] - body_vel[i, d]
                if not everyone:  # the reference's product by present (0.0 keeps the sign)
                    scale = 1.0 if present else 0.0
                    dp, dv = dp * scale, dv * scale
                row[base + nb_at[0] + d] = dp
                row[base + nb_at[1] + d] = dv
            row[base + nb_at[2]] = 1.0 if (present and is_uav[jj]) else 0.0
            row[base + nb_at[3]] = 1.0 if present else 0.0


@_jit
def _sort_by_distance(points, order, squared):  # pragma: no cover - compiled
    p, c = order.shape
    dims = points.shape[1]
    for i in range(p):
        for s in range(c):
            j = order[i, s]
            total = 0.0
            for d in range(dims):
                r = points[j, d] - points[i, d]
                total = r * r if d == 0 else total + r * r
            # insertion sort, stable: move left past the strictly greater (NaN the greatest)
            t = s
            while t > 0 and _after(squared[i, t - 1], total):
                squared[i, t] = squared[i, t - 1]
                order[i, t] = order[i, t - 1]
                t -= 1
            squared[i, t] = total
            order[i, t] = j


@numba.njit(inline="always")
def _after(a, b):  # pragma: no cover - compiled
    """a sorts after b in NumPy's order (NaN last)."""
    return a > b or (a != a and b == b)


def _warm_args() -> tuple[tuple, tuple]:
    """Arguments of the two kernels for one row: their only signatures (inputs read-only,
    as the wrappers pass them)."""
    f2, rows, one = np.zeros((1, 3)), np.zeros((1, 1), dtype=np.intp), np.zeros(1)
    obs = (np.zeros((1, LAYOUT.dim(1)), dtype=np.float32), _AT, _NB_AT,
           *(_ro(x, x.dtype.type) for x in (np.zeros(1, dtype=bool), one, f2, f2,
                                            np.zeros((1, 2)), f2, f2, np.zeros(1, dtype=np.intp),
                                            f2, f2, np.zeros(1, dtype=bool), np.zeros((1, 5)),
                                            one, rows)))
    return obs, (_ro(f2), rows.copy(), np.zeros((1, 1)))


def _kernels() -> tuple:
    return (_observations, _sort_by_distance)


_broken: list[bool] = []


def load_cached() -> bool:
    """Make the kernels ready from numba's on-disk cache, never compiling: True when both are
    (compiled or loaded in this process before, or loaded now), False when either would have
    to be compiled (no cache, a stale one, a cache numba cannot read)."""
    if _broken:
        return False
    try:
        for kernel, args in zip(_kernels(), _warm_args(), strict=True):
            sig = tuple(numba.typeof(a) for a in args)
            if sig in kernel.overloads:
                continue
            if kernel._cache.load_overload(sig, kernel.targetctx) is None:
                return False
            kernel.compile(sig)  # found in the cache: loaded, not compiled
            if sig not in kernel.overloads:
                return False
    except Exception:  # numba's cache internals moved: as if there were no cache
        _broken.append(True)
        return False
    return True


_started: list[subprocess.Popen] = []


def compile_in_background() -> None:
    """Start, once per process, a detached ``python -m aeroground_env.compiled`` that compiles
    the kernels into numba's cache for later processes (a failure leaves the cache empty)."""
    if _started:
        return
    _started.append(subprocess.Popen(
        [sys.executable, "-m", "aeroground_env.compiled"],
        cwd=Path(__file__).resolve().parents[1], stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))


if __name__ == "__main__":  # python -m aeroground_env.compiled: compile into the cache
    for _kernel, _args in zip(_kernels(), _warm_args(), strict=True):
        _kernel(*_args)
