"""The bare env's step time of a checkout, for comparisons across commits.

    python benchmarks/env_step.py [ROOT] [N]

ROOT: the checkout whose code is timed (default: this one), e.g. a ``git worktree`` of an older
commit; run it for each checkout in turn, alternating, on an idle machine. Prints one JSON line:
per UAV model, the median step (ms) over 40 steps after 10 untimed, N pairs (default 1000), the
nominal policy's actions, the landing signal at 2 s (during the timed steps).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> None:
    root = argv[0] if argv else str(Path(__file__).resolve().parents[1])
    n = int(argv[1]) if len(argv) > 1 else 1000
    sys.path.insert(0, root)
    import aeroground_env
    from agents import NominalPolicy

    ms = {}
    for model in ("kinematic", "dynamic"):
        env = aeroground_env.parallel_env(n_pairs=n, uav_model=model, landing_time=2.0)
        policy = NominalPolicy(env)
        obs, _ = env.reset(seed=0)
        times = []
        for t in range(50):
            actions = policy.act(obs)
            t0 = time.perf_counter()
            obs, *_ = env.step(actions)
            if t >= 10:
                times.append(time.perf_counter() - t0)
        ms[model] = round(1e3 * float(np.median(times)), 2)
    print(json.dumps({"root": root, "pairs": n, "ms": ms}))


if __name__ == "__main__":
    main(sys.argv[1:])
