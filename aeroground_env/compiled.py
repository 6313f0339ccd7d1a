"""The env's hot loops compiled with numba: the same values as the NumPy reference, bit for bit.

- :func:`observations`: :func:`aeroground_env.observations.build_observations`, one pass over
  the rows instead of some twenty strided NumPy writes;
- :func:`sort_by_distance`: each point's candidates by their squared distance, what
  :func:`aeroground_env.pairs.sort_by_distance` gives (a stable sort; the squares summed
  coordinate by coordinate, as the k-d tree sums them);
- :func:`nearest_step`: :func:`aeroground_env.pairs.nearest_step`, a kept nearest list's step
  (the odometer, the sort of :func:`sort_by_distance`, the distances, the points to query
  again) in one pass;
- :func:`nearest_by_distance`: :func:`aeroground_env.pairs.nearest_by_distance`, the c nearest
  of a few points from their distances to every point (the points a kept nearest list queries
  again, without building the k-d tree);
- :func:`neighbour_slots`: :func:`aeroground_env.observations.nearest_neighbours`' choice of
  each agent's K neighbours among the nearest it was given;
- :func:`pairs_within`: the filter of :meth:`aeroground_env.pairs.PairList.within`, the kept
  pairs within the distance asked (squares summed coordinate by coordinate);
- :func:`uav_loop`: :func:`aeroground_env.tasks.uav_setpoint`'s Hermite loop after its
  ``np.mod`` (which stays NumPy's);
- :func:`unicycle_step`: :func:`aeroground_env.dynamics.step_ugv` where no wheel saturates
  (the default configuration's every step), its arithmetic and the angles' wrap in three
  kernels; the arctangents, sines, cosines and ``exp`` between them stay NumPy's calls;
- :func:`quadrotor_substeps`: the sub-steps of
  :func:`aeroground_env.dynamics.step_quadrotor`, their arithmetic in three kernels per
  sub-step; the cosines, sines, ``hypot``, ``arcsin`` and ``arctan2`` between them stay
  NumPy's own calls, on the reference's array layouts (NumPy may round them differently from
  the C library that numba calls: on an AVX-512 machine, NumPy 2.4's ``hypot``, ``arcsin``,
  ``arctan2`` and ``tan`` differ from it in 1-8 % of random arguments).

Only exact operations: copies, +, -, *, /, sqrt, comparisons, each in NumPy's order, and
float32 rounding of float64 values, so every output bit is the reference's
(``tests/aeroground_env/test_kernels.py`` holds them to it, ``np.array_equal`` on the bits).
Which one runs is :mod:`aeroground_env.kernels`' decision. Compiling takes a few seconds; numba
keeps the machine code (``cache=True``) and :func:`load_cached` loads it without ever
compiling. ``python -m aeroground_env.compiled`` compiles them into the cache.
"""

from __future__ import annotations

import math
import subprocess

import numba
import numpy as np

from aeroground_env import kernels
from aeroground_env.config import QuadrotorParams
from aeroground_env.dynamics import SATURATION_ROOM, QuadState, UgvStep, headings
from aeroground_env.observations import LAYOUT, ObservationInputs
from aeroground_env.observations import _span as _field_span
from aeroground_env.pairs import _TOL as _NEAREST_TOL

__all__ = [
    "Decline",
    "compile_in_background",
    "load_cached",
    "nearest_by_distance",
    "nearest_step",
    "neighbour_slots",
    "observations",
    "pairs_within",
    "quadrotor_substeps",
    "sort_by_distance",
    "uav_loop",
    "unicycle_step",
]

Array = np.ndarray

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


class Decline(Exception):
    """Inputs a kernel does not take as they are (shapes NumPy would broadcast, indices it would
    wrap or refuse, dtypes it would keep): :func:`aeroground_env.kernels.call` lets NumPy answer
    this call, and the kernels stay chosen."""


def _require(ok: bool) -> None:
    if not ok:
        raise Decline


def _exactly(*pairs: tuple[Array, type]) -> bool:
    """Whether each is an array of its dtype: the kernels take no other (NumPy would compute
    in it, overflow in it or refuse it, where a conversion would not)."""
    return all(isinstance(x, np.ndarray) and x.dtype == dtype for x, dtype in pairs)


