"""How often a step builds the snapshot's k-d tree, and how many points the observations'
nearest list queries again, for a checkout.

    python benchmarks/tree_builds.py [ROOT] [N,N,...]

ROOT: the checkout whose code runs (default: this one), e.g. a ``git worktree`` of an older
commit. For each N (default 10,100,1000) and UAV model: 150 steps of the nominal policy (the
landing signal at 6 s) of the bare env and of ``CBFShield`` at its defaults, the tree's
constructor counted (:attr:`aeroground_env.state.WorldState.body_tree`); and the batched world
(``vector_env(1024, n_pairs=3)``, shield at ``infos="none"``, random actions), 50 steps after
5. Prints one JSON line per setting: the trees built, the ms a step their construction took,
and the points queried again per step.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> None:
    root = argv[0] if argv else str(Path(__file__).resolve().parents[1])
    sizes = [int(x) for x in argv[1].split(",")] if len(argv) > 1 else [10, 100, 1000]
    sys.path.insert(0, root)
    import aeroground_env
    import aeroground_env.state as state
    from agents import NominalPolicy
    from shields import CBFShield, ShieldConfig

    built, spent = [0], [0.0]
    tree = state.cKDTree

    def counted(*args, **kwargs):
        built[0] += 1
        t0 = time.perf_counter()
        try:
            return tree(*args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t0

    state.cKDTree = counted
    for n in sizes:
        for model in ("kinematic", "dynamic"):
            for shielded in (False, True):
                env = aeroground_env.parallel_env(n_pairs=n, uav_model=model, landing_time=6.0,
                                                  max_cycles=400)
                env = CBFShield(env) if shielded else env
                policy, world = NominalPolicy(env), env.unwrapped.world
                obs, _ = env.reset(seed=0)
                built[0], spent[0], queried = 0, 0.0, world._nearest.queried
                for _ in range(150):
                    obs, *_ = env.step(policy.act(obs))
                print(json.dumps({"root": root, "pairs": n, "model": model, "shield": shielded,
                                  "steps": 150, "trees": built[0],
                                  "tree_ms_per_step": round(1e3 * spent[0] / 150, 3),
                                  "queried_per_step": round(
                                      (world._nearest.queried - queried) / 150, 2)}))
    venv = aeroground_env.vector_env(1024, shield=ShieldConfig(infos="none"), seed=0, n_pairs=3)
    venv.reset()
    actions = np.random.default_rng(0).uniform(
        -1, 1, (venv.num_envs, *venv.action_space.shape)).astype(np.float32)
    for _ in range(5):
        venv.step(actions)
    built[0], spent[0] = 0, 0.0
    for _ in range(50):
        venv.step(actions)
    print(json.dumps({"root": root, "pairs": 3, "copies": 1024, "shield": True, "steps": 50,
                      "trees": built[0], "tree_ms_per_step": round(1e3 * spent[0] / 50, 3)}))


if __name__ == "__main__":
    main(sys.argv[1:])
