"""Exact vectorised solver for batches of tiny projection QPs (the default backend).

Algorithm
---------
Each agent projects a point ``p`` onto a polytope ``{z : G z >= g}`` in ``d <= 4``
dimensions (``d = n`` for the hard problem, ``d = n + 1`` for the slack-relaxed one, whose
slack is scaled to ``t' = sqrt(rho) t`` so that the objective is again ``||z - p||^2``).
Writing ``y = z - p`` and ``s = G p - g`` (row values at ``p``, rows scaled to unit norm)
the task is ``min ||y||^2  s.t.  G y + s >= 0``.

Why enumeration is exact: by the KKT conditions and Caratheodory's theorem the optimum
``y*`` is the projection of the origin onto the affine hull ``{G_S y = -s_S}`` of some set
``S`` of at most ``d`` linearly independent rows, i.e. ``y* = G_S^T lam`` with
``(G_S G_S^T) lam = -s_S``.  Every such candidate that is feasible is a point of the
polytope, so the feasible candidate of minimum norm *is* the optimum.  Three exact
reductions keep the enumeration small:

1. ``S`` must contain a row violated at ``p`` (``s_j < 0``), because
   ``||y*||^2 = -sum_j lam_j s_j`` with ``lam >= 0``.  Rows are ordered violated-first and
   only faces whose first row is violated are formed.
2. Once a feasible point at distance ``R`` is known, a row with ``s_j > R`` holds on the
   whole ball of radius ``R`` and cannot be active at the optimum: it is dropped.  CBF
   rows that hold on the whole box are dropped up front for the same reason.
3. A feasible candidate with ``lam >= 0`` satisfies the KKT conditions and is optimal;
   its agent stops.  Faces are visited by size ``k = 1, ..., d``, so a typical agent
   stops after its single violated row.

Before any of this the screen ``q = clip(p, lo, hi)`` is tried: if it satisfies every
CBF row (within tolerance) it is the projection onto the box, which lies in the smaller set
and is therefore optimal; when ``p`` is inside the box this returns ``u_nom`` bit for bit.
The hard problem is declared infeasible when no candidate is feasible (a non-empty
polytope has a projection, and that projection is one of the candidates).  The relaxed
problem always has the feasible point ``(clip(p), sqrt(rho) * max violation)``, which
seeds its ball.

All agents are processed together: they are grouped by (live-row count, violated-row
count), neighbouring groups are merged (padded with inert rows) while that is cheaper
than another numpy pass, and each group evaluates all its faces in a few numpy calls.
The only Python loops are over face sizes, groups and memory blocks, never over agents.

Tolerances
----------
``FEAS_TOL`` (1e-10) times the agent's scale ``max(1, |p|, |lo|, |hi|)`` is the
feasibility tolerance on unit-norm rows, i.e. a distance (in the relaxed problem at least
``1e-3 * FEAS_TOL * sqrt(rho) t0`` because rounding grows with the scaled slack).  It is
far above rounding (about 1e-15 of the scale) and far below the 1e-7 promised for returned
solutions.  ``PIVOT_TOL`` (1e-14) is the smallest Cholesky pivot, i.e. squared sine between
a row and the span of the face's other rows, for which a face is solved; faces closer to
dependent (rows within about 1e-7 rad) are skipped, their affine hull being that of a
smaller face to that precision.  Each candidate's feasibility and distance are evaluated on
the computed point itself, so an ill-conditioned face can lose a candidate but cannot
produce a wrong one.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, fields
from functools import lru_cache
from math import comb

import numpy as np

from aeroground_env.rowwise import row_any
from shields.qp import DEFAULT_SLACK_WEIGHT, QPProblem, QPSolution, Status
from shields.qp._common import (
    all_optimal,
    check_slack_weight,
    checked_fallback,
    fallback_controls,
    finalize,
    invalid_agents,
)

__all__ = ["FEAS_TOL", "PIVOT_TOL", "solve"]

FEAS_TOL = 1e-10
"""Relative feasibility tolerance (distance to a unit-norm row, times the agent scale)."""

PIVOT_TOL = 1e-14
"""Smallest Cholesky pivot (squared sine) accepted when solving a face's Gram system."""

