"""Pieces shared by every QP backend: input checks, fallback handling and the result.

A backend computes ``u``, ``status`` and ``slack`` for the agents it could solve and
hands them to :func:`finalize`, which substitutes the fallback control, clips into the
box, computes the ``active`` mask and guarantees a NaN-free :class:`~shields.qp.QPSolution`.
Per-agent backends (Clarabel, cvxpy) additionally share the loop :func:`solve_agentwise`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from aeroground_env.rowwise import row_any
from shields.qp.problem import DEFAULT_SLACK_WEIGHT, QPProblem, QPSolution, Status

ACTIVE_TOL = 1e-7
"""A row is reported active when ``A u + b <= ACTIVE_TOL`` at the returned ``u``."""

_TIGHT_CLARABEL: Mapping[str, float | int] = MappingProxyType(
    {
        "tol_gap_abs": 1e-14,
        "tol_gap_rel": 1e-14,
        "tol_feas": 1e-10,
        "tol_infeas_abs": 1e-10,
        "tol_infeas_rel": 1e-10,
        "tol_ktratio": 1e-10,
        "max_iter": 400,
    }
)

CLARABEL_SETTINGS: tuple[Mapping[str, float | int], ...] = (_TIGHT_CLARABEL, MappingProxyType({}))
"""Clarabel settings tried in turn by the ``clarabel`` and ``cvxpy`` backends until one ends
in a solved or infeasible status.  The objective is a squared distance, so a gap tolerance
``eps`` only pins ``u`` to about ``sqrt(eps)`` when the optimum is (nearly) ``u_nom``: the
tight tier (1e-14) makes the backends accurate to about 1e-8, as a 1e-6 reference needs.  It
occasionally stalls (``InsufficientProgress``); Clarabel's defaults are the second tier."""


class AgentResult(NamedTuple):
    """Outcome of one agent's QP in a per-agent backend."""

    status: Status
    u: np.ndarray
    """Control, shape (n,)."""
    slack: float


AgentSolver = Callable[
    [np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float], AgentResult
]
"""``solve_one(u_nom, A, b, lo, hi, relax, slack_weight)`` with shapes (n,), (m, n), (m,), (n,),
(n,), (m,)."""


def check_slack_weight(slack_weight: float) -> float:
    """Return ``slack_weight`` as a float, or raise ``ValueError`` unless finite and > 0."""
    rho = float(slack_weight)
    if not (np.isfinite(rho) and rho > 0.0):
        raise ValueError(f"slack_weight must be finite and > 0, got {slack_weight!r}")
    return rho


def invalid_agents(problem: QPProblem) -> np.ndarray:
    """Agents whose data cannot be solved: any non-finite entry, or ``lo > hi``.

    Returns
    -------
    np.ndarray, shape (B,), bool
    """
    arrays = (problem.u_nom, problem.A, problem.b, problem.lo, problem.hi)
    # common case: a finite sum means every entry is finite (a NaN or an infinity makes it
    # NaN or infinite; a finite sum that overflows only takes the exact path below)
    if all(np.isfinite(x.sum()) for x in arrays):
        return row_any(problem.lo > problem.hi)
    with np.errstate(invalid="ignore"):
        ordered = (problem.lo <= problem.hi).all(axis=1)
    finite = np.ones(problem.batch_size, dtype=bool)
    for x in arrays:
        finite &= np.isfinite(x).reshape(x.shape[0], -1).all(axis=1)
    return ~(finite & ordered)


def checked_fallback(problem: QPProblem, fallback: np.ndarray | None) -> np.ndarray | None:
    """The caller's fallback as a float64 (B, n) array (an (n,) one broadcast), or None; its
    values are not yet made finite or clipped (:func:`fallback_controls`).

    Raises
    ------
    ValueError
        If ``fallback`` has neither shape (B, n) nor (n,).
    """
    if fallback is None:
        return None
    B, n = problem.u_nom.shape
    fb = np.asarray(fallback, dtype=np.float64)
    if fb.shape == (n,):
        return np.broadcast_to(fb, (B, n))
    if fb.shape != (B, n):
        raise ValueError(f"fallback: expected shape {(B, n)} or ({n},), got {fb.shape}")
    return fb


