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
    base = env.unwrapped
    cfg = base.config
    n = cfg.n_pairs
    policy.reset(seed)
    obs, _ = env.reset(seed=seed, options=options)
    if on_step is not None:
        on_step(env)
    collisions = np.zeros(len(KINDS), dtype=np.int64)
    collision_steps = np.zeros(len(KINDS), dtype=np.int64)
    violations = dict.fromkeys(FAMILIES, 0)
    min_h = dict.fromkeys(FAMILIES, np.inf)
    track_sum, track_count = 0.0, 0
    inter_sum = inter_max = 0.0
    intervened = filtered = 0
    rows_sum, rows_max = 0.0, 0
    statuses = np.zeros(3, dtype=np.int64)
    ever_violated = np.zeros(2 * n, dtype=bool)
    h_floor: list[float] = []
    age_sum, age_max, watchdog = 0.0, 0, 0
    shield_time = env_time = 0.0
    total_reward = 0.0
    series: dict[str, list] = {k: [] for k in Trace.__dataclass_fields__}
    steps = 0
    while env.agents:
        actions = policy.act(obs)
        t0 = time.perf_counter()
        obs, rewards, _, _, _ = env.step(actions)
        elapsed = time.perf_counter() - t0
        steps += 1
        total_reward += float(sum(rewards.values()))
        summary, result, step = env.last_summary, env.last_filter, base.last_step
        assert summary is not None and result is not None and step is not None
        shield_time += summary.watcher_seconds + summary.qp_seconds
        env_time += elapsed - summary.watcher_seconds - summary.qp_seconds
        collisions += step.new_contacts
        collision_steps += step.contacts.counts.sum(axis=0)
        for fam in FAMILIES:
            violations[fam] += summary.violations[fam]
            min_h[fam] = min(min_h[fam], summary.h_min[fam])
        task = np.ones(2 * n, dtype=bool)
        if base.world_state().landing_signal:
            task[:n] = False
        track_sum += float(step.tracking_error[task].sum())
        track_count += int(task.sum())
        f = result.filtered
        inter = result.intervention[f]
        inter_sum += float(inter.sum())
        inter_max = max(inter_max, float(inter.max(initial=0.0)))
        intervened += int(np.count_nonzero(inter > INTERVENED_TOL))
        filtered += int(f.sum())
        rows_sum += summary.rows_mean_uav * np.count_nonzero(f[:n]) + summary.rows_mean_ugv * n
        rows_max = max(rows_max, summary.rows_max_uav, summary.rows_max_ugv)
        statuses += np.bincount(result.status[f], minlength=3)[:3]
        h_agents = env.last_h_min
        assert h_agents is not None
        ever_violated |= h_agents < 0
        h_floor.append(float(h_agents.min()))
        age_sum += float(result.age[f].sum())
        age_max = max(age_max, int(result.age[f].max(initial=0)))
        watchdog += int(np.count_nonzero(result.watchdog & f))
        if keep_trace:
            ws = base.world_state()
            series["t"].append(ws.t)
            series["h_min"].append([summary.h_min[fam] for fam in FAMILIES])
            series["intervention_mean"].append(summary.intervention_mean)
            series["intervention_max"].append(summary.intervention_max)
            n_f = max(int(f.sum()), 1)
            series["rows_mean"].append(
                (summary.rows_mean_uav * np.count_nonzero(f[:n]) + summary.rows_mean_ugv * n) / n_f)
            series["rows_max"].append(max(summary.rows_max_uav, summary.rows_max_ugv))
            series["uav_pos"].append(ws.uav_pos.copy())
            series["ugv_pose"].append(ws.ugv_pose.copy())
            series["landed"].append(ws.landed.copy())
        if on_step is not None:
            on_step(env)
    landing = base.landing_times
    radius = {"AA": cfg.s_a, "AGO": cfg.s_ag, "GG": cfg.s_g}
    separation = {fam: float(np.sqrt(max(min_h[fam] + r * r, 0.0))) if np.isfinite(min_h[fam])
                  else float("inf") for fam, r in radius.items()}
    trace = Trace(**{k: np.asarray(v) for k, v in series.items()}) if keep_trace else None
    return EpisodeMetrics(
        seed=seed,
        n_pairs=n,
        steps=steps,
        landed=int(np.isfinite(landing).sum()),
        landing_times=[float(x) for x in landing],
        signal_time=base.signal_time,
        tracking_error=track_sum / max(track_count, 1),
        collisions=dict(zip(KINDS, collisions.tolist(), strict=True)),
        collision_steps=dict(zip(KINDS, collision_steps.tolist(), strict=True)),
        violations=violations,
        min_separation=separation,
        radius=radius,
        min_h={k: float(v) for k, v in min_h.items()},
        intervention_mean=inter_sum / max(filtered, 1),
        intervention_max=inter_max,
        intervened_share=intervened / max(filtered, 1),
        rows_mean=rows_sum / max(filtered, 1),
        rows_max=rows_max,
        full_rows_uav=2 * n + 4,
        full_rows_ugv=n + 3,
        statuses={"optimal": int(statuses[Status.OPTIMAL]),
                  "relaxed": int(statuses[Status.RELAXED]),
                  "fallback": int(statuses[Status.FALLBACK])},
        safety_rate=float(1.0 - ever_violated.mean()),
        h_floor=h_floor,
        age_mean=age_sum / max(filtered, 1),
        age_max=age_max,
        watchdog_steps=watchdog,
        shield_seconds_per_step=shield_time / max(steps, 1),
        env_seconds_per_step=env_time / max(steps, 1),
        total_reward=total_reward,
        trace=trace,
    )
