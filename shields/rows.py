"""The pair rows of a block, from the occupied data slots of its agents: the quadrotor's
second-order rows, the first-order rows (kinematic UAVs, UGVs), and the late link's extra rows
over a neighbour's reach (``docs/shield.md``, lemmas 1-6 and section 7).

:class:`shields.watcher.Watcher` gathers the slots (:class:`PairSlots`) and the block's box rows
(a :class:`RowBlock` filled in place); the functions here compute every pair's ``h``, ``grad``
and ``b`` and write them, the funnel's extra rows included, into the block. Vectorized over P slots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aeroground_env.config import EnvConfig
from shields import barriers, split
from shields.barriers import ClassK, ConvexityTable
from shields.constraints import (
    AA,
    AGC,
    AGO,
    PAD,
    RELAX_FUNNEL,
    RELAX_UNSHARED,
    RowBlock,
)
from shields.funnel import funnel_rows, funnel_speed_rows

Array = np.ndarray


@dataclass(frozen=True)
class PairSlots:
    """The occupied data slots of a block's M agents, flat over P slots: row (P,) the agent's
    row in the block, col (P,) its slot, src (P,) its agent index; kind, other (P,) the slot's;
    vel (P, d) the other point's velocity (this step's motion where the forecast knows it);
    rel (P, d) the agent's point minus the other's, dist (P,) its norm; radius (P,) the
    shield's (age-inflated where asked); reach (P,) how far the other may be from its point
    (lemma 5; 0 on the ideal link and for the funnel); box, extra (P,) a tighter reach where
    known (a kinematic UAV flying in the data: within the box of half-width ``box`` per axis
    widened by a ball of radius ``extra``; 0 elsewhere); funnel (P,) the own funnel's slots;
    split (P,) shared rows the pair splits; shared (P,) the other runs a filter; escape (P, 3)
    the pair's escape speeds."""

    row: Array
    col: Array
    src: Array
    kind: Array
    other: Array
    vel: Array
    rel: Array
    dist: Array
    radius: Array
    reach: Array
    box: Array
    extra: Array
    funnel: Array
    split: Array
    shared: Array
    escape: Array


