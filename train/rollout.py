"""Running episodes of any policy through the shield and measuring them.

``run_episode`` is the one evaluation loop of the project: ``aeroground run``, ``compare``,
``stress`` and the training evaluations all use it, and :func:`step_counts` is the one count of a
step (the training telemetry adds it up too); what they measure is :mod:`train.metrics`. It
always goes through :class:`shields.CBFShield` (with ``enabled=False`` for unshielded runs), so
shielded and unshielded numbers come from identical telemetry.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroground_env.collisions import KINDS
from agents.base import Policy
from shields import CBFShield
from shields.qp import Status
from shields.telemetry import FAMILIES, INTERVENED_TOL
from train.metrics import EpisodeMetrics, Trace

__all__ = ["EpisodeMetrics", "StepCounts", "Trace", "run_episode", "step_counts"]

Array = np.ndarray


@dataclass(frozen=True)
class StepCounts:
    """One shield step, counted over the agents that had a QP (``FilterResult.filtered``).

    new_contacts (4,) contact events and contact_steps (4,) agents in contact, by kind of
    :data:`aeroground_env.collisions.KINDS`; agents filtered; intervened those corrected by more
    than ``INTERVENED_TOL``; intervention the summed correction norms (m/s) and
    intervention_max; rows the summed active rows; statuses (3,) QPs by :class:`Status`; age
    the summed data age (steps) and age_max; watchdog agents past the link's max age.
    """

    new_contacts: Array
    contact_steps: Array
    agents: int
    intervened: int
    intervention: float
    intervention_max: float
    rows: float
    statuses: Array
    age: float
    age_max: int
    watchdog: int


def step_counts(env: CBFShield) -> StepCounts:
    """The :class:`StepCounts` of the step ``env`` (a shield, enabled or not) has just taken:
    the one count of a step that :func:`run_episode` and the training telemetry
    (:class:`train.training_env.TeamTelemetry`) both add up."""
    rows, result, step = env.last_rows, env.last_filter, env.unwrapped.last_step
    if rows is None or result is None or step is None:
        raise RuntimeError("step_counts needs a shield that has taken a step")
    f = result.filtered
    inter = result.intervention[f]
    return StepCounts(
        new_contacts=step.new_contacts.astype(np.int64),
        contact_steps=step.contacts.counts.sum(axis=0),
        agents=int(f.sum()),
        intervened=int(np.count_nonzero(inter > INTERVENED_TOL)),
        intervention=float(inter.sum()),
        intervention_max=float(inter.max(initial=0.0)),
        rows=float(rows.uav.n_active.sum() + rows.ugv.n_active.sum()),
        statuses=np.bincount(result.status[f], minlength=3)[:3],
        age=float(result.age[f].sum()),
        age_max=int(result.age[f].max(initial=0)),
        watchdog=int(np.count_nonzero(result.watchdog & f)),
    )


def run_episode(
    env: CBFShield,
    policy: Policy,
    seed: int,
    *,
    keep_trace: bool = False,
    on_step: Callable[[CBFShield], None] | None = None,
    options: dict[str, Any] | None = None,
) -> EpisodeMetrics:
    """Run one episode of ``policy`` through ``env`` (shield enabled or not) and measure it.

    ``on_step(env)`` is called after reset and after every step (e.g. to record frames).
    """
    policy.reset(seed)
    obs, _ = env.reset(seed=seed, options=options)
    tally = _Tally(env, keep_trace)
    if on_step is not None:
        on_step(env)
    while env.agents:
        actions = policy.act(obs)
        t0 = time.perf_counter()
        obs, rewards, _, _, _ = env.step(actions)
        tally.add(time.perf_counter() - t0, float(sum(rewards.values())))
        if on_step is not None:
            on_step(env)
    return tally.metrics(seed)


class _Tally:
    """Running sums of one episode, read off the shield and the env after every step."""

    def __init__(self, env: CBFShield, keep_trace: bool) -> None:
        self.env, self.base, self.keep_trace = env, env.unwrapped, keep_trace
        n = self.n = self.base.config.n_pairs
        self.steps = 0
        self.collisions = np.zeros(len(KINDS), dtype=np.int64)
        self.collision_steps = np.zeros(len(KINDS), dtype=np.int64)
        self.violations = dict.fromkeys(FAMILIES, 0)
        self.min_h = dict.fromkeys(FAMILIES, np.inf)
        self.track_sum, self.track_count = 0.0, 0
        self.inter_sum = self.inter_max = 0.0
        self.intervened = self.filtered = 0
        self.rows_sum, self.rows_max = 0.0, 0
        self.statuses = np.zeros(3, dtype=np.int64)
        self.ever_violated = np.zeros(2 * n, dtype=bool)
        self.h_floor: list[float] = []
        self.age_sum, self.age_max, self.watchdog = 0.0, 0, 0
        self.shield_time = self.env_time = self.total_reward = 0.0
        self.series: dict[str, list] = {k: [] for k in Trace.__dataclass_fields__}

    def add(self, step_seconds: float, reward: float) -> None:
        """Account for the step the env has just taken (``step_seconds`` wall time)."""
        env, n = self.env, self.n
        summary, step, h_agents = env.last_summary, self.base.last_step, env.last_h_min
        assert summary is not None and step is not None and h_agents is not None
        counts = step_counts(env)
        self.steps += 1
        self.total_reward += reward
        shield = summary.watcher_seconds + summary.qp_seconds
        self.shield_time += shield
        self.env_time += step_seconds - shield
        self.collisions += counts.new_contacts
        self.collision_steps += counts.contact_steps
        for fam in FAMILIES:
            self.violations[fam] += summary.violations[fam]
            self.min_h[fam] = min(self.min_h[fam], summary.h_min[fam])
        task = np.ones(2 * n, dtype=bool)
        task[:n] = not self.base.world_state().landing_signal  # UAVs track until the signal
        self.track_sum += float(step.tracking_error[task].sum())
        self.track_count += int(task.sum())
        self.inter_sum += counts.intervention
        self.inter_max = max(self.inter_max, counts.intervention_max)
        self.intervened += counts.intervened
        self.filtered += counts.agents
        self.rows_sum += counts.rows
        self.rows_max = max(self.rows_max, summary.rows_max_uav, summary.rows_max_ugv)
        self.statuses += counts.statuses
        self.ever_violated |= h_agents < 0
        self.h_floor.append(float(h_agents.min()))
        self.age_sum += counts.age
        self.age_max = max(self.age_max, counts.age_max)
        self.watchdog += counts.watchdog
        if self.keep_trace:
            ws = self.base.world_state()
            for key, value in (
                ("t", ws.t), ("h_min", [summary.h_min[fam] for fam in FAMILIES]),
                ("intervention_mean", summary.intervention_mean),
                ("intervention_max", summary.intervention_max),
                ("rows_mean", counts.rows / max(counts.agents, 1)),
                ("rows_max", max(summary.rows_max_uav, summary.rows_max_ugv)),
                ("uav_pos", ws.uav_pos.copy()), ("ugv_pose", ws.ugv_pose.copy()),
                ("landed", ws.landed.copy()),
            ):
                self.series[key].append(value)

    def metrics(self, seed: int) -> EpisodeMetrics:
        """The episode's :class:`EpisodeMetrics`."""
        cfg, n, per_agent = self.base.config, self.n, max(self.filtered, 1)
        selection = self.env.selection
        assert selection is not None
        landing = self.base.landing_times
        radius = {"AA": cfg.s_a, "AGO": cfg.s_ag, "GG": cfg.s_g}
        separation = {fam: float(np.sqrt(max(self.min_h[fam] + r * r, 0.0)))
                      if np.isfinite(self.min_h[fam]) else float("inf")
                      for fam, r in radius.items()}
        trace = (Trace(**{k: np.asarray(v) for k, v in self.series.items()})
                 if self.keep_trace else None)
        return EpisodeMetrics(
            seed=seed,
            n_pairs=n,
            steps=self.steps,
            landed=int(np.isfinite(landing).sum()),
            landing_times=[float(x) for x in landing],
            signal_time=self.base.signal_time,
            tracking_error=self.track_sum / max(self.track_count, 1),
            collisions=dict(zip(KINDS, self.collisions.tolist(), strict=True)),
            collision_steps=dict(zip(KINDS, self.collision_steps.tolist(), strict=True)),
            violations=self.violations,
            min_separation=separation,
            radius=radius,
            min_h={k: float(v) for k, v in self.min_h.items()},
            intervention_mean=self.inter_sum / per_agent,
            intervention_max=self.inter_max,
            intervened_share=self.intervened / per_agent,
            rows_mean=self.rows_sum / per_agent,
            rows_max=self.rows_max,
            full_rows_uav=selection.full_rows_uav,
            full_rows_ugv=selection.full_rows_ugv,
            links_star=selection.links_star,
            links_full=selection.links_full,
            statuses={"optimal": int(self.statuses[Status.OPTIMAL]),
                      "relaxed": int(self.statuses[Status.RELAXED]),
                      "fallback": int(self.statuses[Status.FALLBACK])},
            safety_rate=float(1.0 - self.ever_violated.mean()),
            h_floor=self.h_floor,
            age_mean=self.age_sum / per_agent,
            age_max=self.age_max,
            watchdog_steps=self.watchdog,
            shield_seconds_per_step=self.shield_time / max(self.steps, 1),
            env_seconds_per_step=self.env_time / max(self.steps, 1),
            total_reward=self.total_reward,
            trace=trace,
        )
