"""Batched shielded sampling with Python's collector as is and with the heap frozen
(``train.heap.frozen_heap``, as ``aeroground train`` samples), alternated in one process; then,
frozen, summary infos against none (``infos="none"``, what training samples with).

    python benchmarks/gc_freeze.py

Prints agent-steps/s per (B, N) for [plain, frozen, plain, frozen] (kinematic, summary infos,
random actions, torch imported as in a training process), then [summary, none, summary, none].
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
import torch  # noqa: F401  (a training process's heap)

import aeroground_env
from shields import ShieldConfig
from train.heap import frozen_heap


def _venv(b: int, n: int, level: str) -> tuple[object, list[np.ndarray]]:
    venv = aeroground_env.vector_env(b, shield=ShieldConfig(infos=level), seed=0, n_pairs=n,
                                     uav_model="kinematic")
    venv.reset()
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32) for _ in range(4)]
    for i in range(3):
        venv.step(actions[i % 4])
    return venv, actions


def _rate(venv: object, actions: list[np.ndarray], steps: int) -> float:
    t0 = time.perf_counter()
    for i in range(steps):
        venv.step(actions[i % 4])  # type: ignore[attr-defined]
    return round(venv.num_envs * steps / (time.perf_counter() - t0) / 1e3, 1)  # type: ignore


def rates(b: int, n: int, steps: int) -> list[float]:
    venv, actions = _venv(b, n, "summary")
    out = []
    for frozen in (False, True, False, True):
        with frozen_heap() if frozen else contextlib.nullcontext():
            out.append(_rate(venv, actions, steps))
    return out


def level_rates(b: int, n: int, steps: int) -> list[float]:
    envs = {level: _venv(b, n, level) for level in ("summary", "none")}
    with frozen_heap():
        return [_rate(*envs[level], steps) for level in ("summary", "none", "summary", "none")]


CASES = ((256, 3, 30), (1024, 3, 10), (256, 10, 10), (1024, 10, 5))

if __name__ == "__main__":
    for b, n, steps in CASES:
        print(f"B={b} N={n}: k agent-steps/s [plain, frozen, plain, frozen] {rates(b, n, steps)}")
    for b, n, steps in CASES:
        print(f"B={b} N={n}: k agent-steps/s, frozen [summary, none, summary, none] "
              f"{level_rates(b, n, steps)}")