def _rows_of(n: int, x: Array | float | bool, *tail: int) -> bool:
    """Whether ``x`` has the shape (n, *tail) exactly (no broadcasting)."""
    return np.shape(x) == (n, *tail)


def observations(inp: ObservationInputs, neighbours: Array) -> Array:
    """:func:`aeroground_env.observations.build_observations`: the matrix (2N, 31 + 8K)
    float32 of ``inp`` and ``neighbours`` (2N, K) (-1: an empty slot)."""
    n = len(inp.is_uav)
    _require(neighbours.ndim == 2 and len(neighbours) == n
             and all(_rows_of(n, getattr(inp, f), 3) for f in (
                 "control_pos", "control_vel", "setpoint_pos", "setpoint_vel", "body_pos",
                 "body_vel"))
             and _rows_of(n, inp.heading, 2) and _rows_of(n, inp.box_dist, 5)
             and all(_rows_of(n, getattr(inp, f)) for f in ("is_uav", "partner", "docked"))
             and all(np.ndim(getattr(inp, f)) == 0 or _rows_of(n, getattr(inp, f))
                     for f in ("landing_signal", "progress"))
             and _indices_below(inp.partner, n) and _indices_below(neighbours, n, empty=True))
    k, at = neighbours.shape[1], LAYOUT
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
    _require(points.ndim == 2 and points.dtype == np.float64 and candidates.ndim == 2
             and len(candidates) == len(points) and candidates.dtype == np.intp
             and _indices_below(candidates, len(points)))
    squared = np.empty(candidates.shape)
    order = np.array(candidates, dtype=np.intp, order="C")
    _sort_by_distance(_ro(points), order, squared)
    return squared, order


def nearest_step(points: Array, last: Array | None, at: Array, bound: Array, odometer: Array,
                 travelled: float, candidates: Array, k: int) -> tuple[float, Array, Array, Array]:
    """:func:`aeroground_env.pairs.nearest_step`: -> (travelled, the candidates (P, c) by
    distance, the distances (P, k) of the first k, the points (S,) to query again)."""
    n, c = np.shape(candidates)
    moved = last is not None
    _require(isinstance(points, np.ndarray) and points.ndim == 2
             and points.dtype == np.float64 and 1 <= k <= c
             and all(_rows_of(n, x, points.shape[1])
                     for x in (points, at, *((last,) if moved else ())))
             and _rows_of(n, bound) and _rows_of(n, odometer)
             and np.asarray(candidates).dtype == np.intp and _indices_below(candidates, n))
    order = np.array(candidates, dtype=np.intp, order="C")
    dist, stale = np.empty((n, k)), np.empty(n, dtype=np.intp)
    travelled, count = _nearest_step(_ro(points), _ro(last if moved else points), moved,
                                     _ro(at), _ro(bound), _ro(odometer), float(travelled),
                                     1.0 - _NEAREST_TOL, order, dist, stale)
    return travelled, order, dist, stale[:count]


def nearest_by_distance(points: Array, rows: Array, c: int) -> tuple[Array, Array]:
    """:func:`aeroground_env.pairs.nearest_by_distance`: distances (R, c) and indices (R, c) of
    the c nearest of ``points`` (P, d) (finite) to each of ``points[rows]`` (R,), nearest
    first, equal distances by index; where several points lie at the c-th distance, the
    kernel keeps those of the lowest indices (NumPy's ``argpartition`` leaves it open)."""
    n = len(points)
    _require(isinstance(points, np.ndarray) and points.ndim == 2
             and points.dtype == np.float64 and 1 <= c <= n and np.ndim(rows) == 1
             and _indices_below(rows, n) and bool(np.isfinite(points).all()))
    squared = np.empty((len(rows), c))
    found = np.empty((len(rows), c), dtype=np.intp)
    _nearest_by_distance(_ro(points), _ro(rows, np.intp), squared, found)
    return squared, found


