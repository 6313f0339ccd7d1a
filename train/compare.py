"""``aeroground compare``: policies side by side, each with and without the shield, under the
identical ``ShieldConfig`` and on the same seeds; every figure (:mod:`train.metrics`) with a 95%
confidence interval (:meth:`train.metrics.Estimate.of`: Wilson for the landing rate, a bootstrap
over episodes for the rest). Writes CSV, Markdown and a plot, all computed from
``compare_episodes.csv``, one row per episode appended as it completes (``--resume`` runs only
the missing ones; ``--engine ray`` spreads them over a Ray cluster)."""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import aeroground_env
from aeroground_env.config import EnvConfig
from agents.base import Policy
from agents.registry import make_policy
from shields import CBFShield, ShieldConfig
from train.campaign import EpisodeLog, Schema, run_missing
from train.metrics import FIGURE_NAMES, Estimate, episode_figures, figure
from train.rollout import run_episode

COMPARED: tuple[str, ...] = (
    "landing_rate", "time_to_land", "tracking_error", "return_per_agent", "collisions",
    "violations", "intervention_mean", "intervened_share", "relaxed_rate", "fallback_rate")
"""The figures of :mod:`train.metrics` that ``compare`` reports, in table order."""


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
    values=tuple((key, "float") for key in FIGURE_NAMES),
)
"""The columns of ``compare_episodes.csv``: the episode, the settings (``settings``: a digest of
the whole EnvConfig and ShieldConfig) and every figure of :func:`train.metrics.episode_figures`."""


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
        trials = [env_config.n_pairs] * len(setting)
        estimates = {key: Estimate.of([v[key] for v in setting],
                                      trials if key == "landing_rate" else None)
                     for key in COMPARED}
        rows.append(CompareRow(spec, on, episodes, estimates))
    return rows


def _episode(task: tuple[Any, ...]) -> dict[str, Any]:
    """One episode ``(policy, shield on, seed)`` (runs in a worker)."""
    spec, on, seed, first_seed, env_config, shield_config = task
    env, policy = _setting(spec, on, first_seed, env_config, shield_config)
    return {"policy": spec, "shield": on, "seed": seed,
            **episode_figures(run_episode(env, policy, seed))}


@functools.lru_cache(maxsize=2)
def _setting(spec: str, on: bool, seed: int, env_config: EnvConfig,
             shield_config: ShieldConfig) -> tuple[CBFShield, Policy]:
    """The env and policy of one setting, built once per worker process and reused by its
    episodes (each episode reseeds both)."""
    env = CBFShield(aeroground_env.parallel_env(config=env_config),
                    dataclasses.replace(shield_config, enabled=on))
    return env, make_policy(spec, env, seed=seed)


def markdown(rows: Sequence[CompareRow]) -> str:
    """Figures as rows, policy x shield as columns (mean [95% CI])."""
    head = [f"{r.policy}, shield {'on' if r.shield else 'off'}" for r in rows]
    lines = ["| metric | " + " | ".join(head) + " |", "|---|" + "---|" * len(rows)]
    for key in COMPARED:
        spec = figure(key)
        lines.append(f"| {spec.label} | "
                     + " | ".join(r.estimates[key].text(spec.share) for r in rows) + " |")
    return "\n".join(lines)


def write_outputs(rows: Sequence[CompareRow], out_dir: str | Path) -> list[Path]:
    """compare.csv (per figure: mean, the 95% CI's ci_low and ci_high, n), compare.md,
    compare.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path_csv = out / "compare.csv"
    with path_csv.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", "shield", "episodes", "figure", "mean", "ci_low", "ci_high",
                         "n"])
        for r in rows:
            for key in COMPARED:
                e = r.estimates[key]
                writer.writerow([r.policy, "on" if r.shield else "off", r.episodes, key, e.mean,
                                 e.low, e.high, e.n])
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
    for ax, key in zip(axes, shown, strict=True):
        est = [r.estimates[key] for r in rows]
        means = np.array([e.mean for e in est])
        errs = np.nan_to_num(np.array([[e.mean - e.low for e in est],
                                       [e.high - e.mean for e in est]])).clip(min=0.0)
        ax.bar(range(len(rows)), means, yerr=errs, color=colours, capsize=4)
        ax.set_xticks(range(len(rows)), labels, fontsize=8)
        ax.set_title(figure(key).label, fontsize=9)
    fig.suptitle("policies with (blue) and without (red) the shield, 95% CI over episodes")
    fig.tight_layout()
    fig.savefig(path)
