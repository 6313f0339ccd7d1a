"""The algorithm of :mod:`shields.qp.fast`, compiled agent by agent with numba (``"compiled"``).

The same screen, the same hard and slack-relaxed face enumeration, the same tolerances
(:data:`~shields.qp.fast.FEAS_TOL`, :data:`~shields.qp.fast.PIVOT_TOL`) and the same visiting
order of rows and faces as the numpy reference, written as loops over one agent at a time and
compiled once (``cache=True``: later processes load the machine code from ``__pycache__``).
The slack-weight check and the fallback controls are :mod:`shields.qp._common`'s. The bad-data
test of ``_common.invalid_agents`` and the result assembly of ``_common.finalize`` are compiled
too (in numpy they would cost more than the kernel); ``tests/shields/test_qp_compiled.py``
holds every field of the result to ``fast``'s.

Layout: one pass over all agents (the checks, ``u = clip(u_nom)``, the row values there, which
are also the active mask); the agents that fail the screen (a few per cent in the shield's
problems) are solved in a second pass.

Differences from ``fast``: none in the mathematics. Rounding differs (loops instead of BLAS
and einsum; about 1e-16 relative, amplified by ill-conditioned faces to about 1e-10 in ``u`` in
the worst random instances), so a decision that sits exactly on a tolerance could go the other
way; and ``fast`` pads agents of merged groups with extra faces (feasible candidates of the
same polytope), so where two candidates are within ``FEAS_TOL`` of each other the two could
pick different ones. The tests hold the two to 1e-9 on ``u`` and to equal statuses and masks.

Failures never give a silent wrong answer: if the kernel cannot be compiled or raises, the call
is answered by ``fast`` with a ``RuntimeWarning`` (after a compilation error the kernel is not
tried again in this process). The kernel uses numpy's floating-point semantics
(``error_model="numpy"``: a division by zero gives ``inf``, as in ``fast``); its indexing was
checked with ``NUMBA_BOUNDSCHECK=1`` on the test suite.

Requires numba (``pip install 'aeroground[speed]'``). Compiling takes about 10 s; numba keeps
the machine code (``cache=True``) and later processes load it in well under a second.
:func:`load_cached` loads it without ever compiling (what the default backend ``"auto"`` asks
before it picks this one, :func:`shields.qp.resolve`); ``python -m shields.qp.compiled`` compiles
it into the cache (what ``"auto"`` starts in the background when the cache is empty).
"""
from __future__ import annotations

import math
import subprocess
import warnings

import numpy as np

from aeroground_env import kernels
from shields.qp import DEFAULT_SLACK_WEIGHT, NEEDS_NUMBA, QPProblem, QPSolution, Status
from shields.qp import fast as _fast
from shields.qp._common import ACTIVE_TOL, check_slack_weight, fallback_controls

try:
    import numba
except ImportError as exc:  # pragma: no cover - exercised by a test that hides numba
    raise ImportError(NEEDS_NUMBA) from exc

__all__ = ["compile_in_background", "load_cached", "solve"]

_ACTIVE_TOL = ACTIVE_TOL
_FEAS_TOL = _fast.FEAS_TOL
_PIVOT_TOL = _fast.PIVOT_TOL
_OPTIMAL, _RELAXED, _FALLBACK = int(Status.OPTIMAL), int(Status.RELAXED), int(Status.FALLBACK)
_PENDING = -1
"""Status of an agent that failed the screen, until the second pass solves it."""
_AT_Q, _NORM, _AT_P, _RELEVANT = range(4)
"""Rows of the per-row buffer ``rows`` (4, m) of an agent that failed the screen: values at
``clip(p)``, norms, values at ``p``, relevant (1.0) or not (0.0)."""
_Y0, _Y, _BEST, _FACE, _W, _LAM, _INV = range(7)
"""Rows of the vector buffer ``vec`` (7, d): seed, best point, best of the current face size,
the face's candidate, and the face's Cholesky work (forward solution, multipliers, 1 / pivots)."""

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
_inline = numba.njit(inline="always", nogil=True, error_model="numpy")
"""Per-agent pieces, inlined by numba (LLVM does not inline across jitted functions)."""

_broken: list[BaseException] = []
"""The compilation error, once the kernel failed to compile (then ``fast`` answers)."""


