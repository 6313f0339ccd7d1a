"""Backend calling Clarabel's own Python API, one solve per agent.

Clarabel solves ``min 1/2 x'Px + q'x  s.t.  Mx + s = c,  s >= 0``.  With ``x = u``
(hard problem) or ``x = (u, t)`` (relaxed problem) the shield QP becomes

* objective ``P = diag(1, ..., 1[, rho])``, ``q = (-u_nom[, 0])``;
* CBF rows ``[-A (, -1)] x + s = b``, the slack row ``[0, -1] x + s = 0`` (relaxed only),
  and the box rows ``[I, 0] x + s = hi`` and ``[-I, 0] x + s = -lo``,

all in one non-negative cone.  The hard problem is infeasible when Clarabel reports
``PrimalInfeasible`` or ``AlmostPrimalInfeasible``.  No state is kept between calls.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from shields.qp._common import AgentResult, agentwise_backend, hard_then_relaxed

__all__ = ["solve"]

_SOLVED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
_INFEASIBLE = (clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.AlmostPrimalInfeasible)


def _settings(values: Mapping[str, float | int]) -> clarabel.DefaultSettings:
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for name, value in values.items():
        setattr(settings, name, value)
    return settings


def _clarabel_data(
    u_nom: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    relax: np.ndarray,
    rho: float | None,
) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray]:
    """Clarabel's ``(P, q, M, c)`` for the hard (``rho is None``) or relaxed problem.

    Parameters
    ----------
    u_nom, lo, hi : np.ndarray, shape (n,)
    A : np.ndarray, shape (m, n)
    b, relax : np.ndarray, shape (m,)
    rho : float or None

    Returns
    -------
    P : scipy.sparse.csc_matrix, shape (N, N)
    q : np.ndarray, shape (N,)
    M : scipy.sparse.csc_matrix, shape (m + 2n [+ 1], N)
    c : np.ndarray, shape (m + 2n [+ 1],)
        ``N = n`` for the hard problem, ``n + 1`` for the relaxed one.
    """
    n = u_nom.shape[0]
    eye = np.eye(n)
    if rho is None:
        P_diag, q = np.ones(n), -u_nom
        M = np.vstack([-A, eye, -eye])
        c = np.concatenate([b, hi, -lo])
    else:
        P_diag, q = np.append(np.ones(n), rho), np.append(-u_nom, 0.0)
        zero = np.zeros((n, 1))
        M = np.vstack(
            [
                np.hstack([-A, -relax[:, None]]),
                np.eye(1, n + 1, n) * -1.0,
                np.hstack([eye, zero]),
                np.hstack([-eye, zero]),
            ]
        )
        c = np.concatenate([b, [0.0], hi, -lo])
    return sp.diags(P_diag, format="csc"), q, sp.csc_matrix(M), c


def _solve_one(
    u_nom: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    relax: np.ndarray, rho: float,
) -> AgentResult:
    """Hard problem, then the relaxed one if Clarabel reports it primal infeasible."""
    n = u_nom.shape[0]

    def attempt(relaxed: bool, settings: Mapping[str, float | int]) -> tuple[str, Any, float]:
        P, q, M, c = _clarabel_data(u_nom, A, b, lo, hi, relax, rho if relaxed else None)
        cones = [clarabel.NonnegativeConeT(M.shape[0])]
        solution = clarabel.DefaultSolver(P, q, M, c, cones, _settings(settings)).solve()
        if solution.status in _SOLVED:
            x = np.asarray(solution.x)
            return "solved", x[:n], float(x[n]) if relaxed else 0.0
        return ("infeasible" if solution.status in _INFEASIBLE else "failed"), None, 0.0

    return hard_then_relaxed(n, attempt)


solve = agentwise_backend(_solve_one, recoverable=(ValueError, ArithmeticError),
                          name="Clarabel directly")
