"""The shield's hot loops compiled with numba: the same values as the NumPy reference, bit for bit
(but for a NaN's sign and payload, which IEEE leaves open: of a sum of two NaNs the compiled code
may keep either).

- :func:`pair_rows`: the pair rows of a block from its agents' data slots, on data of age 0
  with the linear class-K function (the ideal link's rows, and a late link's without the
  age-robust margin): what ``Watcher._pairs``, :func:`shields.rows.first_order_pair_rows` or
  :func:`shields.rows.quadrotor_pair_rows`, and :func:`shields.rows.write_pair_rows` write into
  the block, in one pass over the occupied slots instead of some 150 (first order) to 260
  (quadrotor) NumPy and Python calls over them. Two kernels: the first-order rows (kinematic
  UAVs, UGVs: the sphere rows, the shared rows' split, the landing funnel's four chord rows)
  and the quadrotor's second-order rows (the split of a shared row's drive, the funnel's
  curvature and its speed row). The funnel's ``exp`` and the ``hypot`` of its convexity lookup
  stay NumPy's (computed before the kernels, for the funnel slots only), as NumPy may round
  them differently from the C library numba calls.
- :func:`pack`: :func:`shields.constraints.pack`, the Watcher's candidate rows into each
  agent's slots, most urgent first (``np.lexsort``'s permutation: a counting sort by owner and
  an insertion sort of each owner's few rows), and the scatter into the slots;
- :func:`escape_speeds`: :func:`shields.split.escape_speeds`, how fast each agent of a shared
  pair can move apart (its speed box, walls and the funnel's least climb, whose ``exp`` and
  ``hypot`` stay NumPy's); :func:`pair_escape_speeds`: ``Watcher.escape_speeds``, each pair's
  once and its reversed row's mirrored;
- :func:`candidate_rows` and :func:`urgency`: the rest of ``Watcher.select_data`` between its
  candidate pairs and the packing (the pairs within reach that need a row, the funnel rows,
  their points; the urgency each is packed by);
- :func:`stage_bounds`: :func:`shields.filter.stage_bounds`, a QP stage's hard bounds on u
  from its box rows, the speed box and the speed cap, and the backup held in them;
- :func:`box_rows`: ``Watcher.write_box_rows``, a block's box rows (the walls' values and
  gradients, the first-order or the quadrotor's second-order rows).

Only exact operations (+, -, *, /, sqrt, comparisons) in NumPy's order: ``np.einsum``'s
``"pd,pd->p"`` over three coordinates sums ``(x0 + x2) + x1`` (its SIMD lanes) and over two
``x0 + x1``, both from +0.0; ``np.maximum``, ``np.minimum`` and ``np.clip`` with array bounds
keep NaN and take the second operand on a tie, ``np.clip`` with scalar bounds keeps x on a
tie. :func:`einsum_order_holds` checks the summation order on this machine's NumPy once per
process; where it does not hold, every call is NumPy's (:class:`Decline`), and so is every
input of another dtype or shape than the reference's own (NumPy would compute in it,
broadcast it or refuse it). ``tests/shields/test_compiled_rows.py``
holds the kernels to the reference's bits. They are companions of the env's kernels
(:func:`aeroground_env.kernels.companion_for`): taken where those are and their machine code
loads from numba's cache, else compiled in the background (``python -m shields.compiled``)
for later processes.
"""

from __future__ import annotations

import subprocess
import weakref
from typing import TYPE_CHECKING

import numba
import numpy as np

from aeroground_env import kernels
from aeroground_env.compiled import Decline, _exactly, _indices_below, _maximum, _minimum, _ro
from shields.constraints import (
    AA,
    AGC,
    AGC_ROWS,
    AGO,
    BOX,
    GG,
    RELAX_FUNNEL,
    RELAX_UNSHARED,
    ConstraintData,
    RowBlock,
    StepForecast,
    empty_slots,
    packed_data,
)
from shields.funnel import FUNNEL_SPEED_MIN, FUNNEL_SPEED_RAMP, climb_acceleration
from shields.split import CLOSING_SLOW, CORNER_RATE, EscapeLimits, least_climb

if TYPE_CHECKING:
    from aeroground_env.state import WorldState
    from shields.watcher import Watcher

__all__ = ["Decline", "box_rows", "candidate_rows", "compile_in_background", "einsum_order_holds",
           "escape_speeds", "load_cached", "pack", "pair_escape_speeds", "pair_rows",
           "shared_escape_speeds", "slot_values", "urgency"]

Array = np.ndarray

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")

_K_KAPPA, _K_DT, _K_ALPHA, _K_BETA_ALPHA, _K_TWO_BETA_ALPHA, _K_GAMMA, _K_LO, _K_HI = range(8)
_K_LANDING, _K_SHARED_MODE, _K_RATE_SQUARED, _K_RATE_RATE, _K_TWO_RATE = range(8, 13)
_K_FOUR_RATE, _K_MINUS_FOUR_RATE, _K_KVEL, _K_TWO_KVEL, _K_FOUR_BETA_ALPHA2 = range(13, 18)
_K_CLIMB, _K_TOP_SQUARED, _K_MIN_SQUARED, _K_CLIMB_PER_RAMP, _K_RAMP, _K_CLOSING = range(18, 24)
_K_RATE, _N_CONSTS = 24, 25
"""Where the kernels read their scalars in their constants (float64, :func:`_constants`):
each product of two Python floats is taken as the reference's expression takes it."""

_order: list[bool] = []
"""Whether :func:`einsum_order_holds` on this machine, once checked."""


def einsum_order_holds() -> bool:
    """Whether NumPy's ``np.einsum("pd,pd->p")`` sums as the kernels do (module docstring), on
    random products with signed zeros and a wide range of magnitudes; checked once per process."""
    if not _order:
        rng = np.random.default_rng(0)
        ok = True
        for d in (2, 3):
            x, y = (rng.normal(size=(4096, d)) * rng.choice([1e-9, 1.0, 1e6], size=(4096, d))
                    for _ in range(2))
            x[rng.random(x.shape) < 0.1] = -0.0
            got = np.einsum("pd,pd->p", x, y)
            p = x * y
            want = (p[:, 0] + p[:, 2]) + p[:, 1] if d == 3 else p[:, 0] + p[:, 1]
            ok &= bool(np.array_equal((want + 0.0).view(np.uint64), got.view(np.uint64)))
        _order.append(ok)
    return _order[0]