def solve(
    problem: QPProblem,
    *,
    slack_weight: float = DEFAULT_SLACK_WEIGHT,
    fallback: np.ndarray | None = None,
) -> QPSolution:
    """Solve every agent with the compiled kernel: the arguments and the result of
    :func:`shields.qp.fast.solve` (see :func:`shields.qp.solve`). Where the kernel cannot be
    compiled or raises, ``fast`` answers the call and a ``RuntimeWarning`` says why."""
    rho = check_slack_weight(slack_weight)
    fallback_u = fallback_controls(problem, fallback)
    if _broken:
        why = f"could not be compiled ({_broken[0]!r})"
    else:
        B, m = problem.b.shape
        out = QPSolution(u=np.empty_like(fallback_u), status=np.empty(B, dtype=np.int8),
                         slack=np.empty(B), active=np.empty((B, m), dtype=bool))
        arrays = (problem.u_nom, problem.A, problem.b, problem.lo, problem.hi, problem.relax,
                  fallback_u)
        try:
            _solve_batch(*(np.ascontiguousarray(x, dtype=np.float64) for x in arrays), rho,
                         out.u, out.status, out.slack, out.active)
        except Exception as err:  # a kernel failure must not become a wrong answer
            if isinstance(err, numba.core.errors.NumbaError):
                _broken.append(err)
            why = f"raised {err!r}"
        else:
            return out
    warnings.warn(f"QP backend 'compiled' {why}; this call is solved by 'fast'", RuntimeWarning,
                  stacklevel=3)
    return _fast.solve(problem, slack_weight=rho, fallback=fallback)


def _warm_args() -> tuple:
    """Arguments of :func:`_solve_batch` for a problem of one agent: its only signature (every
    array C-contiguous, as :func:`solve` passes them)."""
    B, m, n = 1, 1, 3
    return (np.zeros((B, n)), np.zeros((B, m, n)), np.zeros((B, m)), -np.ones((B, n)),
            np.ones((B, n)), np.ones((B, m)), np.zeros((B, n)), 1.0, np.empty((B, n)),
            np.empty(B, dtype=np.int8), np.empty(B), np.empty((B, m), dtype=bool))


def load_cached() -> bool:
    """Make the kernel ready from numba's on-disk cache, never compiling it: True when it is
    ready (compiled or loaded in this process before, or loaded now), False when it would have
    to be compiled (no cache, a stale one, a cache numba cannot read, a kernel that failed;
    :func:`aeroground_env.kernels.load_cached`)."""
    return not _broken and kernels.load_cached([(_solve_batch, _warm_args())])


_started: list[subprocess.Popen] = []
"""The background compilation of this process, once started."""


def compile_in_background() -> None:
    """Start, once per process, a detached ``python -m shields.qp.compiled`` that compiles the
    kernel into numba's cache for later processes
    (:func:`aeroground_env.kernels.start_compiling`)."""
    kernels.start_compiling("shields.qp.compiled", _started)


@_jit
def _solve_batch(p, A, b, lo, hi, relax, fallback_u, rho, u, status, slack,
                 active):  # pragma: no cover
    """Every agent: the checks of ``_common.invalid_agents``, ``fast``'s screen, the solve where
    the screen fails, and the output of ``_common.finalize`` (``u`` (B, n), ``status`` (B,),
    ``slack`` (B,), ``active`` (B, m)). The agents that fail the screen are marked ``_PENDING``
    and solved in a second pass (so that this loop stays small)."""
    B, m, n = A.shape
    rows = np.zeros((4, m))
    pending = False
    for k in range(B):
        valid = True
        for i in range(n):
            u[k, i] = _clip(p[k, i], lo[k, i], hi[k, i])
            valid &= (abs(p[k, i]) < np.inf) & (lo[k, i] <= hi[k, i])
            valid &= (abs(lo[k, i]) < np.inf) & (abs(hi[k, i]) < np.inf)
        negative, finite = _rows_at(A, b, k, u, active)
        if not finite:  # a non-finite entry, or an overflow: look at the entries themselves
            valid &= _finite_rows(A, b, k)
        if not valid:
            _finish(A, b, lo, hi, fallback_u, k, _FALLBACK, 0.0, u, status, slack, active)
        elif negative and _screen_tol(p, A, b, lo, hi, k, u, rows) > 0.0:
            status[k] = _PENDING
            pending = True
        else:  # clip(p) is the answer, and active is already its mask
            status[k], slack[k] = _OPTIMAL, 0.0
    if pending:
        _solve_pending(p, A, b, lo, hi, relax, fallback_u, rho, u, status, slack, active)