def fallback_controls(problem: QPProblem, fallback: np.ndarray | None) -> np.ndarray:
    """The fallback control of every agent, made finite and clipped into its box.

    Parameters
    ----------
    problem : QPProblem
        The batch (``B`` agents, ``n`` variables).
    fallback : np.ndarray, shape (B, n) or (n,), optional
        Caller's fallback; zeros when ``None``.  Non-finite entries become 0.

    Returns
    -------
    np.ndarray, shape (B, n)
        Finite controls.  Non-finite bounds are ignored for the clip; where
        ``lo > hi`` the result is clipped to ``hi``.

    Raises
    ------
    ValueError
        If ``fallback`` has neither shape (B, n) nor (n,).
    """
    fb = checked_fallback(problem, fallback)
    fb = np.zeros(problem.u_nom.shape) if fb is None else np.where(np.isfinite(fb), fb, 0.0)
    lo = np.where(np.isfinite(problem.lo), problem.lo, -np.inf)
    hi = np.where(np.isfinite(problem.hi), problem.hi, np.inf)
    return np.minimum(np.maximum(fb, lo), hi)


def finalize(
    problem: QPProblem,
    u: np.ndarray,
    status: np.ndarray,
    slack: np.ndarray,
    fallback_u: np.ndarray,
) -> QPSolution:
    """Assemble a :class:`~shields.qp.QPSolution` that honours every documented guarantee.

    Parameters
    ----------
    problem : QPProblem
        The batch that was solved.
    u : np.ndarray, shape (B, n)
        Backend controls (ignored where ``status`` is ``FALLBACK``).
    status : np.ndarray, shape (B,)
        Backend statuses.
    slack : np.ndarray, shape (B,)
        Backend slacks (used only where ``status`` is ``RELAXED``).
    fallback_u : np.ndarray, shape (B, n)
        Output of :func:`fallback_controls`.

    Returns
    -------
    QPSolution
        ``u`` clipped into the box; agents with a non-finite ``u`` or slack demoted to
        ``FALLBACK``; ``slack`` zero except for ``RELAXED``; ``active`` per
        :data:`ACTIVE_TOL`, padding rows excluded.

    Notes
    -----
    Agents flagged by :func:`invalid_agents` must already carry ``FALLBACK`` in ``status``
    (the backends never solve them).
    """
    status = np.asarray(status, dtype=np.int8).copy()
    if not status.any() and np.isfinite(u).all():  # common case: every agent optimal
        return all_optimal(problem, u)
    relaxed = status == Status.RELAXED.value
    broken = ~np.isfinite(u).all(axis=1) | (relaxed & ~np.isfinite(slack))
    status[broken & (status != Status.FALLBACK.value)] = Status.FALLBACK
    use_fallback = status == Status.FALLBACK.value
    u_out = np.where(use_fallback[:, None], fallback_u, u)
    u_out = np.where(use_fallback[:, None], u_out, np.clip(u_out, problem.lo, problem.hi))
    slack_out = np.where(status == Status.RELAXED.value, np.maximum(slack, 0.0), 0.0)
    return QPSolution(u=u_out, status=status, slack=slack_out, active=_active(problem, u_out))


def box_solution(problem: QPProblem, fallback: np.ndarray | None) -> QPSolution:
    """The exact solution of a batch with no CBF rows (``m = 0``), whatever the backend: the
    nominal clipped into the box; agents with bad data (:func:`invalid_agents`) get the
    fallback control."""
    bad = invalid_agents(problem)
    if not bad.any():  # common case
        checked_fallback(problem, fallback)  # a badly shaped one is the caller's error
        return all_optimal(problem, problem.u_nom)
    fallback_u = fallback_controls(problem, fallback)
    status = np.where(bad, Status.FALLBACK, Status.OPTIMAL).astype(np.int8)
    u = np.where(bad[:, None], fallback_u, problem.u_nom)
    return finalize(problem, u, status, np.zeros(len(status)), fallback_u)


def all_optimal(problem: QPProblem, u: np.ndarray,
                values: np.ndarray | None = None) -> QPSolution:
    """The solution where every agent is optimal at finite controls u (B, n): u clipped into
    the box (what :func:`finalize` gives then, without its fallback's work). ``values`` (B, m):
    the rows' values ``A u + b`` where u is already the box's point they were taken at."""
    u_box = np.clip(u, problem.lo, problem.hi) if values is None else u
    B = len(u_box)
    return QPSolution(u=u_box, status=np.zeros(B, dtype=np.int8), slack=np.zeros(B),
                      active=_active(problem, u_box, values))


