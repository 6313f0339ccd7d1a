"""What the shield reports: ``infos[agent]["shield"]``, the env's ``cost`` and ``clipped``
extended, and ``CBFShield.last_summary``. Pure functions of the filter's result and the Watcher's
rows (arrays in ``possible_agents`` order, 2N rows); :mod:`shields.wrapper` calls them.

``infos[agent]["shield"]`` keys (:func:`agent_infos`):

| key          | meaning                                                                  |
|--------------|--------------------------------------------------------------------------|
| n_active     | constraint rows the agent's QP had (box and AGC rows included)           |
| active       | those rows per kind: AA, AGO, AGC, GG, box                               |
| n_full       | rows of the unpruned problem: 2N + 4 (UAV), N + 3 (UGV)                  |
| overflow     | proximal rows dropped because the capacity C was full                     |
| binding      | rows binding at the solution                                             |
| intervention | abs(u_safe - u_nominal), m/s                                                |
| h_min        | smallest barrier value after the step, env radii (< 0: violation; None: no rows) |
| violations   | rows with h < 0 after the step (env radii)                               |
| status       | "optimal", "relaxed" (only the funnel gave way) or "fallback" (a failure) |
| slack        | the largest loosening of a row when relaxed or fallback (0 otherwise)    |
| u_nominal    | the policy's velocity command, m/s                                       |
| u_safe       | the filter's velocity (applied unless ``enabled=False``), m/s            |
| age          | age of the constraint data used, steps (0 on the ideal link)             |
| watchdog     | the data was older than ``link.max_age``: the safe behaviour was filtered |
| speed_cap    | m/s: the speed box shrank to this (capacity dropped rows; UGVs: a UAV near) |

The env's own keys are extended, not replaced (:meth:`ShieldInfos.extend`):

- ``cost`` (Safety-Gymnasium convention) = the env's ``cost`` (its collision count) plus
  ``violations``: > 0 when the agent is in collision or outside the paper's safe set;
- ``clipped`` = the env's flag or the policy's action was clipped to [-1, 1] by the shield. The
  shield clips the policy's actions (``stack_actions``) before filtering and hands the env
  commands already inside [-1, 1], so the env's own flag is always False behind a shield: the
  clip that happened is the policy-side one.

``h_min`` takes the minimum over the agent's rows of every family (m^2 for the spheres, m for the
box and the funnel: its sign is what it tells); ``last_summary.h_min`` has it per family.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroground_env.dynamics import UgvPlan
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


def replace_agents(rows: AgentRows, agents: Array, local: AgentRows) -> AgentRows:
    """``rows`` with the statistics of ``agents`` (K,) replaced by ``local`` (K rows, in
    ``agents`` order): e.g. a batched world's copies that ended, from their last state."""
    fields = {}
    for name in ("n_active", "per_kind", "overflow", "h_min", "violations"):
        value = getattr(rows, name).copy()
        value[agents] = getattr(local, name)
        fields[name] = value
    return AgentRows(**fields)


class AgentRowsCache:
    """:func:`agent_rows` of the last two constraint sets seen (the batched env reads the
    Watcher's set of a step for both that step's infos and its copies' reset infos)."""

    def __init__(self, n_agents: int) -> None:
        self.n_agents = n_agents
        self._cache: list[tuple[ConstraintSet, AgentRows]] = []

    def __call__(self, sel: ConstraintSet) -> AgentRows:
        for cached, rows in self._cache:
            if cached is sel:
                return rows
        rows = agent_rows(sel, self.n_agents)
        self._cache = [*self._cache[-1:], (sel, rows)]
        return rows


