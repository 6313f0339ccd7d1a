"""The shielded step at each info level against the bare env, one process, alternating steps.

    python benchmarks/levels.py [ROOT] [N] [MODEL]

ROOT: the checkout whose code is timed (default: this one), e.g. a ``git worktree`` of an older
commit to compare with; one from before the info levels times its one shield (``lazy``: infos
built on first read, unread). Prints one JSON line: median step times (ms) over 35 steps after
10 untimed, and each shield's cost over the bare step, us per agent.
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
    model = argv[2] if len(argv) > 2 else "kinematic"
    sys.path.insert(0, root)
    import aeroground_env
    from agents import NominalPolicy
    from shields import CBFShield, ShieldConfig

    kw = dict(n_pairs=n, uav_model=model, landing_time=2.0, max_cycles=400)
    envs = {"env": aeroground_env.parallel_env(**kw)}
    if "infos" in ShieldConfig.__dataclass_fields__:
        for level in ("off", "summary", "full"):
            envs[level] = CBFShield(aeroground_env.parallel_env(**kw), ShieldConfig(infos=level))
    else:
        envs["lazy"] = CBFShield(aeroground_env.parallel_env(**kw))
    policy = NominalPolicy(envs["env"])
    current = {k: e.reset(seed=0)[0] for k, e in envs.items()}
    times: dict[str, list[float]] = {k: [] for k in envs}
    for t in range(45):
        for k, env in envs.items():
            actions = policy.act(current[k])
            t0 = time.perf_counter()
            current[k], *_ = env.step(actions)
            if t >= 10:
                times[k].append(time.perf_counter() - t0)
    ms = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    over = {k: round((v - ms["env"]) * 1e3 / (2 * n), 2) for k, v in ms.items() if k != "env"}
    print(json.dumps({"root": root, "pairs": n, "model": model,
                      "ms": {k: round(v, 2) for k, v in ms.items()}, "us_per_agent": over}))


if __name__ == "__main__":
    main(sys.argv[1:])
