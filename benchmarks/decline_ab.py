"""One compiled kernel against the path it replaces, side by side in one process.

    python -m benchmarks.decline_ab KERNEL PART [--model M] [--room default|crowd] [--bare]
                                     [--pairs N] [--steps S]

KERNEL: a kernel wrapper, ``module:function`` (e.g. ``shields.compiled:shared_escape_speeds``);
PART: the function to time, ``module:function`` or ``module:Class.method`` (e.g.
``shields.watcher:Watcher.select_data``). Two identical envs of N pairs (default 1000) of the
model (default dynamic) in the bench's room (``benchmarks.bench``: the default one, or the
crowd of ``crowd_kwargs``), shielded at summary infos unless ``--bare``, stepped on the nominal
policy's actions in a seeded random order (S steps each, default 85, after 5 each): one with
the kernel, the other with it declining (``Decline``: the caller's NumPy path answers, the same
bits). The collector's heap is frozen while they run. Prints one JSON line: the medians (ms) of
the step and of the part per step, each side, and their ratios.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import json
import time
from typing import Any

import numpy as np


def _owner(path: str) -> tuple[Any, str]:
    """(object, attribute) of ``module:function`` or ``module:Class.method``."""
    module, _, name = path.partition(":")
    owner: Any = importlib.import_module(module)
    *outer, attr = name.split(".")
    for part in outer:
        owner = getattr(owner, part)
    return owner, attr


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("kernel")
    parser.add_argument("part")
    parser.add_argument("--model", default="dynamic")
    parser.add_argument("--room", choices=("default", "crowd"), default="default")
    parser.add_argument("--bare", action="store_true")
    parser.add_argument("--pairs", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=85)
    args = parser.parse_args(argv)

    import aeroground_env
    from agents import NominalPolicy
    from benchmarks.bench import BenchConfig, _env_kwargs, crowd_kwargs
    from shields import CBFShield, ShieldConfig

    k_owner, k_name = _owner(args.kernel)
    kernel, decline_error = getattr(k_owner, k_name), importlib.import_module(
        args.kernel.partition(":")[0]).Decline

    def decline(*_: Any, **__: Any) -> Any:
        raise decline_error

    p_owner, p_name = _owner(args.part)
    part = p_owner.__dict__[p_name] if isinstance(p_owner, type) else getattr(p_owner, p_name)
    spent: list[float] = []

    def timed(*a: Any, **k: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return part(*a, **k)
        finally:
            spent.append(time.perf_counter() - t0)

    cfg = BenchConfig(steps=args.steps)
    room = (crowd_kwargs if args.room == "crowd" else _env_kwargs)(args.pairs, args.model, cfg)

    def make() -> Any:
        env = aeroground_env.parallel_env(**room)
        return env if args.bare else CBFShield(env, ShieldConfig(infos="summary"))

    sides = ("declined", "kernel")
    envs = [make() for _ in sides]
    policies = [NominalPolicy(env) for env in envs]
    obs = [env.reset(seed=0)[0] for env in envs]
    times: dict[str, dict[str, list[float]]] = {s: {"step": [], "part": []} for s in sides}
    order = np.random.default_rng(0).permutation(np.repeat([0, 1], args.steps + 5))
    seen = [0, 0]
    setattr(p_owner, p_name, staticmethod(timed) if isinstance(part, staticmethod) else timed)
    gc.collect()
    gc.freeze()
    try:
        for k in order:
            setattr(k_owner, k_name, kernel if k else decline)
            actions = policies[k].act(obs[k])
            before = len(spent)
            t0 = time.perf_counter()
            obs[k], *_ = envs[k].step(actions)
            step = time.perf_counter() - t0
            seen[k] += 1
            if seen[k] > 5:
                times[sides[k]]["step"].append(step)
                times[sides[k]]["part"].append(sum(spent[before:]))
    finally:
        gc.unfreeze()
        setattr(k_owner, k_name, kernel)
        setattr(p_owner, p_name, part)
    med = {s: {key: round(1e3 * float(np.median(v)), 3) for key, v in t.items()}
           for s, t in times.items()}
    print(json.dumps({"kernel": args.kernel, "part": args.part, "model": args.model,
                      "room": args.room, "shielded": not args.bare, "pairs": args.pairs,
                      "steps": args.steps, "ms": med,
                      "step_ratio": round(med["kernel"]["step"] / med["declined"]["step"], 3),
                      "part_ratio": round(med["kernel"]["part"] / med["declined"]["part"], 3)}))


if __name__ == "__main__":
    main()
