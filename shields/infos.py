"""The shield's part of the info dicts, at a detail level (``ShieldConfig.infos``), and the
training records. Built from a step's :class:`~shields.telemetry.ShieldReport` (arrays) into
plain dicts of Python values, when the step returns: ``json.dumps``, dm-tree, torch's pytree
and SB3's ``VecMonitor`` read them as any dict.

Every level extends the env's own keys (:mod:`aeroground_env.infos`) the same way:

- ``cost`` (Safety-Gymnasium convention) = the env's ``cost`` (its collision count) plus the
  agent's rows with h < 0 after the step (env radii): > 0 when it is in collision or outside the
  paper's safe set;
- ``clipped`` = the env's flag or the policy's action was clipped to [-1, 1] by the shield (the
  shield hands the env commands already inside [-1, 1], so the env's own flag is always False
  behind a shield: the clip that happened is the policy-side one).

``info["shield"]`` by level (:data:`INFO_LEVELS`):

| level     | ``info["shield"]``                                        | cost at N = 1000      |
|-----------|-----------------------------------------------------------|-----------------------|
| "full"    | the table below                                           | docs/speed.md         |
| "summary" | ``intervention``, ``status``, ``n_active``, ``h_min``     | at most 1 us / agent  |
| "off"     | absent (``cost`` and ``clipped`` still extended)          | the two keys          |
| "none"    | absent, and the env's keys too: each info is ``{}``       | none (batched world)  |

The full table (:func:`shield_tables`):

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
| u_nominal    | the policy's velocity command, m/s (list: 3 UAV, 2 UGV)                  |
| u_safe       | the filter's velocity (applied unless ``enabled=False``), m/s (list)     |
| age          | age of the constraint data used, steps (0 on the ideal link)             |
| watchdog     | data older than ``link.watchdog_age``: the safe behaviour was filtered   |
| speed_cap    | m/s the speed box shrank to (dropped rows; UGVs: a UAV near), or None   |

``h_min`` takes the minimum over the agent's rows of every family (m^2 for the spheres, m for the
box and the funnel: its sign is what it tells); ``last_summary.h_min`` has it per family. For
many agents read the arrays (``CBFShield.last_report``) rather than the dicts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from shields.config import INFO_LEVELS
from shields.qp import Status
from shields.telemetry import INTERVENED_TOL, REPORTED_KINDS, STATUS_LABELS, ShieldReport

__all__ = ["INFO_LEVELS", "TEAM_EPISODE_KEY", "TEAM_KEY", "extend_infos", "shield_tables",
           "team_records"]

Array = np.ndarray

TEAM_KEY = "team"
"""Info key of the training env's per-step team record (one per env copy and step, the same
dict in the info of every agent of the copy): ``collisions`` (4,) new contact events by kind,
``agents`` filtered, ``intervened``, ``intervention`` (m/s summed), ``rows`` (active rows
summed), ``relaxed`` and ``fallback`` QP statuses (:func:`team_records`)."""
TEAM_EPISODE_KEY = "team_episode"
"""Info key of the per-episode team record (on the episode's last step, every agent of the
copy): ``return`` (every agent's rewards summed), ``length`` (steps), ``landed`` UAVs,
``n_pairs`` and ``collisions`` (events)."""


_STATUS_LABELS = np.array(STATUS_LABELS, dtype=object)


def _none_if_inf(values: Array) -> list[float | None]:
    """values (K,) -> Python floats, None where not finite."""
    out = values.tolist()
    for k in np.flatnonzero(~np.isfinite(values)).tolist():  # few: agents without rows
        out[k] = None
    return out


def shield_tables(report: ShieldReport, agents: Array, level: str) -> list[dict[str, Any]]:
    """``info["shield"]`` of each of ``agents`` (K,) (world rows) at ``level`` ("full" or
    "summary"; module docstring), new dicts of Python values."""
    if level == "summary":
        holders: list[dict[str, Any]] = [{} for _ in range(len(agents))]
        _add_summaries(holders, report, agents)
        return [holder["shield"] for holder in holders]
    result, before, rows = report.result, report.before, report.rows_before
    n_active = report.n_active_before[agents].tolist()
    inter = result.intervention[agents].tolist()
    h_min = _none_if_inf(report.h_min[agents])
    status = _STATUS_LABELS[result.status[agents]].tolist()
    n_pairs = len(result.intervention) // 2
    uav = agents < n_pairs
    u_nominal = result.u_nominal[agents].tolist()
    u_safe = result.u_safe[agents].tolist()
    for k in np.flatnonzero(~uav).tolist():  # a UGV's command is 2-D
        u_nominal[k], u_safe[k] = u_nominal[k][:2], u_safe[k][:2]
    columns = zip(
        n_active, rows.per_kind[np.ix_(agents, [k for k, _ in REPORTED_KINDS])].tolist(),
        np.where(uav, before.full_rows_uav, before.full_rows_ugv).tolist(),
        rows.overflow[agents].tolist(), result.binding[agents].tolist(), inter, h_min,
        report.violations[agents].tolist(), status, result.slack[agents].tolist(),
        u_nominal, u_safe, result.age[agents].tolist(), result.watchdog[agents].tolist(),
        _none_if_inf(before.data.speed_cap[agents]), strict=True)
    return [{"n_active": a, "active": {"AA": aa, "AGO": ago, "AGC": agc, "GG": gg, "box": box},
             "n_full": full, "overflow": over, "binding": bind, "intervention": i, "h_min": h,
             "violations": v, "status": s, "slack": sl, "u_nominal": un, "u_safe": us,
             "age": age, "watchdog": w, "speed_cap": cap}
            for (a, (aa, ago, agc, gg, box), full, over, bind, i, h, v, s, sl, un, us, age, w,
                 cap) in columns]


def _add_summaries(infos: Sequence[dict[str, Any]], report: ShieldReport, agents: Array) -> None:
    """``info["shield"]`` at "summary" of each of ``agents`` (K,) into ``infos`` (K dicts)."""
    result = report.result
    for info, i, s, a, h in zip(infos, result.intervention[agents].tolist(),
                                _STATUS_LABELS[result.status[agents]].tolist(),
                                report.n_active_before[agents].tolist(),
                                _none_if_inf(report.h_min[agents]), strict=True):
        info["shield"] = {"intervention": i, "status": s, "n_active": a, "h_min": h}


def extend_infos(infos: Sequence[dict[str, Any]], agents: Sequence[int] | Array,
                 report: ShieldReport, level: str) -> None:
    """Extend the env's info dicts ``infos`` of ``agents`` (K,) (world rows) in place, at
    ``level`` (module docstring): ``"shield"`` added (not at "off"), ``cost`` plus the
    violations, ``clipped`` or-ed with the policy-side clip (only the dicts these change are
    touched); at "none" they are emptied."""
    if level == "none":
        for info in infos:
            info.clear()
        return
    rows = np.asarray(agents, dtype=np.intp)
    if level == "summary":  # the common case, written straight into the dicts
        _add_summaries(infos, report, rows)
    elif level != "off":
        for info, table in zip(infos, shield_tables(report, rows, level), strict=True):
            info["shield"] = table
    violations = report.violations[rows]
    clip = report.policy_clipped
    clipped = np.zeros(len(rows), dtype=bool) if clip is None else clip[rows]
    for k in np.flatnonzero((violations > 0) | clipped).tolist():
        info = infos[k]
        info["cost"] += int(violations[k])
        info["clipped"] = info["clipped"] or bool(clipped[k])


def team_records(report: ShieldReport, copy_of: Array, n_copies: int,
                 new_contacts: Array) -> list[dict[str, Any]]:
    """Every copy's :data:`TEAM_KEY` record (B,) of one step: ``copy_of`` (2P,) the copy of each
    agent, ``new_contacts`` (B, 4) the step's contact events by kind; the counts are over the
    agents that had a QP (``FilterResult.filtered``), the rows those of the set they used."""
    filt, used, b = report.result, report.before, n_copies
    f = filt.filtered
    agents = np.bincount(copy_of[f], minlength=b)
    big = f & (filt.intervention > INTERVENED_TOL)
    inter_n = np.bincount(copy_of[big], minlength=b)
    inter = np.bincount(copy_of[f], weights=filt.intervention[f], minlength=b)
    rows = (np.bincount(copy_of[used.uav.agents], weights=used.uav.n_active, minlength=b)
            + np.bincount(copy_of[used.ugv.agents], weights=used.ugv.n_active, minlength=b))
    relaxed = np.bincount(copy_of[f & (filt.status == Status.RELAXED.value)], minlength=b)
    fallback = np.bincount(copy_of[f & (filt.status == Status.FALLBACK.value)], minlength=b)
    return [{"collisions": new_contacts[c], "agents": int(agents[c]),
             "intervened": int(inter_n[c]), "intervention": float(inter[c]),
             "rows": float(rows[c]), "relaxed": int(relaxed[c]), "fallback": int(fallback[c])}
            for c in range(b)]