def _active(problem: QPProblem, u: np.ndarray, values: np.ndarray | None = None) -> np.ndarray:
    """(B, m) rows with ``A u + b <= ACTIVE_TOL`` at u (B, n), padding rows excluded
    (``values``: ``A u + b`` when known)."""
    if problem.n_rows == 0:
        return np.zeros((problem.batch_size, 0), dtype=bool)
    if values is None:
        with np.errstate(invalid="ignore", over="ignore"):
            values = np.matmul(problem.A, u[..., None])[..., 0] + problem.b
    padding = problem.b == 0.0
    for i in range(problem.n_vars):  # column by column: much faster than .all(axis=2)
        padding &= problem.A[..., i] == 0.0
    return (values <= ACTIVE_TOL) & ~padding  # NaN compares False


Outcome = str
"""What one solver attempt ended in: ``"solved"``, ``"infeasible"`` or anything else (failed)."""
Attempt = Callable[[bool, Mapping[str, float | int]], tuple[Outcome, np.ndarray | None, float]]
"""``attempt(relaxed, settings) -> (outcome, u, slack)`` for one agent and one settings tier."""


def hard_then_relaxed(n: int, attempt: Attempt) -> AgentResult:
    """The per-agent protocol of the Clarabel and cvxpy backends: the hard problem, then (only
    if it is infeasible) the relaxed one; each tried with every tier of
    :data:`CLARABEL_SETTINGS` until one ends solved or infeasible."""
    for relaxed in (False, True):
        outcome, u, slack = "failed", None, 0.0
        for settings in CLARABEL_SETTINGS:
            outcome, u, slack = attempt(relaxed, settings)
            if outcome in ("solved", "infeasible"):
                break
        if outcome == "solved" and u is not None:
            return AgentResult(Status.RELAXED if relaxed else Status.OPTIMAL, u, slack)
        if relaxed or outcome != "infeasible":
            break
    return AgentResult(Status.FALLBACK, np.zeros(n), 0.0)


def solve_agentwise(
    problem: QPProblem,
    solve_one: AgentSolver,
    *,
    slack_weight: float,
    fallback: np.ndarray | None,
    recoverable: tuple[type[Exception], ...],
) -> QPSolution:
    """Run a per-agent solver over the valid agents of a batch.

    Parameters
    ----------
    problem : QPProblem
        The batch.
    solve_one : AgentSolver
        Solves one agent (hard problem, then the relaxed one if infeasible).
    slack_weight : float
        ``rho`` of the relaxed problem.
    fallback : np.ndarray, shape (B, n) or (n,), optional
        Fallback controls.
    recoverable : tuple of exception types
        Exceptions of ``solve_one`` that mean "this agent failed" and give
        ``FALLBACK`` for it; any other exception propagates.

    Returns
    -------
    QPSolution
    """
    rho = check_slack_weight(slack_weight)
    fallback_u = fallback_controls(problem, fallback)
    B, n = problem.u_nom.shape
    u = np.zeros((B, n))
    status = np.full(B, Status.FALLBACK.value, dtype=np.int8)
    slack = np.zeros(B)
    for k in np.flatnonzero(~invalid_agents(problem)):
        try:
            assert problem.relax is not None
            result = solve_one(problem.u_nom[k], problem.A[k], problem.b[k], problem.lo[k],
                               problem.hi[k], problem.relax[k], rho)
        except recoverable:
            result = AgentResult(Status.FALLBACK, fallback_u[k], 0.0)
        status[k], u[k], slack[k] = result.status, result.u, result.slack
    return finalize(problem, u, status, slack, fallback_u)


def agentwise_backend(solve_one: AgentSolver, recoverable: tuple[type[Exception], ...],
                      name: str) -> Callable[..., QPSolution]:
    """The ``solve(problem, *, slack_weight, fallback)`` of a backend that solves agent by agent
    with ``solve_one`` (:func:`solve_agentwise`; ``recoverable`` as there)."""

    def solve(problem: QPProblem, *, slack_weight: float = DEFAULT_SLACK_WEIGHT,
              fallback: np.ndarray | None = None) -> QPSolution:
        return solve_agentwise(problem, solve_one, slack_weight=slack_weight, fallback=fallback,
                               recoverable=recoverable)

    solve.__doc__ = f"Solve every agent with {name} (see :func:`shields.qp.solve`)."
    return solve
