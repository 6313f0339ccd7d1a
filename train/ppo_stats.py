"""Training statistics of the SB3 path: totals and recent means of the :class:`TeamTelemetry`
records (fed by :class:`train.callbacks.InfoLogger`), as TensorBoard scalars and progress-bar
figures.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from aeroground_env.collisions import KINDS
from train.metrics import shield_scalars
from train.training_env import EPISODE_KEY, STEP_KEY

Array = np.ndarray

_ROLLOUT_COUNTERS = ("agents", "intervened", "intervention", "rows", "relaxed", "fallback")


class TrainingStats:
    """Totals over the whole run and recent means of the :class:`TeamTelemetry` records that come
    out of the vector env (one per env copy and step).

    Parameters
    ----------
    window : episodes in the running means of return, landing rate, collisions and length.
    """

    def __init__(self, window: int = 100) -> None:
        self.env_steps = 0
        self.episodes = 0
        self.collisions = np.zeros(len(KINDS), dtype=np.int64)
        self.recent: deque[Mapping[str, float]] = deque(maxlen=window)
        self._rollout = dict.fromkeys(_ROLLOUT_COUNTERS, 0.0)

    def update(self, infos: Sequence[Mapping[str, Any]], dones: Array) -> None:
        """Read one vector-env step (infos and dones of every slot): each copy's record once
        (it is one dict shared by the copy's slots)."""
        seen: set[int] = set()
        for info, done in zip(infos, dones, strict=True):
            # at a done step the infos hold the next episode's reset infos; ours are kept whole
            source = info.get("final_info", info) if done else info
            step = source.get(STEP_KEY)
            if step is None or id(step) in seen:
                continue
            seen.add(id(step))
            self.env_steps += 1
            self.collisions += step["collisions"]
            for key in _ROLLOUT_COUNTERS:
                self._rollout[key] += step[key]
            episode = source.get(EPISODE_KEY)
            if episode is not None:
                self.episodes += 1
                self.recent.append(episode)

    @property
    def landing_rate(self) -> float:
        """Share of UAVs that landed over the recent episodes (NaN before the first)."""
        if not self.recent:
            return float("nan")
        return sum(e["landed"] for e in self.recent) / sum(e["n_pairs"] for e in self.recent)

    def collisions_by_kind(self) -> dict[str, int]:
        return dict(zip(KINDS, self.collisions.tolist(), strict=True))

    def state(self) -> dict[str, Any]:
        """The totals and the recent episodes, JSON (saved in a resume point)."""
        return {"env_steps": self.env_steps, "episodes": self.episodes,
                "collisions": self.collisions.tolist(), "window": self.recent.maxlen,
                "recent": [dict(e) for e in self.recent]}

    @classmethod
    def from_state(cls, data: Mapping[str, Any]) -> TrainingStats:
        """Inverse of :meth:`state` (a resumed run goes on counting)."""
        stats = cls(window=int(data["window"]))
        stats.env_steps, stats.episodes = int(data["env_steps"]), int(data["episodes"])
        stats.collisions = np.asarray(data["collisions"], dtype=np.int64)
        stats.recent.extend(data["recent"])
        return stats

    def scalars(self) -> dict[str, float]:
        """TensorBoard scalars, named ``aeroground/<group>/<figure>`` after the figures of
        :mod:`train.metrics` where they are one; the shield counters cover the steps since the
        previous call."""
        out: dict[str, float] = {f"aeroground/collisions/{k}": float(v)
                                 for k, v in self.collisions_by_kind().items()}
        out["aeroground/collisions/total"] = float(self.collisions.sum())
        out["aeroground/episodes"] = float(self.episodes)
        if self.recent:
            for key in ("return", "collisions", "length"):
                out[f"aeroground/episode/{key}"] = float(np.mean([e[key] for e in self.recent]))
            out["aeroground/episode/landing_rate"] = self.landing_rate
        out.update(shield_scalars(self._rollout))
        self._rollout = dict.fromkeys(_ROLLOUT_COUNTERS, 0.0)
        return out

    def postfix(self) -> dict[str, Any]:
        """Short figures for the progress bar."""
        rate = self.landing_rate
        return {"episodes": self.episodes, "landing": "-" if math.isnan(rate) else f"{rate:.2f}",
                "collisions": int(self.collisions.sum())}
