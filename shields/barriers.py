"""Control barrier functions of the paper, as pure vectorized functions.

Each family returns, for P agent-constraint pairs at once, the barrier value ``h``, its gradient
with respect to the filtered agent's own position (``dh/dx``, the row of ``A``) and its time
derivative through the *other* agent's motion (``dh/dt``). The CBF-QP row (``eq:qp``) is then

    A u >= -b,   A = dh/dx,   b = xi(h) + dh/dt.

| family | h                                        | dh/dx             | dh/dt                    |
|--------|------------------------------------------|-------------------|--------------------------|
| AA     | abs(p_ai - p_aj)^2 - s_a^2               | 2 r               | -2 r . p_aj'             |
| AGO    | abs(p_ai - p_gj)^2 - s_ag^2              | 2 r               | -2 r . p_gj'             |
| GG     | abs(rho_oi - rho_oj)^2 - s_g^2           | 2 r               | -2 r . rho_oj'           |
| AGC    | r_z - beta alpha l exp(-alpha l) - gamma | [k r_x, k r_y, 1] | -k (r_x x_g' + r_y y_g') |
| box    | upper - x, x - lower (per axis)          | -e, +e            | 0                        |

with ``r`` the relative position of the filtered agent to the other one (``eq:sph_cbf``),
``l = r_x^2 + r_y^2`` and ``k = 2 beta alpha (alpha l - 1) exp(-alpha l)`` (``eq:lcbf``).
UAV boxes have 6 rows (the paper's 5 and a floor just above the platforms' height, which keeps a
UAV off every UGV's body whatever the funnel does), UGV boxes 4 rows on the offset point
(``eq:box_cbf``). Sampled-data forms (rows that hold after a step of ``dt``, the funnel's curvature
term, the quadrotor's second-order rows) are built by :mod:`shields.watcher` and
:mod:`shields.funnel` from these pieces; ``docs/shield.md`` derives them. The Watcher's rows go
through :meth:`Barrier.rows` (box rows, the funnel) and :func:`pairwise_rows` (AA, AGO, GG; the
shared pairwise form) for first-order agents; the quadrotor's pairwise and funnel rows go
through :func:`hocbf_offset`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Array = np.ndarray
ClassK = Callable[[Array], Array]


@dataclass(frozen=True)
class Barrier:
    """Values of one barrier family over P rows: h (P,), grad (P, d) = dh/dx, dh_dt (P,)."""

    h: Array
    grad: Array
    dh_dt: Array

    def rows(self, xi: ClassK) -> tuple[Array, Array]:
        """The QP rows (A (P, d), b (P,)) of ``A u >= -b``."""
        return self.grad, xi(self.h) + self.dh_dt


def pairwise_rows(bar: Barrier, xi: ClassK, shared: Array,
                  part: Callable[[Array], Array]) -> tuple[Array, Array]:
    """The rows (A (P, d), b (P,)) of P pairwise barriers in the shared pairwise form.

    Against an agent that does not avoid this one (``shared`` False) the paper's row
    (:meth:`Barrier.rows`): ``A = dh/dx``, ``b = xi(h) + dh/dt``. Between two filtered agents
    the pair's condition ``2 r.(u_i - u_j) >= -xi(h)`` is split into one row each,
    ``A u_i >= -q_i`` with ``q_i = part(xi(h))`` this agent's part of the budget (the other's
    motion is the other's own row, so no dh/dt; ``q_i + q_j = xi(h)``, e.g. ``part = q / 2``,
    the reciprocal form, or :func:`shields.split.first_order_part`). shared (P,) bool; part
    maps the budgets (P,) to this agent's parts (P,)."""
    A, b = bar.rows(xi)
    return A, np.where(shared, part(xi(bar.h)), b)


def late_platform_speed(rate: float, h: Array, far: Array) -> Array:
    """The speed (P,) m/s a platform (or a docked UAV's) may close on a quadrotor's sphere at on
    a late link: ``rate h / (8 far)``, h >= 0 the lower bound of the barrier, far (P,) > 0 the
    bound ``|r| + rho`` of the true distance; at that distance it takes half of the row's
    ``rate^2 h`` (``docs/shield.md``, section 7). The UGV's cap and the UAV's row both use it."""
    return rate * h / (8.0 * far)


def reach_lower_bound(dist: Array, reach: Array | float, radius: Array | float) -> Array:
    """A lower bound of the sphere barrier ``|r_true|^2 - s^2`` for a neighbour anywhere within
    ``reach`` of its known point, ``dist = |r|`` away (``docs/shield.md``, lemma 5):
    ``max(|r| - rho, 0)^2 - s^2``. dist (P,), reach and radius (P,) or scalars -> (P,)."""
    gap = np.maximum(dist - reach, 0.0)
    return gap * gap - radius**2