def quadrotor_pair_rows(pairs: PairSlots, own_vel: Array, out: RowBlock, funnel_columns: slice,
                        *, cfg: EnvConfig, rate: float, gamma: float,
                        convexity: ConvexityTable, top_speed: float,
                        robust: bool, other_top_speed: Array | None = None
                        ) -> tuple[Array, Array, Array]:
    """The quadrotor's second-order rows of the pairs (lemma 2; on a late link, section 7):
    h (P,), grad (P, d), b (P,); the funnel's horizontal speed row goes into ``out`` (the first of
    ``funnel_columns``, the block's funnel columns). own_vel
    (M, d) the block's agents' velocities; rate the rows' rate (``dynamic_rate``), gamma the
    shield's funnel offset, top_speed the largest horizontal speed over a platform;
    other_top_speed (P,) the fastest each pair's other body can move at all (a platform, a
    docked UAV: on a late link its worst velocity is the smaller of that and its cap)."""
    p = pairs
    k, funnel, rel, dist, vel = p.kind, p.funnel, p.rel, p.dist, p.vel
    bar = barriers.sphere(rel, vel, p.radius)
    hv, grad = bar.h, bar.grad  # the funnel's rows overwrite theirs in place
    if robust:  # data of any age: a lower bound of the true barrier (docs/shield.md, lemma 5)
        hv = np.where(funnel, hv, barriers.reach_lower_bound(dist, p.reach, p.radius))
        # a platform's velocity is unknown: the worst its cap allows (lemma 3), a cap that
        # leaves this row half of the lower bound's budget, ``rate h / (8 (|r| + rho))``,
        # charged at ``|r| + rho`` (the true distance's bound; section 7)
        yielding = (k == AGO) | ((k == AA) & ~p.shared)
        far = np.maximum(dist + p.reach, 1e-9)
        worst = barriers.late_platform_speed(rate, np.maximum(hv, 0.0), far)
        if other_top_speed is not None:  # no faster than it can move at all
            worst = np.minimum(worst, other_top_speed)
        along = worst * far / np.maximum(dist, 1e-9) ** 2
        vel = np.where(yielding[:, None], along[:, None] * rel, vel)
    mine = own_vel[p.row]
    w = mine - vel
    curvature = 2.0 * np.einsum("pd,pd->p", w, w)
    if funnel.any():
        fun = barriers.landing_funnel(rel[funnel], vel[funnel, :2], cfg.alpha, cfg.beta, gamma)
        hv[funnel], grad[funnel] = fun.h, fun.grad
        curvature[funnel] = -barriers.funnel_curvature(rel[funnel, :2], w[funnel, :2],
                                                       cfg.alpha, cfg.beta)
    # against a UGV platform (which may reverse every step) the relative velocity need not
    # last: no credit for a curvature that would help, only its cost
    against_platform = (k == AGO) | funnel | ((k == AA) & ~p.shared)
    curvature = np.where(against_platform, np.minimum(curvature, 0.0), curvature)
    h_dot = np.einsum("pd,pd->p", grad, w)
    k_vel = cfg.quad.k_vel
    if robust:  # no credit from the data's velocities, the lower bound clipped at 0
        curvature = np.where(funnel, curvature, np.minimum(curvature, 0.0))
        level = np.where(funnel, hv, np.maximum(hv, 0.0))
    else:  # a pair row the tube has taken a hair past its boundary (h < 0 at the shield's
        # radius) asks to recover only as fast as the partial brake can (lemma 2's rest
        # ``curvature + rate^2 h`` kept >= 0), so no pair row is loosened
        floor = np.minimum(0.0, -curvature / rate**2)
        level = np.where(funnel, hv, np.maximum(hv, floor))
    drive = curvature + 2.0 * rate * h_dot + rate**2 * level
    if robust:  # each its own velocity's term and half of the rest (lemma 2's range)
        part = (2.0 * rate * np.einsum("pd,pd->p", grad, mine)
                + 0.5 * (curvature + rate**2 * level))
    else:  # a shared row splits the drive by what each can do, kept where the partial brake
        # u = (1 - 2 rate / k_vel) v meets every such row (split.hocbf_part)
        part = split.hocbf_part(drive, p.escape, rel, mine, vel, dist, h_dot, k_vel, rate)
    transfer = np.where(p.split, part - 0.5 * drive, 0.0)
    bv = barriers.hocbf_offset(grad, mine, level, h_dot, curvature, rate, k_vel,
                               np.where(p.split, 0.5, 1.0), transfer)
    if funnel.any():  # the horizontal speed the funnel's curvature allows, one row
        grad_s, b_s, real_s = funnel_speed_rows(
            rel[funnel], w[funnel], mine[funnel], hv[funnel], h_dot[funnel],
            convexity=convexity, rate=rate, quad=cfg.quad, top_speed=top_speed)
        at = (p.row[funnel], np.full(int(funnel.sum()), funnel_columns.start))
        out.A[at] = np.where(real_s[:, None], grad_s, 0.0)
        out.b[at] = np.where(real_s, b_s, 0.0)
        out.kind[at] = np.where(real_s, AGC, PAD)
        out.h[at] = out.h_true[at] = np.where(real_s, np.inf, 0.0)
        out.other[at] = np.where(real_s, p.other[funnel], -1)
    return hv, grad, bv


