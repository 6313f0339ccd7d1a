"""The bare env's step with Python's collector as is and with the heap frozen: what the
collector's full passes add to the mean step at scale.

    python benchmarks/env_gc.py [ROOT] [N] [STEPS]

ROOT: the checkout whose code is timed (default: this one), e.g. a ``git worktree`` of an older
commit. Per UAV model, N pairs (default 1000), the nominal policy's actions, the landing signal at
2 s: STEPS steps (default 100) after 10 untimed, ``env.step`` timed alone, first with the
collector as is, then in ``train.heap.frozen_heap()`` (the heap alive after the reset left out of
the collector, as ``aeroground train`` samples). Prints one JSON line: median, mean and largest
step (ms) of each.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def _steps(env, policy, steps: int) -> dict[str, float]:
    obs, _ = env.reset(seed=0)
    times = []
    for t in range(steps + 10):
        if not env.agents:
            obs, _ = env.reset(seed=0)
        actions = policy.act(obs)
        t0 = time.perf_counter()
        obs, *_ = env.step(actions)
        if t >= 10:
            times.append(1e3 * (time.perf_counter() - t0))
    # one rounding for all three, so that median <= max and mean <= max hold as printed
    return {k: round(float(f(times)), 2) for k, f in
            (("median", np.median), ("mean", np.mean), ("max", np.max))}


def main(argv: list[str]) -> None:
    root = argv[0] if argv else str(Path(__file__).resolve().parents[1])
    n = int(argv[1]) if len(argv) > 1 else 1000
    steps = int(argv[2]) if len(argv) > 2 else 100
    sys.path.insert(0, root)
    import aeroground_env
    from agents import NominalPolicy
    from train.heap import frozen_heap

    out: dict[str, dict[str, dict[str, float]]] = {}
    for model in ("kinematic", "dynamic"):
        env = aeroground_env.parallel_env(n_pairs=n, uav_model=model, landing_time=2.0)
        policy = NominalPolicy(env)
        plain = _steps(env, policy, steps)
        with frozen_heap():
            frozen = _steps(env, policy, steps)
        out[model] = {"collector": plain, "frozen": frozen}
    print(json.dumps({"root": root, "pairs": n, "ms": out}))


if __name__ == "__main__":
    main(sys.argv[1:])
