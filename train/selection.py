"""``python -m train.selection``: choosing a checkpoint on validation episodes, by the rule the
shipped policies were chosen by.

Input: the episode CSVs of ``aeroground compare --seed S --shield on --policies
nominal,CKPT,... --out DIR`` (``DIR/compare_episodes.csv``), one per crowd size, on validation
seeds disjoint from the evaluation's. Every candidate is judged against the nominal controller
of its own file, episode by episode on the same seeds, by the learning issue's bars:

* absolute: every UAV landed, 0 contacts, 0 env safe-set violations, in every episode;
* relative: time to land at most 1x the nominal's, tracking error at most 1.5x, intervention
  mean at most 1x (ratios of the means over the file's seeds).

A relative margin is ``1 - ratio / bar`` (0.03: 3 % inside the bar). The rule: **of the
candidates that meet every bar at every N, the one whose smallest margin has the largest
one-sided 95 % bootstrap bound** (the seeds resampled with replacement, the candidate's and the
nominal's episodes of a seed kept together; the bound is the 5 % quantile of the smallest
margin over ``resamples`` draws). The bound, not the margin itself, because a figure that
varies 10x between seeds (the tracking error at N = 3) can sit inside a bar on ten validation
seeds and outside it on the evaluation's. Usage::

    python -m train.selection DIR_N3/compare_episodes.csv DIR_N10/compare_episodes.csv

prints one line per candidate and N (ratios, margins, bounds) and the choice; exit code 1 if no
candidate meets every bar.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["BARS", "Candidate", "Judged", "choose", "judge", "main"]

Array = np.ndarray

BARS: tuple[tuple[str, float], ...] = (
    ("time_to_land", 1.0), ("tracking_error", 1.5), ("intervention_mean", 1.0))
"""The relative bars: (figure of the episode CSV, the most its ratio to the nominal's may be)."""

NOMINAL = "nominal"
"""The policy spec every file's candidates are judged against."""


@dataclass(frozen=True)
class Judged:
    """One candidate at one crowd size: ratios (3,) and margins (3,) in :data:`BARS` order, the
    bootstrap bound of the smallest margin, and whether the absolute bars held (every UAV
    landed, no contact, no violation, in each of the ``episodes``)."""

    n_pairs: int
    episodes: int
    ratios: tuple[float, ...]
    margins: tuple[float, ...]
    bound: float
    absolute: bool

    @property
    def meets(self) -> bool:
        return self.absolute and min(self.margins) >= 0.0


@dataclass(frozen=True)
class Candidate:
    """A candidate policy judged at every crowd size of the input (``judged`` by N)."""

    policy: str
    judged: tuple[Judged, ...]

    @property
    def meets(self) -> bool:
        return all(j.meets for j in self.judged)

    @property
    def margin(self) -> float:
        """The smallest margin over every bar and N."""
        return min(min(j.margins) for j in self.judged)

    @property
    def bound(self) -> float:
        """The smallest bootstrap bound over the N (each N resampled on its own)."""
        return min(j.bound for j in self.judged)


def _read(path: Path) -> tuple[int, dict[str, dict[int, dict[str, str]]]]:
    """The shield-on episodes of one compare CSV: (N, {policy: {seed: row}})."""
    with path.open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r.get("shield") == "True"]
    if not rows:
        raise ValueError(f"{path}: no shield-on episodes (run aeroground compare --shield on)")
    sizes = {int(r["n_pairs"]) for r in rows}
    if len(sizes) != 1:
        raise ValueError(f"{path}: episodes of several crowd sizes {sorted(sizes)}")
    by_policy: dict[str, dict[int, dict[str, str]]] = {}
    for r in rows:
        by_policy.setdefault(r["policy"], {})[int(r["seed"])] = r
    if NOMINAL not in by_policy:
        raise ValueError(f"{path}: no '{NOMINAL}' episodes to judge the candidates against")
    return sizes.pop(), by_policy


def _column(rows: dict[int, dict[str, str]], seeds: Sequence[int], key: str) -> Array:
    return np.array([float(rows[s][key]) for s in seeds])


