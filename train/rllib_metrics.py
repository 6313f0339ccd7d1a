"""Metrics of the RLlib path: the :class:`train.training_env.TeamTelemetry` records of the
infos, summed on the env runners by the ``ShieldMetrics`` callback, and the driver-side
:class:`Totals` that turn each iteration's results into the SB3 path's TensorBoard scalars."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroground_env.collisions import KINDS
from train.metrics import shield_scalars
from train.training_env import EPISODE_KEY, STEP_KEY

PREFIX = "aeroground"
STEP_SUMS = ("agents", "intervened", "intervention", "rows", "relaxed", "fallback")
EPISODE_MEANS = ("return", "length", "collisions", "landing_rate")
WINDOW = 100


def callback_class() -> type:
    """:class:`ShieldMetrics`, defined on first use so that this module imports without Ray."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class ShieldMetrics(RLlibCallback):
        """Log each env step's ``info["team"]`` (sums per iteration) and each episode's
        ``info["team_episode"]`` (running means over 100 episodes) to the env runner's
        MetricsLogger, under ``aeroground/...``."""

        def on_episode_step(self, *, episode: Any, metrics_logger: Any, **kwargs: Any) -> None:
            record = find_record(episode.get_infos(-1), STEP_KEY)
            if record is None:
                return
            for kind, count in zip(KINDS, np.asarray(record["collisions"]).tolist(), strict=True):
                metrics_logger.log_value(f"{PREFIX}/collisions/{kind}", count, reduce="sum")
            for key in STEP_SUMS:
                metrics_logger.log_value(f"{PREFIX}/step/{key}", float(record[key]),
                                         reduce="sum")
            record = find_record(episode.get_infos(-1), EPISODE_KEY)
            if record is None:
                return
            values = {**record, "landing_rate": record["landed"] / record["n_pairs"]}
            metrics_logger.log_value(f"{PREFIX}/episodes", 1, reduce="sum")
            for key in EPISODE_MEANS:
                metrics_logger.log_value(f"{PREFIX}/episode/{key}", float(values[key]),
                                         reduce="mean", window=WINDOW)

    return ShieldMetrics


def metric_number(value: Any) -> float:
    """A value of RLlib's results: missing or NaN (no env runner reported it) is 0."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        return 0.0
    return value if math.isfinite(value) else 0.0


def metric_count(value: Any) -> int:
    return int(metric_number(value))


def find_record(infos: Mapping[str, Any], key: str) -> Mapping[str, Any] | None:
    """The record under ``key`` in one step's infos (it is in the first acting agent's)."""
    for info in infos.values():
        if isinstance(info, Mapping) and key in info:
            return info[key]
    return None


@dataclass
class Totals:
    """Driver-side totals over the run (the env runners report per iteration)."""

    collisions: dict[str, float] = dataclasses.field(default_factory=lambda: dict.fromkeys(KINDS,
                                                                                           0.0))
    episodes: float = 0.0
    landing_rate: float = float("nan")

    def scalars(self, runners: Mapping[str, Any]) -> dict[str, float]:
        """TensorBoard scalars (the SB3 path's names) from one iteration's env-runner results."""
        for kind in KINDS:
            self.collisions[kind] += metric_number(runners.get(f"{PREFIX}/collisions/{kind}"))
        self.episodes += metric_number(runners.get(f"{PREFIX}/episodes"))
        out = {f"{PREFIX}/collisions/{k}": v for k, v in self.collisions.items()}
        out[f"{PREFIX}/collisions/total"] = sum(self.collisions.values())
        out[f"{PREFIX}/episodes"] = self.episodes
        for key in EPISODE_MEANS:
            value = runners.get(f"{PREFIX}/episode/{key}")
            if value is not None and math.isfinite(float(value)):  # none before an episode
                out[f"{PREFIX}/episode/{key}"] = float(value)
        self.landing_rate = out.get(f"{PREFIX}/episode/landing_rate", self.landing_rate)
        step = {key: metric_number(runners.get(f"{PREFIX}/step/{key}")) for key in STEP_SUMS}
        out.update(shield_scalars(step, PREFIX))
        return out
