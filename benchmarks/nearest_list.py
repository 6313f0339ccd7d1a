"""The observations' kept nearest list with its compiled kernels against NumPy's, side by side.

    python benchmarks/nearest_list.py [N] [STEPS]

(1) Two identical bare envs of N pairs (default 1000) per UAV model, the nominal policy, the
landing signal at 6 s, stepped in a seeded random order in one process (STEPS each, default
120, after 10): one takes the kernels as the process chose them, the other the list's NumPy
reference (``pairs.nearest_step`` and ``pairs.nearest_by_distance`` as NumPy computes them, at
most ``BRUTE_FORCE_MAX`` points answered without the tree). Medians and means of
``NearestList.query`` and of the step, ms, and the trees each built. (2) The cost the kernels'
limit ``COMPILED_BRUTE_FORCE_MAX`` weighs: R points' c = 20 nearest among P by the kernel's
pass over every point against building the tree and querying it (best of 5 x 20 calls, us).
Prints JSON lines. Needs the env's kernels (numba's cache: ``python -m aeroground_env.compiled``).
"""

from __future__ import annotations

import gc
import json
import sys
import time
import timeit
from typing import Any

import numpy as np


def _side_by_side(n: int, steps: int, model: str) -> dict[str, Any]:
    import aeroground_env
    from aeroground_env import compiled, pairs, state
    from agents import NominalPolicy

    kernels = {name: getattr(compiled, name) for name in ("nearest_step", "nearest_by_distance")}

    def decline(*_: Any, **__: Any) -> Any:
        raise compiled.Decline

    query = pairs.NearestList.query
    tree = state.cKDTree
    spent: list[float] = []
    built = [0]

    def timed(self: Any, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return query(self, *args, **kwargs)
        finally:
            spent.append(time.perf_counter() - t0)

    def counted(*args: Any, **kwargs: Any) -> Any:
        built[0] += 1
        return tree(*args, **kwargs)

    def use(side: str) -> None:
        for name, kernel in kernels.items():
            setattr(compiled, name, kernel if side == "compiled" else decline)
        pairs.COMPILED_BRUTE_FORCE_MAX = limit if side == "compiled" else pairs.BRUTE_FORCE_MAX

    limit = pairs.COMPILED_BRUTE_FORCE_MAX
    sides = ("numpy", "compiled")
    envs = [aeroground_env.parallel_env(n_pairs=n, uav_model=model, landing_time=6.0,
                                        max_cycles=10 * steps) for _ in sides]
    policies = [NominalPolicy(env) for env in envs]
    obs = [env.reset(seed=0)[0] for env in envs]
    figures: dict[str, dict[str, list[float]]] = {s: {"query": [], "step": []} for s in sides}
    trees = dict.fromkeys(sides, 0)
    order = np.random.default_rng(0).permutation(np.repeat([0, 1], steps + 10))
    pairs.NearestList.query, state.cKDTree = timed, counted
    gc.collect()
    gc.freeze()
    try:
        seen = [0, 0]
        for k in order:
            side = sides[k]
            use(side)
            actions = policies[k].act(obs[k])
            before, trees_before = len(spent), built[0]
            t0 = time.perf_counter()
            obs[k], *_ = envs[k].step(actions)
            step = time.perf_counter() - t0
            seen[k] += 1
            if seen[k] > 10:
                figures[side]["query"].append(sum(spent[before:]))
                figures[side]["step"].append(step)
                trees[side] += built[0] - trees_before
    finally:
        gc.unfreeze()
        use("compiled")
        pairs.NearestList.query, state.cKDTree = query, tree
    out: dict[str, Any] = {"pairs": n, "model": model, "steps": steps}
    for side in sides:
        f = figures[side]
        out[side] = {"query_ms_median": round(1e3 * float(np.median(f["query"])), 3),
                     "query_ms_mean": round(1e3 * float(np.mean(f["query"])), 3),
                     "step_ms_median": round(1e3 * float(np.median(f["step"])), 3),
                     "trees": trees[side]}
    out["step_ratio"] = round(out["compiled"]["step_ms_median"]
                              / out["numpy"]["step_ms_median"], 3)
    return out


TABLE: tuple[tuple[int, ...], tuple[int, ...]] = ((256, 2000, 20000), (16, 32, 64, 128))
"""The points P and the points queried again R of the second part."""


def _brute_force_against_the_tree() -> list[dict[str, Any]]:
    from scipy.spatial import cKDTree

    from aeroground_env import compiled

    rng = np.random.default_rng(0)
    rows_out = []
    for p in TABLE[0]:
        points = rng.uniform(0.0, 100.0, size=(p, 3)) * (1.0, 1.0, 0.05)
        for r in TABLE[1]:
            rows = rng.choice(p, size=r, replace=False)
            brute = _best(lambda x=points, i=rows: compiled.nearest_by_distance(x, i, 20))
            tree = _best(lambda x=points, i=rows: cKDTree(x).query(x[i], k=20))
            rows_out.append({"points": p, "rows": r, "kernel_us": round(1e6 * brute, 1),
                             "tree_build_and_query_us": round(1e6 * tree, 1)})
    return rows_out


def _best(call: Any) -> float:
    """Seconds per call, best of 5 rounds of 20."""
    return min(timeit.repeat(call, number=20, repeat=5)) / 20


def main(argv: list[str]) -> None:
    from aeroground_env import kernels

    n = int(argv[0]) if argv else 1000
    steps = int(argv[1]) if len(argv) > 1 else 120
    if kernels.compiled_for(max(2 * n, kernels.MIN_ROWS)) is None:
        raise SystemExit("needs the env's compiled kernels (python -m aeroground_env.compiled)")
    if 2 * n < kernels.MIN_ROWS:
        raise SystemExit(f"N = {n}: worlds under {kernels.MIN_ROWS} agents take NumPy anyway")
    for model in ("kinematic", "dynamic"):
        print(json.dumps(_side_by_side(n, steps, model)))
    for row in _brute_force_against_the_tree():
        print(json.dumps(row))


if __name__ == "__main__":
    main(sys.argv[1:])