@_jit
def _solve_pending(p, A, b, lo, hi, relax, fallback_u, rho, u, status, slack,
                   active):  # pragma: no cover
    """The agents marked ``_PENDING``: the hard problem, then (where it is infeasible) the
    relaxed one, then ``_finish``."""
    B, m, n = A.shape
    d = n + 1
    n_rows = m + 2 * n + 1  # CBF rows, box rows, t' >= 0
    G = np.zeros((n_rows, d))
    s = np.zeros(n_rows)  # row values at y = 0
    live = np.zeros(n_rows, dtype=np.bool_)
    order = np.zeros(n_rows, dtype=np.int64)
    rows = np.zeros((4, m))
    vec = np.zeros((7, d))
    mat = np.zeros((2, n_rows, n_rows))  # Gram matrix of the live rows, a face's Cholesky factor
    idx = np.zeros(d, dtype=np.int64)
    for k in range(B):
        if status[k] != _PENDING:
            continue
        tol = _screen_tol(p, A, b, lo, hi, k, u, rows)  # u[k] is still clip(p)
        code, t = _OPTIMAL, 0.0
        if not _solve_hard(p, A, b, lo, hi, k, tol, u, G, s, live, order, rows, vec, mat, idx):
            code, t = _solve_relaxed(p, A, lo, hi, relax, rho, k, tol, u, G, s, live, order,
                                     rows, vec, mat, idx)
        _finish(A, b, lo, hi, fallback_u, k, code, t, u, status, slack, active)


@_inline
def _rows_at(A, b, k, u, active):  # pragma: no cover
    """Row values of agent ``k`` at ``u[k]``: ``active[k, j]`` where ``<= ACTIVE_TOL`` and the
    row is not padding (``A[k, j] == 0`` and ``b[k, j] == 0``); returns (some value < 0, every
    value finite)."""
    _, m, n = A.shape
    negative, finite = False, True
    for j in range(m):
        value = 0.0
        real = b[k, j] != 0.0
        for i in range(n):
            value += A[k, j, i] * u[k, i]
            real |= A[k, j, i] != 0.0
        value += b[k, j]
        negative |= value < 0.0
        finite &= abs(value) < np.inf
        active[k, j] = (value <= _ACTIVE_TOL) & real
    return negative, finite


@_inline
def _finite_rows(A, b, k):  # pragma: no cover
    """Whether every entry of ``A[k]`` and ``b[k]`` is finite."""
    _, m, n = A.shape
    finite = True
    for j in range(m):
        finite &= abs(b[k, j]) < np.inf
        for i in range(n):
            finite &= abs(A[k, j, i]) < np.inf
    return finite


@_inline
def _screen_tol(p, A, b, lo, hi, k, u, rows):  # pragma: no cover
    """``fast``'s screen for an agent with a negative row value at ``u[k] = clip(p)``: 0 where
    every row holds within ``tol`` times its norm, else the agent's ``tol`` (> 0); the row
    values and norms into ``rows``."""
    _, m, n = A.shape
    scale = 1.0
    for i in range(n):
        scale = max(scale, abs(p[k, i]), abs(lo[k, i]), abs(hi[k, i]))
    tol = _FEAS_TOL * scale
    screened = True
    for j in range(m):
        rows[_AT_Q, j] = _dot_batch(A, k, j, u, n) + b[k, j]
        square = 0.0
        for i in range(n):
            square += A[k, j, i] * A[k, j, i]
        rows[_NORM, j] = math.sqrt(square)
        screened &= rows[_AT_Q, j] >= -tol * rows[_NORM, j]
    return 0.0 if screened else tol


@_inline
def _finish(A, b, lo, hi, fallback_u, k, code, t, u, status, slack, active):  # pragma: no cover
    """``_common.finalize`` for agent ``k``: a non-finite ``u`` or slack demotes to FALLBACK
    (the fallback control), ``u`` clipped into the box, the slack kept only where RELAXED,
    ``active`` where a non-padding row has ``A u + b <= ACTIVE_TOL``."""
    n = A.shape[2]
    finite = abs(t) < np.inf or code != _RELAXED
    for i in range(n):
        finite &= abs(u[k, i]) < np.inf
    if code == _FALLBACK or not finite:
        code = _FALLBACK
        for i in range(n):
            u[k, i] = fallback_u[k, i]
    else:
        for i in range(n):
            u[k, i] = _clip(u[k, i], lo[k, i], hi[k, i])
    status[k] = code
    slack[k] = max(t, 0.0) if code == _RELAXED else 0.0
    _rows_at(A, b, k, u, active)