def pair_rows(watcher: Watcher, agents: Array, own: Array, own_vel: Array, data: ConstraintData,
              forecast: StepForecast | None, out: RowBlock, funnel: slice) -> RowBlock:
    """Write the pair rows of a block into ``out`` (its box rows already there), as
    ``watcher._block`` does on data of age 0 with the linear class-K function: ``agents`` (M,),
    their points ``own`` and velocities ``own_vel`` (M, d), their ``data``, the step's
    ``forecast`` (or None), ``funnel`` the block's funnel columns. First-order rows (kinematic
    UAVs, UGVs) or, for the quadrotor's UAVs (``watcher.dynamic`` and d = 3), its
    second-order rows. -> ``out``. Raises :class:`Decline` for inputs it does not take as they
    are (then nothing is written)."""
    _require(np.ndim(own) == 2 and np.ndim(out.A) == 3 and np.ndim(data.kind) == 2
             and isinstance(funnel.start, int) and isinstance(funnel.stop, int))
    (m, d), cols = np.shape(own), np.shape(out.A)[1]
    _require(einsum_order_holds() and d in (2, 3)
             and np.shape(own_vel) == (m, d) and np.shape(agents) == (m,)
             and np.shape(out.A)[:1] == (m,) and np.shape(out.A)[2:] == (d,) and all(
                 x.flags.c_contiguous and x.shape == out.b.shape
                 for x in (out.b, out.h, out.h_true, out.kind, out.other, out.relax))
             and out.A.flags.c_contiguous and out.A.dtype == np.float64
             and out.kind.dtype == np.int8 and out.other.dtype == np.int64
             and all(x.dtype == np.float64 for x in (out.b, out.h, out.h_true, out.relax))
             # the funnel's extra rows go into its columns: AGC_ROWS - 1 of them (UAVs)
             and (d == 2 or (funnel.start >= 0 and funnel.stop - funnel.start == AGC_ROWS - 1
                             and funnel.stop <= cols)))
    kind, count = data.kind, data.count
    n2, slots = np.shape(kind)
    _require(kind.dtype == np.int8 and np.shape(count) == (n2,)
             and np.shape(data.other) == (n2, slots) and np.shape(data.shared) == (n2, slots)
             and all(np.shape(x) == (n2, slots, 3) for x in (data.point, data.vel, data.escape))
             and _indices_below(agents, n2) and _exactly(
                 (agents, np.intp), (count, np.intp), (data.other, np.int64),
                 (data.shared, np.bool_),
                 (own, np.float64), (own_vel, np.float64), (data.point, np.float64),
                 (data.vel, np.float64), (data.escape, np.float64)))
    cfg = watcher.env_config
    e = np.zeros(m)
    curve = np.zeros(m)
    if d == 3 and slots and m:  # the funnel's NumPy part, on the reference's layouts
        at = np.flatnonzero((kind[agents, 0] == AGC) & (count[agents] > 0))
        rel = own[at] - data.point[agents[at], 0]
        e[at] = np.exp(-cfg.alpha * (rel[:, 0] ** 2 + rel[:, 1] ** 2))
        try:  # a point NumPy's lookup refuses (NaN): NumPy's rows say so themselves
            curve[at] = watcher.convexity(np.hypot(rel[:, 0], rel[:, 1]))
        except IndexError as err:
            raise Decline from err
    if forecast is None:
        platform = docked = nominal = np.zeros((1, 3))
    else:
        platform, docked, nominal = forecast.platform, forecast.docked, forecast.nominal
        _require(len(platform) > 0 and all(np.shape(x) == (len(platform), 3)
                                           for x in (platform, docked, nominal))
                 and _exactly((platform, np.float64), (docked, np.float64),
                              (nominal, np.float64)))
    args = (_ro(agents, np.intp), _ro(own), _ro(count, np.intp), _ro(kind, np.int8),
            _ro(data.other, np.int64), _ro(data.point), _ro(data.vel), _ro(data.shared, bool),
            _ro(data.escape), _ro(platform), _ro(docked), _ro(nominal), forecast is not None,
            _ro(e), _ro(curve), _ro(watcher.radius), _ro(watcher.true_radius),
            _constants(watcher), funnel.start, funnel.stop, out.A, out.b, out.h,
            out.h_true, out.kind, out.other, out.relax)
    if watcher.dynamic and d == 3:
        ok = _quadrotor_rows(*args, _ro(own_vel))
    else:
        ok = _first_order_rows(*args)
    _require(ok)
    return out


def _constants(watcher: Watcher) -> Array:
    """The kernels' scalars (:data:`_N_CONSTS`), from the watcher's configs (read-only, made
    once per watcher: its configs are frozen)."""
    if watcher not in _CONSTANTS:
        _CONSTANTS[watcher] = _ro(_make_constants(watcher))
    return _CONSTANTS[watcher]


_CONSTANTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""Each live watcher's :func:`_constants`."""


def _make_constants(watcher: Watcher) -> Array:
    cfg, config, quad = watcher.env_config, watcher.config, watcher.env_config.quad
    rate, alpha, beta, dt = watcher.rate, cfg.alpha, cfg.beta, cfg.dt
    c = np.zeros(_N_CONSTS)
    c[[_K_KAPPA, _K_DT, _K_ALPHA, _K_GAMMA, _K_LANDING]] = (config.kappa, dt, alpha,
                                                            watcher.gamma, config.landing_margin)
    c[_K_BETA_ALPHA] = beta * alpha  # as ``beta * alpha * l`` groups it
    c[_K_TWO_BETA_ALPHA] = 2.0 * beta * alpha
    c[_K_FOUR_BETA_ALPHA2] = 4.0 * beta * alpha**2
    c[_K_LO], c[_K_HI] = -cfg.v_max * dt, cfg.v_max * dt
    c[_K_SHARED_MODE] = 1.0 if config.pairwise == "shared" else 0.0
    c[_K_RATE], c[_K_RATE_SQUARED], c[_K_RATE_RATE] = rate, rate**2, rate * rate
    c[_K_TWO_RATE] = 2.0 * rate
    c[_K_FOUR_RATE], c[_K_MINUS_FOUR_RATE] = 4.0 * rate, -4.0 * rate
    c[_K_KVEL], c[_K_TWO_KVEL] = quad.k_vel, 2.0 * quad.k_vel
    climb = climb_acceleration(quad)
    c[_K_CLIMB], c[_K_TOP_SQUARED] = climb, watcher.funnel_top_speed**2
    c[_K_MIN_SQUARED], c[_K_CLIMB_PER_RAMP] = FUNNEL_SPEED_MIN**2, climb / FUNNEL_SPEED_RAMP
    c[_K_RAMP], c[_K_CLOSING] = FUNNEL_SPEED_RAMP, CLOSING_SLOW
    return c


def _require(ok: bool) -> None:
    if not ok:
        raise Decline


def _vector(x: object) -> int:
    """The length of ``x`` if it is a 1-D array, else -1 (which no shape check takes)."""
    return len(x) if isinstance(x, np.ndarray) and x.ndim == 1 else -1


@numba.njit(inline="always")
def _clip(x, lo, hi):  # pragma: no cover - compiled
    """``np.clip`` with array bounds: ``np.minimum(np.maximum(x, lo), hi)`` element by
    element."""
    return _minimum(_maximum(x, lo), hi)


@numba.njit(inline="always")
def _clip_to(x, lo, hi):  # pragma: no cover - compiled
    """``np.clip`` with scalar bounds, which keeps x on a tie (``np.clip(-0.0, 0.0, 1.0)`` is
    -0.0) and NaN."""
    x = lo if x < lo else x
    return hi if x > hi else x


@numba.njit(inline="always")
def _dot(x0, x1, x2, y0, y1, y2, d):  # pragma: no cover - compiled
    """``np.einsum("pd,pd->p")`` of one row of d (2 or 3) entries, in its order."""
    if d == 3:
        return ((x0 * y0 + x2 * y2) + x1 * y1) + 0.0
    return (x0 * y0 + x1 * y1) + 0.0


@numba.njit(inline="always")
def _blend(budget, mine, theirs, cornered):  # pragma: no cover - compiled
    """:func:`shields.split._blend` of one row."""
    even = 0.5 * (budget + theirs - mine)
    half = 0.5 * budget
    recip = half + _maximum(0.0, -mine - half) - _maximum(0.0, -theirs - half)
    return cornered * even + (1.0 - cornered) * recip


@numba.njit(inline="always")
def _valid(agents, count, kind, other, nominal, forecast, d, fun_stop,
           cols):  # pragma: no cover - compiled
    """Whether the kernels take the data: slot counts within the data and the block, kinds a
    pair row has, a funnel (d = 3) in the first slot only, no empty slot within a count."""
    slots = kind.shape[1]
    for m in range(len(agents)):
        a = agents[m]
        cnt = count[a]
        if cnt < 0 or cnt > slots or fun_stop + cnt > cols:
            return False
        for col in range(cnt):
            k = kind[a, col]
            if not (k in (AA, AGO, GG) or (k == AGC and col == 0 and d == 3)):
                return False
            if other[a, col] < 0 or (forecast and k == AGC and a >= len(nominal)):
                return False
    return True


# The kernels' loops read and write arrays in their own bodies and call helpers of scalars only:
# a helper taking arrays costs numba reference counts per call, several times the arithmetic.