def quadrotor_substeps(state: QuadState, u_cmd: Array, params: QuadrotorParams,
                       h: float) -> QuadState:
    """``params.n_substeps`` sub-steps of length ``h`` of N quadrotors from ``state`` under the
    velocity command u_cmd (N, 3): :func:`aeroground_env.dynamics.step_quadrotor`'s loop, on
    C-contiguous float64 copies of the state."""
    pos, vel, att, rate = (np.array(a, dtype=np.float64, order="C") for a in
                           (state.pos, state.vel, state.att, state.att_rate))
    n = len(pos)
    _require(all(_rows_of(n, x, 3) for x in (pos, vel, att, rate, u_cmd)))
    m, g = params.mass, params.gravity
    consts = np.array([m, g, m * params.k_vel, m * g, 0.1 * m * g, float(np.tan(params.max_tilt)),
                       params.max_thrust * m * g, params.att_freq**2, 2.0 * params.att_freq,
                       *params.inertia, h])
    u = _ro(u_cmd)
    fx, fy, fz = np.empty(n), np.empty(n), np.empty(n)
    thrust, arg, ty, tx = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for _ in range(params.n_substeps):
        # NumPy's calls on the reference's layouts: cos, sin (3, N) of att.T (their .T, the
        # kernels' (N, 3), is C-contiguous), the yaw's arctan2 on their rows
        cos, sin = np.cos(att.T), np.sin(att.T)
        _force(vel, u, consts, fx, fy, fz)
        horizontal = np.hypot(fx, fy)
        _thrust(fx, fy, fz, horizontal, cos.T, sin.T, consts, thrust, arg, ty, tx)
        phi_des = np.arcsin(arg)
        th_des = np.arctan2(ty, tx)
        yaw = np.arctan2(sin[2], cos[2])
        _integrate(pos, vel, att, rate, cos.T, sin.T, phi_des, th_des, yaw, thrust, consts)
    return QuadState(pos, vel, att, rate)


def unicycle_step(pose: Array, u: Array, *, offset: float, half_track: float,
                  wheel_speed_max: float, omega_max: float, dt: float,
                  heading: Array | None = None) -> UgvStep:
    """:func:`aeroground_env.dynamics.step_ugv` of N unicycles at ``pose`` (N, 3) under the
    offset-point commands u (N, 2) m/s where every one is below the wheel and yaw limits (its
    closed form; otherwise :class:`Decline`: the sub-steps are NumPy's). ``heading``: the
    pose's (cos, sin) (N, 2) if known. NumPy's own calls on the reference's arrays: the
    commands' and the heading's ``arctan2``, ``exp``, ``sin``, ``cos``."""
    n = len(pose)
    _require(_exactly((pose, np.float64), (u, np.float64)) and _rows_of(n, pose, 3)
             and _rows_of(n, u, 2) and (heading is None or (
                 _exactly((heading, np.float64)) and _rows_of(n, heading, 2))))
    if heading is None:
        heading = headings(pose[:, 2])
    heading_u = np.arctan2(u[:, 1], u[:, 0])
    consts = np.array([offset, half_track, wheel_speed_max, omega_max, dt,
                       math.hypot(1.0, half_track / offset), SATURATION_ROOM * wheel_speed_max,
                       SATURATION_ROOM * omega_max * offset])
    rho, half, rate = np.empty((n, 2)), np.empty(n), np.empty(n)
    u_ro = _ro(u)
    _require(_unicycle_free(_ro(pose), _ro(heading), u_ro, _ro(heading_u), consts, rho, half,
                            rate))
    turned = np.arctan2(np.sin(half) * np.exp(rate), np.cos(half))
    theta = np.empty(n)
    _unicycle_heading(_ro(heading_u), _ro(turned), theta)
    end = np.empty((n, 2))
    end[:, 0], end[:, 1] = np.cos(theta), np.sin(theta)
    pose_out = np.empty((n, 3))
    v, omega, r1, r2 = (np.empty(n) for _ in range(4))
    _unicycle_end(rho, _ro(theta), _ro(end), u_ro, consts, pose_out, v, omega, r1, r2)
    return UgvStep(pose_out, v, omega, r1, r2, np.zeros(n, dtype=bool), end)


def neighbour_slots(idx: Array, dist: Array | None, partner: Array, k: int,
                    limit: float) -> Array:
    """The first ``k`` of each row of ``idx`` (n, c) that are not the row itself, its
    ``partner`` (n,), an index >= n, or (where ``dist`` (n, c) is given) at ``limit`` or
    farther; -1 where fewer: (n, k) intp."""
    n = len(idx)
    given = dist is not None
    _require(idx.ndim == 2 and _rows_of(n, partner)
             and (not given or np.shape(dist) == idx.shape))
    out = np.empty((n, k), dtype=np.intp)
    _neighbour_slots(_ro(idx, np.intp), _ro(dist if given else np.zeros((1, 1))), given,
                     _ro(partner, np.intp), float(limit), out)
    return out