class ShieldInfos:
    """The shield's part of one step's infos, per agent on its first read: ``"shield"`` (the
    table above), ``cost`` plus the violations, ``clipped`` or-ed with the policy-side clip
    (an :class:`aeroground_env.infos.AgentInfos` layer, or :meth:`extend` by hand).

    result : the filters' result; before : the set the filters used; after : the Watcher's set
    after the step (its barrier values); policy_clipped : (2N,) bool the policy's actions
    clipped by ``stack_actions`` (None: keep the env's flag, e.g. at reset). rows : the two
    sets' row statistics (``rows_before``, ``rows_after``), computed on the first agent built
    (default: :func:`agent_rows` of ``before`` and ``after``); h_min falls back to the rows used
    when an agent has none after (e.g. just docked). Plain Python values.
    """

    keys = frozenset({"shield", "cost", "clipped"})

    def __init__(self, n_pairs: int, result: FilterResult, before: ConstraintSet,
                 after: ConstraintSet, policy_clipped: Array | None = None,
                 rows: Callable[[], tuple[AgentRows, AgentRows]] | None = None) -> None:
        self.n_pairs, self.result, self.before, self.after = n_pairs, result, before, after
        self.policy_clipped = policy_clipped
        self._rows = rows
        self._columns: tuple[list, ...] | None = None
        self._row_stats: tuple[AgentRows, AgentRows] | None = None

    @property
    def rows_after(self) -> AgentRows:
        """Row statistics of the set after the step (2N,), computed once."""
        return self._stats()[1]

    def _stats(self) -> tuple[AgentRows, AgentRows]:
        if self._row_stats is None:
            n_agents = 2 * self.n_pairs
            self._row_stats = (self._rows() if self._rows is not None else
                               (agent_rows(self.before, n_agents), agent_rows(self.after,
                                                                              n_agents)))
        return self._row_stats

    def _lists(self) -> tuple[list, ...]:
        if self._columns is None:
            n, result, before = self.n_pairs, self.result, self.before
            rows_before, rows_after = self._stats()
            h_min = np.where(np.isfinite(rows_after.h_min), rows_after.h_min, rows_before.h_min)
            clipped = None if self.policy_clipped is None else self.policy_clipped.tolist()
            self._columns = (
                rows_before.n_active.tolist(),
                rows_before.per_kind[:, [k for k, _ in REPORTED_KINDS]].tolist(),
                [before.full_rows_uav] * n + [before.full_rows_ugv] * n,
                rows_before.overflow.tolist(),
                result.binding.tolist(),
                result.intervention.tolist(),
                [h if -np.inf < h < np.inf else None for h in h_min.tolist()],  # None: no rows
                rows_after.violations.tolist(),
                [STATUS_LABELS[k] for k in result.status.tolist()],
                result.slack.tolist(),
                [*result.u_nominal[:n], *result.u_nominal[n:, :2]],  # row views, UGVs 2-D
                [*result.u_safe[:n], *result.u_safe[n:, :2]],
                result.age.tolist(),
                result.watchdog.tolist(),
                [None if c == np.inf else c for c in before.data.speed_cap.tolist()],
                clipped,
            )
        return self._columns

    def report(self, i: int) -> dict[str, Any]:
        """``infos[agent]["shield"]`` of agent row ``i``."""
        (n_active, per_kind, full, overflow, binding, inter, h_min, violations, status, slack,
         u_nom, u_safe, age, watchdog, cap, _) = self._lists()
        aa, ago, agc, gg, box = per_kind[i]
        return {
            "n_active": n_active[i],
            "active": {"AA": aa, "AGO": ago, "AGC": agc, "GG": gg, "box": box},
            "n_full": full[i],
            "overflow": overflow[i],
            "binding": binding[i],
            "intervention": inter[i],
            "h_min": h_min[i],
            "violations": violations[i],
            "status": status[i],
            "slack": slack[i],
            "u_nominal": u_nom[i],
            "u_safe": u_safe[i],
            "age": age[i],
            "watchdog": watchdog[i],
            "speed_cap": cap[i],
        }

    def extend(self, i: int, info: dict[str, Any]) -> None:
        """Extend agent row ``i``'s env info in place (module docstring): ``"shield"`` added,
        the violations added to ``cost``, ``clipped`` or-ed with the policy-side clip."""
        report = self.report(i)
        info["shield"] = report
        info["cost"] = info["cost"] + report["violations"]
        clipped = self._lists()[-1]
        if clipped is not None:
            info["clipped"] = info["clipped"] or clipped[i]


def agent_infos(
    names: Iterable[str], index: Mapping[str, int], n_pairs: int, result: FilterResult,
    before: ConstraintSet, rows_before: AgentRows, rows_after: AgentRows,
) -> dict[str, dict[str, Any]]:
    """``infos[name]["shield"]`` (the table above) for each of ``names``, built now:
    :meth:`ShieldInfos.report` with the row statistics given (``rows_before`` of ``before``,
    ``rows_after`` of the set after the step)."""
    layer = ShieldInfos(n_pairs, result, before, before, rows=lambda: (rows_before, rows_after))
    return {name: layer.report(index[name]) for name in names}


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
        n_relaxed=int(np.count_nonzero(result.status == Status.RELAXED)),
        n_fallback=int(np.count_nonzero(result.status == Status.FALLBACK)),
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