@_jit
def _first_order_rows(agents, own, count, kind, other, point, vel, shared, escape, platform,
                      docked, nominal, forecast, e_fun, curve, radius, true_radius, c,
                      fun_start, fun_stop, A, b, h, h_true, kind_out, other_out,
                      relax_out):  # pragma: no cover - compiled
    """The first-order rows of :func:`pair_rows`; False (nothing written) for data it does
    not take (:func:`_valid`)."""
    d = own.shape[1]
    if not _valid(agents, count, kind, other, nominal, forecast, d, fun_stop, A.shape[1]):
        return False
    kappa, dt, n = c[_K_KAPPA], c[_K_DT], len(platform)
    shared_mode = c[_K_SHARED_MODE] != 0.0
    fc = (c[_K_KAPPA], c[_K_DT], c[_K_ALPHA], c[_K_BETA_ALPHA], c[_K_TWO_BETA_ALPHA],
          c[_K_GAMMA], c[_K_LO], c[_K_HI])
    for m in range(len(agents)):
        a = agents[m]
        for col in range(count[a]):
            k, who, sh = kind[a, col], other[a, col], shared[a, col]
            # Watcher._pairs: the agent's point minus the other's, the other's velocity (this
            # step's motion where the forecast knows it: platforms, docked UAVs)
            r0, r1 = own[m, 0] - point[a, col, 0], own[m, 1] - point[a, col, 1]
            v0, v1 = vel[a, col, 0], vel[a, col, 1]
            r2 = own[m, 2] - point[a, col, 2] if d == 3 else 0.0
            v2 = vel[a, col, 2] if d == 3 else 0.0
            if forecast and (k in (AGO, AGC) or (k == AA and not sh)):
                q = who % n
                moved = platform if k != AA else docked
                v0, v1 = moved[q, 0] / dt, moved[q, 1] / dt
                v2 = moved[q, 2] / dt if d == 3 else 0.0
            at = fun_stop + col
            other_out[m, at] = who
            kind_out[m, at] = k
            if k == AGC:  # shields.funnel.funnel_rows: the main row, the chords where convex
                nx = nominal[a, 0] if forecast else 0.0
                ny = nominal[a, 1] if forecast else 0.0
                (hf, g0, g1, base, sx0, sx1, sy0, sy1, tx0, tx1, ty0, ty1) = _funnel(
                    r0, r1, r2, v0, v1, e_fun[m], curve[m], nx, ny, forecast, fc)
                A[m, at, 0], A[m, at, 1], A[m, at, 2] = g0 - sx0, g1 - sy0, 1.0
                b[m, at] = base + tx0 + ty0
                h[m, at] = hf
                h_true[m, at] = hf + c[_K_LANDING]
                relax_out[m, at] = RELAX_FUNNEL
                if curve[m] > 0.0:  # pieces (x, y) = (0, 1), (1, 0), (1, 1)
                    for row in range(1, 4):
                        to = fun_start + row - 1
                        upper_x, upper_y = row >= 2, row % 2 == 1
                        A[m, to, 0] = g0 - (sx1 if upper_x else sx0)
                        A[m, to, 1] = g1 - (sy1 if upper_y else sy0)
                        A[m, to, 2] = 1.0
                        b[m, to] = base + (tx1 if upper_x else tx0) + (ty1 if upper_y else ty0)
                        h[m, to] = np.inf
                        h_true[m, to] = np.inf
                        kind_out[m, to] = AGC
                        other_out[m, to] = who
                continue
            square = _dot(r0, r1, r2, r0, r1, r2, d)
            rad = radius[k]
            hv = square - rad * rad
            budget = kappa * hv
            split = sh and shared_mode
            if split:  # split.part of the budget, as barriers.pairwise_rows takes it
                dist = np.sqrt(square)
                bv = _clip(_blend(budget, 2.0 * dist * escape[a, col, 0],
                                  2.0 * dist * escape[a, col, 1], escape[a, col, 2]),
                           _minimum(budget, 0.0), _maximum(budget, 0.0))
            else:
                bv = budget + -2.0 * _dot(r0, r1, r2, v0, v1, v2, d)
            A[m, at, 0], A[m, at, 1] = 2.0 * r0, 2.0 * r1
            if d == 3:
                A[m, at, 2] = 2.0 * r2
            b[m, at] = bv
            h[m, at] = hv
            h_true[m, at] = hv + (rad * rad - true_radius[k] * true_radius[k])
            relax_out[m, at] = 1.0 if split else RELAX_UNSHARED
    return True


@numba.njit(inline="always")
def _funnel(r0, r1, r2, v0, v1, e, curve, nx, ny, forecast, fc):  # pragma: no cover - compiled
    """:func:`shields.funnel.funnel_rows` of one UAV: h, the gradient's (g0, g1), the paper's
    b, and per axis the chord pieces' slopes and terms (lower, upper)."""
    kappa, dt, alpha, beta_alpha, two_beta_alpha, gamma, lo_end, hi_end = fc
    l = r0 * r0 + r1 * r1
    hf = r2 - beta_alpha * l * e - gamma
    kf = two_beta_alpha * (alpha * l - 1.0) * e
    base = kappa * hf + -kf * (r0 * v0 + r1 * v1)
    half = 0.5 * curve
    sx0, sx1, tx0, tx1 = _chords(v0, nx, forecast, half, dt, lo_end, hi_end)
    sy0, sy1, ty0, ty1 = _chords(v1, ny, forecast, half, dt, lo_end, hi_end)
    return hf, kf * r0, kf * r1, base, sx0, sx1, sy0, sy1, tx0, tx1, ty0, ty1


@numba.njit(inline="always")
def _chords(v, nominal, forecast, half, dt, lo_end, hi_end):  # pragma: no cover - compiled
    """One axis's chord pieces of :func:`shields.funnel.funnel_rows`: (slope of the lower
    piece, of the upper, term of the lower, of the upper)."""
    delta = v * dt
    lo, hi = lo_end - delta, hi_end - delta
    brk = _clip(nominal * dt - delta if forecast else 0.0, lo, hi)
    low, high = lo + brk, brk + hi
    return (half * low, half * high, half * (low * delta + lo * brk) / dt,
            half * (high * delta + brk * hi) / dt)