def pairs_within(points: Array, pairs: Array, limit: float) -> Array:
    """The ``pairs`` (K, 2) of ``points`` (P, d) whose squared distance (summed coordinate by
    coordinate: :func:`aeroground_env.pairs.squared_distances`) is at most ``limit``, in
    their order (K', 2)."""
    _require(isinstance(points, np.ndarray) and points.ndim == 2
             and points.dtype == np.float64 and isinstance(pairs, np.ndarray)
             and pairs.ndim == 2 and pairs.shape[1] == 2 and pairs.dtype == np.intp
             and _indices_below(pairs, len(points)))
    kept = np.empty((len(pairs), 2), dtype=np.intp)  # the kernel writes them (no gather)
    count = _pairs_within(_ro(points), _ro(pairs, np.intp), float(limit), kept)
    return kept[:count]


def uav_loop(tau: Array, knots: Array, waypoints: Array, tangents: Array) -> tuple[Array, Array]:
    """Position and velocity (N, 3) on each UAV's loop at its loop time ``tau`` (N,):
    knots (N, W + 1), waypoints and tangents (N, W, 3) of :class:`aeroground_env.tasks.Tasks`."""
    n = len(knots)
    _require(knots.ndim == 2 and knots.shape[1] >= 2 and _rows_of(n, tau)
             and _rows_of(n, waypoints, knots.shape[1] - 1, 3)
             and _rows_of(n, tangents, knots.shape[1] - 1, 3)
             and all(np.asarray(x).dtype == np.float64 for x in (tau, knots, waypoints,
                                                                 tangents)))
    pos, vel = np.empty((n, 3)), np.empty((n, 3))
    _uav_loop(_ro(tau), _ro(knots), _ro(waypoints), _ro(tangents), pos, vel)
    return pos, vel


def _indices_below(idx: Array, n: int, empty: bool = False) -> bool:
    """Whether every entry of the integer array ``idx`` is in [0, n) (``empty``: or -1 and
    below, an empty slot), as the kernels index without bounds checks."""
    idx = np.asarray(idx)
    if idx.dtype.kind not in "iu":
        return False
    if idx.size == 0:
        return True
    return bool(idx.max() < n and (empty or idx.min() >= 0))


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
    for i in range(p):
        for s in range(c):
            j = order[i, s]
            total = _squared(points, j, i)
            # insertion sort, stable: move left past the strictly greater (NaN the greatest)
            t = s
            while t > 0 and _after(squared[i, t - 1], total):
                squared[i, t] = squared[i, t - 1]
                order[i, t] = order[i, t - 1]
                t -= 1
            squared[i, t] = total
            order[i, t] = j


@_jit
def _nearest_step(points, last, moved, at, bound, odometer, travelled, shrink, order, dist,
                  stale):  # pragma: no cover - compiled
    """The odometer's new reading (plus the largest motion since ``last`` where ``moved``),
    each row's candidates sorted (:func:`_sort_by_distance`), the square roots of the first k,
    and the rows not nearer than their reach times ``shrink``. -> (travelled, stale rows)."""
    p, dims = points.shape
    k = dist.shape[1]
    if moved:
        largest = 0.0
        for i in range(p):
            total = 0.0
            for d in range(dims):
                r = points[i, d] - last[i, d]
                total = r * r if d == 0 else total + r * r
            largest = _maximum(total, largest)  # NaN from either side, as NumPy's max
        travelled = travelled + math.sqrt(largest)
    squared = np.empty(order.shape)
    _sort_by_distance(points, order, squared)
    count = 0
    for i in range(p):
        for s in range(k):
            dist[i, s] = math.sqrt(squared[i, s])
        total = 0.0
        for d in range(dims):
            r = points[i, d] - at[i, d]
            total = r * r if d == 0 else total + r * r
        reach = bound[i] - math.sqrt(total) - (travelled - odometer[i])
        if not dist[i, k - 1] < reach * shrink:
            stale[count] = i
            count += 1
    return travelled, count


