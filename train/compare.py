"""``aeroground compare``: policies side by side, each with and without the shield, under the
identical ``ShieldConfig`` and on the same seeds; every figure with a 95% confidence interval
(Student t over episodes). Writes CSV, Markdown and a plot, all computed from
``compare_episodes.csv``, one row per episode appended as it completes (``--resume`` runs only
the missing ones; ``--engine ray`` spreads them over a Ray cluster)."""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

import aeroground_env
from aeroground_env.config import EnvConfig
from agents.base import Policy
from agents.registry import make_policy
from shields import CBFShield, ShieldConfig
from train.campaign import EpisodeLog, Schema, run_missing
from train.rollout import EpisodeMetrics, run_episode

#: (column, label, how one episode gives it)
METRICS: tuple[tuple[str, str], ...] = (
    ("landing_rate", "landing success"),
    ("time_to_land", "time to land after the signal, s"),
    ("tracking_error", "task tracking error, m"),
    ("return_per_agent", "return per agent"),
    ("collisions", "collisions (events)"),
    ("violations", "safety violations (agent-rows, h < 0)"),
    ("intervention_mean", "intervention mean, m/s"),
    ("intervened_share", "steps intervened"),
    ("relaxed_rate", "relaxed QPs"),
    ("fallback_rate", "fallback QPs"),
)


def episode_values(m: EpisodeMetrics) -> dict[str, float]:
    """One episode's figure for every metric (NaN where undefined, e.g. no landing)."""
    qps = max(sum(m.statuses.values()), 1)
    return {
        "landing_rate": m.landing_rate,
        "time_to_land": m.time_to_land,
        "tracking_error": m.tracking_error,
        "return_per_agent": m.total_reward / (2 * m.n_pairs),
        "collisions": float(sum(m.collisions.values())),
        "violations": float(sum(m.violations.values())),
        "intervention_mean": m.intervention_mean,
        "intervened_share": m.intervened_share,
        "relaxed_rate": m.statuses["relaxed"] / qps,
        "fallback_rate": m.statuses["fallback"] / qps,
    }


@dataclass(frozen=True)
class Estimate:
    """Mean over episodes and the half width of its 95% confidence interval (n episodes with a
    defined value)."""

    mean: float
    half_width: float
    n: int

    @classmethod
    def of(cls, values: Sequence[float]) -> Estimate:
        x = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
        if len(x) == 0:
            return cls(float("nan"), float("nan"), 0)
        if len(x) == 1:
            return cls(float(x[0]), float("nan"), 1)
        half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
        return cls(float(x.mean()), float(half), len(x))

    def text(self, percent: bool = False) -> str:
        if self.n == 0:
            return "-"
        scale, unit = (100.0, "%") if percent else (1.0, "")
        if not np.isfinite(self.half_width):
            return f"{scale * self.mean:.3g}{unit}"
        return f"{scale * self.mean:.3g} ± {scale * self.half_width:.2g}{unit}"


@dataclass(frozen=True)
class CompareRow:
    """One policy under one shield setting: an Estimate per metric."""

    policy: str
    shield: bool
    episodes: int
    estimates: dict[str, Estimate]


EPISODES_FILE = "compare_episodes.csv"
"""One row per finished episode, written as it completes; the tables are computed from it."""
EPISODE_SCHEMA = Schema(
    key=(("policy", "str"), ("shield", "bool"), ("seed", "int")),
    fixed=(("n_pairs", "int"), ("uav_model", "str"), ("landing_time", "float"),
           ("max_cycles", "int"), ("settings", "str")),
    values=tuple((key, "float") for key, _ in METRICS),
)
"""The columns of ``compare_episodes.csv``: the episode, the settings (``settings``: a digest of
the whole EnvConfig and ShieldConfig) and every metric of :func:`episode_values`."""


