"""The Watcher's data types: the row kind codes, the message it sends (:class:`ConstraintData`),
the rows built from it (:class:`RowBlock`, :class:`ConstraintSet`) and what a filter knows of the
coming step (:class:`StepForecast`).

A block's rows are laid out, per agent, as box rows first (:data:`UAV_BOX_ROWS` or
:data:`UGV_BOX_ROWS`), then (UAVs) the landing funnel's :data:`AGC_ROWS` rows, then the rows of
the data slots, padded with zero rows (kind :data:`PAD`) to the most rows any agent of the
block has (at most the capacity).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroground_env.dynamics import UgvPlan
from aeroground_env.rowwise import row_count, row_min

Array = np.ndarray

#: row kind codes (``RowBlock.kind``); 0 is a padding row
PAD, BOX, AGC, AA, AGO, GG = range(6)
KIND_NAMES: tuple[str, ...] = ("pad", "box", "AGC", "AA", "AGO", "GG")
UAV_BOX_ROWS, UGV_BOX_ROWS = 6, 4
AGC_ROWS = 4
"""Rows of a UAV's landing funnel: the sampled-data row and three more that bound its curvature
term piecewise (kinematic UAVs; the quadrotor's second-order row needs one, the rest are
padding)."""
RELAX_UNSHARED, RELAX_FUNNEL = 0.3, 0.05
"""Slack coefficients of the rows against agents that do not avoid this one and of the funnel
(shared rows: 1): when a QP is infeasible, the rows a neighbour can make up for give way first."""


@dataclass(frozen=True)
class ConstraintData:
    """The Watcher's message, one row per agent of ``possible_agents`` (2N), D slots each (D:
    the most slots any agent fills, at most its ``limit``).

    kind (2N, D) int8 barrier kind per slot (PAD where empty); other (2N, D) the other agent's
    index (-1 when empty); point, vel (2N, D, 3) the other agent's point (UAV centre, platform-top
    centre, or UGV offset point with z = 0) and velocity at the snapshot; shared (2N, D) the other
    agent runs a filter of its own; count (2N,) occupied slots, the first ``count`` of each row;
    overflow (2N,) proximal neighbours left out for capacity; limit (2N,) slots each agent may
    use (its capacity left after its own rows); stamp (2N,) the env step each agent's data was
    taken at (agents can hold data of different ages); speed_cap (2N,) m/s, the speed at which
    the rows capacity dropped hold for any command (inf: nothing dropped; the QP's speed box is
    shrunk to it); escape (2N, D, 3) for a shared row, how fast this agent and the other can move
    apart along the row's direction at the snapshot, m/s, and whether the walls pin one of them
    (:func:`shields.split.escape_speeds`; it sets how the pair splits the barrier). On a late
    link the slots after ``count`` may hold a UAV's rows against platforms and UAVs that capacity
    dropped: no QP row is built from them, but the platforms yield to them (the speed caps of
    ``ShieldFilter.platform_caps``).
    """

    kind: Array
    other: Array
    point: Array
    vel: Array
    shared: Array
    count: Array
    overflow: Array
    limit: Array
    stamp: Array
    speed_cap: Array
    escape: Array

    @property
    def slots(self) -> int:
        """D, the slots per agent (the most any agent fills; empty slots are padding)."""
        return self.kind.shape[1]

    def widened(self, slots: int) -> ConstraintData:
        """This data with D padded to ``slots`` empty slots per agent (>= D)."""
        extra = slots - self.slots
        if extra <= 0:
            return self

        def pad(x: Array, fill: float) -> Array:
            return np.pad(x, [(0, 0), (0, extra)] + [(0, 0)] * (x.ndim - 2),
                          constant_values=fill)

        return dataclasses.replace(self, kind=pad(self.kind, PAD), other=pad(self.other, -1),
                                   point=pad(self.point, 0.0), vel=pad(self.vel, 0.0),
                                   shared=pad(self.shared, False), escape=pad(self.escape, 0.0))

    def take(self, rows: Array, source: ConstraintData) -> ConstraintData:
        """This data with the agents ``rows`` replaced by ``source``'s (the narrower of the two
        padded to the other's slots)."""
        width = max(self.slots, source.slots)
        mine, source = self.widened(width), source.widened(width)

        def mix(ours: Array, theirs: Array) -> Array:
            out = ours.copy()
            out[rows] = theirs[rows]
            return out

        return ConstraintData(mix(mine.kind, source.kind), mix(mine.other, source.other),
                              mix(mine.point, source.point), mix(mine.vel, source.vel),
                              mix(mine.shared, source.shared), mix(mine.count, source.count),
                              mix(mine.overflow, source.overflow), mine.limit,
                              mix(mine.stamp, source.stamp), mix(mine.speed_cap, source.speed_cap),
                              mix(mine.escape, source.escape))