@_jit
def _quadrotor_rows(agents, own, count, kind, other, point, vel, shared, escape, platform,
                    docked, nominal, forecast, e_fun, curve, radius, true_radius, c, fun_start,
                    fun_stop, A, b, h, h_true, kind_out, other_out, relax_out,
                    own_vel):  # pragma: no cover - compiled
    """The quadrotor's second-order rows of :func:`pair_rows`
    (:func:`shields.rows.quadrotor_pair_rows` on the ideal link, its funnel speed row
    included); False (nothing written) for data it does not take (:func:`_valid`)."""
    if not _valid(agents, count, kind, other, nominal, forecast, 3, fun_stop, A.shape[1]):
        return False
    dt, n = c[_K_DT], len(platform)
    rate_sq, rate_rate, two_rate = c[_K_RATE_SQUARED], c[_K_RATE_RATE], c[_K_TWO_RATE]
    k_vel, alpha = c[_K_KVEL], c[_K_ALPHA]
    shared_mode = c[_K_SHARED_MODE] != 0.0
    speed_row = (c[_K_TOP_SQUARED], c[_K_CLIMB], c[_K_RAMP], c[_K_MIN_SQUARED], rate_rate,
                 c[_K_CLIMB_PER_RAMP], c[_K_RATE], k_vel)
    for m in range(len(agents)):
        a = agents[m]
        u0, u1, u2 = own_vel[m, 0], own_vel[m, 1], own_vel[m, 2]  # the agent's own velocity
        for col in range(count[a]):
            k, who, sh = kind[a, col], other[a, col], shared[a, col]
            r0, r1 = own[m, 0] - point[a, col, 0], own[m, 1] - point[a, col, 1]
            r2 = own[m, 2] - point[a, col, 2]
            v0, v1, v2 = vel[a, col, 0], vel[a, col, 1], vel[a, col, 2]
            if forecast and (k in (AGO, AGC) or (k == AA and not sh)):
                q = who % n
                moved = platform if k != AA else docked
                v0, v1, v2 = moved[q, 0] / dt, moved[q, 1] / dt, moved[q, 2] / dt
            funnel = k == AGC
            square = _dot(r0, r1, r2, r0, r1, r2, 3)
            rad = radius[k]
            hv = square - rad * rad
            g0, g1, g2 = 2.0 * r0, 2.0 * r1, 2.0 * r2
            w0, w1, w2 = u0 - v0, u1 - v1, u2 - v2
            curvature = 2.0 * _dot(w0, w1, w2, w0, w1, w2, 3)
            if funnel:  # barriers.landing_funnel and -barriers.funnel_curvature
                e = e_fun[m]
                l = r0 * r0 + r1 * r1
                hv = r2 - c[_K_BETA_ALPHA] * l * e - c[_K_GAMMA]
                kf = c[_K_TWO_BETA_ALPHA] * (alpha * l - 1.0) * e
                g0, g1, g2 = kf * r0, kf * r1, 1.0
                f = c[_K_TWO_BETA_ALPHA] * (1.0 - alpha * l) * e
                radial = _dot(r0, r1, 0.0, w0, w1, 0.0, 2)
                curvature = -(f * _dot(w0, w1, 0.0, w0, w1, 0.0, 2)
                              - c[_K_FOUR_BETA_ALPHA2] * (2.0 - alpha * l) * e * (radial * radial))
            if k == AGO or funnel or (k == AA and not sh):  # no credit against a platform
                curvature = _minimum(curvature, 0.0)
            h_dot = _dot(g0, g1, g2, w0, w1, w2, 3)
            level = hv if funnel else _maximum(hv, _minimum(0.0, -curvature / rate_sq))
            drive = curvature + two_rate * h_dot + rate_sq * level
            split = sh and shared_mode
            transfer = 0.0
            if split:  # split.hocbf_part
                dist = np.sqrt(square)
                near = _maximum(dist, 1e-12)
                own_dot = _dot(r0, r1, r2, u0, u1, u2, 3)
                other_dot = _dot(r0, r1, r2, v0, v1, v2, 3)
                reach0 = escape[a, col, 0] - own_dot / near
                reach1 = escape[a, col, 1] + other_dot / near
                closing = -h_dot / _maximum(2.0 * dist, 1e-12)
                fast = _clip_to((closing - c[_K_CLOSING]) / c[_K_CLOSING], 0.0, 1.0)
                q = _blend(drive, c[_K_TWO_KVEL] * dist * reach0,
                           c[_K_TWO_KVEL] * dist * reach1, _maximum(escape[a, col, 2], fast))
                own_term = c[_K_FOUR_RATE] * own_dot
                rest = drive - own_term - c[_K_MINUS_FOUR_RATE] * other_dot
                lo = own_term + _minimum(rest, 0.0)
                transfer = _clip(q, lo, lo + np.abs(rest)) - 0.5 * drive
            share = 0.5 if split else 1.0  # barriers.hocbf_offset
            bv = -_dot(g0, g1, g2, u0, u1, u2, 3) + (
                share * (curvature + two_rate * h_dot + rate_rate * level) + transfer) / k_vel
            at = fun_stop + col
            A[m, at, 0], A[m, at, 1], A[m, at, 2] = g0, g1, g2
            b[m, at] = bv
            h[m, at] = hv
            other_out[m, at] = who
            kind_out[m, at] = k
            if not funnel:
                h_true[m, at] = hv + (rad * rad - true_radius[k] * true_radius[k])
                relax_out[m, at] = 1.0 if split else RELAX_UNSHARED
                continue
            h_true[m, at] = hv + c[_K_LANDING]
            relax_out[m, at] = RELAX_FUNNEL
            real, s0, s1, bs = _speed_row(w0, w1, u0, u1, u2, hv, h_dot, curve[m], speed_row)
            if real:  # elsewhere the padding is what the reference writes
                A[m, fun_start, 0], A[m, fun_start, 1], A[m, fun_start, 2] = s0, s1, 0.0
                b[m, fun_start] = bs
                h[m, fun_start] = np.inf
                h_true[m, fun_start] = np.inf
                kind_out[m, fun_start] = AGC
                other_out[m, fun_start] = who
    return True


@numba.njit(inline="always")
def _speed_row(w0, w1, u0, u1, u2, hv, h_dot, convex, sc):  # pragma: no cover - compiled
    """:func:`shields.funnel.funnel_speed_rows` of one UAV: (real, the row's gradient's
    (g0, g1), its b)."""
    top_squared, climb, ramp_height, min_squared, rate_rate, climb_per_ramp, rate, k_vel = sc
    if not convex * top_squared > climb:
        return False, 0.0, 0.0, 0.0
    ramp = _clip_to(hv / ramp_height, 0.0, 1.0)
    limit = min_squared + (climb * ramp + rate_rate * _maximum(hv, 0.0)) / convex
    slope = ((climb_per_ramp if (hv > 0.0 and hv < ramp_height) else 0.0)
             + (rate_rate if hv > 0.0 else 0.0)) / convex
    s = limit - _dot(w0, w1, 0.0, w0, w1, 0.0, 2)
    g0, g1 = -2.0 * w0, -2.0 * w1
    # -einsum(grad, own_vel) with grad = (g0, g1, 0): its zero's product too
    bs = -_dot(g0, g1, 0.0, u0, u1, u2, 3) + (slope * h_dot + rate * s) / k_vel
    return True, g0, g1, bs


def pack(agent: Array, other: Array, kind: Array, shared: Array, point: Array, vel: Array,
         escape: Array, h: Array, limit: Array,
         step: int | Array) -> tuple[ConstraintData, Array]:
    """:func:`shields.constraints.pack`: candidate rows (P,) into per-agent slots, most urgent
    first, at most ``limit`` (A,) each, and the indices of the candidates capacity dropped;
    the same arrays, bit for bit (the order is ``np.lexsort((other, h, agent))``'s). Raises
    :class:`Decline` for inputs it does not take as they are."""
    p, n_agents = _vector(agent), _vector(limit)
    _require(p >= 0 and n_agents >= 0
             and all(np.shape(x) == (p,) for x in (other, kind, shared, h))
             and all(np.shape(x) == (p, 3) for x in (point, vel, escape))
             and _exactly((agent, np.intp), (other, np.int64), (kind, np.int8),
                          (shared, np.bool_), (h, np.float64), (limit, np.intp),
                          (point, np.float64), (vel, np.float64), (escape, np.float64))
             and _indices_below(agent, n_agents))
    per_agent = np.zeros(n_agents, dtype=np.intp)
    order = np.empty(p, dtype=np.intp)
    slots = _urgency_order(_ro(agent, np.intp), _ro(h), _ro(other, np.int64),
                           _ro(limit, np.intp), per_agent, order)
    _require(slots >= 0)  # an owner with more rows than the insertion sort is for
    out = empty_slots(n_agents, slots)
    count = np.zeros(n_agents, dtype=np.intp)
    dropped = np.empty(p, dtype=np.intp)
    n_dropped = _scatter(order, _ro(agent, np.intp), _ro(limit, np.intp), _ro(kind, np.int8),
                         _ro(other, np.int64), _ro(shared, bool), _ro(point), _ro(vel),
                         _ro(escape), out["kind"], out["other"], out["point"], out["vel"],
                         out["shared"], out["escape"], count, dropped)
    return packed_data(out, count, per_agent, limit, step), dropped[:n_dropped]


SORT_ROWS = 512
"""The most rows one owner may have for :func:`pack`'s insertion sort (quadratic in them); an
owner with more is NumPy's call (the Watcher's have a few dozen at most)."""


@numba.njit(inline="always")
def _before(h_a, other_a, h_b, other_b):  # pragma: no cover - compiled
    """Row a sorts before row b in ``np.lexsort((other, h))``'s order (NaN last; -0.0 and 0.0
    tie; a tie of both keys keeps the input order)."""
    if h_a < h_b or (h_b != h_b and h_a == h_a):
        return True
    if h_b < h_a or (h_a != h_a and h_b == h_b):
        return False
    return other_a < other_b


@_jit
def _urgency_order(agent, h, other, limit, per_agent, order):  # pragma: no cover - compiled
    """``np.lexsort((other, h, agent))`` into ``order`` (P,), each agent's row count into
    ``per_agent`` (A,): a stable counting sort by owner, then each owner's rows by (h, other),
    a stable insertion sort. -> the most slots any agent keeps (``min(per_agent, limit)``), or
    -1 (nothing sorted) where an owner has more than :data:`SORT_ROWS` rows."""
    n_agents = len(per_agent)
    for i in range(len(agent)):
        per_agent[agent[i]] += 1
    for a in range(n_agents):
        if per_agent[a] > SORT_ROWS:
            return -1
    start = np.empty(n_agents + 1, dtype=np.intp)
    start[0] = 0
    slots = 0
    for a in range(n_agents):
        start[a + 1] = start[a] + per_agent[a]
        slots = max(slots, min(per_agent[a], limit[a]))
    fill = start[:n_agents].copy()
    for i in range(len(agent)):
        order[fill[agent[i]]] = i
        fill[agent[i]] += 1
    for a in range(n_agents):
        for j in range(start[a] + 1, start[a + 1]):
            row = order[j]
            k = j
            while k > start[a] and _before(h[row], other[row], h[order[k - 1]],
                                           other[order[k - 1]]):
                order[k] = order[k - 1]
                k -= 1
            order[k] = row
    return slots


