"""Where the shielded step goes: a timer around each of the shield's parts, on the PettingZoo
shield or on the batched world.

    python benchmarks/shield_parts.py [N] [MODEL] [B] [--rows-ab]

N pairs (default 1000), MODEL (default kinematic). Without B: ``CBFShield(parallel_env(...))``
at summary infos, the nominal policy's actions, the landing signal at 2 s. With B: the batched
world ``vector_env(B, shield=ShieldConfig(infos="none"))`` on random actions (what training
samples with). The default QP backend; 40 steps after 10, with the collector off (its full
passes would land in whichever part allocates). Each part is timed by wrapping its function
(:data:`PARTS`; a part inside another is counted in both), the step as a whole too. Prints one
JSON line: the median ms per step of each part (a part called twice a step, e.g. the QP of
each agent kind, is summed per step), and the shield's four parts' sum, per step and per
agent (us). ``--rows-ab``: the steps take the shield's compiled pair rows
(:mod:`shields.compiled`, where the env's kernels run) or NumPy's, which give the same bits, so
both see the same episode, 50 steps each in a seeded random order (not alternately: an
episode's steps are not alike, and alternation gives each side one parity's): the figures of
each side by side (``"numpy"``, ``"compiled"``) and the ratio of their shields' sums.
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
    ("filter", "shields.filter", "ShieldFilter._stage"),
    ("filter", "shields.filter", "ShieldFilter._solve"),
    ("select", "shields.watcher", "Watcher.select_data"),
    ("select", "shields.watcher", "Watcher.escape_speeds"),
    ("select", "shields.constraints", "pack"),
    ("select", "shields.watcher", "Watcher.fresh_rows"),
    ("pairs", "aeroground_env.pairs", "PairList.within"),
)
"""(group, module, function or Class.method) of each timed part: the world's two parts, the
shield's four (what both faces call, :class:`shields.step.ShieldStep`), and parts within the
filtering and the selection, and the kept pair lists' answers (the env's contacts and the
Watcher's candidates, summed). A module function is timed in the module it is looked up
from."""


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
    ab = "--rows-ab" in argv
    argv = [a for a in argv if a != "--rows-ab"]
    n = int(argv[0]) if argv else 1000
    model = argv[1] if len(argv) > 1 else "kinematic"
    copies = int(argv[2]) if len(argv) > 2 else None
    times: dict[str, list[float]] = defaultdict(list)
    with timed_parts(times):
        runs = _run(n, model, copies, times, ROWS if ab else (None,))
    out: dict[str, Any] = {"pairs": n, "model": model, "copies": copies}
    for rows, ms in runs.items():
        shield = sum(ms.get(path, 0.0) for group, _, path in PARTS if group == "shield")
        figures = {"ms": ms, "shield_ms": round(shield, 3),
                   "shield_us_per_agent": round(1e3 * shield / (2 * n * (copies or 1)), 3)}
        out.update(figures if rows is None else {rows: figures})
    if ab:
        out["shield_ratio"] = round(out["numpy"]["shield_ms"] / out["compiled"]["shield_ms"], 3)
    print(json.dumps(out))


ROWS = ("numpy", "compiled")
"""The two sides of ``--rows-ab``: the shield's pair rows from NumPy or its compiled kernels."""


def _use_rows(rows: str | None) -> None:
    """The shield's pair rows from ``rows`` ("numpy", "compiled"; None: as the process
    decided), by setting the companion's decision (:mod:`aeroground_env.kernels`)."""
    from aeroground_env import kernels

    if rows is None:
        return
    if rows == "compiled":
        if kernels.compiled_for(10**6) is None:
            raise SystemExit("--rows-ab needs the env's compiled kernels (numba's cache)")
        module = importlib.import_module("shields.compiled")
        kernels._companions["shields.compiled"] = module
    else:
        kernels._companions["shields.compiled"] = None


def _run(n: int, model: str, copies: int | None, times: dict[str, list[float]],
         modes: tuple[str | None, ...]) -> dict[str | None, dict[str, float]]:
    """50 steps (per mode) of the env :func:`main` describes, the parts timed into ``times``:
    for each of the ``modes`` (:func:`_use_rows`, in a seeded random order), the median ms per
    step of each part that was called."""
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
    # each mode's seconds per step of each part
    per_step: dict[str | None, dict[str, list[float]]] = {m: defaultdict(list) for m in modes}
    # each mode's 50 steps in a seeded random order (the first 10 x len(modes) steps warm up)
    order = np.random.default_rng(0).permutation(np.repeat(np.arange(len(modes)), 50))
    enabled = gc.isenabled()
    gc.disable()
    try:
        for t, pick in enumerate(order):
            mode = modes[pick]
            _use_rows(mode)
            before = {k: len(v) for k, v in times.items()}
            step()
            if t >= 10 * len(modes):  # every part every step (0: not called): medians align
                for k in labels:
                    per_step[mode][k].append(sum(times[k][before.get(k, 0):]))
    finally:
        if enabled:
            gc.enable()
    return {mode: {k: round(1e3 * float(np.median(parts[k])), 3) for k in labels
                   if any(parts[k])}  # the parts this model calls
            for mode, parts in per_step.items()}


if __name__ == "__main__":
    main(sys.argv[1:])