@dataclass(frozen=True)
class RowBlock:
    """Constraint rows of the M filtered agents of one kind, padded to C rows each (the most any
    of them has, at most the capacity).

    agents (M,) indices into ``possible_agents``; A (M, C, d), b (M, C) rows of ``A u >= -b``;
    h (M, C) barrier values at the shield's radii, h_true (M, C) at the env's radii (< 0: the
    paper's safe set is violated); kind (M, C) int8 codes (see :data:`KIND_NAMES`); other (M, C)
    the other agent of a row (-1 otherwise); overflow (M,) proximal rows dropped for capacity;
    relax (M, C) each row's coefficient of the relaxed QP's slack (``QPProblem.relax``): shared
    rows 1 (the neighbour takes up what this agent cannot), rows against agents that do not
    avoid this one :data:`RELAX_UNSHARED`, the funnel :data:`RELAX_FUNNEL` (gives way last).
    """

    agents: Array
    A: Array
    b: Array
    h: Array
    h_true: Array
    kind: Array
    other: Array
    overflow: Array
    relax: Array

    @property
    def n_active(self) -> Array:
        """(M,) non-padding rows per agent."""
        return row_count(self.kind != PAD)


class ConstraintSet:
    """Every agent's rows at one instant (env step ``step``), with the data they came from.

    uav covers the flying UAVs (docked ones are not filtered), ugv every UGV. The paper's
    scalability figures: ``full_rows_uav = 2N + 4`` and ``full_rows_ugv = N + 3`` rows per agent
    without pruning; ``links_star = 2N`` links to the Watcher versus ``links_full = 2N (2N - 1)``
    in a fully connected network.

    ``uav`` may be given as a function that builds the block: it is then built on the first
    read of :attr:`uav` (the Watcher's UAV rows at a snapshot serve only its barrier values
    once the filter builds the UAVs' rows on this step's forecast, so they cost nothing until
    an info or a summary reads them). Read-only.
    """

    __slots__ = ("_uav", "_uav_values", "data", "n_pairs", "step", "ugv")

    def __init__(self, uav: RowBlock | Callable[[], RowBlock], ugv: RowBlock,
                 data: ConstraintData, step: int, n_pairs: int) -> None:
        for name, value in (("_uav", uav), ("ugv", ugv), ("data", data), ("step", step),
                            ("n_pairs", n_pairs), ("_uav_values", None)):
            object.__setattr__(self, name, value)

    def with_uav_values(self, values: Callable[[], tuple[Array, Array, Array]]) -> ConstraintSet:
        """This set, able to give the flying UAVs' barrier values without building their block:
        ``values()`` -> (agents (M,), h_min (M,), violations (M,)) (:meth:`uav_values`)."""
        object.__setattr__(self, "_uav_values", values)
        return self

    def uav_values(self) -> tuple[Array, Array, Array]:
        """(agents (M,), h_min (M,) inf without rows, violations (M,)) of the UAV block's rows
        at the env's radii: from the block when it is built, else from the values function."""
        if isinstance(self._uav, RowBlock) or self._uav_values is None:
            block = self.uav
            real = block.kind != PAD
            return (block.agents, row_min(np.where(real, block.h_true, np.inf), initial=np.inf),
                    row_count(real & (block.h_true < 0)))
        return self._uav_values()

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"ConstraintSet is read-only (tried to set {name!r})")

    def __reduce__(self) -> tuple[Any, ...]:
        """Copied, deep-copied and pickled with its UAV block built."""
        return (ConstraintSet, (self.uav, self.ugv, self.data, self.step, self.n_pairs))

    @property
    def uav(self) -> RowBlock:
        if not isinstance(self._uav, RowBlock):
            object.__setattr__(self, "_uav", self._uav())
        return self._uav

    @property
    def full_rows_uav(self) -> int:
        return 2 * self.n_pairs + 4

    @property
    def full_rows_ugv(self) -> int:
        return self.n_pairs + 3

    @property
    def links_star(self) -> int:
        return 2 * self.n_pairs

    @property
    def links_full(self) -> int:
        return 2 * self.n_pairs * (2 * self.n_pairs - 1)


