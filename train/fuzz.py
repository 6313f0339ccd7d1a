"""``python -m train.fuzz``: a configuration fuzzer against the shield's accepted region.

Every sample draws the fields the shield's derivation relies on (``docs/shield.md``, section 8)
around their defaults: each field keeps its default with probability 3/4, otherwise it is drawn
log-uniformly between half and twice the default (integers rounded, probabilities and
latencies from their own ranges). A sample is then either

* **refused**: constructing the env and the shield raises ``ValueError`` whose message names a
  field (a refusal that names none counts as a failure), or
* **accepted**: it runs one attack episode (attack, UAV model, N and seed drawn too), judged from
  geometry by :mod:`train.attacks` (body contacts, crossings, exceptions, fallback QPs,
  loosened pair rows).

The claim it tests: no accepted configuration gives a contact, a crossing, an exception, a
fallback QP or a loosened pair row. Usage::

    python -m train.fuzz --samples 4000 --out DIR

writes ``fuzz.csv`` (one row per sample: the drawn values, refused-by, the episode's counts)
and prints the totals. Exit code 1 on any failure.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aeroground_env import EnvConfig, QuadrotorParams
from shields import ShieldConfig
from train.attacks import CampaignConfig, EpisodeSpec, make_env, run_episode

ENV_FIELDS = ("dt", "s_a", "s_ag", "s_g", "wall_margin", "uav_radius", "ugv_radius",
              "platform_height", "v_max", "v_ugv_max", "omega_max", "wheel_speed_max",
              "wheelbase", "offset", "alpha", "beta", "gamma", "land_tol_xy", "land_tol_z",
              "room_height", "cell_size")
QUAD_FIELDS = ("max_thrust", "max_tilt", "k_vel", "att_freq", "n_substeps")
SHIELD_FIELDS = ("kappa", "margin", "landing_margin", "capacity", "dynamic_rate")
ATTACK_POOL = ("converge_ceiling", "converge_corner", "chase", "pincer", "wall_run",
               "dive_own_bangbang_post", "dive_other", "side_push", "greedy_push",
               "random_bangbang", "nominal")
"""The attacks a fuzzed configuration is judged by (one per sample, drawn)."""
CHANGE = 0.25
"""Probability that a field leaves its default in a sample."""


@dataclass(frozen=True)
class Sample:
    """One drawn configuration: overrides (field, value) of the env (``quad.`` for
    QuadrotorParams) and the shield, the link, and the episode."""

    env: tuple[tuple[str, Any], ...]
    shield: tuple[tuple[str, Any], ...]
    latency: int
    loss: float
    attack: str
    model: str
    n_pairs: int
    seed: int


def _draw(rng: np.random.Generator, default: float, integer: bool = False) -> float:
    value = default * math.exp(rng.uniform(math.log(0.5), math.log(2.0)))
    return max(1, round(value)) if integer else float(value)


def draw_sample(rng: np.random.Generator) -> Sample:
    """A configuration drawn as the module docstring says."""
    env_default, quad_default, shield_default = EnvConfig(), QuadrotorParams(), ShieldConfig()
    env: list[tuple[str, Any]] = []
    for name in ENV_FIELDS:
        if rng.random() < CHANGE:
            env.append((name, _draw(rng, getattr(env_default, name))))
    for name in QUAD_FIELDS:
        if rng.random() < CHANGE:
            env.append((f"quad.{name}", _draw(rng, getattr(quad_default, name),
                                              integer=name == "n_substeps")))
    # the capacity is drawn around its ideal-link default, 20 (``capacity=None`` resolves per link)
    shield = [(name, _draw(rng, shield_default.row_capacity if name == "capacity"
                           else getattr(shield_default, name), integer=name == "capacity"))
              for name in SHIELD_FIELDS if rng.random() < CHANGE]
    lossy = rng.random() < 0.3
    return Sample(
        env=tuple(env), shield=tuple(shield),
        latency=int(rng.integers(1, 6)) if lossy else 0,
        loss=float(rng.choice([0.0, 0.3, 0.7])) if lossy else 0.0,
        attack=str(rng.choice(ATTACK_POOL)), model=str(rng.choice(["kinematic", "dynamic"])),
        n_pairs=int(rng.choice([2, 3, 5])), seed=int(rng.integers(0, 2**31 - 1)))


def names_a_field(message: str) -> bool:
    """Whether a refusal's message names a configuration field."""
    known = {f.name for f in dataclasses.fields(EnvConfig)} | {
        f.name for f in dataclasses.fields(ShieldConfig)} | {
        f.name for f in dataclasses.fields(QuadrotorParams)} | {"link", "age_margin"}
    return any(name in message for name in known)


