"""SB3 callbacks of ``aeroground train`` (generic: nothing here knows the env).

:class:`InfoLogger` feeds the step infos to an aggregator and logs its scalars,
:class:`CurveLogger` writes the landing-rate curve, :class:`ProgressBar` is a tqdm bar (SB3's own
needs ``rich``), :class:`PeriodicCheckpoint` calls a save function every so many timesteps and
:class:`ResumePoints` saves resume points at rollout boundaries and ends ``learn`` there on a
stop request.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

Array = np.ndarray


class InfoAggregator(Protocol):
    """What :class:`InfoLogger` feeds: the step infos, and scalars to log at each rollout end."""

    def update(self, infos: Sequence[dict[str, Any]], dones: Array) -> None: ...

    def scalars(self) -> dict[str, float]: ...


class InfoLogger(BaseCallback):
    """Feed every step's infos and dones to ``aggregator``; at each rollout end record its
    scalars in SB3's logger (TensorBoard)."""

    def __init__(self, aggregator: InfoAggregator) -> None:
        super().__init__()
        self.aggregator = aggregator

    def _on_step(self) -> bool:
        self.aggregator.update(self.locals["infos"], self.locals["dones"])
        return True

    def _on_rollout_end(self) -> None:
        for key, value in self.aggregator.scalars().items():
            self.logger.record(key, value)


class CurveLogger(BaseCallback):
    """Append one row per rollout to ``path`` (CSV, header on creation; a resumed run goes on
    appending): timesteps, env_steps, episodes, landing_rate (the running landing rate of
    ``stats``, its last 100 episodes), collisions (events so far) and wall_s (seconds since this
    callback's training start). The landing-rate curve of a run (``aeroground train``'s
    ``OUT/curve.csv``; :func:`train.report.curve_plot` draws it)."""

    COLUMNS = ("timesteps", "env_steps", "episodes", "landing_rate", "collisions", "wall_s")

    def __init__(self, stats: Any, path: Path) -> None:
        super().__init__()
        self.stats, self.path = stats, Path(path)
        self._t0 = 0.0

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()
        if not self.path.exists():
            self.path.write_text(",".join(self.COLUMNS) + "\n")

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        s = self.stats
        row = (self.model.num_timesteps, s.env_steps, s.episodes, f"{s.landing_rate:.6g}",
               int(s.collisions.sum()), f"{time.perf_counter() - self._t0:.3f}")
        with self.path.open("a") as fh:
            fh.write(",".join(str(v) for v in row) + "\n")


class ProgressBar(BaseCallback):
    """A tqdm bar over the training timesteps (from the model's count, so a resumed run starts
    where it stopped); ``postfix()`` (optional) is shown beside it. Its end is the step count
    SB3 will reach: whole rollouts (``n_steps * n_envs`` each) until ``total`` is passed."""

    def __init__(self, total: int, postfix: Callable[[], dict[str, Any]] | None = None) -> None:
        super().__init__()
        self.total = total
        self.postfix = postfix
        self._bar: tqdm | None = None

    def _on_training_start(self) -> None:  # a resumed run starts at its saved step count
        start = self.model.num_timesteps
        rollout = getattr(self.model, "n_steps", 1) * self.model.n_envs
        end = start + -(-max(self.total - start, 0) // rollout) * rollout
        self._bar = tqdm(total=end, initial=start, unit="step", dynamic_ncols=True)

    def _on_step(self) -> bool:
        assert self._bar is not None
        self._bar.update(self.model.n_envs)
        return True

    def _on_rollout_end(self) -> None:
        if self._bar is not None and self.postfix is not None:
            self._bar.set_postfix(self.postfix(), refresh=False)

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class PeriodicCheckpoint(BaseCallback):
    """Call ``save(num_timesteps)`` every ``every`` timesteps (at the first step past each
    multiple); the paths it returns are collected in ``saved``."""

    def __init__(self, every: int, save: Callable[[int], Path]) -> None:
        super().__init__()
        if every < 1:
            raise ValueError(f"checkpoint interval must be >= 1, got {every}")
        self.every = every
        self.save = save
        self.saved: list[Path] = []
        self._next = every

    def _on_training_start(self) -> None:  # a resumed run goes on from its step count
        self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self.saved.append(self.save(self.num_timesteps))
            self._next = (self.num_timesteps // self.every + 1) * self.every
        return True


class ResumePoints(BaseCallback):
    """Save a resume point at rollout boundaries (after an update, before the next rollout's
    first step): at the first boundary past every ``every`` timesteps (0: never) and as soon as
    ``stop()`` is true, which then ends ``learn`` cleanly (the next step callback returns False,
    before any of that rollout is trained on). ``save(num_timesteps)`` returns the saved path;
    ``stopped_at`` is the path saved for the stop (None while not stopped), at ``stop_step``."""

    def __init__(self, every: int, save: Callable[[int], Path], stop: Callable[[], bool]) -> None:
        super().__init__()
        if every < 0:
            raise ValueError(f"resume interval must be >= 0, got {every}")
        self.every = every
        self.save = save
        self.stop = stop
        self.stopped_at: Path | None = None
        self.stop_step = 0
        self._next = 0

    def _on_training_start(self) -> None:
        t = self.model.num_timesteps
        self._next = (t // self.every + 1) * self.every if self.every else 0

    def _on_rollout_start(self) -> None:
        t = self.model.num_timesteps  # (the callback's own count is updated by steps only)
        if self.stop():
            self.stopped_at, self.stop_step = self.save(t), t
        elif self.every and t >= self._next:
            self.save(t)
            self._next = (t // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return self.stopped_at is None
