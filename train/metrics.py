"""The project's one metrics schema: what an episode measured and the figures every report uses.

:class:`EpisodeMetrics` is one episode as :func:`train.rollout.run_episode` measures it (the raw
counts, one row of ``aeroground run --log``). :data:`FIGURES` names the figures made from it;
:func:`episode_figures` gives one episode's, :func:`summarize` pools many into a
:class:`Summary`. ``aeroground run --json``, the ``compare`` and ``stress`` CSV files, the
training evaluation (:func:`train.ppo_eval.evaluate`) and the TensorBoard scalars all use these
names for these figures (``tests/train/test_metrics.py``). Confidence intervals:
:meth:`Estimate.of`.

Figures (name: what; how :func:`summarize` pools episodes):

| name              | what                                                  | pooled           |
|-------------------|-------------------------------------------------------|------------------|
| landing_rate      | share of UAVs that docked                             | landed / UAVs    |
| time_to_land      | s from the signal to touchdown (landed UAVs)          | over landed UAVs |
| tracking_error    | task tracking error, m (UGVs; UAVs before the signal) | step-weighted    |
| return_per_agent  | summed reward of all agents / 2N                      | episode mean     |
| collisions        | contact events, all kinds                             | sum              |
| violations        | agent-rows with h < 0 after a step (env radii)        | sum              |
| intervention_mean | mean abs(u_safe - u_nominal), m/s                     | step-weighted    |
| intervened_share  | share of filtered agent-steps corrected               | step-weighted    |
| relaxed_rate      | share of QPs that took slack                          | over QPs         |
| fallback_rate     | share of QPs that fell back                           | over QPs         |
| watchdog_rate     | share of QPs past the link's max age                  | over QPs         |
| safety_rate       | share of agents never outside the safe set            | episode mean     |
| age_mean          | mean age of the Watcher's data used, steps            | step-weighted    |
| age_max           | oldest data used, steps                               | max              |
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from scipy import stats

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
class ShieldBreakdown:
    """What the shield saw, of one episode or pooled over many: min_separation per spherical
    family (m; radius: the env's) and min_h per family, the smallest; intervention_max (m/s);
    active rows per filtered agent rows_mean and rows_max; the paper's counts from
    :class:`shields.ConstraintSet`: full_rows_uav = 2N + 4 and full_rows_ugv = N + 3 rows
    without pruning, links_star = 2N links to the Watcher against links_full = 2N (2N - 1);
    the QP statuses (counts)."""

    min_separation: dict[str, float]
    radius: dict[str, float]
    min_h: dict[str, float]
    intervention_max: float
    rows_mean: float
    rows_max: int
    full_rows_uav: int
    full_rows_ugv: int
    links_star: int
    links_full: int
    statuses: dict[str, int]


@dataclass(frozen=True)
class EpisodeMetrics(ShieldBreakdown):
    """What one episode did (the :class:`ShieldBreakdown` and the rest). Counts are over the
    whole episode.

    landed / n_pairs UAVs docked, at landing_times (s after the start; NaN: did not land), the
    signal having come at signal_time;
    tracking_error mean task tracking error, m (UGVs all episode, UAVs before the signal);
    collisions (events: pairs coming into contact, walls: agents) and collision_steps
    (agent-steps in contact) per kind; violations agent-rows with h < 0 after a step, per family;
    the intervention norm's mean (m/s) over filtered agent-steps and the share of them with one;
    safety_rate the share of agents never in violation; h_floor the lowest h over the agents
    after each step; the data's age (mean, max) and the watchdog's agent-steps; the shield's and
    the env's time per step (s); the summed reward of all agents.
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
    intervention_mean: float
    intervened_share: float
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
        times = self.times_after_signal()
        return float(np.mean(times)) if times else float("nan")

    def times_after_signal(self) -> list[float]:
        """Landing times of the UAVs that landed, s after the signal."""
        return [t - self.signal_time for t in self.landing_times if np.isfinite(t)]

    @property
    def qps(self) -> int:
        """QPs solved (filtered agent-steps)."""
        return sum(self.statuses.values())

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly view: the raw fields (no trace, no h_floor) and :func:`episode_figures`
        (NaN as None)."""
        out = {k: v for k, v in self.__dict__.items() if k not in ("trace", "h_floor")}
        out.update(episode_figures(self))
        out["landing_times"] = list(self.landing_times)
        out["signal_time"] = self.signal_time
        return json_ready(out)


@dataclass(frozen=True)
class FigureSpec:
    """One figure of the schema: its name, its label in tables, whether it is a share (shown in
    %), and its value for one episode."""

    name: str
    label: str
    share: bool
    of: Callable[[EpisodeMetrics], float]


def _rate(count: Callable[[EpisodeMetrics], int]) -> Callable[[EpisodeMetrics], float]:
    return lambda m: count(m) / max(m.qps, 1)


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("landing_rate", "landing success", True, lambda m: m.landing_rate),
    FigureSpec("time_to_land", "time to land after the signal, s", False,
               lambda m: m.time_to_land),
    FigureSpec("tracking_error", "task tracking error, m", False, lambda m: m.tracking_error),
    FigureSpec("return_per_agent", "return per agent", False,
               lambda m: m.total_reward / (2 * m.n_pairs)),
    FigureSpec("collisions", "collisions (events)", False,
               lambda m: float(sum(m.collisions.values()))),
    FigureSpec("violations", "safety violations (agent-rows, h < 0)", False,
               lambda m: float(sum(m.violations.values()))),
    FigureSpec("intervention_mean", "intervention mean, m/s", False,
               lambda m: m.intervention_mean),
    FigureSpec("intervened_share", "steps intervened", True, lambda m: m.intervened_share),
    FigureSpec("relaxed_rate", "relaxed QPs", True, _rate(lambda m: m.statuses["relaxed"])),
    FigureSpec("fallback_rate", "fallback QPs", True, _rate(lambda m: m.statuses["fallback"])),
    FigureSpec("watchdog_rate", "watchdog steps", True, _rate(lambda m: m.watchdog_steps)),
    FigureSpec("safety_rate", "agents never in violation", True, lambda m: m.safety_rate),
    FigureSpec("age_mean", "data age mean, steps", False, lambda m: m.age_mean),
    FigureSpec("age_max", "data age max, steps", False, lambda m: float(m.age_max)),
)
"""Every figure of the schema, in report order (the table in this module's docstring)."""
FIGURE_NAMES: tuple[str, ...] = tuple(f.name for f in FIGURES)


def figure(name: str) -> FigureSpec:
    """The :class:`FigureSpec` called ``name`` (a KeyError names the known ones)."""
    for spec in FIGURES:
        if spec.name == name:
            return spec
    raise KeyError(f"no figure {name!r}; the figures are {', '.join(FIGURE_NAMES)}")


def episode_figures(m: EpisodeMetrics) -> dict[str, float]:
    """One episode's value of every figure, by name (NaN where undefined, e.g. no landing)."""
    return {spec.name: float(spec.of(m)) for spec in FIGURES}


@dataclass(frozen=True)
class Summary(ShieldBreakdown):
    """Episodes pooled: every figure of :data:`FIGURES` (pooled as the module docstring says),
    the :class:`ShieldBreakdown` (minima, maxima, step-weighted rows_mean, status totals) and
    the breakdowns behind the figures.

    episodes, n_pairs, steps (all episodes); landed of uavs; landing_times of the landed UAVs (s
    after the start); collisions_by_kind, collision_steps_by_kind, violations_by_family totals;
    shield_ms_per_step, env_ms_per_step (step-weighted).
    """

    episodes: int
    n_pairs: int
    steps: int
    landed: int
    uavs: int
    landing_rate: float
    time_to_land: float
    tracking_error: float
    return_per_agent: float
    collisions: int
    violations: int
    intervention_mean: float
    intervened_share: float
    relaxed_rate: float
    fallback_rate: float
    watchdog_rate: float
    safety_rate: float
    age_mean: float
    age_max: int
    landing_times: list[float]
    collisions_by_kind: dict[str, int]
    collision_steps_by_kind: dict[str, int]
    violations_by_family: dict[str, int]
    shield_ms_per_step: float
    env_ms_per_step: float

    @property
    def collision_free(self) -> bool:
        return self.collisions == 0

    def figures(self) -> dict[str, float]:
        """The pooled value of every figure, by name."""
        return {name: float(getattr(self, name)) for name in FIGURE_NAMES}

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly view (NaN and inf as None)."""
        return json_ready({f.name: getattr(self, f.name) for f in fields(self)})


def summarize(episodes: Sequence[EpisodeMetrics]) -> Summary:
    """Pool episodes (of one setting, the same N) into a :class:`Summary`."""
    if not episodes:
        raise ValueError("no episodes to summarize")
    first = episodes[0]
    steps = sum(m.steps for m in episodes)
    qps = max(sum(m.qps for m in episodes), 1)

    def total(key: str) -> dict[str, int]:
        return {k: int(sum(getattr(m, key)[k] for m in episodes)) for k in getattr(first, key)}

    def weighted(key: str) -> float:
        return float(sum(getattr(m, key) * m.steps for m in episodes) / max(steps, 1))

    after = [t for m in episodes for t in m.times_after_signal()]
    statuses = total("statuses")
    collisions, violations = total("collisions"), total("violations")
    landed = int(sum(m.landed for m in episodes))
    uavs = int(sum(m.n_pairs for m in episodes))
    return Summary(
        episodes=len(episodes), n_pairs=first.n_pairs, steps=steps, landed=landed, uavs=uavs,
        landing_rate=landed / max(uavs, 1),
        time_to_land=float(np.mean(after)) if after else float("nan"),
        tracking_error=weighted("tracking_error"),
        return_per_agent=float(np.mean([figure("return_per_agent").of(m) for m in episodes])),
        collisions=sum(collisions.values()), violations=sum(violations.values()),
        intervention_mean=weighted("intervention_mean"),
        intervened_share=weighted("intervened_share"),
        relaxed_rate=statuses["relaxed"] / qps, fallback_rate=statuses["fallback"] / qps,
        watchdog_rate=sum(m.watchdog_steps for m in episodes) / qps,
        safety_rate=float(np.mean([m.safety_rate for m in episodes])),
        age_mean=weighted("age_mean"), age_max=max(m.age_max for m in episodes),
        landing_times=[t for m in episodes for t in m.landing_times if np.isfinite(t)],
        collisions_by_kind=collisions, collision_steps_by_kind=total("collision_steps"),
        violations_by_family=violations,
        min_separation={k: min(m.min_separation[k] for m in episodes)
                        for k in first.min_separation},
        radius=first.radius,
        min_h={k: min(m.min_h[k] for m in episodes) for k in first.min_h},
        intervention_max=max(m.intervention_max for m in episodes),
        rows_mean=weighted("rows_mean"), rows_max=max(m.rows_max for m in episodes),
        full_rows_uav=first.full_rows_uav, full_rows_ugv=first.full_rows_ugv,
        links_star=first.links_star, links_full=first.links_full, statuses=statuses,
        shield_ms_per_step=1e3 * weighted("shield_seconds_per_step"),
        env_ms_per_step=1e3 * weighted("env_seconds_per_step"),
    )


def shield_scalars(sums: Mapping[str, float], prefix: str = "aeroground") -> dict[str, float]:
    """TensorBoard scalars of the shield over some steps, from the summed
    :class:`train.rollout.StepCounts` fields ``agents``, ``intervened``, ``intervention``,
    ``rows``, ``relaxed`` and ``fallback`` (both training engines log these)."""
    agents = max(float(sums["agents"]), 1.0)
    return {
        f"{prefix}/shield/intervened_share": sums["intervened"] / agents,
        f"{prefix}/shield/intervention_mean": sums["intervention"] / agents,
        f"{prefix}/shield/active_rows_mean": sums["rows"] / agents,
        f"{prefix}/shield/relaxed_rate": sums["relaxed"] / agents,
        f"{prefix}/shield/fallback_rate": sums["fallback"] / agents,
    }


CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 4000


@dataclass(frozen=True)
class Estimate:
    """A figure over episodes: its mean, a 95% confidence interval [low, high] and the number n
    of episodes with a defined value.

    :meth:`of` gives the interval: for ``landing_rate`` the Wilson score interval of the
    landed UAVs among all (``trials``), for every other figure the percentile bootstrap of the
    mean over episodes (``scipy.stats.bootstrap``, a fixed seed); both stay inside the values'
    range, so a rate's never leaves [0, 1]. One episode: no interval (NaN).
    """

    mean: float
    low: float
    high: float
    n: int

    @classmethod
    def of(cls, values: Sequence[float], trials: Sequence[int] | None = None) -> Estimate:
        """``values`` one per episode (NaN: undefined, left out). ``trials``: the episode's
        number of Bernoulli trials (e.g. UAVs) when the values are success rates: a Wilson
        interval on the pooled counts."""
        x = np.asarray(values, dtype=float)
        keep = np.isfinite(x)
        x = x[keep]
        if len(x) == 0:
            return cls(float("nan"), float("nan"), float("nan"), 0)
        if trials is not None:
            n_trials = np.asarray(trials, dtype=float)[keep]
            successes = float(np.round(x @ n_trials))
            low, high = wilson(successes, float(n_trials.sum()))
            return cls(successes / n_trials.sum(), low, high, len(x))
        if len(x) == 1:
            return cls(float(x[0]), float("nan"), float("nan"), 1)
        if np.ptp(x) == 0:
            return cls(float(x[0]), float(x[0]), float(x[0]), len(x))
        res = stats.bootstrap((x,), np.mean, confidence_level=CONFIDENCE, method="percentile",
                              n_resamples=BOOTSTRAP_RESAMPLES, rng=np.random.default_rng(0))
        ci, mean = res.confidence_interval, float(x.mean())
        # the percentile interval of a skewed sample can miss its own mean by a rounding error
        return cls(mean, min(float(ci.low), mean), max(float(ci.high), mean), len(x))

    def text(self, percent: bool = False) -> str:
        """``mean [low, high]`` (3 significant digits; in % for shares)."""
        if self.n == 0:
            return "-"
        scale, unit = (100.0, "%") if percent else (1.0, "")
        mean = f"{scale * self.mean:.3g}{unit}"
        if not np.isfinite(self.low):
            return mean
        return f"{mean} [{scale * self.low:.3g}, {scale * self.high:.3g}]"


def wilson(successes: float, trials: float, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (successes of trials); exactly 0 below
    when there is no success and 1 above when all are (not a rounding error away)."""
    if trials <= 0:
        return float("nan"), float("nan")
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (
        1 + z * z / trials)
    low = 0.0 if successes <= 0 else max(0.0, centre - half)
    high = 1.0 if successes >= trials else min(1.0, centre + half)
    return low, high


def json_ready(value: Any) -> Any:
    """``value`` with NumPy scalars as Python numbers and non-finite floats as None (strict
    JSON), recursively through dicts and lists."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