def box_reach_lower_bound(rel: Array, half: Array, extra: Array,
                          radius: Array | float) -> Array:
    """A lower bound of the sphere barrier ``|r_true|^2 - s^2`` for a neighbour anywhere within
    the box of half-width ``half`` per axis around its known point, widened by a ball of
    radius ``extra`` (``docs/shield.md``, lemma 5: a kinematic UAV's reach): the distance to
    the box less ``extra``, clipped at 0, squared, less ``s^2``. rel (P, d) the agent's point
    minus the other's known point; half, extra (P,) m -> (P,)."""
    gap = np.maximum(np.abs(rel) - half[:, None], 0.0)
    out = np.maximum(np.sqrt(np.einsum("pd,pd->p", gap, gap)) - extra, 0.0)
    return out * out - radius**2


def box_uncertain_rows(rel: Array, width: Array) -> Array:
    """The rows of ``2 r.u - 2 w |u|_1 >= -q`` (P, 2^d, d): ``(2 r - 2 w s).u >= -q`` for every
    sign vector s of the world's axes, exactly (``|u|_1 = max_s s.u``). A neighbour within the
    box of half-width ``half`` per axis widened by a ball of radius ``extra`` has ``2 r_true.u
    >= 2 r.u - 2 half |u|_1 - 2 extra |u| >= 2 r.u - 2 (half + extra) |u|_1``: ``width`` (P,)
    is ``half + extra``. Each row is met by u = 0 when q >= 0. rel (P, d) as in
    :func:`uncertain_rows`."""
    return 2.0 * rel[:, None, :] - 2.0 * width[:, None, None] * _signs(rel.shape[1])[None]


def _signs(d: int) -> Array:
    """The 2^d sign vectors (2^d, d) of +-1, all +1 first."""
    return np.array(np.meshgrid(*[[1.0, -1.0]] * d, indexing="ij")).reshape(d, -1).T


def uncertain_rows(rel: Array, reach: Array) -> Array:
    """The rows of ``2 r.u - 2 rho |u| >= -q`` as linear rows that imply it (P, 2^d, d).

    An agent that knows the other's point only to within ``rho`` (stale data: the other may
    have moved ``rho = V_j age dt`` since) has the true ``2 r_true.u >= 2 r.u - 2 rho |u|``.
    With an orthonormal frame ``f_0 = r / |r|, f_1, ...`` and ``|u| <= sum_k |f_k.u|``, the
    rows ``(2 r - 2 rho sum_k s_k f_k).u >= -q`` for every sign vector s imply the condition
    (the factor lost is at most sqrt(d)). Each row is met by u = 0 when q >= 0. rel (P, d) the
    agent's point minus the other's last known point, reach (P,) = rho, m."""
    p, d = rel.shape
    dist = np.sqrt(np.einsum("pd,pd->p", rel, rel))
    frame = np.zeros((p, d, d))
    normal = np.zeros((p, d))
    normal[:, 0] = 1.0
    far = dist > 1e-12
    normal[far] = rel[far] / dist[far, None]
    frame[:, 0] = normal
    if d == 2:
        frame[:, 1] = np.column_stack([-normal[:, 1], normal[:, 0]])
    else:  # complete the frame from the axis least aligned with the normal
        helper = np.zeros((p, d))
        helper[np.arange(p), np.argmin(np.abs(normal), axis=1)] = 1.0
        first = helper - np.einsum("pd,pd->p", helper, normal)[:, None] * normal
        first /= np.linalg.norm(first, axis=1, keepdims=True)
        frame[:, 1] = first
        frame[:, 2] = np.cross(normal, first)
    return 2.0 * rel[:, None, :] - 2.0 * reach[:, None, None] * np.einsum(
        "sk,pkd->psd", _signs(d), frame)


def linear_class_k(kappa: float) -> ClassK:
    """xi(h) = kappa h, the default extended class-K function."""

    def xi(h: Array) -> Array:
        return kappa * h

    return xi


def sphere(r: Array, other_vel: Array, radius: float | Array) -> Barrier:
    """Spherical / circular barrier ``|r|^2 - s^2`` (AA, AGO, GG: ``eq:sph_cbf``).

    Parameters
    ----------
    r : (P, d) filtered agent's point minus the other agent's point.
    other_vel : (P, d) velocity of the other agent's point.
    radius : safety radius s (scalar or (P,)).
    """
    return Barrier(sphere_value(r, radius), 2.0 * r, -2.0 * np.einsum("pd,pd->p", r, other_vel))