def first_order_pair_rows(pairs: PairSlots, nominal: Array | None, out: RowBlock,
                          funnel_columns: slice, *, cfg: EnvConfig, xi: ClassK, gamma: float,
                          convexity: ConvexityTable, robust: bool) -> tuple[Array, Array, Array]:
    """First-order rows of the pairs (section 1, lemmas 1, 5, 6): h (P,), grad (P, d), b (P,);
    the funnel's extra chord rows go into ``out``'s ``funnel_columns``. nominal (F, 2) the
    funnel UAVs' nominal horizontal velocities (None: not known), where the chords break (on a
    late link, at stop: lemma 6)."""
    p = pairs
    funnel = p.funnel
    bar = barriers.sphere(p.rel, p.vel, p.radius)
    hv, grad = bar.h, bar.grad  # the funnel's rows overwrite theirs in place
    if robust:  # data of any age: a lower bound of the true barrier (docs/shield.md, lemma 5)
        hv = np.where(funnel, hv, barriers.reach_lower_bound(p.dist, p.reach, p.radius))
        boxed = p.box > 0.0  # the better of the two bounds where the box is known
        if boxed.any():
            hv[boxed] = np.maximum(hv[boxed], barriers.box_reach_lower_bound(
                p.rel[boxed], p.box[boxed], p.extra[boxed], p.radius[boxed]))
    bv = barriers.pairwise_rows(bar, xi, p.split, split.first_order_part(p.escape, p.dist))[1]
    if robust:  # data of any age: half of the lower bound's budget each (lemma 5)
        bv = np.where(funnel, bv, 0.5 * xi(np.maximum(hv, 0.0)))
    if funnel.any():
        if robust:  # break the chords at the UAV's stop, which then meets them exactly
            nominal = np.zeros((int(funnel.sum()), 2))  # (lemma 6)
        fun = funnel_rows(p.rel[funnel], p.vel[funnel], nominal, convexity=convexity, xi=xi,
                          alpha=cfg.alpha, beta=cfg.beta, gamma=gamma, v_max=cfg.v_max,
                          dt=cfg.dt)
        hv[funnel], grad[funnel], bv[funnel] = fun.h, fun.grad[:, 0], fun.b[:, 0]
        # the extra rows, where real (a UAV has all or none: the funnel is convex there);
        # elsewhere they stay padding
        real = fun.real[:, 1]
        at = (p.row[funnel][real], funnel_columns)
        out.A[at], out.b[at] = fun.grad[real, 1:], fun.b[real, 1:]
        out.kind[at] = AGC
        # the extra rows share the main row's h: telemetry reads it there only
        out.h[at] = out.h_true[at] = np.inf
        out.other[at] = p.other[funnel][real, None]
    return hv, grad, bv


def write_pair_rows(pairs: PairSlots, hv: Array, grad: Array, bv: Array, out: RowBlock,
                    funnel_columns: slice, *, spread: int, true_margin: Array,
                    landing_margin: float) -> None:
    """Write each pair's row (hv, grad, bv: (P,), (P, d), (P,)) into its column of ``out``,
    and with ``spread`` 2^d (a late link) the other 2^d - 1 rows of its neighbour's reach
    (``barriers.uncertain_rows``). true_margin (P,) ``radius^2 - s_env^2`` of each slot (its
    h_true is h plus that; the funnel's, plus ``landing_margin``)."""
    p = pairs
    funnel, row = p.funnel, p.row
    col = p.col * spread + funnel_columns.stop  # the pair rows follow the funnel's
    weight = np.where(funnel, RELAX_FUNNEL, np.where(p.split, 1.0, RELAX_UNSHARED))
    if spread > 1:  # the other rows of each uncertain pair (they share its h)
        wide = ~funnel & (p.reach > 0.0)
        rows = barriers.uncertain_rows(p.rel[wide], p.reach[wide])
        # a box reach's rows where their worst case, sqrt(d) (box + extra) |u|, is the smaller
        width = p.box[wide] + p.extra[wide]
        boxed = (p.box[wide] > 0.0) & (width <= p.reach[wide])
        if boxed.any():
            rows[boxed] = barriers.box_uncertain_rows(p.rel[wide][boxed], width[boxed])
        grad = grad.copy()
        grad[wide] = rows[:, 0]
        for extra in range(1, spread):
            at = (row[wide], col[wide] + extra)
            out.A[at], out.b[at], out.h[at], out.h_true[at] = (rows[:, extra], bv[wide],
                                                               hv[wide], np.inf)
            out.kind[at], out.other[at], out.relax[at] = (p.kind[wide], p.other[wide],
                                                          weight[wide])
    at = row * out.b.shape[1] + col  # flat (row, col): one index is the faster scatter
    _rows_view(out.A)[at] = grad
    for name, value in (("b", bv), ("h", hv),
                        ("h_true", hv + np.where(funnel, landing_margin, true_margin)),
                        ("kind", p.kind), ("other", p.other), ("relax", weight)):
        _rows_view(getattr(out, name))[at] = value


def _rows_view(a: Array) -> Array:
    """A block's array (M, c, ...) as a writable view (M c, ...) of its slots."""
    if not a.flags.c_contiguous:
        raise ValueError("a RowBlock's arrays must be C-contiguous to be written in place")
    return a.reshape(-1, *a.shape[2:])