def judge(sample: Sample, max_cycles: int) -> dict[str, Any]:
    """Refuse or run one sample: a CSV row."""
    config = CampaignConfig(attacks=(sample.attack,), models=(sample.model,),
                            pairs=(sample.n_pairs,), seeds=1, max_cycles=max_cycles,
                            env_overrides=sample.env, shield_overrides=sample.shield,
                            latency=sample.latency, loss=sample.loss, jobs=1)
    row: dict[str, Any] = {"env": dict(sample.env), "shield": dict(sample.shield),
                           "latency": sample.latency, "loss": sample.loss,
                           "attack": sample.attack, "model": sample.model,
                           "n_pairs": sample.n_pairs, "seed": sample.seed}
    try:
        make_env(config, sample.model, sample.n_pairs)
    except (ValueError, TypeError) as exc:
        return {**row, "refused": str(exc)[:300], "named": names_a_field(str(exc))}
    result = run_episode(EpisodeSpec(sample.attack, sample.model, sample.n_pairs, 0,
                                     sample.seed), config)
    return {**row, "refused": "", "named": True, "steps": result.steps,
            "contacts": result.total_contacts, "crossings": result.total_crossings,
            "fallback": result.statuses.get("fallback", 0),
            "relaxed": result.statuses.get("relaxed", 0), "loosened": result.loosened,
            "exception": result.exception}


def failed(row: dict[str, Any]) -> bool:
    """A refusal naming no field, or an accepted sample with a contact, a crossing, an
    exception, a fallback QP or a loosened pair row."""
    if row["refused"]:
        return not row["named"]
    return bool(row["contacts"] or row["crossings"] or row["exception"] or row["fallback"]
                or row.get("loosened", 0))


def run(samples: int, seed: int = 0, max_cycles: int = 150) -> list[dict[str, Any]]:
    """Judge ``samples`` drawn configurations."""
    rng = np.random.default_rng(seed)
    return [judge(draw_sample(rng), max_cycles) for _ in range(samples)]


def summary(rows: Sequence[dict[str, Any]]) -> str:
    accepted = [r for r in rows if not r["refused"]]
    refused = Counter(next((w for w in r["refused"].replace("=", " ").split()
                            if names_a_field(w)), "?") for r in rows if r["refused"])
    bad = [r for r in rows if failed(r)]
    return (f"{len(rows)} samples: {len(accepted)} accepted, {len(rows) - len(accepted)} refused "
            f"(first field named: {dict(refused.most_common(8))}); failures {len(bad)} "
            f"(contacts {sum(r.get('contacts', 0) for r in accepted)}, crossings "
            f"{sum(r.get('crossings', 0) for r in accepted)}, fallback QPs "
            f"{sum(r.get('fallback', 0) for r in accepted)}, loosened pair rows "
            f"{sum(r.get('loosened', 0) for r in accepted)}, exceptions "
            f"{sum(bool(r.get('exception')) for r in accepted)}, unnamed refusals "
            f"{sum(1 for r in rows if r['refused'] and not r['named'])})")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.fuzz", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-cycles", type=int, default=150)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    start = time.perf_counter()
    rows = run(a.samples, a.seed, a.max_cycles)
    print(summary(rows), f"in {time.perf_counter() - start:.0f} s")
    for r in rows:
        if failed(r):
            print("FAILED:", {k: v for k, v in r.items() if v not in ("", 0, None)})
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        with open(a.out / "fuzz.csv", "w", newline="") as fh:
            keys = sorted({k for r in rows for k in r})
            writer = csv.DictWriter(fh, fieldnames=keys)
            writer.writeheader()
            writer.writerows(rows)
    return 1 if any(failed(r) for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