@_inline
def _solve_hard(p, A, b, lo, hi, k, tol, u, G, s, live, order, rows, vec, mat,
                idx):  # pragma: no cover
    """``fast._solve_hard``: True (and ``u[k]`` written) where feasible. Also fills the rows'
    values at ``p`` and relevance for the relaxed problem."""
    _, m, n = A.shape
    hopeless = False
    r = 0
    for j in range(m):
        low = 0.0
        for i in range(n):
            low += min(A[k, j, i] * lo[k, i], A[k, j, i] * hi[k, i])
        rows[_RELEVANT, j] = 1.0 if low + b[k, j] < 0.0 else 0.0
        if rows[_RELEVANT, j] == 0.0:
            continue  # holds on the whole box
        rows[_AT_P, j] = _dot_batch(A, k, j, p, n) + b[k, j]
        norm = rows[_NORM, j]
        for i in range(n):
            G[r, i] = A[k, j, i] / norm if norm > 0.0 else 0.0
        s[r] = rows[_AT_P, j] / norm if norm > 0.0 else -np.inf
        hopeless |= not np.isfinite(s[r])
        r += 1
    if hopeless:
        return False
    r = _box_rows(p, lo, hi, k, n, G, s, r)
    for c in range(n):
        vec[_Y0, c] = 0.0
    if not np.isfinite(_project(G, s, live, order, r, n, tol, vec, mat, idx)):
        return False
    for i in range(n):
        u[k, i] = _clip(p[k, i] + vec[_Y, i], lo[k, i], hi[k, i])
    return True


@_inline
def _solve_relaxed(p, A, lo, hi, relax, rho, k, tol, u, G, s, live, order, rows, vec, mat,
                   idx):  # pragma: no cover
    """``fast._solve_relaxed`` in ``(u, t' = sqrt(rho) t)``: writes ``u[k]``, returns
    (RELAXED, t), or (FALLBACK, 0) where not even the relaxed problem was solved."""
    _, m, n = A.shape
    w = 1.0 / math.sqrt(rho)
    worst = np.inf
    r = 0
    for j in range(m):
        if rows[_RELEVANT, j] == 0.0:
            continue
        worst = min(worst, rows[_AT_Q, j] / relax[k, j])
        c = w * relax[k, j]
        row_norm = math.sqrt(rows[_NORM, j] ** 2 + c * c)
        for i in range(n):
            G[r, i] = A[k, j, i] / row_norm
        G[r, n] = c / row_norm
        s[r] = rows[_AT_P, j] / row_norm
        r += 1
    t0 = max(0.0, -worst)  # feasible: u = clip(p), t = the largest violation there
    r = _box_rows(p, lo, hi, k, n + 1, G, s, r)
    for i in range(n):
        vec[_Y0, i] = _clip(p[k, i], lo[k, i], hi[k, i]) - p[k, i]
    vec[_Y0, n] = t0 / w
    tol = max(tol, 1e-3 * _FEAS_TOL * t0 / w)  # rounding grows with t'
    d2 = _project(G, s, live, order, r, n + 1, tol, vec, mat, idx)
    for i in range(n):
        u[k, i] = _clip(p[k, i] + vec[_Y, i], lo[k, i], hi[k, i])
    if not np.isfinite(d2):
        return _FALLBACK, 0.0
    return _RELAXED, max(vec[_Y, n], 0.0) * w


@_inline
def _box_rows(p, lo, hi, k, d, G, s, r):  # pragma: no cover
    """Append ``u >= lo``, ``u <= hi`` (and ``t' >= 0`` when ``d = n + 1``) after row ``r``,
    in ``fast._with_box_rows``'s order; returns the row count."""
    n = p.shape[1]
    for row in range(r, r + 2 * n + (d - n)):
        for c in range(d):
            G[row, c] = 0.0
    for i in range(n):
        G[r + i, i] = 1.0
        s[r + i] = p[k, i] - lo[k, i]
        G[r + n + i, i] = -1.0
        s[r + n + i] = hi[k, i] - p[k, i]
    if d > n:
        G[r + 2 * n, n] = 1.0
        s[r + 2 * n] = 0.0
    return r + 2 * n + (d - n)