_BLOCK = 1 << 17
"""Target number of (agent, face, row) elements evaluated per numpy call."""

_GROUP_COST = 10_000
"""Fixed cost of one agent group, in units of (agent, face, row) elements (the numpy call
overhead of one :func:`_best_face` call, about 0.3 ms, at about 30 ns per element)."""


def solve(
    problem: QPProblem,
    *,
    slack_weight: float = DEFAULT_SLACK_WEIGHT,
    fallback: np.ndarray | None = None,
) -> QPSolution:
    """Solve every agent of the batch exactly with vectorised face enumeration.

    Parameters
    ----------
    problem : QPProblem
        ``B`` agents, ``n`` variables, ``m`` CBF rows.
    slack_weight : float
        ``rho`` of the relaxed problem.
    fallback : np.ndarray, shape (B, n) or (n,), optional
        Control for agents with bad data (zeros by default).

    Returns
    -------
    QPSolution
    """
    rho = check_slack_weight(slack_weight)
    bad = invalid_agents(problem)
    if not bad.any():  # common case: the fallback is only needed where the solve fails
        checked_fallback(problem, fallback)  # a badly shaped one is the caller's error
        assert problem.relax is not None
        u, status, slack, at_u = _solve_valid(problem.u_nom, problem.A, problem.b, problem.lo,
                                              problem.hi, problem.relax, rho)
        if at_u is not None:  # every agent passed the screen: its box projection, rows known
            return all_optimal(problem, u, at_u)
        if not status.any() and np.isfinite(u).all():
            return all_optimal(problem, u)
        return finalize(problem, u, status, slack, fallback_controls(problem, fallback))
    fallback_u = fallback_controls(problem, fallback)
    B = problem.batch_size
    u = fallback_u.copy()
    status = np.full(B, Status.FALLBACK.value, dtype=np.int8)
    slack = np.zeros(B)
    valid = np.flatnonzero(~bad)
    if valid.size:
        sub = problem if valid.size == B else problem.subset(valid)
        assert sub.relax is not None
        u[valid], status[valid], slack[valid] = _solve_valid(
            sub.u_nom, sub.A, sub.b, sub.lo, sub.hi, sub.relax, rho
        )[:3]
    return finalize(problem, u, status, slack, fallback_u)