@dataclass(frozen=True)
class StepForecast:
    """What an agent's filter knows of the coming step besides its data (ideal link).

    platform (N, 3) displacement of every UGV's platform-top centre over the step and
    docked (N, 3) of every docked UAV, from the UGVs' filtered commands of this very step
    (UGVs are filtered first: they do not avoid UAVs); nominal (N, 3) the UAVs' nominal
    velocities, m/s (where the funnel's piecewise curvature rows are exact); plan the UGVs'
    step itself (:class:`aeroground_env.dynamics.UgvPlan`: the env reuses it), None when not
    known.
    """

    platform: Array
    docked: Array
    nominal: Array
    plan: UgvPlan | None = None


RADIX_AGENTS = 1 << 16
"""Agent counts up to this sort their rows' owners as ``uint16``, which NumPy's stable sort
orders by radix (:func:`urgency_order`)."""

RADIX_ROWS = 1024
"""Fewer rows than this are ordered by ``np.lexsort`` itself, which is faster there."""


def urgency_order(agent: Array, h: Array, other: Array, n_agents: int) -> Array:
    """``np.lexsort((other, h, agent))``, the same permutation, faster on many rows: rows (P,)
    by owner ``agent`` (integers in [0, n_agents), as :func:`pack` has them), each owner's by
    ``h`` and ties by ``other``. Sorts ``h`` and then the owners (a stable radix sort of
    ``uint16`` s), which is lexsort's order wherever no owner has two rows of equal ``h``; where
    one has (or NaN, or 0 and -0), below :data:`RADIX_ROWS` rows or above :data:`RADIX_AGENTS`
    agents, it is lexsort. -> (P,) indices."""
    if n_agents > RADIX_AGENTS or len(h) < RADIX_ROWS:
        return np.lexsort((other, h, agent))
    order = np.argsort(h)
    order = order[np.argsort(agent.astype(np.uint16).take(order), kind="stable")]
    sorted_h, owner = h.take(order), agent.take(order)
    if np.any((owner[1:] == owner[:-1]) & ~(sorted_h[1:] > sorted_h[:-1])):
        return np.lexsort((other, h, agent))
    return order


