"""The shielded batched world's step time of a checkout, for comparisons across commits.

    python benchmarks/vector_step.py [ROOT] [MODEL] [B] [N]

ROOT: the checkout whose code is timed (default: this one), e.g. a ``git worktree`` of an older
commit; run it for each checkout in turn, alternating. Prints one JSON line: the median step
(ms) over 40 steps after 5 untimed and the agent-steps/s, ``vector_env(B, n_pairs=N,
uav_model=MODEL)`` (defaults kinematic, 1024, 3) with the shield at ``infos="none"`` (what
training samples with) and the reference QP backend ``fast``, random actions.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> None:
    root = argv[0] if argv else str(Path(__file__).resolve().parents[1])
    model = argv[1] if len(argv) > 1 else "kinematic"
    b, n = (int(argv[2]) if len(argv) > 2 else 1024), (int(argv[3]) if len(argv) > 3 else 3)
    sys.path.insert(0, root)
    import aeroground_env
    from shields import ShieldConfig

    venv = aeroground_env.vector_env(b, shield=ShieldConfig(infos="none", backend="fast"),
                                     seed=0, n_pairs=n, uav_model=model)
    venv.reset()
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32) for _ in range(4)]
    times = []
    for t in range(45):
        t0 = time.perf_counter()
        venv.step(actions[t % 4])
        if t >= 5:
            times.append(time.perf_counter() - t0)
    step = float(np.median(times))
    print(json.dumps({"root": root, "model": model, "copies": b, "pairs": n,
                      "ms": round(1e3 * step, 2),
                      "agent_steps_per_s": round(venv.num_envs / step)}))


if __name__ == "__main__":
    main(sys.argv[1:])