@_jit
def _scatter(order, agent, limit, kind, other, shared, point, vel, escape, out_kind,
             out_other, out_point, out_vel, out_shared, out_escape, count,
             dropped):  # pragma: no cover - compiled
    """:func:`shields.constraints.pack`'s slots from the ordered rows: each owner's first
    ``limit`` rows in turn, the rest into ``dropped`` (in order). -> how many were dropped."""
    n_dropped = 0
    for j in range(len(order)):
        i = order[j]
        a = agent[i]
        col = count[a]
        if col >= limit[a]:
            dropped[n_dropped] = i
            n_dropped += 1
            continue
        out_kind[a, col] = kind[i]
        out_other[a, col] = other[i]
        out_shared[a, col] = shared[i]
        for d in range(3):
            out_point[a, col, d] = point[i, d]
            out_vel[a, col, d] = vel[i, d]
            out_escape[a, col, d] = escape[i, d]
        count[a] = col + 1
    return n_dropped


def slot_values(watcher: Watcher, flying: Array, own: Array, data: ConstraintData,
                h_min: Array, violations: Array) -> tuple[Array, Array]:
    """The data slots' part of ``Watcher.uav_values``: each of the ``flying`` UAVs' (M,) (at
    ``own`` (M, 3)) lowest barrier value at the env's radii and its violations, from the box
    rows' ``h_min`` and ``violations`` (M,) and one value per slot of its ``data``; the same
    bits (the funnel's ``exp`` from NumPy, on the reference's values). -> (h_min,
    violations), new arrays. Raises :class:`Decline` for inputs it does not take as they
    are."""
    m, kind = _vector(flying), data.kind
    _require(einsum_order_holds() and m >= 0 and np.ndim(kind) == 2
             and np.shape(own) == (m, 3) and np.shape(h_min) == (m,)
             and np.shape(violations) == (m,))
    n2, slots = np.shape(kind)
    _require(slots > 0 and np.shape(data.count) == (n2,)
             and np.shape(data.point) == (n2, slots, 3)
             and _exactly((flying, np.intp), (own, np.float64), (kind, np.int8),
                          (data.count, np.intp), (data.point, np.float64),
                          (h_min, np.float64), (violations, np.intp))
             and _indices_below(flying, n2) and int(data.count.max(initial=0)) <= slots
             and np.shape(watcher.true_radius) == np.shape(watcher.radius))
    cfg = watcher.env_config
    funnel = np.zeros(m)  # exp(-alpha l) of each UAV's funnel row, its slot 0: NumPy's
    at = np.flatnonzero((kind[flying, 0] == AGC) & (data.count[flying] > 0))
    rel = own[at] - data.point[flying[at], 0]
    funnel[at] = np.exp(-cfg.alpha * (rel[:, 0] ** 2 + rel[:, 1] ** 2))
    h_min, violations = h_min.copy(), violations.copy()
    _require(_slot_values(_ro(flying, np.intp), _ro(own), _ro(data.count, np.intp),
                          _ro(kind, np.int8), _ro(data.point), _ro(funnel),
                          _ro(watcher.radius), _ro(watcher.true_radius), cfg.beta * cfg.alpha,
                          float(watcher.gamma), float(watcher.config.landing_margin), h_min,
                          violations))
    return h_min, violations


@_jit
def _slot_values(flying, own, count, kind, point, funnel, radius, true_radius, beta_alpha,
                 gamma, landing_margin, h_min, violations):  # pragma: no cover - compiled
    """:func:`slot_values` into ``h_min`` and ``violations``; False (nothing to trust) where a
    funnel row is not a UAV's first slot or a kind has no radius."""
    for r in range(len(flying)):
        a = flying[r]
        for c in range(count[a]):
            k = kind[a, c]
            if k < 0 or k >= len(radius) or (k == AGC and c != 0):
                return False
            r0, r1, r2 = own[r, 0] - point[a, c, 0], own[r, 1] - point[a, c, 1], \
                own[r, 2] - point[a, c, 2]
            if k == AGC:  # barriers.funnel_value, plus the landing margin
                l = r0 ** 2 + r1 ** 2
                h = (r2 - beta_alpha * l * funnel[r] - gamma) + landing_margin
            else:  # barriers.sphere_value, plus the margin of the true radius
                s = radius[k]
                h = (_dot(r0, r1, r2, r0, r1, r2, 3) - s * s) + (
                    s ** 2 - true_radius[k] ** 2)
            h_min[r] = _minimum(h_min[r], h)  # np.minimum.at's order and NaN
            if h < 0:
                violations[r] += 1
    return True


def escape_speeds(limits: EscapeLimits, state: WorldState, agent: Array, other: Array,
                  own: Array, point: Array) -> Array:
    """:func:`shields.split.escape_speeds` (P, 3), the same bits: the funnel's least climb
    (its ``exp`` and ``hypot``) from NumPy, the rest in one pass over the pairs. Raises
    :class:`Decline` for inputs it does not take as they are."""
    return _escapes(limits, state, agent, other, own, point, mirror=False)


def shared_escape_speeds(limits: EscapeLimits, state: WorldState, agent: Array, other: Array,
                         own: Array, point: Array, shared: Array) -> Array:
    """``Watcher.shared_escape_speeds`` (P, 3), the same bits: :func:`pair_escape_speeds` of the
    rows ``shared`` (P,) bool marks, read where they lie, and zeros at the others. Raises
    :class:`Decline` for inputs it does not take as they are."""
    _require(isinstance(shared, np.ndarray) and shared.dtype == np.bool_
             and shared.shape == np.shape(agent))
    return _escapes(limits, state, agent, other, own, point, mirror=True, shared=shared)


def pair_escape_speeds(limits: EscapeLimits, state: WorldState, agent: Array, other: Array,
                       own: Array, point: Array) -> Array:
    """``Watcher.escape_speeds`` (P, 3), the same bits: :func:`escape_speeds` of each pair's
    first order (``agent < other``), and a reversed row of the same kind whose pair has its
    first order among the rows reads that row's speeds with the two agents' swapped (the
    first such row by index: NumPy's stable sort). Raises :class:`Decline` for inputs it does
    not take as they are."""
    return _escapes(limits, state, agent, other, own, point, mirror=True)


def _escapes(limits: EscapeLimits, state: WorldState, agent: Array, other: Array, own: Array,
             point: Array, mirror: bool, shared: Array | None = None) -> Array:
    """:func:`escape_speeds` (``mirror`` False), :func:`pair_escape_speeds` or, of the rows
    ``shared`` marks, :func:`shared_escape_speeds`."""
    p, n = _vector(agent), state.n_pairs
    _require(einsum_order_holds() and p >= 0 and np.shape(other) == (p,)
             and np.shape(own) == (p, 3) and np.shape(point) == (p, 3)
             and _exactly((agent, np.intp), (other, np.intp), (own, np.float64),
                          (point, np.float64))
             # einsum sums a Fortran-ordered difference in another order (NumPy's reference
             # of the shared rows takes them gathered, in C order, whatever these are)
             and (shared is not None or (own.flags.c_contiguous and point.flags.c_contiguous))
             and _indices_below(agent, 2 * n) and _indices_below(other, 2 * n)
             and np.shape(limits.uav_box.lower) == (3,) and np.shape(limits.ugv_box.lower) == (2,)
             # np.clip's bounds (the speed box) tie with a zero only at a zero speed
             and limits.v_max > 0.0 and limits.v_ugv_max > 0.0)
    if shared is None:
        rows, out = np.arange(p), np.empty((p, 3))
    else:
        rows, out = np.flatnonzero(shared), np.zeros((p, 3))
        if not len(rows):  # NumPy's reference computes nothing then
            return out
    climb = least_climb(limits, state, limits.kappa)
    bounds = np.array([*limits.uav_box.lower, *limits.uav_box.upper, *limits.ugv_box.lower,
                       -np.inf, *limits.ugv_box.upper, np.inf], dtype=float)
    agent, other, rows = _ro(agent, np.intp), _ro(other, np.intp), _ro(rows, np.intp)
    found = np.full(len(rows), -1, dtype=np.intp)
    if mirror:
        _mirrors(agent, other, rows, n, found)
    _escape_speeds(agent, other, rows, _ro(own), _ro(point), _ro(climb), _ro(bounds), n,
                   float(limits.v_max), float(limits.v_ugv_max), float(limits.kappa),
                   float(CORNER_RATE), _ro(found, np.intp), out)
    return out


