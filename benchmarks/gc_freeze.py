"""Batched shielded sampling with Python's collector as is and with the heap frozen
(``train.heap.frozen_heap``, as ``aeroground train`` samples), alternated in one process.

    python benchmarks/gc_freeze.py

Prints agent-steps/s per (B, N) for [plain, frozen, plain, frozen] (kinematic, summary infos,
random actions, torch imported as in a training process).
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
import torch  # noqa: F401  (a training process's heap)

import aeroground_env
from shields import ShieldConfig
from train.heap import frozen_heap


def rates(b: int, n: int, steps: int) -> list[float]:
    venv = aeroground_env.vector_env(b, shield=ShieldConfig(infos="summary"), seed=0,
                                     n_pairs=n, uav_model="kinematic")
    venv.reset()
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32) for _ in range(4)]
    for i in range(3):
        venv.step(actions[i % 4])
    out = []
    for frozen in (False, True, False, True):
        with frozen_heap() if frozen else contextlib.nullcontext():
            t0 = time.perf_counter()
            for i in range(steps):
                venv.step(actions[i % 4])
            out.append(round(venv.num_envs * steps / (time.perf_counter() - t0) / 1e3, 1))
    return out


if __name__ == "__main__":
    for b, n, steps in ((256, 3, 30), (1024, 3, 10), (256, 10, 10), (1024, 10, 5)):
        print(f"B={b} N={n}: k agent-steps/s [plain, frozen, plain, frozen] {rates(b, n, steps)}")