@_jit
def _project(G, s, live, order, r, d, tol, vec, mat, idx):  # pragma: no cover
    """``fast._project``: the minimum-norm ``y`` (into ``vec[_Y]``) with ``G y + s >= -tol``
    over the first ``r`` rows, seeded by ``vec[_Y0]``; returns ``||y||^2``
    (``inf`` where no feasible point was found)."""
    seed_ok = True
    for row in range(r):
        live[row] = True
        seed_ok &= _dot(G, row, vec, _Y0, d) + s[row] >= -tol
    d2 = _dot(vec, _Y0, vec, _Y0, d) if seed_ok else np.inf
    for c in range(d):
        vec[_Y, c] = vec[_Y0, c]
    done = False
    for k in range(1, d + 1):  # face sizes
        bound = math.sqrt(d2) + tol  # rows farther than the best point cannot be active
        n_viol = 0
        for row in range(r):
            live[row] = live[row] and s[row] <= bound
            if live[row] and s[row] < 0.0:
                order[n_viol] = row
                n_viol += 1
        n_live = n_viol
        for row in range(r):
            if live[row] and not s[row] < 0.0:
                order[n_live] = row
                n_live += 1
        if done or n_viol == 0 or n_live < k:
            break
        if k > 1:  # the Gram entries the k-faces use (k = 1: computed by _face)
            for a in range(n_live):
                for c in range(a + 1):
                    if k > 2 or c < n_viol or c == a:
                        mat[0, a, c] = _dot(G, order[a], G, order[c], d)
        best = d2
        for i in range(k):
            idx[i] = i
        while idx[0] < n_viol:  # the k-faces whose first row is violated, lexicographically
            d2_face, certified = _face(G, s, order, n_live, idx, k, d, tol, vec, mat)
            if d2_face < best:
                best = d2_face
                for c in range(d):
                    vec[_BEST, c] = vec[_FACE, c]
            done |= certified
            i = k - 1
            while i >= 0 and idx[i] == n_live - k + i:
                i -= 1
            if i < 0:
                break
            idx[i] += 1
            for j in range(i + 1, k):
                idx[j] = idx[j - 1] + 1
        if best < d2:
            d2 = best
            for c in range(d):
                vec[_Y, c] = vec[_BEST, c]
    return d2


@_inline
def _face(G, s, order, n_live, idx, k, d, tol, vec, mat):  # pragma: no cover
    """``fast._evaluate_faces`` and ``fast._face_multipliers`` for one face (rows
    ``order[idx[:k]]``): the candidate (into ``vec[_FACE]``), its ``||y||^2`` (``inf`` unless
    solvable and feasible on the ``n_live`` live rows) and whether it is a KKT point."""
    if k == 1:
        mat[0, idx[0], idx[0]] = _dot(G, order[idx[0]], G, order[idx[0]], d)
    for j in range(k):  # Cholesky, as fast's unrolled one
        pivot = mat[0, idx[j], idx[j]]
        for q in range(j):
            pivot -= mat[1, j, q] * mat[1, j, q]
        if not pivot > _PIVOT_TOL:  # rows (numerically) dependent: not solvable
            return np.inf, False
        vec[_INV, j] = 1.0 / math.sqrt(pivot)
        for i in range(j + 1, k):
            entry = mat[0, idx[i], idx[j]]
            for q in range(j):
                entry -= mat[1, i, q] * mat[1, j, q]
            mat[1, i, j] = entry * vec[_INV, j]
    for i in range(k):  # forward substitution
        acc = -s[order[idx[i]]]
        for q in range(i):
            acc -= mat[1, i, q] * vec[_W, q]
        vec[_W, i] = acc * vec[_INV, i]
    for i in range(k - 1, -1, -1):  # back substitution
        acc = vec[_W, i]
        for q in range(i + 1, k):
            acc -= mat[1, q, i] * vec[_LAM, q]
        vec[_LAM, i] = acc * vec[_INV, i]
    for c in range(d):
        vec[_FACE, c] = vec[_LAM, 0] * G[order[idx[0]], c]
    for i in range(1, k):
        for c in range(d):
            vec[_FACE, c] += vec[_LAM, i] * G[order[idx[i]], c]
    for pos in range(n_live):
        row = order[pos]
        if not _dot(G, row, vec, _FACE, d) + s[row] >= -tol:
            return np.inf, False
    certified = True
    for i in range(k):
        row = order[idx[i]]
        on_face = abs(_dot(G, row, vec, _FACE, d) + s[row]) <= tol
        certified &= vec[_LAM, i] >= -tol and on_face
    return _dot(vec, _FACE, vec, _FACE, d), certified


@_inline
def _dot(X, i, Z, j, d):  # pragma: no cover
    """``X[i, :d] . Z[j, :d]``, left to right."""
    acc = 0.0
    for c in range(d):
        acc += X[i, c] * Z[j, c]
    return acc


@_inline
def _dot_batch(A, k, j, x, n):  # pragma: no cover
    """``A[k, j] . x[k]``, left to right."""
    acc = 0.0
    for i in range(n):
        acc += A[k, j, i] * x[k, i]
    return acc


@_inline
def _clip(x, lo, hi):  # pragma: no cover
    """``np.clip(x, lo, hi)`` for ``lo <= hi``, NaN kept (numba's ``max`` drops a NaN)."""
    return lo if x < lo else (hi if x > hi else x)


if __name__ == "__main__":  # python -m shields.qp.compiled: compile the kernel into the cache
    _solve_batch(*_warm_args())
