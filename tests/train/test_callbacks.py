"""SB3 callbacks of the training path (train/callbacks.py)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

pytest.importorskip("stable_baselines3")

from train.callbacks import ProgressBar


@pytest.mark.parametrize(("start", "end"), [(0, 21504), (10752, 32256), (21504, 21504)])
def test_the_progress_bar_ends_where_sb3_stops(start: int, end: int) -> None:
    """20 000 steps asked, rollouts of 256 x 84: SB3 runs whole rollouts past the total (the bar
    used to overshoot it); a resumed run starts at its saved count."""
    bar = ProgressBar(20_000)
    bar.model = SimpleNamespace(num_timesteps=start, n_steps=256, n_envs=84)
    bar._on_training_start()
    assert bar._bar is not None and (bar._bar.n, bar._bar.total) == (start, end)
    bar._on_training_end()