def compare(
    env_config: EnvConfig, shield_config: ShieldConfig, policies: Sequence[str],
    shields: Sequence[bool], episodes: int, seed: int = 0, *,
    episodes_file: str | Path | None = None, resume: bool = False, engine: str = "process",
    jobs: int = 1,
) -> list[CompareRow]:
    """Every policy x shield setting over the same seeds ``seed .. seed + episodes - 1``.

    ``episodes_file``: the CSV that gets one row per finished episode (None: kept in memory);
    ``resume``: keep its rows and run only the missing episodes; ``engine`` and ``jobs``: where
    they run (:func:`train.campaign.run_tasks`; the same results everywhere, each episode being
    seeded by its own seed). SIGINT / SIGTERM stop it cleanly, the finished episodes saved.
    """
    keys = {(spec, on, seed + k): None for spec in policies for on in shields
            for k in range(episodes)}
    tasks = {key: (*key, seed, env_config, shield_config) for key in keys}
    digest = hashlib.sha256(repr((env_config, dataclasses.replace(shield_config, enabled=True)))
                            .encode()).hexdigest()[:16]
    fixed = {"n_pairs": env_config.n_pairs, "uav_model": env_config.uav_model,
             "landing_time": env_config.landing_time, "max_cycles": env_config.max_cycles,
             "settings": digest}
    with EpisodeLog(episodes_file, EPISODE_SCHEMA, fixed, resume) as log:
        run_missing(_episode, tasks, log, command="aeroground compare", engine=engine, jobs=jobs)
        values = log.rows(keys)
    rows = []
    for s, (spec, on) in enumerate((spec, on) for spec in policies for on in shields):
        setting = values[s * episodes:(s + 1) * episodes]
        estimates = {key: Estimate.of([v[key] for v in setting]) for key, _ in METRICS}
        rows.append(CompareRow(spec, on, episodes, estimates))
    return rows


def _episode(task: tuple[Any, ...]) -> dict[str, Any]:
    """One episode ``(policy, shield on, seed)`` (runs in a worker)."""
    spec, on, seed, first_seed, env_config, shield_config = task
    env, policy = _setting(spec, on, first_seed, env_config, shield_config)
    return {"policy": spec, "shield": on, "seed": seed,
            **episode_values(run_episode(env, policy, seed))}


@functools.lru_cache(maxsize=2)
def _setting(spec: str, on: bool, seed: int, env_config: EnvConfig,
             shield_config: ShieldConfig) -> tuple[CBFShield, Policy]:
    """The env and policy of one setting, built once per worker process and reused by its
    episodes (each episode reseeds both)."""
    env = CBFShield(aeroground_env.parallel_env(config=env_config),
                    dataclasses.replace(shield_config, enabled=on))
    return env, make_policy(spec, env, seed=seed)


def markdown(rows: Sequence[CompareRow]) -> str:
    """Metrics as rows, policy x shield as columns (mean ± 95% CI half width)."""
    head = [f"{r.policy}, shield {'on' if r.shield else 'off'}" for r in rows]
    lines = ["| metric | " + " | ".join(head) + " |", "|---|" + "---|" * len(rows)]
    for key, label in METRICS:
        percent = key in ("landing_rate", "intervened_share", "relaxed_rate", "fallback_rate")
        lines.append(f"| {label} | " + " | ".join(r.estimates[key].text(percent) for r in rows)
                     + " |")
    return "\n".join(lines)


def write_outputs(rows: Sequence[CompareRow], out_dir: str | Path) -> list[Path]:
    """compare.csv (mean, ci95, n per metric), compare.md, compare.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path_csv = out / "compare.csv"
    with path_csv.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", "shield", "episodes", "metric", "mean", "ci95", "n"])
        for r in rows:
            for key, _ in METRICS:
                e = r.estimates[key]
                writer.writerow([r.policy, "on" if r.shield else "off", r.episodes, key, e.mean,
                                 e.half_width, e.n])
    path_md = out / "compare.md"
    path_md.write_text(markdown(rows) + "\n")
    path_png = out / "compare.png"
    _plot(rows, path_png)
    return [path_csv, path_md, path_png]


def _plot(rows: Sequence[CompareRow], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    shown = ("landing_rate", "collisions", "violations", "intervention_mean", "tracking_error",
             "return_per_agent")
    fig = Figure(figsize=(12, 6), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3).ravel()
    labels = [f"{r.policy}\n{'on' if r.shield else 'off'}" for r in rows]
    colours = ["C0" if r.shield else "C3" for r in rows]
    names = dict(METRICS)
    for ax, key in zip(axes, shown, strict=True):
        means = [r.estimates[key].mean for r in rows]
        errs = [r.estimates[key].half_width if np.isfinite(r.estimates[key].half_width) else 0
                for r in rows]
        ax.bar(range(len(rows)), means, yerr=errs, color=colours, capsize=4)
        ax.set_xticks(range(len(rows)), labels, fontsize=8)
        ax.set_title(names[key], fontsize=9)
    fig.suptitle("policies with (blue) and without (red) the shield, 95% CI over episodes")
    fig.tight_layout()
    fig.savefig(path)
