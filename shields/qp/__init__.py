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

``"auto"``
    the default: ``"compiled"`` where numba is installed and its kernel is in numba's cache,
    else ``"fast"`` (:func:`resolve`, decided once per process).
``"fast"``
    exact vectorised active-face enumeration in numpy (see :mod:`.fast`).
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
import importlib.util
import os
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
    "resolve",
    "solve",
]

BACKENDS: tuple[str, ...] = ("auto", "fast", "clarabel", "cvxpy", "compiled")
"""Names accepted by :func:`solve`."""

AUTO_ENV = "AEROGROUND_QP_AUTO"
"""Environment variable that fixes what ``"auto"`` stands for ("fast" or "compiled"), e.g. for
runs that must repeat bit for bit across machines (the two agree to about 1e-10 in u)."""

NEEDS_NUMBA = "backend 'compiled' needs numba: pip install 'aeroground[speed]'"
"""The error of choosing ``"compiled"`` where numba is not installed."""

_BACKEND_MODULES = {
    "fast": "shields.qp.fast",
    "clarabel": "shields.qp.clarabel_backend",
    "cvxpy": "shields.qp.cvxpy_backend",
    "compiled": "shields.qp.compiled",
}


_auto: list[str] = []
"""What "auto" stands for in this process, once decided."""


def resolve(backend: str) -> str:
    """The backend that answers for ``backend``: itself, or for ``"auto"`` the one this process
    decided at its first "auto" (then fixed, so that every shield of a process solves alike):

    - ``$AEROGROUND_QP_AUTO`` when set ("fast" or "compiled");
    - ``"compiled"`` where numba is installed and its kernel loads from numba's cache
      (:func:`shields.qp.compiled.load_cached`: well under a second, never a compilation);
    - else ``"fast"``, and where numba is installed a background process compiles the kernel
      into the cache (:func:`shields.qp.compiled.compile_in_background`), so that later
      processes take ``"compiled"`` and no step ever waits for the compiler.

    The decision is written into ``$AEROGROUND_QP_AUTO``, so that the worker processes a run
    starts afterwards (``--jobs``, SB3's subprocess envs) take the same backend.
    """
    if backend != "auto":
        return backend
    if not _auto:
        _auto.append(_decide_auto())
        os.environ[AUTO_ENV] = _auto[0]  # worker processes started from here solve alike
    return _auto[0]


def _decide_auto() -> str:
    chosen = os.environ.get(AUTO_ENV)
    if chosen is not None:
        if chosen not in ("fast", "compiled"):
            raise ValueError(f"${AUTO_ENV} must be 'fast' or 'compiled', got {chosen!r}")
        if chosen == "compiled" and importlib.util.find_spec("numba") is None:
            raise ValueError(f"${AUTO_ENV}=compiled: {NEEDS_NUMBA}")
        return chosen
    if importlib.util.find_spec("numba") is None:
        return "fast"
    try:  # by name, as solve() loads every backend module (they import this package)
        compiled = importlib.import_module(_BACKEND_MODULES["compiled"])
    except ImportError:  # numba there but broken
        return "fast"
    if compiled.load_cached():
        return "compiled"
    compiled.compile_in_background()
    return "fast"


def solve(
    problem: QPProblem,
    backend: str = "auto",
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
        One of :data:`BACKENDS` (``"auto"``: :func:`resolve`).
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
    if backend not in BACKENDS:
        raise ValueError(f"unknown QP backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    backend = resolve(backend)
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