def _solve_valid(
    p: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    relax: np.ndarray, rho: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Solve agents with finite data and ``lo <= hi``: screen, hard problem, relaxed problem.

    Parameters
    ----------
    p, lo, hi : np.ndarray, shape (B, n)
    A : np.ndarray, shape (B, m, n)
    b, relax : np.ndarray, shape (B, m)
    rho : float

    Returns
    -------
    u : np.ndarray, shape (B, n)
    status : np.ndarray, shape (B,), int8
    slack : np.ndarray, shape (B,)
    at_u : np.ndarray, shape (B, m), or None
        The rows' values ``A u + b`` where every agent passed the screen (u is then the box
        projection the screen took them at); None otherwise.
    """
    B = p.shape[0]
    u = np.clip(p, lo, hi)
    status = np.full(B, Status.OPTIMAL.value, dtype=np.int8)
    slack = np.zeros(B)
    # Screen: the box projection is optimal whenever it satisfies every CBF row (within
    # tol, measured as a distance to the row).  Only agents with a negative row value
    # need the row norms for that test.
    at_q = np.matmul(A, u[..., None])[..., 0] + b
    rest = np.flatnonzero(row_any(at_q < 0.0))
    norm = np.sqrt(np.einsum("bmn,bmn->bm", A[rest], A[rest]))
    tol = FEAS_TOL * np.abs(np.concatenate([p[rest], lo[rest], hi[rest]], axis=1)).max(
        axis=1, initial=1.0
    )
    failed = ~(at_q[rest] >= -tol[:, None] * norm).all(axis=1)
    rest, norm, tol = rest[failed], norm[failed], tol[failed]
    if rest.size == 0:
        return u, status, slack, at_q

    rows = _CbfRows(p[rest], A[rest], b[rest], lo[rest], hi[rest], norm, at_q[rest], tol,
                    relax[rest])
    u_rest, feasible = _solve_hard(rows)
    infeasible = np.flatnonzero(~feasible)
    status_rest = np.full(rest.size, Status.OPTIMAL.value, dtype=np.int8)
    slack_rest = np.zeros(rest.size)
    if infeasible.size:
        u_rest[infeasible], slack_rest[infeasible], solved = _solve_relaxed(
            rows.subset(infeasible), rho
        )
        status_rest[infeasible] = np.where(solved, Status.RELAXED, Status.FALLBACK)
    u[rest], status[rest], slack[rest] = u_rest, status_rest, slack_rest
    return u, status, slack, None


@dataclass(frozen=True, eq=False)
class _CbfRows:
    """Data of the agents that fail the screen, with derived row quantities.

    ``p, lo, hi`` (B, n); ``A`` (B, m, n); ``b, norm, at_q`` (B, m): row norms and row
    values ``A q + b`` at ``q = clip(p)``; ``tol`` (B,); ``relax`` (B, m) the rows' slack
    coefficients.
    """

    p: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    norm: np.ndarray
    at_q: np.ndarray
    tol: np.ndarray
    relax: np.ndarray

    @property
    def at_p(self) -> np.ndarray:
        """Row values ``A p + b``, shape (B, m)."""
        return np.matmul(self.A, self.p[..., None])[..., 0] + self.b

    @property
    def relevant(self) -> np.ndarray:
        """Rows violated somewhere in the box, shape (B, m); the others (padding included)
        hold on the whole box and can never be active."""
        A, lo, hi = self.A, self.lo[:, None, :], self.hi[:, None, :]
        return np.minimum(A * lo, A * hi).sum(axis=2) + self.b < 0.0

    def subset(self, idx: np.ndarray) -> _CbfRows:
        return _CbfRows(*(getattr(self, f.name)[idx] for f in fields(self)))


def _solve_hard(rows: _CbfRows) -> tuple[np.ndarray, np.ndarray]:
    """Project ``p`` onto ``{A u + b >= 0, lo <= u <= hi}``.

    Returns
    -------
    u : np.ndarray, shape (B, n)
        Solution where feasible, ``clip(p)`` elsewhere.
    feasible : np.ndarray, shape (B,), bool
    """
    relevant = rows.relevant
    with np.errstate(over="ignore"):  # a tiny nonzero norm makes an infinitely far row
        positive = rows.norm > 0.0
        s = np.divide(rows.at_p, rows.norm, out=np.full_like(rows.b, -np.inf), where=positive)
        G = np.divide(
            rows.A, rows.norm[..., None], out=np.zeros_like(rows.A), where=positive[..., None]
        )
    # A relevant row at infinite distance (e.g. a zero row with b < 0) cannot be met.
    hopeless = (relevant & ~np.isfinite(s)).any(axis=1)
    u = np.clip(rows.p, rows.lo, rows.hi)
    feasible = np.zeros(u.shape[0], dtype=bool)
    h = np.flatnonzero(~hopeless)
    if h.size:
        G, s, live = _with_box_rows(
            G[h], s[h], relevant[h], rows.p[h], rows.lo[h], rows.hi[h], slack_axis=False
        )
        y, d2 = _project(G, s, live, rows.tol[h], np.zeros_like(rows.p[h]))
        found = h[np.isfinite(d2)]
        u[found] = np.clip(rows.p[found] + y[np.isfinite(d2)], rows.lo[found], rows.hi[found])
        feasible[found] = True
    return u, feasible


def _solve_relaxed(rows: _CbfRows, rho: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project ``(p, 0)`` onto ``{A u + b + t >= 0, t >= 0, lo <= u <= hi}`` in ``(u, t')``.

    The slack is scaled to ``t' = sqrt(rho) t`` so that the objective is a plain squared
    distance; row ``j`` becomes ``(a_j, c_j / sqrt(rho)) . (u, t') + b_j >= 0`` with its
    coefficient ``c_j`` (``QPProblem.relax``).

    Returns
    -------
    u : np.ndarray, shape (B, n)
    slack : np.ndarray, shape (B,)
        ``t``.
    solved : np.ndarray, shape (B,), bool
    """
    w = 1.0 / np.sqrt(rho)
    relevant = rows.relevant
    c = w * rows.relax  # row j's coefficient of t'
    norm = np.sqrt(rows.norm**2 + c * c)
    G = np.concatenate([rows.A, c[..., None]], axis=2) / norm[..., None]
    s = rows.at_p / norm
    # Known feasible point: u = clip(p), t = the largest violation there (per coefficient).
    q = np.clip(rows.p, rows.lo, rows.hi)
    t0 = np.maximum(0.0, -np.where(relevant, rows.at_q / rows.relax, np.inf).min(
        axis=1, initial=np.inf))
    y0 = np.concatenate([q - rows.p, (t0 / w)[:, None]], axis=1)
    G, s, live = _with_box_rows(G, s, relevant, rows.p, rows.lo, rows.hi, slack_axis=True)
    tol = np.maximum(rows.tol, 1e-3 * FEAS_TOL * t0 / w)  # rounding grows with t'
    y, d2 = _project(G, s, live, tol, y0)
    u = np.clip(rows.p + y[:, :-1], rows.lo, rows.hi)
    return u, np.maximum(y[:, -1], 0.0) * w, np.isfinite(d2)