def pack(agent: Array, other: Array, kind: Array, shared: Array, point: Array, vel: Array,
          escape: Array, h: Array, limit: Array,
          step: int | Array) -> tuple[ConstraintData, Array]:
    """Candidate rows into per-agent slots, most urgent (lowest ``h``: the speed at which the row
    holds for any command) first (ties: the lower ``other`` first, so that the order the
    candidates come in does not matter), at most ``limit[agent]`` each; also the indices of the
    candidates that capacity dropped."""
    n_agents = len(limit)
    per_agent = np.bincount(agent, minlength=n_agents)
    slots = int(np.minimum(per_agent, limit).max(initial=0))  # the most any agent keeps
    order = urgency_order(agent, h, other, n_agents)
    start = np.cumsum(per_agent) - per_agent
    owner = agent[order]
    rank = np.arange(len(order)) - start[owner]
    kept = rank < limit[owner]
    sel, owner, col = order[kept], owner[kept], rank[kept]
    out = empty_slots(n_agents, slots)
    at = owner * slots + col  # flat (owner, col): one index is the faster scatter
    # a shared row takes half of the pair's barrier; where capacity dropped the neighbour's half,
    # the neighbour's speed cap keeps that half (Watcher._speed_cap)
    for name, value in (("kind", kind.take(sel)), ("other", other.take(sel)),
                        ("shared", shared[sel]), ("point", point.take(sel, axis=0)),
                        ("vel", vel.take(sel, axis=0)), ("escape", escape.take(sel, axis=0))):
        out[name].reshape(-1, *out[name].shape[2:])[at] = value
    count = np.bincount(owner, minlength=n_agents)
    return packed_data(out, count, per_agent, limit, step), order[~kept]


def empty_slots(n_agents: int, slots: int) -> dict[str, Array]:
    """The slot arrays of :class:`ConstraintData` (kind, other, point, vel, shared, escape) for
    ``n_agents`` x ``slots`` empty slots (PAD, -1, zeros), for :func:`pack` to fill."""
    return {"kind": np.zeros((n_agents, slots), dtype=np.int8),
            "other": np.full((n_agents, slots), -1, dtype=np.int64),
            "point": np.zeros((n_agents, slots, 3)), "vel": np.zeros((n_agents, slots, 3)),
            "shared": np.zeros((n_agents, slots), dtype=bool),
            "escape": np.zeros((n_agents, slots, 3))}


def packed_data(slots: dict[str, Array], count: Array, per_agent: Array, limit: Array,
                step: int | Array) -> ConstraintData:
    """The :class:`ConstraintData` of filled :func:`empty_slots`: ``count`` (A,) rows kept of
    each agent's ``per_agent`` (the rest overflow), its ``limit``, taken at ``step``, no speed
    cap yet."""
    n_agents = len(count)
    return ConstraintData(slots["kind"], slots["other"], slots["point"], slots["vel"],
                          slots["shared"], count, per_agent - count, limit,
                          np.full(n_agents, step), np.full(n_agents, np.inf), slots["escape"])


def with_yield_rows(data: ConstraintData, agent: Array, other: Array, kind: Array,
                     shared: Array, point: Array, vel: Array) -> ConstraintData:
    """``data`` with the UAV rows against platforms and UAVs (AGO, AA) that capacity dropped
    written after each agent's ``count`` rows (P candidates: agent, other, kind, shared (P,),
    point, vel (P, 3)): no QP row is built from them, but on a late link the platforms still
    yield to them (``ShieldFilter.platform_caps``; ``docs/shield.md``, section 7). The agent's
    speed cap keeps the row itself, but against a platform that does not yield stop is not
    enough once the data's lower bound has reached 0."""
    keep = (kind == AGO) | (kind == AA)
    if not keep.any():
        return data
    order = np.argsort(agent[keep], kind="stable")
    agent, other, kind = agent[keep][order], other[keep][order], kind[keep][order]
    shared, point, vel = shared[keep][order], point[keep][order], vel[keep][order]
    per_agent = np.bincount(agent, minlength=len(data.count))
    rank = np.arange(len(agent)) - (np.cumsum(per_agent) - per_agent)[agent]
    col = data.count[agent] + rank
    data = data.widened(int(col.max()) + 1)
    out = {name: getattr(data, name).copy() for name in ("kind", "other", "point", "vel",
                                                         "shared")}
    for name, value in (("kind", kind), ("other", other), ("point", point), ("vel", vel),
                        ("shared", shared)):
        out[name][agent, col] = value
    return dataclasses.replace(data, **out)
