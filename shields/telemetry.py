"""What the shield reports, as arrays: the filters' :class:`FilterResult`, the step's
:class:`ShieldReport` (the info dicts are built from it, :mod:`shields.infos`) and the
aggregate ``CBFShield.last_summary`` (:class:`ShieldSummary`). Pure functions of the filter's
result and the Watcher's rows (arrays in agent order, 2P rows).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroground_env.dynamics import UgvPlan
from aeroground_env.rowwise import row_count, row_min
from shields.constraints import (
    AA,
    AGC,
    AGO,
    BOX,
    GG,
    KIND_NAMES,
    PAD,
    ConstraintSet,
    RowBlock,
)
from shields.qp import Status

Array = np.ndarray

STATUS_NAMES = {Status.OPTIMAL: "optimal", Status.RELAXED: "relaxed", Status.FALLBACK: "fallback"}
STATUS_LABELS: tuple[str, ...] = tuple(STATUS_NAMES[Status(k)] for k in range(len(Status)))
"""``info["shield"]["status"]`` by status code."""
REPORTED_KINDS: tuple[tuple[int, str], ...] = (
    (AA, "AA"), (AGO, "AGO"), (AGC, "AGC"), (GG, "GG"), (BOX, "box"))
"""(Watcher kind code, label) of every reported barrier family."""
FAMILIES: tuple[str, ...] = tuple(label for _, label in REPORTED_KINDS)
"""The barrier families reported per step (``ShieldSummary.h_min``, ``violations``)."""
INTERVENED_TOL = 1e-6
"""An agent counts as corrected when abs(u_safe - u_nominal) exceeds this, m/s."""


@dataclass(frozen=True)
class FilterResult:
    """What the filters did on one step, in ``possible_agents`` order (2N rows).

    u_nominal, u_safe (2N, 3) m/s (UGV rows use 2 columns); intervention (2N,); status (2N,)
    int8; slack (2N,); binding (2N,) rows binding; filtered (2N,) bool agents that had a QP;
    age (2N,) steps of the data used; watchdog (2N,) bool the safe behaviour replaced the policy;
    loosened (2N,) int the hard rows (pair rows: all but the landing funnel's) the applied command
    does not meet (0 unless the status is "relaxed" or "fallback": a relaxed pair row, which the
    attack campaign counts as a failure); plan the UGVs' step under the applied commands,
    forecast for the UAVs' rows (the env reuses it; None when not known).
    """

    u_nominal: Array
    u_safe: Array
    intervention: Array
    status: Array
    slack: Array
    binding: Array
    filtered: Array
    age: Array
    watchdog: Array
    loosened: Array
    plan: UgvPlan | None = None

    @classmethod
    def idle(cls, n_agents: int) -> FilterResult:
        """No agent filtered (after a reset): zero commands, "optimal", age 0."""
        zeros, no = np.zeros((n_agents, 3)), np.zeros(n_agents, dtype=bool)
        return cls(zeros, zeros, np.zeros(n_agents), np.zeros(n_agents, dtype=np.int8),
                   np.zeros(n_agents), np.zeros(n_agents, dtype=int), no,
                   np.zeros(n_agents, dtype=int), no, np.zeros(n_agents, dtype=int))


@dataclass(frozen=True)
class ShieldSummary:
    """Aggregate of one shield step, for loggers (``CBFShield.last_summary``)."""

    step: int
    n_filtered: int
    n_intervened: int
    intervention_mean: float
    intervention_max: float
    n_relaxed: int
    n_fallback: int
    rows_mean_uav: float
    rows_max_uav: int
    rows_mean_ugv: float
    rows_max_ugv: int
    full_rows_uav: int
    full_rows_ugv: int
    overflow: int
    h_min: dict[str, float]
    violations: dict[str, int]
    age_mean: float
    age_max: int
    n_watchdog: int
    watcher_seconds: float
    qp_seconds: float

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class AgentRows:
    """A constraint set's row statistics scattered to ``possible_agents`` order (2N,):
    n_active, per_kind (2N, len(KIND_NAMES)), overflow, h_min (inf without rows), violations."""

    n_active: Array
    per_kind: Array
    overflow: Array
    h_min: Array
    violations: Array


def agent_rows(sel: ConstraintSet, n_agents: int) -> AgentRows:
    """Row statistics per agent of ``sel`` (agents without rows: zeros, h_min inf)."""
    n_active = np.zeros(n_agents, dtype=int)
    per_kind = np.zeros((n_agents, len(KIND_NAMES)), dtype=int)
    overflow = np.zeros(n_agents, dtype=int)
    h_min = np.full(n_agents, np.inf)
    violations = np.zeros(n_agents, dtype=int)
    for block in (sel.uav, sel.ugv):
        _scatter_block(block, n_active, per_kind, overflow, h_min, violations)
    return AgentRows(n_active, per_kind, overflow, h_min, violations)


def _scatter_block(block: RowBlock, n_active: Array, per_kind: Array, overflow: Array,
                   h_min: Array, violations: Array) -> None:
    """Write one block's statistics into the (2N,) arrays at its agents' rows."""
    rows = block.agents
    if len(rows) == 0:
        return
    real = block.kind != PAD
    n_active[rows] = real.sum(axis=1)
    m, kinds = len(rows), len(KIND_NAMES)
    codes = (np.arange(m)[:, None] * kinds + block.kind).ravel()
    per_kind[rows] = np.bincount(codes, minlength=m * kinds).reshape(m, kinds)
    overflow[rows] = block.overflow
    h_min[rows] = np.where(real, block.h_true, np.inf).min(axis=1)
    violations[rows] = np.count_nonzero(real & (block.h_true < 0), axis=1)


@dataclass(frozen=True)
class AgentValues:
    """A constraint set's barrier values per agent, ``possible_agents`` order (2N,): h_min (inf
    without rows) and violations (rows with h < 0), at the env's radii."""

    h_min: Array
    violations: Array

    def replace(self, agents: Array, local: AgentValues) -> AgentValues:
        """These values with those of ``agents`` (K,) replaced by ``local`` (K rows, in
        ``agents`` order): e.g. a batched world's copies that ended, from their last state."""
        h_min, violations = self.h_min.copy(), self.violations.copy()
        h_min[agents], violations[agents] = local.h_min, local.violations
        return AgentValues(h_min, violations)