@_jit
def _mirrors(agent, other, rows, n, found):  # pragma: no cover - compiled
    """Into ``found`` (R,), of the rows ``rows`` (R,) of ``agent``, ``other``: for each reversed
    row (``agent > other``, both UAVs or both UGVs) the first by index (in ``rows``) of its
    pair's first order (``agent < other``), -1 for the others: a counting sort of the first
    orders by agent, then a look through the other's few."""
    n2 = 2 * n
    start = np.zeros(n2 + 1, dtype=np.intp)
    for i in range(len(rows)):
        if agent[rows[i]] < other[rows[i]]:
            start[agent[rows[i]] + 1] += 1
    for a in range(n2):
        start[a + 1] += start[a]
    fill = start[:n2].copy()
    first = np.empty(start[n2], dtype=np.intp)
    for i in range(len(rows)):
        if agent[rows[i]] < other[rows[i]]:
            first[fill[agent[rows[i]]]] = i
            fill[agent[rows[i]]] += 1
    for i in range(len(rows)):
        a, o = agent[rows[i]], other[rows[i]]
        if a > o and (a < n) == (o < n):
            for r in range(start[o], start[o + 1]):
                if other[rows[first[r]]] == a:
                    found[i] = first[r]
                    break


@numba.njit(inline="always")
def _axis_escape(x, direction, lower, upper, speed, kappa, z_rule,
                 climb):  # pragma: no cover - compiled
    """One axis's part of :func:`shields.split.escape` (``max(direction hi, direction lo)``):
    ``z_rule`` 0 an axis with walls, 1 a UGV's z (no motion), 2 a UAV's z without the floor,
    3 a UAV's z with the floor and the funnel's least ``climb``."""
    hi = _clip(kappa * (upper - x), -speed, speed)
    lo = _clip(-kappa * (x - lower), -speed, speed)
    if z_rule == 1:
        lo = hi = 0.0
    elif z_rule == 2:
        lo = -speed
    elif z_rule == 3:
        lo = _minimum(_maximum(lo, climb), hi)
    return _maximum(direction * hi, direction * lo)


@numba.njit(inline="always")
def _escape(uav, x0, x1, x2, d0, d1, d2, climb, kappa, floor, b, v_max,
            v_ugv_max):  # pragma: no cover - compiled
    """:func:`shields.split.escape`'s speed of one agent at (x0, x1, x2) along (d0, d1, d2),
    within its speed box and walls at rate ``kappa`` (``floor``: the floor and the funnel's
    least ``climb`` too), ``b`` the boxes' bounds (a tuple: UAV lower, upper, UGV lower,
    upper); the axes summed left to right, as ``rowwise.row_sum``."""
    speed = v_max if uav else v_ugv_max
    at = 0 if uav else 6
    z_rule = (3 if floor else 2) if uav else 1
    total = _axis_escape(x0, d0, b[at], b[at + 3], speed, kappa, 0, climb)
    total = total + _axis_escape(x1, d1, b[at + 1], b[at + 4], speed, kappa, 0, climb)
    return total + _axis_escape(x2, d2, b[at + 2], b[at + 5], speed, kappa, z_rule, climb)


@_jit
def _escape_speeds(agent, other, rows, own, point, climb, bounds, n, v_max, v_ugv_max, kappa,
                   corner, found, out):  # pragma: no cover - compiled
    """:func:`escape_speeds` of the rows ``rows`` (R,) into ``out`` (P, 3): each row with
    ``found`` (R,) -1 computed, then each other row the swap of its ``found`` row's (one with
    ``found`` -1)."""
    b = (bounds[0], bounds[1], bounds[2], bounds[3], bounds[4], bounds[5], bounds[6],
         bounds[7], bounds[8], bounds[9], bounds[10], bounds[11])
    for k in range(len(rows)):
        if found[k] >= 0:
            continue
        i = rows[k]
        a0, a1, a2 = own[i, 0] - point[i, 0], own[i, 1] - point[i, 1], own[i, 2] - point[i, 2]
        norm = _maximum(np.sqrt(_dot(a0, a1, a2, a0, a1, a2, 3)), 1e-12)
        a0, a1, a2 = a0 / norm, a1 / norm, a2 / norm
        mine, theirs = agent[i], other[i]
        uav_i, uav_j = mine < n, theirs < n
        climb_i = climb[mine] if uav_i else 0.0
        climb_j = climb[theirs] if uav_j else 0.0
        xi0, xi1, xi2 = own[i, 0], own[i, 1], own[i, 2]
        xj0, xj1, xj2 = point[i, 0], point[i, 1], point[i, 2]
        out[i, 0] = _escape(uav_i, xi0, xi1, xi2, a0, a1, a2, climb_i, kappa, True, b, v_max,
                            v_ugv_max)
        out[i, 1] = _escape(uav_j, xj0, xj1, xj2, -a0, -a1, -a2, climb_j, kappa, True, b,
                            v_max, v_ugv_max)
        walls = _minimum(
            _escape(uav_i, xi0, xi1, xi2, a0, a1, a2, 0.0, corner, False, b, v_max, v_ugv_max),
            _escape(uav_j, xj0, xj1, xj2, -a0, -a1, -a2, 0.0, corner, False, b, v_max,
                    v_ugv_max))
        out[i, 2] = _clip_to(1.0 - walls / (v_max if uav_i else v_ugv_max), 0.0, 1.0)
    for k in range(len(rows)):
        if found[k] >= 0:
            i, f = rows[k], rows[found[k]]
            out[i, 0], out[i, 1], out[i, 2] = out[f, 1], out[f, 0], out[f, 2]


def candidate_rows(i: Array, j: Array, landed: Array, point_table: Array, vel_table: Array,
                   reach: Array | None) -> tuple[Array, ...]:
    """``Watcher.select_data``'s rows from its candidate pairs (i, j) (P,): each flying UAV's
    funnel row first, then the pairs a row is kept for, in their order: (agent, other, kind,
    shared, point, vel, own), the same arrays. ``landed`` (N,); ``point_table``,
    ``vel_table`` (3N, 3) the UAV centres, platform tops and offset points (the Watcher's
    ``_Points``); ``reach`` (6,) the activation distance per kind (None: every pair, no
    pruning). Raises :class:`Decline` for inputs it does not take as they are."""
    n, p = _vector(landed), _vector(i)
    _require(einsum_order_holds() and n >= 0 and p >= 0 and np.shape(j) == (p,)
             and np.shape(point_table) == (3 * n, 3) and np.shape(vel_table) == (3 * n, 3)
             and _exactly((i, np.intp), (j, np.intp), (landed, np.bool_),
                          (point_table, np.float64), (vel_table, np.float64))
             and _indices_below(i, 2 * n) and _indices_below(j, 2 * n)
             and (reach is None or (np.shape(reach) == (6,) and _exactly((reach, np.float64)))))
    size = p + n
    agent, other = np.empty(size, dtype=np.intp), np.empty(size, dtype=np.intp)
    kind, shared = np.empty(size, dtype=np.int8), np.empty(size, dtype=bool)
    point, vel, own = np.empty((size, 3)), np.empty((size, 3)), np.empty((size, 3))
    square = np.zeros(6) if reach is None else np.square(reach)
    m = _candidate_rows(_ro(i, np.intp), _ro(j, np.intp), _ro(landed, bool),
                        _ro(point_table), _ro(vel_table), _ro(square), reach is not None,
                        agent, other, kind, shared, point, vel, own)
    return agent[:m], other[:m], kind[:m], shared[:m], point[:m], vel[:m], own[:m]


