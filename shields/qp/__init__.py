"""Batched projection QPs for the CBF safety shield.

Every agent ``k`` of a batch solves its own small projection problem

.. math::

    u^*_k = \\arg\\min_u \\|u - u^{nom}_k\\|^2
    \\quad \\text{s.t.} \\quad A_k u + b_k \\ge 0, \\quad lo_k \\le u \\le hi_k,

where the rows of ``A_k`` are barrier gradients and ``b_k`` is the class-K term plus
``dh/dt``.  All-zero rows with ``b = 0`` are padding.  The box is hard.  When the hard
problem is infeasible the CBF rows share one slack ``t >= 0``, each row ``j`` with its own
coefficient ``c_j > 0`` (``QPProblem.relax``, 1 by default: a small one gives way last),

.. math::

    \\min_{u, t} \\|u - u^{nom}\\|^2 + \\rho t^2
    \\quad \\text{s.t.} \\quad A u + b + c t \\ge 0, \\quad t \\ge 0, \\quad lo \\le u \\le hi,

and the agent is reported as :attr:`Status.RELAXED`.  Non-finite data, ``lo > hi`` or a
backend failure give :attr:`Status.FALLBACK` with the caller's fallback control clipped
into the box.  A :class:`QPSolution` never contains NaN.

Backends (one module each, same signature ``solve(problem, *, slack_weight, fallback)``):

``"fast"``
    exact vectorised active-face enumeration in numpy (default; see :mod:`.fast`).
``"clarabel"``
    Clarabel's own Python API, one solve per agent (see :mod:`.clarabel_backend`).
``"cvxpy"``
    cached DPP-parametrised cvxpy problems solved by Clarabel; the reference
    (see :mod:`.cvxpy_backend`).
``"compiled"``
    the algorithm of ``"fast"`` compiled agent by agent with numba, the optional extra
    ``aeroground[speed]`` (see :mod:`.compiled`); ``fast`` is the reference it is tested against.

Backend modules are imported lazily so that ``import shields.qp`` does not pull in cvxpy.
"""

from __future__ import annotations

import importlib
import warnings

import numpy as np

from shields.qp import _common
from shields.qp.problem import DEFAULT_SLACK_WEIGHT, QPProblem, QPSolution, Status

__all__ = [
    "BACKENDS",
    "DEFAULT_SLACK_WEIGHT",
    "NEEDS_NUMBA",
    "QPProblem",
    "QPSolution",
    "Status",
    "solve",
]

BACKENDS: tuple[str, ...] = ("fast", "clarabel", "cvxpy", "compiled")
"""Names accepted by :func:`solve`."""

NEEDS_NUMBA = "backend 'compiled' needs numba: pip install 'aeroground[speed]'"
"""The error of choosing ``"compiled"`` where numba is not installed."""

_BACKEND_MODULES = {
    "fast": "shields.qp.fast",
    "clarabel": "shields.qp.clarabel_backend",
    "cvxpy": "shields.qp.cvxpy_backend",
    "compiled": "shields.qp.compiled",
}


def solve(
    problem: QPProblem,
    backend: str = "fast",
    *,
    slack_weight: float = DEFAULT_SLACK_WEIGHT,
    fallback: np.ndarray | None = None,
) -> QPSolution:
    """Solve a batch of shield QPs with the chosen backend.

    Parameters
    ----------
    problem : QPProblem
        The batch, ``B`` agents with ``n`` variables and ``m`` rows.
    backend : str
        One of :data:`BACKENDS`.
    slack_weight : float
        Weight ``rho > 0`` of ``t**2`` in the relaxed problem.
    fallback : np.ndarray, shape (B, n) or (n,), optional
        Control used (clipped into the box) for agents with status ``FALLBACK``;
        zeros when omitted.

    Returns
    -------
    QPSolution
        One entry per agent; failures are reported in ``status``, never raised: if the
        backend itself raises (a solver bug or crash), every agent of the batch gets
        :attr:`Status.FALLBACK` and a ``RuntimeWarning`` names the error.

    Raises
    ------
    ValueError
        For an unknown backend, a non-positive or non-finite ``slack_weight`` or a
        ``fallback`` of the wrong shape.
    ImportError
        For ``"compiled"`` without numba (:data:`NEEDS_NUMBA`).
    """
    if backend not in _BACKEND_MODULES:
        raise ValueError(f"unknown QP backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    if problem.n_rows == 0:  # a box projection: the same exact answer for every backend
        _common.check_slack_weight(slack_weight)
        return _common.box_solution(problem, fallback)
    module = importlib.import_module(_BACKEND_MODULES[backend])
    try:
        return module.solve(problem, slack_weight=slack_weight, fallback=fallback)
    except Exception as err:  # a solver failure must not take the filter down
        _common.check_slack_weight(slack_weight)  # ... but bad arguments are the caller's
        fallback_u = _common.fallback_controls(problem, fallback)
        warnings.warn(f"QP backend {backend!r} raised {err!r}; {problem.batch_size} agents get "
                      f"the fallback control", RuntimeWarning, stacklevel=2)
        B = problem.batch_size
        return _common.finalize(problem, fallback_u, np.full(B, Status.FALLBACK, np.int8),
                                np.zeros(B), fallback_u)