def sphere_value(r: Array, radius: float | Array) -> Array:
    """h (P,) of :func:`sphere` alone, r (P, d)."""
    return np.einsum("pd,pd->p", r, r) - np.square(radius)


def funnel_value(r: Array, alpha: float, beta: float, gamma: float) -> Array:
    """h (P,) of :func:`landing_funnel` alone (the same float operations), r (P, 3)."""
    l = r[:, 0] ** 2 + r[:, 1] ** 2
    return r[:, 2] - beta * alpha * l * np.exp(-alpha * l) - gamma


def landing_funnel(r: Array, ugv_vel: Array, alpha: float, beta: float, gamma: float) -> Barrier:
    """Time-varying landing CBF of ``eq:lcbf`` (AGC).

    Parameters
    ----------
    r : (P, 3) UAV centre minus its own UGV's platform-top centre.
    ugv_vel : (P, 2) the UGV centre's horizontal velocity (x_g', y_g').
    """
    l = r[:, 0] ** 2 + r[:, 1] ** 2
    e = np.exp(-alpha * l)
    h = r[:, 2] - beta * alpha * l * e - gamma
    k = 2.0 * beta * alpha * (alpha * l - 1.0) * e
    grad = np.column_stack([k * r[:, 0], k * r[:, 1], np.ones_like(k)])
    dh_dt = -k * (r[:, 0] * ugv_vel[:, 0] + r[:, 1] * ugv_vel[:, 1])
    return Barrier(h, grad, dh_dt)


def funnel_curvature(r_xy: Array, w_xy: Array, alpha: float, beta: float) -> Array:
    """``w^T (d^2 g / d rho^2) w`` for the funnel height ``g(rho) = beta alpha l exp(-alpha l)``,
    ``l = |rho|^2`` (so ``h = r_z - g - gamma``): with ``f = 2 beta alpha (1 - alpha l)
    exp(-alpha l)``, ``grad^2 g = f I - 4 beta alpha^2 (2 - alpha l) exp(-alpha l) rho rho^T``.
    r_xy, w_xy (P, 2) -> (P,)."""
    l = np.einsum("pd,pd->p", r_xy, r_xy)
    e = np.exp(-alpha * l)
    f = 2.0 * beta * alpha * (1.0 - alpha * l) * e
    radial = np.einsum("pd,pd->p", r_xy, w_xy)
    return f * np.einsum("pd,pd->p", w_xy, w_xy) - 4.0 * beta * alpha**2 * (2.0 - alpha * l) * e * (
        radial * radial)


def funnel_convexity(d: Array, alpha: float, beta: float) -> Array:
    """Largest eigenvalue of ``grad^2 g`` at horizontal distance d from the platform centre,
    clipped at 0 (where g is concave the funnel row's linearization is conservative). (P,)."""
    x = alpha * np.square(d)
    e = np.exp(-x)
    tangential = 2.0 * beta * alpha * (1.0 - x) * e
    radial = 2.0 * beta * alpha * (1.0 - 5.0 * x + 2.0 * x * x) * e
    return np.maximum(0.0, np.maximum(tangential, radial))


@dataclass(frozen=True)
class ConvexityTable:
    """``M(d)``: the largest ``funnel_convexity`` within ``reach`` of the distance d, tabulated
    once (conservatively: each cell holds the maximum over its interval widened by ``reach``).
    Bounds the second-order term of ``g`` over one step whose horizontal relative displacement
    is at most ``reach``: ``g(rho + w) <= g(rho) + grad g . w + M(|rho|) |w|^2 / 2``."""

    step: float
    values: Array

    @classmethod
    def make(cls, alpha: float, beta: float, reach: float, step: float = 0.005) -> ConvexityTable:
        extent = 6.0 / np.sqrt(alpha) + 2.0 * reach  # exp(-36): no curvature left
        fine = np.arange(0.0, extent + 2 * step, step / 8.0)
        m = funnel_convexity(fine, alpha, beta)
        window = int(np.ceil((reach + step) / (step / 8.0)))
        padded = np.concatenate([np.full(window, m[0]), m, np.zeros(window)])
        sliding = np.lib.stride_tricks.sliding_window_view(padded, 2 * window + 1).max(axis=1)
        cells = sliding[: len(fine) - len(fine) % 8].reshape(-1, 8).max(axis=1)
        return cls(step, np.append(cells, 0.0))

    def __call__(self, d: Array) -> Array:
        """M at distances d (P,): the cell of d (beyond the table: 0)."""
        idx = np.minimum((np.asarray(d) / self.step).astype(np.intp), len(self.values) - 1)
        return self.values[idx]


