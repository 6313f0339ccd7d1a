"""Running episodes of any policy through the shield and measuring them.

``run_episode`` is the one evaluation loop of the project: ``aeroground run``, ``compare`` and the
training evaluations all use it. It always goes through :class:`shields.CBFShield` (with
``enabled=False`` for unshielded runs), so shielded and unshielded numbers come from identical
telemetry.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aeroground_env.collisions import KINDS
from agents.base import Policy
from shields import CBFShield
from shields.qp import Status
from shields.wrapper import FAMILIES, INTERVENED_TOL

Array = np.ndarray


@dataclass(frozen=True)
class Trace:
    """Per-step series of one episode (T steps): t (T,); h_min (T, 5) per family of FAMILIES
    (env radii, inf when no row); intervention_mean, intervention_max (T,); rows_mean,
    rows_max (T,) active rows per filtered agent; uav_pos (T, N, 3); ugv_pose (T, N, 3);
    landed (T, N)."""

    t: Array
    h_min: Array
    intervention_mean: Array
    intervention_max: Array
    rows_mean: Array
    rows_max: Array
    uav_pos: Array
    ugv_pose: Array
    landed: Array


@dataclass(frozen=True)
class EpisodeMetrics:
    """What one episode did. Counts are over the whole episode.

    landed / n_pairs UAVs docked, at landing_times (s after the start; NaN: did not land), the
    signal having come at signal_time;
    tracking_error mean task tracking error, m (UGVs all episode, UAVs before the signal);
    collisions (events: pairs coming into contact, walls: agents) and collision_steps
    (agent-steps in contact) per kind; violations agent-rows with h < 0 after a step, per family;
    min_separation per spherical family (m, vs the env's radius) and min_h per family; the
    intervention norm (m/s) mean and max over agent-steps and the share of agent-steps with one;
    rows per filtered agent (mean, max) vs the full 2N + 4 (UAV) / N + 3 (UGV); QP statuses;
    the shield's time per step (s); the summed reward of all agents.
    """

    seed: int
    n_pairs: int
    steps: int
    landed: int
    landing_times: list[float]
    signal_time: float
    tracking_error: float
    collisions: dict[str, int]
    collision_steps: dict[str, int]
    violations: dict[str, int]
    min_separation: dict[str, float]
    radius: dict[str, float]
    min_h: dict[str, float]
    intervention_mean: float
    intervention_max: float
    intervened_share: float
    rows_mean: float
    rows_max: int
    full_rows_uav: int
    full_rows_ugv: int
    statuses: dict[str, int]
    safety_rate: float
    h_floor: list[float]
    age_mean: float
    age_max: int
    watchdog_steps: int
    shield_seconds_per_step: float
    env_seconds_per_step: float
    total_reward: float
    trace: Trace | None = field(default=None, repr=False)

    @property
    def landing_rate(self) -> float:
        return self.landed / self.n_pairs

    @property
    def time_to_land(self) -> float:
        """Mean landing time of the UAVs that landed, s after the signal (NaN if none)."""
        times = [t - self.signal_time for t in self.landing_times if np.isfinite(t)]
        return float(np.mean(times)) if times else float("nan")

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly view (no trace; NaN as None)."""
        out = {k: v for k, v in self.__dict__.items() if k not in ("trace", "h_floor")}
        out["landing_times"] = [None if not np.isfinite(t) else t for t in self.landing_times]
        out["landing_rate"] = self.landing_rate
        out["time_to_land"] = None if np.isnan(self.time_to_land) else self.time_to_land
        out["signal_time"] = None if np.isnan(self.signal_time) else self.signal_time
        for key in ("min_separation", "min_h"):
            out[key] = {k: (None if not np.isfinite(v) else v) for k, v in out[key].items()}
        return out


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
        summary, result, step = env.last_summary, env.last_filter, self.base.last_step
        h_agents = env.last_h_min
        assert summary and result is not None and step is not None and h_agents is not None
        self.steps += 1
        self.total_reward += reward
        shield = summary.watcher_seconds + summary.qp_seconds
        self.shield_time += shield
        self.env_time += step_seconds - shield
        self.collisions += step.new_contacts
        self.collision_steps += step.contacts.counts.sum(axis=0)
        for fam in FAMILIES:
            self.violations[fam] += summary.violations[fam]
            self.min_h[fam] = min(self.min_h[fam], summary.h_min[fam])
        task = np.ones(2 * n, dtype=bool)
        task[:n] = not self.base.world_state().landing_signal  # UAVs track until the signal
        self.track_sum += float(step.tracking_error[task].sum())
        self.track_count += int(task.sum())
        f = result.filtered
        inter = result.intervention[f]
        self.inter_sum += float(inter.sum())
        self.inter_max = max(self.inter_max, float(inter.max(initial=0.0)))
        self.intervened += int(np.count_nonzero(inter > INTERVENED_TOL))
        self.filtered += int(f.sum())
        rows = summary.rows_mean_uav * np.count_nonzero(f[:n]) + summary.rows_mean_ugv * n
        self.rows_sum += rows
        self.rows_max = max(self.rows_max, summary.rows_max_uav, summary.rows_max_ugv)
        self.statuses += np.bincount(result.status[f], minlength=3)[:3]
        self.ever_violated |= h_agents < 0
        self.h_floor.append(float(h_agents.min()))
        self.age_sum += float(result.age[f].sum())
        self.age_max = max(self.age_max, int(result.age[f].max(initial=0)))
        self.watchdog += int(np.count_nonzero(result.watchdog & f))
        if self.keep_trace:
            ws = self.base.world_state()
            for key, value in (
                ("t", ws.t), ("h_min", [summary.h_min[fam] for fam in FAMILIES]),
                ("intervention_mean", summary.intervention_mean),
                ("intervention_max", summary.intervention_max),
                ("rows_mean", rows / max(int(f.sum()), 1)),
                ("rows_max", max(summary.rows_max_uav, summary.rows_max_ugv)),
                ("uav_pos", ws.uav_pos.copy()), ("ugv_pose", ws.ugv_pose.copy()),
                ("landed", ws.landed.copy()),
            ):
                self.series[key].append(value)

    def metrics(self, seed: int) -> EpisodeMetrics:
        """The episode's :class:`EpisodeMetrics`."""
        cfg, n, per_agent = self.base.config, self.n, max(self.filtered, 1)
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
            full_rows_uav=2 * n + 4,
            full_rows_ugv=n + 3,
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
