"""The batched world where its copies' episodes end at different steps, for a checkout.

    python benchmarks/staggered_resets.py [ROOT] [B,B,...] [STEPS]

ROOT: the checkout whose code runs (default: this one), e.g. a ``git worktree`` of an older
commit. For each B (default 256,1024) and UAV model: ``vector_env(B, n_pairs=3)`` shielded at
summary infos, the landing signal at 0.5 s and episodes of at most 80 steps, on the nominal
policy's actions; its first 60 steps with noise on them, so that the copies land, and end, at
different steps; then STEPS (default 150) timed steps. Prints one JSON line per setting: the
mean and median step (ms), the steps where some copy ended (and was reset), and the ms a step
spent building the reset copies' ``reset_infos`` (``_set_reset_infos``).
"""

from __future__ import annotations

import gc
import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> None:
    root = argv[0] if argv else str(Path(__file__).resolve().parents[1])
    batches = [int(x) for x in argv[1].split(",")] if len(argv) > 1 else [256, 1024]
    steps = int(argv[2]) if len(argv) > 2 else 150
    sys.path.insert(0, root)
    from aeroground_env import batched

    spent = [0.0]
    original = batched.BatchedVecEnv._set_reset_infos

    def timed(self, *args):
        t0 = time.perf_counter()
        try:
            return original(self, *args)
        finally:
            spent[0] += time.perf_counter() - t0

    batched.BatchedVecEnv._set_reset_infos = timed
    try:
        _run(batches, steps, root, spent)
    finally:
        batched.BatchedVecEnv._set_reset_infos = original


def _run(batches: list[int], steps: int, root: str, spent: list[float]) -> None:
    import aeroground_env
    from aeroground_env import AeroGroundEnv
    from aeroground_env.config import EnvConfig
    from agents.nominal import NominalPolicy
    from shields import ShieldConfig

    for model in ("kinematic", "dynamic"):
        policy = NominalPolicy(AeroGroundEnv(EnvConfig(n_pairs=3, uav_model=model)))
        for b in batches:
            venv = aeroground_env.vector_env(b, shield=ShieldConfig(infos="summary"), seed=0,
                                             n_pairs=3, uav_model=model, landing_time=0.5,
                                             max_cycles=80)
            rng = np.random.default_rng(0)
            obs = venv.reset()
            for t in range(100):
                noise = rng.normal(0.0, 0.3 if t < 60 else 0.0, (len(obs), 3))
                obs, *_ = venv.step(policy.act_matrix(obs.astype(float)) + noise)
            gc.collect()
            gc.freeze()
            times, resets, spent[0] = [], 0, 0.0
            for _ in range(steps):
                actions = policy.act_matrix(obs.astype(float))
                t0 = time.perf_counter()
                obs, _, dones, _ = venv.step(actions)
                times.append(time.perf_counter() - t0)
                resets += bool(dones.any())
            gc.unfreeze()
            print(json.dumps({"root": root, "model": model, "B": b, "steps": steps,
                              "mean_ms": round(1e3 * float(np.mean(times)), 3),
                              "median_ms": round(1e3 * float(np.median(times)), 3),
                              "steps_with_a_reset": resets,
                              "reset_infos_ms_per_step": round(1e3 * spent[0] / steps, 3)}))


if __name__ == "__main__":
    main(sys.argv[1:])
