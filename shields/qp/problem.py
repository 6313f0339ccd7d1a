"""The data of the shield QPs: :class:`QPProblem` (a batch of projection problems),
:class:`QPSolution` (the filtered controls and per-agent :class:`Status`); see :mod:`shields.qp`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

DEFAULT_SLACK_WEIGHT = 1e4
"""Default weight ``rho`` of the squared slack in the relaxed problem."""


class Status(enum.IntEnum):
    """Per-agent outcome of a shield QP. (The hot paths compare status arrays with
    ``Status.X.value``: numpy converts a plain int 5x faster than the enum member.)"""

    OPTIMAL = 0
    """The hard problem was feasible and solved."""
    RELAXED = 1
    """The hard problem was infeasible; the slack-relaxed problem was solved."""
    FALLBACK = 2
    """Bad data or a backend failure; ``u`` is the clipped fallback control."""


def _as_float_array(name: str, value: object) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"QPProblem.{name}: cannot convert to a float64 array ({exc})") from exc


@dataclass(frozen=True, eq=False)
class QPProblem:
    """Batch of ``B`` projection QPs in ``n`` variables with ``m`` CBF rows each.

    Parameters
    ----------
    u_nom : np.ndarray, shape (B, n)
        Nominal controls to be filtered.
    A : np.ndarray, shape (B, m, n)
        CBF rows (barrier gradients); the constraint is ``A u + b >= 0`` row-wise.
        ``m = 0`` is allowed.
    b : np.ndarray, shape (B, m)
        CBF offsets.  A row with ``A[k, j] == 0`` and ``b[k, j] == 0`` is padding.
    lo, hi : np.ndarray, shape (B, n) or (n,)
        Hard box on ``u``; an ``(n,)`` bound is broadcast to every agent.
    relax : np.ndarray, shape (B, m), optional
        Each row's coefficient (> 0) of the shared slack in the relaxed problem
        ``A u + b + relax * t >= 0``: a row with a small coefficient gives way last (its
        violation costs ``rho (t relax)^2 / relax^2``). Ones by default.

    Raises
    ------
    ValueError
        If an array has the wrong number of dimensions or a shape that does not agree
        with ``u_nom``; the message names the field and both shapes.

    Notes
    -----
    Values are not checked here: non-finite entries and ``lo > hi`` are legal inputs that
    the backends answer with :attr:`Status.FALLBACK` for the affected agent only.
    """

    u_nom: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    relax: np.ndarray | None = None

    def __post_init__(self) -> None:
        u_nom = _as_float_array("u_nom", self.u_nom)
        A = _as_float_array("A", self.A)
        b = _as_float_array("b", self.b)
        lo = _as_float_array("lo", self.lo)
        hi = _as_float_array("hi", self.hi)
        if u_nom.ndim != 2:
            raise ValueError(f"QPProblem.u_nom: expected shape (B, n), got {u_nom.shape}")
        B, n = u_nom.shape
        if n < 1:
            raise ValueError(f"QPProblem.u_nom: need at least one variable, got {u_nom.shape}")
        if A.ndim != 3 or A.shape[0] != B or A.shape[2] != n:
            raise ValueError(
                f"QPProblem.A: expected shape (B, m, n) = ({B}, m, {n}) to match "
                f"u_nom {u_nom.shape}, got {A.shape}"
            )
        m = A.shape[1]
        if b.shape != (B, m):
            raise ValueError(f"QPProblem.b: expected shape (B, m) = {(B, m)}, got {b.shape}")
        bounds = {}
        for name, bound in (("lo", lo), ("hi", hi)):
            if bound.shape == (n,):
                bound = np.broadcast_to(bound, (B, n))
            elif bound.shape != (B, n):
                raise ValueError(
                    f"QPProblem.{name}: expected shape (B, n) = {(B, n)} or (n,) = ({n},) "
                    f"to match u_nom {u_nom.shape}, got {bound.shape}"
                )
            bounds[name] = bound
        object.__setattr__(self, "u_nom", u_nom)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "lo", bounds["lo"])
        object.__setattr__(self, "hi", bounds["hi"])
        relax = np.ones((B, m)) if self.relax is None else _as_float_array("relax", self.relax)
        if relax.shape != (B, m):
            raise ValueError(f"QPProblem.relax: expected shape (B, m) = {(B, m)}, got "
                             f"{relax.shape}")
        # min and max carry a NaN through, and fail both tests then
        if relax.size and not (relax.min() > 0.0 and relax.max() < np.inf):
            raise ValueError("QPProblem.relax: every row's slack coefficient must be finite "
                             "and > 0")
        object.__setattr__(self, "relax", relax)

    def subset(self, idx: np.ndarray | slice) -> QPProblem:
        """The sub-batch of the agents selected by ``idx`` (an index array, mask or slice)."""
        assert self.relax is not None
        return QPProblem(self.u_nom[idx], self.A[idx], self.b[idx], self.lo[idx], self.hi[idx],
                         self.relax[idx])

    @property
    def batch_size(self) -> int:
        """Number of agents ``B``."""
        return self.u_nom.shape[0]

    @property
    def n_vars(self) -> int:
        """Number of control variables ``n`` per agent."""
        return self.u_nom.shape[1]

    @property
    def n_rows(self) -> int:
        """Number of CBF rows ``m`` per agent (padding included)."""
        return self.A.shape[1]


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Result of :func:`solve` for a batch of ``B`` agents.

    Attributes
    ----------
    u : np.ndarray, shape (B, n)
        Filtered controls, float64, always finite and always inside ``[lo, hi]``.
    status : np.ndarray, shape (B,)
        ``int8`` :class:`Status` values.
    slack : np.ndarray, shape (B,)
        Shared CBF slack ``t >= 0``; ``0.0`` unless the status is ``RELAXED``.
    active : np.ndarray, shape (B, m)
        ``True`` where a (non-padding) row is binding or violated at ``u``,
        i.e. ``A u + b <= active_tol``.
    """

    u: np.ndarray
    status: np.ndarray
    slack: np.ndarray
    active: np.ndarray

    @property
    def n_optimal(self) -> int:
        """Number of agents whose hard problem was solved."""
        return int(np.count_nonzero(self.status == Status.OPTIMAL))

    @property
    def n_relaxed(self) -> int:
        """Number of agents that needed the slack-relaxed problem."""
        return int(np.count_nonzero(self.status == Status.RELAXED))

    @property
    def n_fallback(self) -> int:
        """Number of agents that got the fallback control."""
        return int(np.count_nonzero(self.status == Status.FALLBACK))