def agent_values(sel: ConstraintSet, n_agents: int) -> AgentValues:
    """The barrier values per agent of ``sel`` (agents without rows: h_min inf, 0 violations);
    the UAVs' without building their block where the set can (a fresh selection)."""
    h_min = np.full(n_agents, np.inf)
    violations = np.zeros(n_agents, dtype=int)
    agents, uav_h, uav_v = sel.uav_values()
    h_min[agents], violations[agents] = uav_h, uav_v
    block = sel.ugv
    if len(block.agents):
        real = block.kind != PAD
        h_min[block.agents] = row_min(np.where(real, block.h_true, np.inf), initial=np.inf)
        violations[block.agents] = row_count(real & (block.h_true < 0))
    return AgentValues(h_min, violations)


@dataclass(frozen=True)
class ShieldReport:
    """What the shield reports about one step, as arrays in agent order (2P,): the filters'
    ``result``, the set they used (``before``: its row statistics ``rows_before``) and the
    Watcher's set after the step (``after``: its barrier values ``values_after`` measure the
    step), and ``policy_clipped`` (2P,) bool the policy's actions clipped by
    ``stack_actions`` (None: no policy actions, e.g. at reset). :mod:`shields.infos` builds
    the info dicts from it."""

    result: FilterResult
    before: ConstraintSet
    after: ConstraintSet
    values_after: AgentValues
    policy_clipped: Array | None = None

    @functools.cached_property
    def rows_before(self) -> AgentRows:
        """Row statistics (2P,) of the set the filters used (computed on first use: the "off"
        level needs none)."""
        return agent_rows(self.before, len(self.result.intervention))

    @functools.cached_property
    def n_active_before(self) -> Array:
        """(2P,) the rows each agent's filter had (``rows_before.n_active``, without the rest
        of the statistics: the "summary" level's)."""
        if "rows_before" in self.__dict__:
            return self.rows_before.n_active
        out = np.zeros(len(self.result.intervention), dtype=int)
        for block in (self.before.uav, self.before.ugv):
            out[block.agents] = block.n_active
        return out

    @functools.cached_property
    def h_min(self) -> Array:
        """(2P,) each agent's smallest barrier value after the step, env radii; the rows it used
        when it has none after (e.g. just docked); inf: no rows at all."""
        after = self.values_after.h_min
        missing = ~np.isfinite(after)
        if not missing.any():
            return after
        if "rows_before" in self.__dict__:
            return np.where(missing, self.rows_before.h_min, after)
        out = after.copy()  # only the agents without values after read the rows used
        for block in (self.before.uav, self.before.ugv):
            pick = np.flatnonzero(missing[block.agents])
            if len(pick):
                out[block.agents[pick]] = np.where(block.kind[pick] != PAD,
                                                   block.h_true[pick], np.inf).min(axis=1)
        return out

    @property
    def violations(self) -> Array:
        """(2P,) each agent's rows with h < 0 after the step (env radii)."""
        return self.values_after.violations


def step_summary(
    result: FilterResult, before: ConstraintSet, after: ConstraintSet,
    watcher_seconds: float, qp_seconds: float,
) -> ShieldSummary:
    """The step's aggregate: interventions and statuses over the filtered agents, row counts of
    the set used (``before``), barrier minima and violations per family of the set after the
    step (``after``), and the two timings (s)."""
    filtered = result.filtered
    inter = result.intervention[filtered]
    uav_rows, ugv_rows = before.uav.n_active, before.ugv.n_active
    h_min, violations = {}, {}
    for kind, label in REPORTED_KINDS:
        values = np.concatenate([b.h_true[b.kind == kind] for b in (after.uav, after.ugv)])
        h_min[label] = float(values.min()) if len(values) else float("inf")
        violations[label] = int(np.count_nonzero(values < 0))
    return ShieldSummary(
        step=after.step,
        n_filtered=int(filtered.sum()),
        n_intervened=int(np.count_nonzero(inter > INTERVENED_TOL)),
        intervention_mean=float(inter.mean()) if len(inter) else 0.0,
        intervention_max=float(inter.max(initial=0.0)),
        n_relaxed=int(np.count_nonzero(result.status == Status.RELAXED.value)),
        n_fallback=int(np.count_nonzero(result.status == Status.FALLBACK.value)),
        rows_mean_uav=float(uav_rows.mean()) if len(uav_rows) else 0.0,
        rows_max_uav=int(uav_rows.max(initial=0)),
        rows_mean_ugv=float(ugv_rows.mean()) if len(ugv_rows) else 0.0,
        rows_max_ugv=int(ugv_rows.max(initial=0)),
        full_rows_uav=before.full_rows_uav,
        full_rows_ugv=before.full_rows_ugv,
        overflow=int(before.uav.overflow.sum() + before.ugv.overflow.sum()),
        h_min=h_min,
        violations=violations,
        age_mean=float(result.age[filtered].mean()) if filtered.any() else 0.0,
        age_max=int(result.age[filtered].max(initial=0)),
        n_watchdog=int(np.count_nonzero(result.watchdog & filtered)),
        watcher_seconds=watcher_seconds,
        qp_seconds=qp_seconds,
    )
