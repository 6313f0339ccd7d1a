"""``aeroground stress``: the fault campaign of the Watcher's link.

A grid of latency x loss x policy x N x (age-aware margin on / off) x UAV model, several seeds per
cell, every episode through the shield (see :mod:`shields.link`). Per cell it reports collisions,
the safety rate (share of agents never in violation), min h and its 1st percentile over steps,
the shares of relaxed / fallback QPs and of watchdog steps, landing success and the data's age.
Every finished episode is appended to ``stress_episodes.csv`` as it completes (flushed); the CSV
of every cell, the Markdown summary and the heat map are computed from those rows, and
``--resume`` runs only the episodes not yet there (each is seeded by its cell and index, so the
tables equal an uninterrupted run's). Episodes run in worker processes (``jobs``) or on Ray
(``engine="ray"``).
"""

from __future__ import annotations

import csv
import itertools
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from train.campaign import ENGINES, EpisodeLog, Schema, run_missing

BASE_SEED = 10_000  # campaign seeds are BASE_SEED + k, apart from the demo's small seeds


@dataclass(frozen=True)
class StressConfig:
    """The campaign grid and episode settings."""

    latencies: tuple[int, ...] = (0, 1, 2, 5, 10)
    """Link latency values, steps."""
    losses: tuple[float, ...] = (0.0, 0.1, 0.3, 0.5)
    """Message loss probabilities."""
    policies: tuple[str, ...] = ("nominal", "random", "adversarial")
    """Policies: nominal, random, adversarial or ppo (the shipped checkpoint)."""
    pairs: tuple[int, ...] = (2, 5, 10)
    """Numbers N of UAV-UGV pairs."""
    margins: tuple[bool, ...] = (True, False)
    """With and without the age-aware margin."""
    uav_models: tuple[str, ...] = ("kinematic",)
    """UAV models."""
    seeds: int = 2
    """Episodes per cell (seeds BASE_SEED .. BASE_SEED + seeds - 1)."""
    jitter: int = 1
    """Extra random delay 0..jitter steps on links with latency > 0 (reorders messages)."""
    max_cycles: int = 300
    """Steps per episode."""
    max_age: int | None = None
    """The links' watchdog age, steps (``LinkConfig.max_age``; None: each link's default)."""
    landing_time: float = 7.5
    """Landing signal, s."""
    jobs: int = max(1, min(2, os.cpu_count() or 1))
    """Worker processes (engine process), or CPUs of a local Ray (engine ray)."""
    engine: str = "process"
    """Where the episodes run: 'process' (this process when jobs is 1, else a process pool) or
    'ray' (a local Ray, or the cluster of the RAY_ADDRESS environment variable); the same results
    either way."""

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {self.engine!r}")

    def cells(self) -> list[tuple[Any, ...]]:
        return list(itertools.product(self.uav_models, self.pairs, self.policies, self.margins,
                                      self.latencies, self.losses))


@dataclass(frozen=True)
class CellResult:
    """Aggregate of the episodes of one grid cell."""

    uav_model: str
    pairs: int
    policy: str
    margin: bool
    latency: int
    loss: float
    episodes: int
    collisions: int
    safety_rate: float
    min_h: float
    h_p1: float
    relaxed_rate: float
    fallback_rate: float
    watchdog_rate: float
    landing_rate: float
    age_mean: float
    age_max: int


EPISODES_FILE = "stress_episodes.csv"
"""One row per finished episode, written as it completes; every other output is computed from it."""

CELL_KEYS = ("uav_model", "pairs", "policy", "margin", "latency", "loss")
EPISODE_SCHEMA = Schema(
    key=(("uav_model", "str"), ("pairs", "int"), ("policy", "str"), ("margin", "bool"),
         ("latency", "int"), ("loss", "float"), ("seed", "int")),
    fixed=(("jitter", "int"), ("max_cycles", "int"), ("landing_time", "float"),
           ("max_age", "json")),
    values=(("collisions", "int"), ("safety_rate", "float"), ("relaxed_rate", "float"),
            ("fallback_rate", "float"), ("watchdog_rate", "float"), ("landing_rate", "float"),
            ("age_mean", "float"), ("age_max", "int"), ("steps", "int"), ("h_floor", "json")),
)
"""The columns of ``stress_episodes.csv``: the episode (cell and seed), the settings, and what
it measured: figures of :mod:`train.metrics` under their names, the steps, and ``h_floor`` (the
lowest h over the agents after each step, a JSON list)."""