@_jit
def _nearest_by_distance(points, rows, dist, found):  # pragma: no cover - compiled
    """Each row's c nearest (``dist``, ``found`` (R, c)): the squared distances to every point
    (a coordinate at a time, as the reference sums them), then one pass keeping the c smallest
    by (distance, index) in order (a point joins only if nearer than the c-th so far: on a tie
    the lower index, met first, stays), then the square roots."""
    r_n, c = found.shape
    p, dims = points.shape
    columns = np.empty((dims, p))  # each coordinate contiguous, for the distance loop
    for j in range(p):
        for d in range(dims):
            columns[d, j] = points[j, d]
    squared = np.empty(p)
    for r in range(r_n):
        i = rows[r]
        for d in range(dims):
            x, column = points[i, d], columns[d]
            for j in range(p):
                rel = column[j] - x
                squared[j] = rel * rel if d == 0 else squared[j] + rel * rel
        kept, farthest = 0, np.inf
        for j in range(p):
            total = squared[j]
            if kept == c and not total < farthest:
                continue
            t = kept if kept < c else c - 1  # full: the c-th makes room
            while t > 0 and dist[r, t - 1] > total:
                dist[r, t] = dist[r, t - 1]
                found[r, t] = found[r, t - 1]
                t -= 1
            dist[r, t] = total
            found[r, t] = j
            if kept < c:
                kept += 1
            if kept == c:
                farthest = dist[r, c - 1]
        for s in range(c):
            dist[r, s] = math.sqrt(dist[r, s])


@_jit
def _neighbour_slots(idx, dist, given, partner, limit, out):  # pragma: no cover - compiled
    n, c = idx.shape
    k = out.shape[1]
    for i in range(n):
        r = 0
        for s in range(c):
            j = idx[i, s]
            if r < k and j != i and j != partner[i] and j < n and (
                    not given or dist[i, s] < limit):
                out[i, r] = j
                r += 1
        for s in range(r, k):
            out[i, s] = -1


@_jit
def _uav_loop(tau, knots, waypoints, tangents, pos, vel):  # pragma: no cover - compiled
    n, w = knots.shape[0], knots.shape[1] - 1
    for i in range(n):
        t = tau[i]
        seg = 0  # the knots passed, at most w - 1
        for j in range(1, w + 1):
            if t >= knots[i, j]:
                seg += 1
        seg = min(seg, w - 1)
        nxt = (seg + 1) % w
        duration = knots[i, seg + 1] - knots[i, seg]
        s = (t - knots[i, seg]) / duration
        s2, s3 = s * s, s * s * s
        h0, h1, h2, h3 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
        d0, d1 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1
        d2, d3 = -6 * s2 + 6 * s, 3 * s2 - 2 * s
        for d in range(3):
            p0, p1 = waypoints[i, seg, d], waypoints[i, nxt, d]
            m0, m1 = tangents[i, seg, d] * duration, tangents[i, nxt, d] * duration
            pos[i, d] = h0 * p0 + h1 * m0 + h2 * p1 + h3 * m1
            vel[i, d] = (d0 * p0 + d1 * m0 + d2 * p1 + d3 * m1) / duration


_M, _G, _MK, _MG, _FZ_MIN, _TAN_TILT, _T_MAX, _W2, _W1, _IX, _IY, _IZ, _H = range(13)
"""The quadrotor kernels' constants (``consts``), each the same float the reference computes."""


@_jit
def _force(vel, u, c, fx, fy, fz):  # pragma: no cover - compiled
    """The desired force before its limits: m k_vel (u - v), its z part lifted by the weight."""
    for i in range(len(vel)):
        fx[i] = c[_MK] * (u[i, 0] - vel[i, 0])
        fy[i] = c[_MK] * (u[i, 1] - vel[i, 1])
        fz[i] = _maximum(c[_MK] * (u[i, 2] - vel[i, 2]) + c[_MG], c[_FZ_MIN])


