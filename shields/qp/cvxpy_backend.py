"""Reference backend: cached DPP-parametrised cvxpy problems solved by Clarabel.

Two problems are built per shape ``(n, m)`` -- the hard projection QP and the relaxed QP
with one shared slack -- as parametrised (DPP) cvxpy problems, so that cvxpy's
canonicalisation runs once per shape and each agent only sets parameter values and calls
the solver.  Infeasibility of the hard problem is read off the solver status.  This
backend is slow (about a millisecond per agent) and serves as the accuracy reference.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from shields.qp._common import AgentResult, agentwise_backend, hard_then_relaxed

__all__ = ["solve"]

_SOLVED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
_INFEASIBLE = (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)


@dataclass(frozen=True, eq=False)
class _Parametrized:
    """A compiled problem and the handles needed to set its data and read ``u``/``t``."""

    problem: cp.Problem
    u: cp.Variable
    t: cp.Variable | None
    u_nom: cp.Parameter
    A: cp.Parameter
    b: cp.Parameter
    lo: cp.Parameter
    hi: cp.Parameter
    rho: cp.Parameter | None
    relax: cp.Parameter | None


_CACHE: dict[tuple[int, int, bool], _Parametrized] = {}
"""Problem cache keyed by ``(n, m, relaxed)``.  The only module state: cvxpy problems are
expensive to canonicalise, and their parameter values are overwritten before every solve."""


def _build(n: int, m: int, relaxed: bool) -> _Parametrized:
    u = cp.Variable(n, name="u")
    u_nom = cp.Parameter(n, name="u_nom")
    A = cp.Parameter((m, n), name="A")
    b = cp.Parameter(m, name="b")
    lo = cp.Parameter(n, name="lo")
    hi = cp.Parameter(n, name="hi")
    objective = cp.sum_squares(u - u_nom)
    constraints = [u >= lo, u <= hi]
    t = rho = relax = None
    if relaxed:
        t = cp.Variable(name="t", nonneg=True)
        rho = cp.Parameter(name="rho", nonneg=True)
        relax = cp.Parameter(m, name="relax", nonneg=True)
        objective = objective + rho * cp.square(t)
        constraints.append(A @ u + b + relax * t >= 0)
    else:
        constraints.append(A @ u + b >= 0)
    problem = cp.Problem(cp.Minimize(objective), constraints)
    return _Parametrized(problem, u, t, u_nom, A, b, lo, hi, rho, relax)


def _cached(n: int, m: int, relaxed: bool) -> _Parametrized:
    key = (n, m, relaxed)
    if key not in _CACHE:
        _CACHE[key] = _build(n, m, relaxed)
    return _CACHE[key]


def _solve_one(
    u_nom: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    relax: np.ndarray, rho: float,
) -> AgentResult:
    """Hard problem, then the relaxed one if cvxpy reports it infeasible."""
    n = u_nom.shape[0]
    if A.shape[0] == 0:  # cvxpy parameters cannot be empty: use one padding row
        A, b, relax = np.zeros((1, n)), np.zeros(1), np.ones(1)

    def attempt(relaxed: bool, settings: Mapping[str, float | int]) -> tuple[str, Any, float]:
        qp = _cached(n, A.shape[0], relaxed)
        qp.u_nom.value, qp.A.value, qp.b.value = u_nom, A, b
        qp.lo.value, qp.hi.value = lo, hi
        if qp.rho is not None and qp.relax is not None:
            qp.rho.value, qp.relax.value = rho, relax
        with warnings.catch_warnings():  # the status is checked explicitly below
            warnings.filterwarnings("ignore", "Solution may be inaccurate", UserWarning)
            # warm_start=False: a warm start from the previous agent's problem gave wrong
            # answers (FALLBACK where the optimum is the nominal command) that depended on
            # what was solved before
            qp.problem.solve(solver=cp.CLARABEL, warm_start=False, **settings)
        status = qp.problem.status
        if status in _SOLVED:
            return "solved", qp.u.value, 0.0 if qp.t is None else float(qp.t.value)
        return ("infeasible" if status in _INFEASIBLE else "failed"), None, 0.0

    return hard_then_relaxed(n, attempt)


solve = agentwise_backend(_solve_one, recoverable=(cp.error.SolverError, ArithmeticError),
                          name="cvxpy + Clarabel")
