"""Where the shielded step goes: a timer around each of the shield's parts, on the PettingZoo
shield or on the batched world.

    python benchmarks/shield_parts.py [N] [MODEL] [B]

N pairs (default 1000), MODEL (default kinematic). Without B: ``CBFShield(parallel_env(...))``
at summary infos, the nominal policy's actions, the landing signal at 2 s. With B: the batched
world ``vector_env(B, shield=ShieldConfig(infos="none"))`` on random actions (what training
samples with). The default QP backend; 40 steps after 10, with the collector off (its full
passes would land in whichever part allocates). Each part is timed by wrapping its function
(:data:`PARTS`; a part inside another is counted in both), the step as a whole too. Prints one
JSON line: the median ms per step of each part (a part called twice a step, e.g. the QP of
each agent kind, is summed per step), and the shield's four parts' sum, per step and per
agent (us).
"""

from __future__ import annotations

import contextlib
import functools
import gc
import importlib
import json
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

PARTS: tuple[tuple[str, str, str], ...] = (
    ("env", "aeroground_env.world", "World.advance"),
    ("env", "aeroground_env.world", "World.sense"),
    ("shield", "shields.step", "ShieldStep.filter_actions"),
    ("shield", "shields.step", "ShieldStep.select"),
    ("shield", "shields.step", "ShieldStep.report"),
    ("shield", "shields.step", "ShieldStep.extend_infos"),
    ("filter", "shields.filter", "ShieldFilter._forecast"),
    ("filter", "shields.watcher", "Watcher.uav_rows"),
    ("filter", "shields.watcher", "quadrotor_pair_rows"),
    ("filter", "shields.watcher", "first_order_pair_rows"),
    ("filter", "shields.filter", "ShieldFilter._solve"),
    ("select", "shields.watcher", "Watcher.select_data"),
    ("select", "shields.watcher", "Watcher.escape_speeds"),
    ("select", "shields.constraints", "pack"),
    ("select", "shields.watcher", "Watcher.fresh_rows"),
)
"""(group, module, function or Class.method) of each timed part: the world's two parts, the
shield's four (what both faces call, :class:`shields.step.ShieldStep`), and parts within the
filtering and the selection. A module function is timed in the module it is looked up from."""


def _wrap(owner: Any, name: str, label: str, times: dict[str, list[float]]) -> Callable[[], None]:
    """Replace ``owner.name`` by a timed call that appends its seconds to ``times[label]``;
    returns what puts the original back."""
    raw = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
    static = isinstance(raw, staticmethod)
    func: Callable[..., Any] = raw.__func__ if static else raw

    @functools.wraps(func)
    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return func(*args, **kwargs)
        finally:
            times[label].append(time.perf_counter() - t0)

    setattr(owner, name, staticmethod(timed) if static else timed)
    return lambda: setattr(owner, name, raw)


@contextlib.contextmanager
def timed_parts(times: dict[str, list[float]]) -> Iterator[None]:
    """Every part of :data:`PARTS` timed into ``times`` (label -> seconds of each call) within
    the block, put back after it."""
    undo = []
    try:
        for _, module, path in PARTS:
            owner: Any = importlib.import_module(module)
            if "." in path:  # Class.method
                owner = getattr(owner, path.split(".")[0])
            undo.append(_wrap(owner, path.rsplit(".", 1)[-1], path, times))
        yield
    finally:
        for put_back in reversed(undo):
            put_back()


def main(argv: list[str]) -> None:
    n = int(argv[0]) if argv else 1000
    model = argv[1] if len(argv) > 1 else "kinematic"
    copies = int(argv[2]) if len(argv) > 2 else None
    times: dict[str, list[float]] = defaultdict(list)
    with timed_parts(times):
        ms = _run(n, model, copies, times)
    shield = sum(ms.get(path, 0.0) for group, _, path in PARTS if group == "shield")
    print(json.dumps({"pairs": n, "model": model, "copies": copies, "ms": ms,
                      "shield_ms": round(shield, 3),
                      "shield_us_per_agent": round(1e3 * shield / (2 * n * (copies or 1)), 3)}))


def _run(n: int, model: str, copies: int | None, times: dict[str, list[float]]
         ) -> dict[str, float]:
    """50 steps of the env :func:`main` describes, the parts timed into ``times``: the median
    ms per step of each part that was called."""
    import aeroground_env
    from agents import NominalPolicy
    from shields import CBFShield, ShieldConfig

    if copies is None:
        env = CBFShield(aeroground_env.parallel_env(n_pairs=n, uav_model=model, landing_time=2.0),
                        ShieldConfig(infos="summary"))
        policy = NominalPolicy(env)
        obs, _ = env.reset(seed=0)

        def step() -> None:
            nonlocal obs
            actions = policy.act(obs)
            t0 = time.perf_counter()
            obs, *_ = env.step(actions)
            times["step"].append(time.perf_counter() - t0)
    else:
        venv = aeroground_env.vector_env(copies, shield=ShieldConfig(infos="none"), seed=0,
                                         n_pairs=n, uav_model=model)
        venv.reset()
        rng = np.random.default_rng(0)
        acts = [rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32) for _ in range(4)]

        def step() -> None:
            t0 = time.perf_counter()
            venv.step(acts[len(times["step"]) % 4])
            times["step"].append(time.perf_counter() - t0)

    labels = ["step", *(path for _, _, path in PARTS)]
    per_step: dict[str, list[float]] = defaultdict(list)  # each part's seconds per step
    enabled = gc.isenabled()
    gc.disable()
    try:
        for t in range(50):
            before = {k: len(v) for k, v in times.items()}
            step()
            if t >= 10:  # every part every step (0: not called), so that medians align
                for k in labels:
                    per_step[k].append(sum(times[k][before.get(k, 0):]))
    finally:
        if enabled:
            gc.enable()
    return {k: round(1e3 * float(np.median(per_step[k])), 3) for k in labels
            if any(per_step[k])}  # the parts this model calls


if __name__ == "__main__":
    main(sys.argv[1:])