@_jit
def _thrust(fx, fy, fz, horizontal, cos, sin, c, thrust, arg, ty, tx):  # pragma: no cover
    """The tilt and thrust limits, the thrust along the body z axis and the arguments of the
    desired roll's arcsin and pitch's arctan2."""
    for i in range(len(fx)):
        cf, ct, cp = cos[i, 0], cos[i, 1], cos[i, 2]
        sf, st, sp = sin[i, 0], sin[i, 1], sin[i, 2]
        tilt = _minimum(1.0, fz[i] * c[_TAN_TILT] / _maximum(horizontal[i], 1e-12))
        x, y, z = fx[i] * tilt, fy[i] * tilt, fz[i]
        norm = math.sqrt(x * x + y * y + z * z)
        cap = _minimum(1.0, c[_T_MAX] / norm)
        x, y, z = x * cap, y * cap, z * cap
        norm = norm * cap
        bz0, bz1, bz2 = cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf
        thrust[i] = _minimum(_maximum(x * bz0 + y * bz1 + z * bz2, 0.0), c[_T_MAX])
        arg[i] = _minimum(_maximum((sp * x - cp * y) / norm, -1.0), 1.0)
        ty[i] = cp * x + sp * y
        tx[i] = z


@_jit
def _integrate(pos, vel, att, rate, cos, sin, phi_des, th_des, yaw, thrust,
               c):  # pragma: no cover - compiled
    """The attitude loop, the rigid body's accelerations and one semi-implicit Euler step."""
    ix, iy, iz, h, w2, w1 = c[_IX], c[_IY], c[_IZ], c[_H], c[_W2], c[_W1]
    for i in range(len(pos)):
        cf, ct, cp = cos[i, 0], cos[i, 1], cos[i, 2]
        sf, st, sp = sin[i, 0], sin[i, 1], sin[i, 2]
        a0 = w2 * (phi_des[i] - att[i, 0]) - w1 * rate[i, 0]
        a1 = w2 * (th_des[i] - att[i, 1]) - w1 * rate[i, 1]
        a2 = w2 * -yaw[i] - w1 * rate[i, 2]
        wa0, wa1, wa2 = a0 - st * a2, cf * a1 + sf * ct * a2, -sf * a1 + cf * ct * a2
        iwa0, iwa1, iwa2 = ix * wa0, iy * wa1, iz * wa2
        t0, t1, t2 = iwa0, cf * iwa1 - sf * iwa2, -st * iwa0 + sf * ct * iwa1 + cf * ct * iwa2
        tt = st / ct
        y0 = t0 / ix
        y1 = (sf * tt * t0 + cf * t1 + sf / ct * t2) / iy
        y2 = (cf * tt * t0 - sf * t1 + cf / ct * t2) / iz
        acc_att = (y0 + sf * tt * y1 + cf * tt * y2, cf * y1 - sf * y2, (sf * y1 + cf * y2) / ct)
        t = thrust[i] / c[_M]
        bz = (cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf)
        for d in range(3):
            acc = t * bz[d] - c[_G] if d == 2 else t * bz[d]
            vel[i, d] = vel[i, d] + h * acc
            pos[i, d] = pos[i, d] + h * vel[i, d]
            rate[i, d] = rate[i, d] + h * acc_att[d]
            att[i, d] = att[i, d] + h * rate[i, d]


_O, _L, _WHEEL, _OMEGA, _DT, _SPREAD, _WHEEL_ROOM, _OMEGA_ROOM = range(8)
"""The unicycle kernels' constants (``consts``): offset, half track, wheel and yaw limits, dt,
``hypot(1, L / o)`` and the two limits' shares below which no wheel saturates."""


@numba.njit(inline="always")
def _wrap(angle):  # pragma: no cover - compiled
    """:func:`aeroground_env.dynamics.wrap_angle`: ``pi - np.remainder(pi - angle, 2 pi)``.
    NumPy's remainder is ``fmod`` moved up by the divisor where it is negative, and a zero
    signed as the divisor: a -0.0 here, which ``pi - `` takes as 0.0 (NaN stays NaN)."""
    mod = np.fmod(np.pi - angle, 2.0 * np.pi)
    return np.pi - (mod + 2.0 * np.pi if mod < 0.0 else mod)


@_jit
def _unicycle_free(pose, heading, u, heading_u, c, rho, half, rate):  # pragma: no cover
    """The closed form's first part: the offset points moved by ``dt u`` (``rho``), half the
    heading's wrapped turn to the command (``half``) and the decay's exponent (``rate``).
    -> whether no command may saturate a wheel or the yaw rate (else the caller declines)."""
    free = True
    for i in range(len(pose)):
        ux, uy = u[i, 0], u[i, 1]
        speed = math.sqrt(ux * ux + uy * uy)
        free = free and speed * c[_SPREAD] <= c[_WHEEL_ROOM] and speed <= c[_OMEGA_ROOM]
        rho[i, 0] = (pose[i, 0] + c[_O] * heading[i, 0]) + c[_DT] * ux
        rho[i, 1] = (pose[i, 1] + c[_O] * heading[i, 1]) + c[_DT] * uy
        half[i] = 0.5 * _wrap(heading_u[i] - pose[i, 2])
        rate[i] = -speed * c[_DT] / c[_O]
    return free