def judge(policy: dict[int, dict[str, str]], nominal: dict[int, dict[str, str]], n_pairs: int,
          *, resamples: int = 4000, seed: int = 0, name: str = "") -> Judged:
    """One candidate's episodes ``policy`` ({seed: CSV row}) against the nominal's on the same
    seeds (module docstring)."""
    seeds = sorted(policy)
    if set(seeds) != set(nominal):
        raise ValueError(f"{name or 'candidate'} at N = {n_pairs}: seeds {seeds} are not the "
                         f"nominal's {sorted(nominal)}")
    ours = np.stack([_column(policy, seeds, k) for k, _ in BARS])  # (3, S)
    base = np.stack([_column(nominal, seeds, k) for k, _ in BARS])
    bad = ~(np.isfinite(base) & (base > 0))
    if bad.any():  # a ratio to it would be NaN or inf, and every candidate silently refused
        f, s = np.argwhere(bad)[0]
        raise ValueError(f"the nominal's {BARS[f][0]} at N = {n_pairs}, seed {seeds[s]}, is "
                         f"{base[f, s]} (not every UAV landed?): no ratio to judge by")
    bars = np.array([bar for _, bar in BARS])[:, None]
    ratios = ours.mean(axis=1) / base.mean(axis=1)
    margins = 1.0 - ratios / bars[:, 0]
    draws = np.random.default_rng(seed).integers(0, len(seeds), (resamples, len(seeds)))
    drawn = 1.0 - (ours[:, draws].mean(axis=2) / base[:, draws].mean(axis=2)) / bars  # (3, R)
    absolute = bool(np.all(_column(policy, seeds, "landing_rate") == 1.0)
                    and np.all(_column(policy, seeds, "collisions") == 0.0)
                    and np.all(_column(policy, seeds, "violations") == 0.0))
    return Judged(n_pairs, len(seeds), tuple(ratios.tolist()), tuple(margins.tolist()),
                  float(np.quantile(drawn.min(axis=0), 0.05)), absolute)


def candidates(paths: Sequence[str | Path], *, resamples: int = 4000,
               seed: int = 0) -> list[Candidate]:
    """Every non-nominal policy of the CSVs ``paths`` (one per N), judged at each N; a policy
    missing from a file is refused by name (it would be judged on fewer crowds)."""
    files = [_read(Path(p)) for p in paths]
    names = sorted({p for _, by in files for p in by if p != NOMINAL})
    for (n, by), path in zip(files, paths, strict=True):
        missing = [p for p in names if p not in by]
        if missing:
            raise ValueError(f"{path} (N = {n}) has no episodes of {missing}")
    return [Candidate(p, tuple(judge(by[p], by[NOMINAL], n, resamples=resamples, seed=seed,
                                     name=p) for n, by in files)) for p in names]


def choose(pool: Sequence[Candidate]) -> Candidate | None:
    """The rule: of the candidates that meet every bar, the largest bound (None: none meets)."""
    eligible = [c for c in pool if c.meets]
    return max(eligible, key=lambda c: c.bound) if eligible else None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.selection", description=__doc__
                                     .split("\n\n")[0])
    parser.add_argument("csv", nargs="+", help="compare_episodes.csv files, one per N")
    parser.add_argument("--resamples", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap draws")
    args = parser.parse_args(argv)
    if args.resamples < 1:
        parser.error("--resamples must be >= 1")
    try:
        pool = candidates(args.csv, resamples=args.resamples, seed=args.seed)
    except (OSError, ValueError, KeyError) as err:
        parser.error(str(err))
    names = "/".join(k for k, _ in BARS)
    for c in pool:
        for j in c.judged:
            print(f"{c.policy}  N = {j.n_pairs} ({j.episodes} episodes): {names} "
                  + " / ".join(f"{r:.3f}x" for r in j.ratios)
                  + f"; margins {' / '.join(f'{100 * m:.1f}' for m in j.margins)} %"
                  + f"; bound {100 * j.bound:.1f} %"
                  + ("" if j.absolute else "; an absolute bar missed"))
    chosen = choose(pool)
    if chosen is None:
        print("no candidate meets every bar")
        return 1
    print(f"chosen: {chosen.policy} (smallest margin {100 * chosen.margin:.1f} %, "
          f"its bound {100 * chosen.bound:.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