@_jit
def _candidate_rows(i, j, landed, point_table, vel_table, square, prune, agent, other, kind,
                    shared, point, vel, own):  # pragma: no cover - compiled
    """:func:`candidate_rows` into the buffers (P + N); -> how many rows."""
    n = len(landed)
    m = 0
    for a in range(n):  # the landing funnel of every flying UAV against its own UGV
        if landed[a]:
            continue
        agent[m], other[m], kind[m], shared[m] = a, a + n, AGC, False
        for d in range(3):
            point[m, d] = point_table[n + a, d]  # its platform's top
            vel[m, d] = vel_table[n + a, d]
            own[m, d] = point_table[a, d]
        m += 1
    for c in range(len(i)):
        x, y = i[c], j[c]
        if x < n:
            k = AA if y < n else AGO
        elif y < n:
            continue  # UGVs ignore UAVs
        else:
            k = GG
        mine = x if x < n else x + n  # a UGV's own point: its offset point
        table = 0 if k == AA else (1 if k == AGO else 2)  # centres, platforms, offset points
        theirs = table * n + y % n
        if prune:
            r0 = point_table[mine, 0] - point_table[theirs, 0]
            r1 = point_table[mine, 1] - point_table[theirs, 1]
            r2 = point_table[mine, 2] - point_table[theirs, 2]
            if not _dot(r0, r1, r2, r0, r1, r2, 3) <= square[k]:
                continue
        if y == x or (x < n and landed[x % n]) or (k == AGO and y - n == x):
            continue  # itself; a docked UAV (no filter); its own UGV (the funnel row)
        agent[m], other[m], kind[m] = x, y, k
        shared[m] = (not landed[y % n]) if k == AA else k == GG
        for d in range(3):
            point[m, d] = point_table[theirs, d]
            vel[m, d] = vel_table[theirs, d]
            own[m, d] = point_table[mine, d]
        m += 1
    return m


def urgency(own: Array, point: Array, kind: Array, shared: Array, escape: Array, *,
            radius: Array, other_speed: Array, docked_speed: float, kappa: float, rate: float,
            dynamic: bool, shared_mode: bool) -> Array:
    """``Watcher._speed_cap`` of the snapshot's rows (not for a lifetime), the funnel's rows at
    -inf: the urgency they are packed in (P,), the same bits. Raises :class:`Decline` for
    inputs it does not take as they are."""
    p = _vector(kind)
    _require(einsum_order_holds() and p >= 0
             and all(np.shape(x) == (p, 3) for x in (own, point, escape))
             and np.shape(shared) == (p,) and np.shape(radius) == (6,)
             and np.shape(other_speed) == (6,)
             and _exactly((own, np.float64), (point, np.float64), (escape, np.float64),
                          (shared, np.bool_), (kind, np.int8), (radius, np.float64),
                          (other_speed, np.float64))
             # einsum sums a Fortran-ordered difference in another order
             and own.flags.c_contiguous and point.flags.c_contiguous)
    out = np.empty(p)
    _require(_urgency(_ro(own), _ro(point), _ro(kind, np.int8), _ro(shared, bool), _ro(escape),
                      _ro(radius), _ro(other_speed), float(docked_speed), float(kappa),
                      float(rate), bool(dynamic), bool(shared_mode), out))
    return out


@_jit
def _urgency(own, point, kind, shared, escape, radius, other_speed, docked_speed, kappa, rate,
             dynamic, shared_mode, out):  # pragma: no cover - compiled
    """:func:`urgency` into ``out`` (P,); False for a kind no row has."""
    for r in range(len(kind)):
        k = kind[r]
        if not (k == AGC or k in (AA, AGO, GG)):
            return False
        if k == AGC:
            out[r] = -np.inf
            continue
        r0, r1, r2 = own[r, 0] - point[r, 0], own[r, 1] - point[r, 1], own[r, 2] - point[r, 2]
        square = _dot(r0, r1, r2, r0, r1, r2, 3)
        d = _maximum(np.sqrt(square), 1e-9)
        h = square - radius[k] * radius[k]
        xi = rate * h if (dynamic and k != GG) else kappa * h
        if shared[r] and shared_mode:
            q = _clip(_blend(xi, 2.0 * d * escape[r, 0], 2.0 * d * escape[r, 1], escape[r, 2]),
                      _minimum(xi, 0.0), _maximum(xi, 0.0))
        else:
            q = xi - 2.0 * d * (docked_speed if k == AA else other_speed[k])
        out[r] = _maximum(0.0, q / (2.0 * d))
    return True


def stage_bounds(block: RowBlock, n_box: int, speed: float, cap: Array,
                 backup: Array) -> tuple[Array, Array, Array]:
    """:func:`shields.filter.stage_bounds`: a stage's hard bounds on u (M, 3) from the block's
    ``n_box`` box rows, the speed box and the speed cap (M,), and the backup (M, 3) held in
    the speed box, in one pass over the agents. -> (lo, hi, held)."""
    a, b = block.A, block.b
    _require(_exactly((a, np.float64), (b, np.float64), (cap, np.float64),
                      (backup, np.float64)) and a.ndim == 3 and a.shape[2] in (2, 3))
    m, c, d = a.shape
    _require(b.shape == (m, c) and cap.shape == (m,) and backup.shape == (m, 3)
             and isinstance(n_box, int) and 0 <= n_box <= c and (m or not n_box)
             and isinstance(speed, float | int) and not isinstance(speed, bool))
    grad = a[0, :n_box] if n_box else np.zeros((0, d))
    axis = np.abs(grad).argmax(axis=1) if n_box else np.zeros(0, dtype=np.intp)
    sign = grad[np.arange(n_box), axis]
    lo, hi, held = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    _stage_bounds(_ro(b), _ro(axis.astype(np.intp), np.intp), _ro(sign), d, float(speed),
                  float(np.sqrt(d)), _ro(cap), _ro(backup), lo, hi, held)
    return lo, hi, held


@_jit
def _stage_bounds(b, axis, sign, d, speed, sqrt_d, cap, backup, lo, hi,
                  held):  # pragma: no cover - compiled
    m, n_box = len(cap), len(axis)
    for i in range(m):
        for k in range(3):
            lo[i, k], hi[i, k] = (-np.inf, np.inf) if k < d else (0.0, 0.0)
        for j in range(n_box):  # box_bounds: each wall's bound, the tightest per axis and side
            bound = (-b[i, j]) / sign[j]
            if sign[j] > 0:
                lo[i, axis[j]] = _maximum(lo[i, axis[j]], bound)
            elif sign[j] < 0:
                hi[i, axis[j]] = _minimum(hi[i, axis[j]], bound)
        inner = _minimum(speed, cap[i] / sqrt_d)
        out = False
        for k in range(3):
            if k < d:
                lo_c, hi_c = _maximum(lo[i, k], -inner), _minimum(hi[i, k], inner)
                if lo_c > hi_c:  # the cap would keep the agent outside a wall's rate
                    lo_c, hi_c = lo[i, k], hi[i, k]
                lo[i, k] = _minimum(_maximum(lo_c, -speed), speed)
                hi[i, k] = _minimum(_maximum(hi_c, -speed), speed)
                held[i, k] = _minimum(_maximum(backup[i, k], -speed), speed)
            else:
                held[i, k] = 0.0
            if _maximum(lo[i, k] - held[i, k], held[i, k] - hi[i, k]) > 1e-12:
                out = True
        if out and np.isfinite(cap[i]):  # bounds that exclude the backup collapse to it
            for k in range(3):
                lo[i, k], hi[i, k] = held[i, k], held[i, k]
        for k in range(3):
            lo[i, k] = _minimum(lo[i, k], held[i, k])
            hi[i, k] = _maximum(hi[i, k], held[i, k])