def hocbf_offset(grad: Array, own_vel: Array, h: Array, h_dot: Array, curvature: Array,
                 rate: float, k_vel: float, share: Array | float = 1.0,
                 transfer: Array | float = 0.0) -> Array:
    """b of the second-order (exponential) CBF row of an agent whose velocity v follows its
    command u through ``v' = k_vel (u - v)`` (the quadrotor's velocity loop).

    With ``h'' = grad . v' + curvature`` (curvature: the part of h'' that does not depend on the
    accelerations, e.g. ``2 |v_i - v_j|^2`` for a sphere), the condition
    ``h'' + 2 rate h' + rate^2 h >= 0`` (both poles at -rate) is the row
    ``grad . u + b >= 0`` with
    ``b = -grad . v + (share (curvature + 2 rate h' + rate^2 h) + transfer) / k_vel``
    (``share`` 1/2 and a ``transfer`` between the two when a filtered neighbour takes the other
    part, see :func:`shields.split.hocbf_part`). grad (P, d), own_vel (P, d), the others (P,)
    -> (P,)."""
    drive = curvature + 2.0 * rate * h_dot + rate * rate * h
    return -np.einsum("pd,pd->p", grad, own_vel) + (share * drive + transfer) / k_vel


@dataclass(frozen=True)
class BoxBarrier:
    """The box barriers of ``eq:box_cbf`` for fixed bounds, two rows per bounded axis, ordered
    (upper_0, lower_0, upper_1, lower_1, ...) over the finite bounds (an infinite bound has no
    row, e.g. the UAV floor). ``keep`` indexes the finite rows of [upper - x, x - lower];
    ``grad`` (R, d) is shared by all agents."""

    lower: Array
    upper: Array
    keep: Array
    grad: Array

    @classmethod
    def make(cls, lower: Array, upper: Array) -> BoxBarrier:
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        d = len(lower)
        order = np.ravel(np.column_stack([np.arange(d), np.arange(d) + d]))
        keep = order[np.isfinite(np.concatenate([upper, lower])[order])]
        return cls(lower, upper, keep, np.concatenate([-np.eye(d), np.eye(d)])[keep])

    def values(self, x: Array) -> Array:
        """h (N, R) for the agents' points x (N, d)."""
        n, d = x.shape
        h = np.empty((n, d, 2))  # (upper_k - x_k, x_k - lower_k) side by side: the rows' order
        np.subtract(self.upper, x, out=h[:, :, 0])
        np.subtract(x, self.lower, out=h[:, :, 1])
        h = h.reshape(n, 2 * d)
        return h if len(self.keep) == 2 * d else h[:, self._columns]

    @functools.cached_property
    def _columns(self) -> Array:
        """``keep`` in the side-by-side layout of :meth:`values` (upper_k at 2k, lower_k at
        2k + 1)."""
        d = len(self.lower)
        return 2 * (self.keep % d) + (self.keep >= d)

    def of(self, x: Array) -> Barrier:
        """h (N, R), grad (R, d), dh_dt (N, R) zeros for the agents' points x (N, d)."""
        h = self.values(x)
        return Barrier(h, self.grad, np.zeros(h.shape))


def box(x: Array, lower: Array, upper: Array) -> Barrier:
    """Box barriers of ``eq:box_cbf`` for N agents (see :class:`BoxBarrier`).

    Parameters
    ----------
    x : (N, d) the agents' points.
    lower, upper : (d,) bounds; use -inf / +inf for an axis side without a wall.
    """
    return BoxBarrier.make(lower, upper).of(x)


def redundancy_distance(radius: float, speed_sum: float, xi: ClassK) -> float:
    """Smallest distance d at which a spherical barrier row is redundant for every input.

    The row ``2 r.u_i - 2 r.v_j >= -xi(|r|^2 - s^2)`` holds for all ``|u_i| + |v_j| <= V`` iff
    ``xi(d^2 - s^2) >= 2 d V``. For a class-K xi the left side grows faster than the right beyond
    some d; found by bisection (exact to 1e-9 m), so any class-K function works, not only
    kappa h (for which ``d = (V + sqrt(V^2 + kappa^2 s^2)) / kappa``).
    """
    def slack(d: float) -> float:
        return float(xi(np.array([d * d - radius * radius]))[0]) - 2.0 * d * speed_sum

    lo, hi = radius, max(2.0 * radius, 1.0)
    while slack(hi) < 0:
        hi *= 2.0
        if hi > 1e6:
            raise ValueError("class-K function grows too slowly to bound the activation distance")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if slack(mid) < 0 else (lo, mid)
        if hi - lo < 1e-9:
            break
    return hi