def _episode(task: tuple[tuple[Any, ...], StressConfig]) -> dict[str, Any]:
    """One episode of one cell, seeded by its key ``(*cell, seed)`` (runs in a worker)."""
    import aeroground_env
    from agents.registry import make_policy
    from shields import CBFShield, ShieldConfig
    from shields.link import LinkConfig
    from train.metrics import episode_figures
    from train.rollout import run_episode

    key, config = task
    uav_model, pairs, policy_name, margin, latency, loss, seed = key
    link = LinkConfig(latency=latency, loss=loss, jitter=config.jitter if latency else 0,
                      age_margin=margin, unsafe_without_age_margin=not margin,
                      max_age=config.max_age)
    # (the margin-off cells measure what the margin buys: the study the opt-in is for)
    env = CBFShield(aeroground_env.parallel_env(n_pairs=pairs, uav_model=uav_model,
                                                landing_time=config.landing_time,
                                                max_cycles=config.max_cycles),
                    ShieldConfig(link=link))
    m = run_episode(env, make_policy(policy_name, env, seed=seed), seed)
    figures = episode_figures(m)
    row: dict[str, Any] = dict(zip((name for name, _ in EPISODE_SCHEMA.key), key, strict=True))
    for name, kind in EPISODE_SCHEMA.values:
        if name in figures:
            row[name] = int(figures[name]) if kind == "int" else figures[name]
    return {**row, "steps": m.steps, "h_floor": m.h_floor}


def run_campaign(config: StressConfig, episodes: str | Path | None = None,
                 resume: bool = False) -> list[CellResult]:
    """Every cell, ``config.seeds`` episodes each, on ``config.engine`` with ``config.jobs``.

    ``episodes``: the CSV that gets one row per finished episode (:data:`EPISODE_SCHEMA`; None:
    kept in memory). ``resume``: keep the rows already there and run only the missing episodes.
    The cells are computed from the rows, in grid order, so they do not depend on the order the
    episodes ran in. SIGINT / SIGTERM stop it cleanly (:func:`train.campaign.run_missing`).
    """
    cells = config.cells()
    keys = {(*cell, BASE_SEED + k): None for cell in cells for k in range(config.seeds)}
    fixed = {"jitter": config.jitter, "max_cycles": config.max_cycles,
             "landing_time": config.landing_time, "max_age": config.max_age}
    with EpisodeLog(episodes, EPISODE_SCHEMA, fixed, resume) as log:
        run_missing(_episode, {key: (key, config) for key in keys}, log,
                    command="aeroground stress", engine=config.engine, jobs=config.jobs)
        rows = log.rows(keys)
    return cells_from_rows(cells, rows, config.seeds)


def cells_from_rows(cells: Sequence[tuple[Any, ...]], rows: Sequence[dict[str, Any]],
                    seeds: int) -> list[CellResult]:
    """The :class:`CellResult` of every cell from its ``seeds`` episode rows (``rows`` in the
    order of ``cells``, then of the seeds)."""
    results = []
    for c, cell in enumerate(cells):
        eps = rows[c * seeds:(c + 1) * seeds]
        floors = np.array([h for e in eps for h in e["h_floor"] if np.isfinite(h)])
        weights = np.array([e["steps"] for e in eps], dtype=float)

        def mean(key: str, eps: Sequence[dict[str, Any]] = eps, w: np.ndarray = weights) -> float:
            return float(np.average([e[key] for e in eps], weights=w))

        results.append(CellResult(
            *cell, episodes=len(eps), collisions=int(sum(e["collisions"] for e in eps)),
            safety_rate=float(np.mean([e["safety_rate"] for e in eps])),
            min_h=float(floors.min()) if len(floors) else float("inf"),
            h_p1=float(np.percentile(floors, 1)) if len(floors) else float("inf"),
            relaxed_rate=mean("relaxed_rate"), fallback_rate=mean("fallback_rate"),
            watchdog_rate=mean("watchdog_rate"),
            landing_rate=float(np.mean([e["landing_rate"] for e in eps])),
            age_mean=mean("age_mean"), age_max=int(max(e["age_max"] for e in eps)),
        ))
    return results