def box_rows(watcher: Watcher, own: Array, own_vel: Array, is_uav: bool, second_order: bool,
             out: RowBlock) -> RowBlock:
    """``Watcher.write_box_rows``: the box rows of the agents at ``own`` (M, d) moving at
    ``own_vel`` (M, d) written into the first columns of ``out`` (A, b, h, h_true, kind), the
    first-order rows of the linear class-K function or (``second_order``) the quadrotor's, in
    one pass over the agents. -> ``out``. Raises :class:`Decline` for inputs it does not take
    as they are (then nothing is written)."""
    walls = watcher.uav_box if is_uav else watcher.ugv_box
    true = watcher._uav_box_true if is_uav else watcher._ugv_box_true
    _require(watcher.config.class_k is None and np.ndim(own) == 2 and np.ndim(out.A) == 3)
    (m, d), n_box = np.shape(own), len(walls.keep)
    _require(np.shape(own_vel) == (m, d) and np.shape(out.A)[::2] == (m, d)
             and np.shape(out.A)[1] >= n_box and np.shape(walls.grad) == (n_box, d)
             and np.shape(true) == (n_box,) and np.shape(walls.lower) == (d,)
             and np.shape(walls.upper) == (d,) and _indices_below(walls.keep, 2 * d)
             and _exactly((own, np.float64), (own_vel, np.float64), (out.A, np.float64),
                          (out.b, np.float64), (out.h, np.float64), (out.h_true, np.float64),
                          (out.kind, np.int8), (walls.grad, np.float64), (true, np.float64),
                          (walls.lower, np.float64), (walls.upper, np.float64))
             and all(x.flags.c_contiguous and x.shape == np.shape(out.A)[:2]
                     for x in (out.b, out.h, out.h_true, out.kind))
             and out.A.flags.c_contiguous)
    _box_rows(_ro(own), _ro(own_vel), _ro(walls.lower), _ro(walls.upper),
              _ro(walls.keep, np.intp), _ro(walls.grad), _ro(true), bool(second_order),
              _constants(watcher), out.A, out.b, out.h, out.h_true, out.kind)
    return out


@_jit
def _box_rows(own, own_vel, lower, upper, keep, grad, true, second_order, c, A, b, h, h_true,
              kind):  # pragma: no cover - compiled
    """:func:`box_rows` into the block's arrays: each box row ``j`` is ``upper_k - x_k``
    (``keep[j] < d``) or ``x_k - lower_k`` of axis ``k = keep[j] % d``; ``h_dot`` sums its
    gradient's products from +0.0 (``np.einsum``'s: one of them is not a zero)."""
    m, d = own.shape
    kappa, two_rate, rate_sq, k_vel = c[_K_KAPPA], c[_K_TWO_RATE], c[_K_RATE_SQUARED], c[_K_KVEL]
    for i in range(m):
        for j in range(len(keep)):
            k = keep[j] % d
            hv = upper[k] - own[i, k] if keep[j] < d else own[i, k] - lower[k]
            h_dot = 0.0
            for e in range(d):
                A[i, j, e] = grad[j, e]
                h_dot = h_dot + grad[j, e] * own_vel[i, e]
            h[i, j] = hv
            if second_order:
                b[i, j] = -h_dot + (two_rate * h_dot + rate_sq * hv) / k_vel
            else:
                b[i, j] = kappa * hv + 0.0
            h_true[i, j] = hv + true[j]
            kind[i, j] = BOX


def _warm_args() -> tuple:
    """The arguments of :func:`_first_order_rows` for one row: its only signature (the
    quadrotor's kernel takes its agents' velocities after them)."""
    f3, one = np.zeros((1, 1, 3)), np.zeros(1)
    return (_ro(np.zeros(1, dtype=np.intp), np.intp), _ro(np.zeros((1, 3))),
            _ro(np.zeros(1, dtype=np.intp), np.intp), _ro(np.zeros((1, 1), dtype=np.int8),
                                                          np.int8),
            _ro(np.zeros((1, 1), dtype=np.int64), np.int64), _ro(f3), _ro(f3),
            _ro(np.zeros((1, 1), dtype=bool), bool), _ro(f3), _ro(np.zeros((1, 3))),
            _ro(np.zeros((1, 3))), _ro(np.zeros((1, 3))), True, _ro(one), _ro(one),
            _ro(np.zeros(6)), _ro(np.zeros(6)), _ro(np.zeros(_N_CONSTS)), 0, 0,
            np.zeros((1, 1, 3)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)),
            np.zeros((1, 1), dtype=np.int8), np.zeros((1, 1), dtype=np.int64),
            np.zeros((1, 1)))


def _kernels() -> tuple:
    return (_first_order_rows, _quadrotor_rows, _urgency_order, _scatter, _escape_speeds,
            _candidate_rows, _urgency, _stage_bounds, _box_rows, _mirrors, _slot_values)


def _all_warm_args() -> tuple[tuple, ...]:
    args = _warm_args()
    one = _ro(np.zeros(1, dtype=np.intp), np.intp)
    f3 = _ro(np.zeros((1, 3)))
    order = (np.zeros(1, dtype=np.intp), one, one, _ro(np.zeros(1, dtype=np.int8), np.int8),
             _ro(np.zeros(1, dtype=np.int64), np.int64), _ro(np.zeros(1, dtype=bool), bool),
             f3, f3, f3, np.zeros((1, 1), dtype=np.int8), np.zeros((1, 1), dtype=np.int64),
             np.zeros((1, 1, 3)), np.zeros((1, 1, 3)), np.zeros((1, 1), dtype=bool),
             np.zeros((1, 1, 3)), np.zeros(1, dtype=np.intp), np.zeros(1, dtype=np.intp))
    return (args, (*args, _ro(np.zeros((1, 3)))),
            (one, _ro(np.zeros(1)), _ro(np.zeros(1, dtype=np.int64), np.int64), one,
             np.zeros(1, dtype=np.intp), np.zeros(1, dtype=np.intp)), order,
            (one, one, one, f3, f3, _ro(np.zeros(1)), _ro(np.zeros(12)), 1, 1.0, 1.0, 1.0, 1.0,
             one, np.zeros((1, 3))),
            (one, one, _ro(np.zeros(1, dtype=bool), bool), f3, f3, _ro(np.zeros(6)), True,
             np.zeros(1, dtype=np.intp), np.zeros(1, dtype=np.intp), np.zeros(1, dtype=np.int8),
             np.zeros(1, dtype=bool), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))),
            (f3, f3, _ro(np.zeros(1, dtype=np.int8), np.int8), _ro(np.zeros(1, dtype=bool), bool),
             f3, _ro(np.zeros(6)), _ro(np.zeros(6)), 1.0, 1.0, 1.0, True, True, np.zeros(1)),
            (_ro(np.zeros((1, 1))), one, _ro(np.ones(1)), 3, 1.0, 1.0, _ro(np.zeros(1)), f3,
             np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))),
            (f3, f3, _ro(np.zeros(3)), _ro(np.zeros(3)), one, _ro(np.zeros((1, 3))),
             _ro(np.zeros(1)), True, _ro(np.zeros(_N_CONSTS)), np.zeros((1, 1, 3)),
             np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)),
             np.zeros((1, 1), dtype=np.int8)),
            (one, one, one, 1, np.zeros(1, dtype=np.intp)),
            (one, f3, one, _ro(np.zeros((1, 1), dtype=np.int8), np.int8),
             _ro(np.zeros((1, 1, 3))), _ro(np.zeros(1)), _ro(np.zeros(6)), _ro(np.zeros(6)), 1.0,
             1.0, 1.0, np.zeros(1), np.zeros(1, dtype=np.intp)))


def load_cached() -> bool:
    """Make the kernels ready from numba's on-disk cache, never compiling
    (:func:`aeroground_env.kernels.load_cached`)."""
    return kernels.load_cached(zip(_kernels(), _all_warm_args(), strict=True))


_started: list[subprocess.Popen] = []
"""The background compilation of this process, once started."""


def compile_in_background() -> None:
    """Start, once per process, a detached ``python -m shields.compiled`` that compiles the
    kernels into numba's cache for later processes."""
    kernels.start_compiling("shields.compiled", _started)


if __name__ == "__main__":  # python -m shields.compiled: compile into the cache
    for _kernel, _args in zip(_kernels(), _all_warm_args(), strict=True):
        _kernel(*_args)