@_jit
def _unicycle_heading(heading_u, turned, theta):  # pragma: no cover - compiled
    """The end headings, wrapped: ``heading_u - 2 turned``."""
    for i in range(len(theta)):
        theta[i] = _wrap(heading_u[i] - 2.0 * turned[i])


@_jit
def _unicycle_end(rho, theta, end, u, c, pose, v, omega, r1, r2):  # pragma: no cover
    """The end pose (centre from the offset point), the body command the onboard controller
    holds there (``eq:NID_inv``, scaled into the limits) and its wheel speeds."""
    for i in range(len(theta)):
        cs, sn, ux, uy = end[i, 0], end[i, 1], u[i, 0], u[i, 1]
        pose[i, 0] = rho[i, 0] - c[_O] * cs
        pose[i, 1] = rho[i, 1] - c[_O] * sn
        pose[i, 2] = theta[i]
        body = cs * ux + sn * uy
        turn = (-sn * ux + cs * uy) / c[_O]
        peak = _maximum(abs(body + c[_L] * turn), abs(body - c[_L] * turn))
        scale = _minimum(1.0, _minimum(c[_WHEEL] / _maximum(peak, 1e-12),
                                       c[_OMEGA] / _maximum(abs(turn), 1e-12)))
        body, turn = scale * body, scale * turn
        v[i], omega[i] = body, turn
        r1[i], r2[i] = body + c[_L] * turn, body - c[_L] * turn


@_jit
def _pairs_within(points, pairs, limit, kept):  # pragma: no cover - compiled
    """The pairs within ``limit`` into ``kept``, in order: each pair written, and kept (the
    count moved on) if within, without a branch; a loop per width, so that the squares of the
    usual three and four coordinates are unrolled (2.5x faster). -> how many were kept."""
    count, d = 0, points.shape[1]
    if d == 3:
        for p in range(len(pairs)):
            i, j = pairs[p, 0], pairs[p, 1]
            kept[count, 0], kept[count, 1] = i, j
            count += 1 if _squared_3(points, i, j) <= limit else 0
    elif d == 4:
        for p in range(len(pairs)):
            i, j = pairs[p, 0], pairs[p, 1]
            kept[count, 0], kept[count, 1] = i, j
            count += 1 if _squared_4(points, i, j) <= limit else 0
    else:
        for p in range(len(pairs)):
            i, j = pairs[p, 0], pairs[p, 1]
            kept[count, 0], kept[count, 1] = i, j
            count += 1 if _squared(points, i, j) <= limit else 0
    return count


@numba.njit(inline="always")
def _squared(points, i, j):  # pragma: no cover - compiled
    """|points[i] - points[j]|^2, the squares summed coordinate by coordinate (the k-d tree's
    order, :func:`aeroground_env.pairs.squared_distances`'); three and four coordinates
    unrolled."""
    d = points.shape[1]
    if d == 3:
        return _squared_3(points, i, j)
    if d == 4:
        return _squared_4(points, i, j)
    total = 0.0
    for k in range(d):
        r = points[i, k] - points[j, k]
        total = r * r if k == 0 else total + r * r
    return total


@numba.njit(inline="always")
def _squared_3(points, i, j):  # pragma: no cover - compiled
    r0, r1, r2 = (points[i, 0] - points[j, 0], points[i, 1] - points[j, 1],
                  points[i, 2] - points[j, 2])
    return (r0 * r0 + r1 * r1) + r2 * r2


@numba.njit(inline="always")
def _squared_4(points, i, j):  # pragma: no cover - compiled
    r0, r1, r2, r3 = (points[i, 0] - points[j, 0], points[i, 1] - points[j, 1],
                      points[i, 2] - points[j, 2], points[i, 3] - points[j, 3])
    return ((r0 * r0 + r1 * r1) + r2 * r2) + r3 * r3