def group(results: Sequence[CellResult], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Combine cells that share ``keys`` (sums of episodes and collisions, episode-weighted
    means, minima of min h and of the 1st percentile)."""
    out: dict[tuple[Any, ...], list[CellResult]] = {}
    for r in results:
        out.setdefault(tuple(getattr(r, k) for k in keys), []).append(r)
    rows = []
    for key, cells in out.items():
        w = np.array([c.episodes for c in cells], dtype=float)

        def avg(name: str, cells: list[CellResult] = cells, w: np.ndarray = w) -> float:
            return float(np.average([getattr(c, name) for c in cells], weights=w))

        rows.append({
            **dict(zip(keys, key, strict=True)),
            "episodes": int(w.sum()), "collisions": sum(c.collisions for c in cells),
            "safety_rate": avg("safety_rate"), "min_h": min(c.min_h for c in cells),
            "h_p1": min(c.h_p1 for c in cells), "relaxed_rate": avg("relaxed_rate"),
            "fallback_rate": avg("fallback_rate"), "watchdog_rate": avg("watchdog_rate"),
            "landing_rate": avg("landing_rate"), "age_mean": avg("age_mean"),
            "age_max": max(c.age_max for c in cells),
        })
    return rows


def markdown(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> str:
    """A Markdown table of grouped rows."""
    cols = [*keys, "episodes", "collisions", "safety_rate", "min_h", "h_p1", "relaxed_rate",
            "fallback_rate", "watchdog_rate", "landing_rate", "age_mean", "age_max"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        cells = []
        for c in cols:
            v = row[c]
            if isinstance(v, bool):
                cells.append("on" if v else "off")
            elif isinstance(v, float):
                cells.append(f"{100 * v:.1f}%" if c.endswith(("rate", "share")) else f"{v:.3f}")
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def read_cells(path: str | Path) -> list[CellResult]:
    """Cells back from a ``stress_cells.csv``."""
    types = {f.name: f.type for f in fields(CellResult)}
    parse = {"str": str, "int": int, "float": float, "bool": lambda v: v == "True"}
    with Path(path).open() as fh:
        return [CellResult(**{k: parse[types[k]](v) for k, v in row.items()})
                for row in csv.DictReader(fh)]


def write_outputs(results: Sequence[CellResult], out_dir: str | Path) -> list[Path]:
    """stress_cells.csv (every cell), stress_summary.md (latency x loss per margin, and per
    policy) and stress_heatmap.png. Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells_csv = out / "stress_cells.csv"
    with cells_csv.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(asdict(results[0])))
        writer.writeheader()
        writer.writerows(asdict(r) for r in results)
    by_link = group(results, ("margin", "latency", "loss"))
    by_policy = group(results, ("margin", "policy"))
    summary = out / "stress_summary.md"
    summary.write_text(
        "## Link faults: latency x loss (all policies, N and seeds pooled)\n\n"
        + markdown(by_link, ("margin", "latency", "loss"))
        + "\n\n## Per policy (all link settings pooled)\n\n"
        + markdown(by_policy, ("margin", "policy")) + "\n")
    heat = out / "stress_heatmap.png"
    _heatmap(results, heat)
    return [cells_csv, summary, heat]


def _heatmap(results: Sequence[CellResult], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    latencies = sorted({r.latency for r in results})
    losses = sorted({r.loss for r in results})
    margins = sorted({r.margin for r in results}, reverse=True)
    metrics = (("collisions", "collisions (sum)"), ("safety_rate", "safety rate"),
               ("landing_rate", "landing rate (nominal policy)"))
    fig = Figure(figsize=(4.0 * len(metrics), 3.3 * len(margins)), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(margins), len(metrics), squeeze=False)
    rows = group(results, ("margin", "latency", "loss"))
    landers = [r for r in results if r.policy == "nominal"] or list(results)
    landing = {(row["margin"], row["latency"], row["loss"]): row["landing_rate"]
               for row in group(landers, ("margin", "latency", "loss"))}
    for row in rows:
        row["landing_rate"] = landing.get((row["margin"], row["latency"], row["loss"]),
                                          float("nan"))
    for r, margin in enumerate(margins):
        for c, (metric, title) in enumerate(metrics):
            grid = np.full((len(latencies), len(losses)), np.nan)
            for row in rows:
                if row["margin"] == margin:
                    grid[latencies.index(row["latency"]), losses.index(row["loss"])] = row[metric]
            ax = axes[r, c]
            image = ax.imshow(grid, cmap="viridis_r" if metric == "collisions" else "viridis",
                              aspect="auto", origin="lower")
            for (i, j), v in np.ndenumerate(grid):
                label = f"{v:.0f}" if metric == "collisions" else f"{100 * v:.0f}%"
                ax.text(j, i, label, ha="center", va="center", color="w", fontsize=8)
            ax.set_xticks(range(len(losses)), [f"{100 * x:.0f}%" for x in losses])
            ax.set_yticks(range(len(latencies)), [str(x) for x in latencies])
            ax.set_xlabel("message loss")
            ax.set_ylabel("latency [steps]")
            ax.set_title(f"{title}, age margin {'on' if margin else 'off'}", fontsize=9)
            fig.colorbar(image, ax=ax)
    fig.tight_layout()
    fig.savefig(path)