def _with_box_rows(
    G: np.ndarray,
    s: np.ndarray,
    live: np.ndarray,
    p: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    slack_axis: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Append the box (and ``t' >= 0``) rows and compact live rows to the front.

    Parameters
    ----------
    G : np.ndarray, shape (B, m, d)
        Unit CBF rows, ``d = n`` or ``n + 1``.
    s : np.ndarray, shape (B, m)
        Row values at ``p`` (``(p, 0)`` in the relaxed problem).
    live : np.ndarray, shape (B, m), bool
        CBF rows still relevant.
    p, lo, hi : np.ndarray, shape (B, n)
    slack_axis : bool
        Whether ``d = n + 1`` with the scaled slack as the last coordinate.

    Returns
    -------
    G : np.ndarray, shape (B, L, d)
    s : np.ndarray, shape (B, L)
    live : np.ndarray, shape (B, L), bool
        ``L`` is the largest live-row count; dead rows sit behind the live ones.
    """
    B, n = p.shape
    d = n + int(slack_axis)
    eye = np.eye(n, d)
    box = np.concatenate([eye, -eye] + ([np.eye(1, d, n)] if slack_axis else []), axis=0)
    box_s = [p - lo, hi - p] + ([np.zeros((B, 1))] if slack_axis else [])
    G = np.concatenate([G, np.broadcast_to(box, (B, *box.shape))], axis=1)
    s = np.concatenate([s, *box_s], axis=1)
    live = np.concatenate([live, np.ones((B, box.shape[0]), dtype=bool)], axis=1)
    order = np.argsort(~live, axis=1, kind="stable")[:, : int(live.sum(axis=1).max())]
    return (
        np.take_along_axis(G, order[..., None], axis=1),
        np.take_along_axis(s, order, axis=1),
        np.take_along_axis(live, order, axis=1),
    )


def _project(
    G: np.ndarray, s: np.ndarray, live: np.ndarray, tol: np.ndarray, y0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-norm ``y`` with ``G y + s >= -tol`` for every agent (see module docstring).

    Parameters
    ----------
    G : np.ndarray, shape (B, L, d)
        Unit rows (rows with ``live`` False are ignored).
    s : np.ndarray, shape (B, L)
        Row values at ``y = 0``.
    live : np.ndarray, shape (B, L), bool
    tol : np.ndarray, shape (B,)
        Feasibility tolerance per agent.
    y0 : np.ndarray, shape (B, d)
        A known feasible point per agent, used only where its row values are all
        ``>= -tol``; pass zeros when none is known (``y = 0`` is infeasible then).

    Returns
    -------
    y : np.ndarray, shape (B, d)
        Best feasible point found (``y0`` where none).
    d2 : np.ndarray, shape (B,)
        ``||y||^2``, ``inf`` where no feasible point exists.
    """
    B, _, d = G.shape
    values0 = np.where(live, np.einsum("bld,bd->bl", G, y0) + s, np.inf)
    y = y0.copy()
    d2 = np.where((values0 >= -tol[:, None]).all(axis=1), np.einsum("bd,bd->b", y0, y0), np.inf)
    done = np.zeros(B, dtype=bool)
    for k in range(1, d + 1):
        live = live & (s <= np.sqrt(d2)[:, None] + tol[:, None])
        violated = live & (s < 0.0)
        n_live, n_viol = live.sum(axis=1), violated.sum(axis=1)
        todo = ~done & (n_viol > 0) & (n_live >= k)
        if not todo.any():
            break
        order = np.argsort(np.where(violated, 0, np.where(live, 1, 2)), axis=1, kind="stable")
        for members, L, V in _groups(np.flatnonzero(todo), n_live, n_viol, k):
            rows = order[members, :L]
            mask = np.take_along_axis(live[members], rows, axis=1)
            G_g = np.where(mask[..., None], G[members[:, None], rows], 0.0)  # inert rows: 0 y + 1
            s_g = np.where(mask, s[members[:, None], rows], 1.0)
            faces = _faces(L, k)[: comb(L, k) - comb(L - V, k)]
            y_g, d2_g, certified = _best_face(G_g, s_g, tol[members], faces)
            better = d2_g < d2[members]
            y[members[better]] = y_g[better]
            d2[members[better]] = d2_g[better]
            done[members] |= certified
    return y, d2


def _best_face(
    G: np.ndarray, s: np.ndarray, tol: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best feasible candidate over a face table, in memory-bounded blocks.

    Parameters
    ----------
    G : np.ndarray, shape (B, L, d)
    s : np.ndarray, shape (B, L)
    tol : np.ndarray, shape (B,)
    faces : np.ndarray, shape (C, k)
        Row-index subsets shared by all agents of the group.

    Returns
    -------
    y : np.ndarray, shape (B, d)
    d2 : np.ndarray, shape (B,)
        ``inf`` where no face gave a feasible point.
    certified : np.ndarray, shape (B,), bool
        Some feasible candidate satisfies the KKT conditions (the agent is solved).
    """
    B, L, d = G.shape
    C = faces.shape[0]
    gram = np.matmul(G, G.transpose(0, 2, 1))  # (B, L, L)
    G_t = np.ascontiguousarray(G.transpose(0, 2, 1))  # (B, d, L)
    rows_and_values = np.concatenate([G, s[..., None]], axis=2)  # (B, L, d + 1)
    y = np.zeros((B, d))
    d2 = np.full(B, np.inf)
    certified = np.zeros(B, dtype=bool)
    agent_step = max(1, _BLOCK // max(1, C * L))
    face_step = C if agent_step > 1 else max(1, _BLOCK // max(1, L))
    for a0 in range(0, B, agent_step):
        a = slice(a0, a0 + agent_step)
        for f0 in range(0, C, face_step):
            y_c, d2_c, cert_c = _evaluate_faces(
                G_t[a], gram[a], rows_and_values[a], s[a], tol[a], faces[f0 : f0 + face_step]
            )
            best = d2_c.argmin(axis=1)
            d2_best = np.take_along_axis(d2_c, best[:, None], axis=1)[:, 0]
            better = d2_best < d2[a]
            y[a][better] = np.take_along_axis(y_c, best[:, None, None], axis=2)[better, :, 0]
            d2[a][better] = d2_best[better]
            certified[a] |= cert_c.any(axis=1)
    return y, d2, certified


def _evaluate_faces(
    G_t: np.ndarray,
    gram: np.ndarray,
    rows_and_values: np.ndarray,
    s: np.ndarray,
    tol: np.ndarray,
    faces: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project the origin onto the affine hull of every face and test the result.

    Arrays are laid out with the face axis last so that every reduction runs over a
    leading axis (fast in numpy) and the row values come from one batched matmul.

    Parameters
    ----------
    G_t : np.ndarray, shape (B, d, L)
        Transposed unit rows.
    gram : np.ndarray, shape (B, L, L)
        ``G G^T``.
    rows_and_values : np.ndarray, shape (B, L, d + 1)
        ``[G, s]``, so that ``rows_and_values @ [y; 1]`` are the row values at ``y``.
    s : np.ndarray, shape (B, L)
    tol : np.ndarray, shape (B,)
    faces : np.ndarray, shape (C, k)

    Returns
    -------
    y : np.ndarray, shape (B, d, C)
        Candidate points.
    d2 : np.ndarray, shape (B, C)
        ``||y||^2`` of feasible candidates, ``inf`` elsewhere.
    certified : np.ndarray, shape (B, C), bool
        Feasible, on its face and with non-negative multipliers (KKT point).
    """
    (B, d, L), (C, k) = G_t.shape, faces.shape
    idx = [faces[:, i] for i in range(k)]
    gram_flat = gram.reshape(B, L * L)
    lam, solvable = _face_multipliers(
        [[np.take(gram_flat, idx[i] * L + idx[j], axis=1) for j in range(i + 1)] for i in range(k)],
        [-np.take(s, idx[i], axis=1) for i in range(k)],
    )
    y_aug = np.empty((B, d + 1, C))
    y_aug[:, d] = 1.0
    y = y_aug[:, :d]
    np.multiply(lam[0][:, None, :], np.take(G_t, idx[0], axis=2), out=y)
    for i in range(1, k):
        y += lam[i][:, None, :] * np.take(G_t, idx[i], axis=2)
    values = np.matmul(rows_and_values, y_aug)  # (B, L, C): row values at each candidate
    t = tol[:, None]
    feasible = solvable & (values.min(axis=1) >= -t)
    d2 = np.where(feasible, (y * y).sum(axis=1), np.inf)
    certified = feasible
    values_flat = values.reshape(B, L * C)
    faces_axis = np.arange(C)
    for i in range(k):
        on_face = np.take(values_flat, idx[i] * C + faces_axis, axis=1)  # (B, C)
        certified = certified & (lam[i] >= -t) & (np.abs(on_face) <= t)
    return y, d2, certified


def _face_multipliers(
    gram: list[list[np.ndarray]], rhs: list[np.ndarray]
) -> tuple[list[np.ndarray], np.ndarray]:
    """Solve ``Gram lam = rhs`` for many faces at once by an unrolled Cholesky factorisation.

    Parameters
    ----------
    gram : list of lists of np.ndarray, each of shape (...)
        Lower triangle ``gram[i][j] = g_i . g_j`` (``j <= i``) of each face's ``k x k``
        Gram matrix, ``k <= 4``.
    rhs : list of np.ndarray, each of shape (...)
        Right-hand side, ``k`` entries.

    Returns
    -------
    lam : list of np.ndarray, each of shape (...)
        Multipliers (finite; meaningless where not ``solvable``).
    solvable : np.ndarray, shape (...), bool
        Every pivot exceeds :data:`PIVOT_TOL` (rows numerically independent).
    """
    k = len(rhs)
    chol: list[list[np.ndarray]] = [[] for _ in range(k)]  # chol[i][j] for j < i
    inv_diag: list[np.ndarray] = []  # 1 / chol[j][j]
    solvable = np.ones(rhs[0].shape, dtype=bool)
    for j in range(k):
        pivot = gram[j][j].copy()
        for m in range(j):
            pivot -= chol[j][m] * chol[j][m]
        solvable &= pivot > PIVOT_TOL
        inv_diag.append(1.0 / np.sqrt(np.maximum(pivot, PIVOT_TOL)))
        for i in range(j + 1, k):
            entry = gram[i][j].copy()
            for m in range(j):
                entry -= chol[i][m] * chol[j][m]
            entry *= inv_diag[j]
            chol[i].append(entry)
    w: list[np.ndarray] = []
    for i in range(k):  # forward substitution  C w = rhs
        acc = rhs[i].copy()
        for m in range(i):
            acc -= chol[i][m] * w[m]
        acc *= inv_diag[i]
        w.append(acc)
    lam = list(w)
    for i in reversed(range(k)):  # back substitution  C^T lam = w
        acc = w[i].copy()
        for m in range(i + 1, k):
            acc -= chol[m][i] * lam[m]
        acc *= inv_diag[i]
        lam[i] = acc
    return lam, solvable


def _face_work(L: int, V: int, k: int) -> int:
    """Elements evaluated per agent for ``k``-faces of ``L`` rows, ``V`` of them violated."""
    return (comb(L, k) - comb(L - V, k)) * (L + 4 * k * k)


def _groups(
    agents: np.ndarray, n_live: np.ndarray, n_viol: np.ndarray, k: int
) -> list[tuple[np.ndarray, int, int]]:
    """Group agents for vectorised face evaluation.

    Agents with equal (live, violated) row counts form the initial groups; neighbouring
    groups (sorted by count) are merged greedily while padding them to common counts is
    cheaper than the fixed cost of a separate numpy pass (see :data:`_GROUP_COST`).

    Parameters
    ----------
    agents : np.ndarray, shape (A,)
        Indices of the agents to process.
    n_live, n_viol : np.ndarray, shape (B,)
        Live and violated row counts of every agent.
    k : int
        Face size.

    Returns
    -------
    list of (members, L, V)
        Agent indices, padded live-row count and padded violated-row count per group.
    """
    keys = n_live[agents] * (int(n_live.max()) + 1) + n_viol[agents]
    order = np.argsort(keys, kind="stable")
    agents, keys = agents[order], keys[order]
    starts = np.flatnonzero(np.diff(keys, prepend=-1))
    groups: list[list[int]] = []  # [start, stop, L, V] of runs of the sorted agents
    for start, stop in zip(starts.tolist(), [*starts[1:].tolist(), keys.size], strict=True):
        L, V = int(n_live[agents[start]]), int(n_viol[agents[start]])
        if groups:
            g_start, g_stop, gL, gV = groups[-1]
            count, mL, mV = g_stop - g_start, max(gL, L), max(gV, V)
            merged = (count + stop - start) * _face_work(mL, mV, k)
            separate = (
                _GROUP_COST + count * _face_work(gL, gV, k) + (stop - start) * _face_work(L, V, k)
            )
            if merged <= separate:
                groups[-1] = [g_start, stop, mL, mV]
                continue
        groups.append([start, stop, L, V])
    return [(agents[start:stop], L, V) for start, stop, L, V in groups]


@lru_cache(maxsize=256)
def _faces(L: int, k: int) -> np.ndarray:
    """All ``k``-subsets of ``range(L)`` in lexicographic order, shape (C(L, k), k).

    Lexicographic order puts the subsets whose first row is among the first ``V`` rows
    in a prefix of length ``C(L, k) - C(L - V, k)``.  Cached (pure, read-only result).
    """
    table = np.fromiter(
        itertools.chain.from_iterable(itertools.combinations(range(L), k)),
        dtype=np.intp,
        count=comb(L, k) * k,
    ).reshape(-1, k)
    table.flags.writeable = False
    return table
