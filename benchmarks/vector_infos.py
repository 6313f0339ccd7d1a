"""What the info dicts cost the batched world: its median step with and without them.

    python benchmarks/vector_infos.py [B] [N]

For each UAV model, ``aeroground_env.vector_env(B, n_pairs=N)`` (default B = 1024, N = 3)
unshielded with the env's info dicts and with ``infos="none"``, and shielded with
``ShieldConfig(infos="summary")`` and ``infos="none"``: the median of 50 steps of random actions
after 5 untimed, ms, and agent-steps/s. One JSON line per row; compare rows of one run.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import numpy as np


def settings() -> list[tuple[str, dict[str, Any]]]:
    from shields import ShieldConfig

    return [("off, env infos", {}), ("off, infos none", {"infos": "none"}),
            ("on, summary", {"shield": ShieldConfig(infos="summary")}),
            ("on, none", {"shield": ShieldConfig(infos="none")})]


def main(argv: list[str]) -> None:
    import aeroground_env

    b = int(argv[0]) if argv else 1024
    n = int(argv[1]) if len(argv) > 1 else 3
    for model in ("kinematic", "dynamic"):
        for label, kwargs in settings():
            env = aeroground_env.vector_env(b, seed=0, n_pairs=n, uav_model=model, **kwargs)
            env.reset()
            actions = np.random.default_rng(0).uniform(-1, 1, (55, env.num_envs, 3))
            times = []
            for t, act in enumerate(actions.astype(np.float32)):
                t0 = time.perf_counter()
                env.step(act)
                if t >= 5:
                    times.append(time.perf_counter() - t0)
            ms = 1e3 * float(np.median(times))
            print(json.dumps({"model": model, "setting": label, "copies": b, "pairs": n,
                              "ms": round(ms, 2),
                              "agent_steps_per_s": round(env.num_envs / ms * 1e3)}))


if __name__ == "__main__":
    main(sys.argv[1:])