@numba.njit(inline="always")
def _maximum(a, b):  # pragma: no cover - compiled
    """``np.maximum``: NaN from either side, the second on a tie (-0.0 against 0.0)."""
    return a if (a > b or a != a) else b


@numba.njit(inline="always")
def _minimum(a, b):  # pragma: no cover - compiled
    """``np.minimum``: NaN from either side, the second on a tie (-0.0 against 0.0)."""
    return a if (a < b or a != a) else b


@numba.njit(inline="always")
def _after(a, b):  # pragma: no cover - compiled
    """a sorts after b in NumPy's order (NaN last)."""
    return a > b or (a != a and b == b)


def _warm_args() -> tuple[tuple, ...]:
    """Arguments of the kernels (:func:`_kernels` order) for one row: their only signatures
    (inputs read-only, as the wrappers pass them)."""
    f2, rows, one = np.zeros((1, 3)), np.zeros((1, 1), dtype=np.intp), np.zeros(1)
    obs = (np.zeros((1, LAYOUT.dim(1)), dtype=np.float32), _AT, _NB_AT,
           *(_ro(x, x.dtype.type) for x in (np.zeros(1, dtype=bool), one, f2, f2,
                                            np.zeros((1, 2)), f2, f2, np.zeros(1, dtype=np.intp),
                                            f2, f2, np.zeros(1, dtype=bool), np.zeros((1, 5)),
                                            one, rows)))
    trig, consts = np.ones((1, 3)), np.ones(13)
    return (obs, (_ro(f2), rows.copy(), np.zeros((1, 1))),
            (f2.copy(), _ro(f2), consts, one.copy(), one.copy(), one.copy()),
            (one, one, one, one, trig, trig, consts, one.copy(), one.copy(), one.copy(),
             one.copy()),
            (f2.copy(), f2.copy(), f2.copy(), f2.copy(), trig, trig, one, one, one, one, consts),
            (_ro(one), _ro(np.ones((1, 3))), _ro(np.zeros((1, 2, 3))), _ro(np.zeros((1, 2, 3))),
             f2.copy(), f2.copy()),
            (_ro(rows, np.intp), _ro(np.zeros((1, 1))), True, _ro(np.zeros(1), np.intp), 1.0,
             rows.copy()),
            (_ro(f2), _ro(np.zeros((1, 2), dtype=np.intp), np.intp), 1.0,
             np.zeros((1, 2), dtype=np.intp)),
            (_ro(f2), _ro(np.zeros(1, dtype=np.intp), np.intp), np.zeros((1, 1)),
             rows.copy()),
            (_ro(f2), _ro(f2), True, _ro(f2), _ro(one), _ro(one), 0.0, 1.0, rows.copy(),
             np.zeros((1, 1)), np.zeros(1, dtype=np.intp)),
            (_ro(f2), _ro(np.zeros((1, 2))), _ro(np.zeros((1, 2))), _ro(one), np.ones(8),
             np.zeros((1, 2)), one.copy(), one.copy()),
            (_ro(one), _ro(one), one.copy()),
            (np.zeros((1, 2)), _ro(one), _ro(np.zeros((1, 2))), _ro(np.zeros((1, 2))),
             np.ones(8), f2.copy(), one.copy(), one.copy(), one.copy(), one.copy()))


def _kernels() -> tuple:
    return (_observations, _sort_by_distance, _force, _thrust, _integrate, _uav_loop,
            _neighbour_slots, _pairs_within, _nearest_by_distance, _nearest_step,
            _unicycle_free, _unicycle_heading, _unicycle_end)


def load_cached() -> bool:
    """Make the kernels ready from numba's on-disk cache, never compiling
    (:func:`aeroground_env.kernels.load_cached`)."""
    return kernels.load_cached(zip(_kernels(), _warm_args(), strict=True))


_started: list[subprocess.Popen] = []
"""The background compilation of this process, once started."""


def compile_in_background() -> None:
    """Start, once per process, a detached ``python -m aeroground_env.compiled`` that compiles
    the kernels into numba's cache for later processes."""
    kernels.start_compiling("aeroground_env.compiled", _started)


if __name__ == "__main__":  # python -m aeroground_env.compiled: compile into the cache
    for _kernel, _args in zip(_kernels(), _warm_args(), strict=True):
        _kernel(*_args)
