"""``python -m benchmarks.vector``: agent-steps/s of the native vector env against SuperSuit's.

With random actions and the shield on, for each N (pairs) and UAV model: (a) today's training
path, ``train.vec.make_vec_env`` over ``copies`` (8) copies of ``CBFShield(parallel_env(...))``,
and (b) the native vector env (what ``aeroground_env.vector_env(B, n_pairs=N, ...)`` builds)
with B in ``batches`` (1, 8, 64; B = 64 at N >= 10 only with ``--all``: one step of it is 64
shielded env steps). Both paths get the same copies, a :class:`TimedShield`, which also yields
each path's own overhead: the time per copy-step spent outside the shield's ``step`` and
``reset`` (auto-resets happen within the timed steps).

An agent-step is one slot of one vector step (B * 2N per step); only the ``step`` calls are
timed. Each row is timed in ``rounds`` alternating slices of ``seconds / rounds`` (after
``warmup`` steps) and the best slice counts, so that a burst of load from another process on a
shared machine hits one slice rather than one row. The ratio is (b) over (a) at the same N and
model. ``--quick``: N = 3, B in (1, 8), short slices; ``--json``: the result as JSON instead of
the table.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from functools import partial
from typing import Any, ClassVar

import numpy as np

import aeroground_env
from aeroground_env import AeroGroundVecEnv
from benchmarks.bench import machine
from shields import CBFShield, ShieldConfig


@dataclass(frozen=True)
class VectorBenchConfig:
    """What to measure."""

    pairs: tuple[int, ...] = (3, 10)
    """Numbers N of UAV-UGV pairs."""
    models: tuple[str, ...] = ("kinematic", "dynamic")
    """UAV models."""
    batches: tuple[int, ...] = (1, 8, 64)
    """B, env copies of the native vector env."""
    copies: int = 8
    """Env copies of the SuperSuit pipeline (today's training default)."""
    seconds: float = 3.0
    """Timed seconds per row, split into ``rounds`` slices that alternate between the rows of
    one N and model; the fastest slice of a row counts."""
    rounds: int = 3
    warmup: int = 2
    """Untimed vector steps first."""
    max_cycles: int = 100
    """Episode length: auto-resets happen inside the timed steps (a row of B copies resets
    about B / max_cycles copies per step, as in training)."""
    full: bool = False
    """Also B = 64 at N >= 10 (one step of it is 64 shielded steps of a large env)."""


class TimedShield(CBFShield):
    """``CBFShield`` that adds the seconds spent in its ``step`` and ``reset`` to ``spent[0]``
    (shared by every instance, SuperSuit's clones included): what is left of a vector step is
    the vector env's own overhead."""

    spent: ClassVar[list[float]] = [0.0]

    def step(self, actions: Any) -> tuple[dict, dict, dict, dict, dict]:
        t0 = time.perf_counter()
        try:
            return super().step(actions)
        finally:
            TimedShield.spent[0] += time.perf_counter() - t0

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        t0 = time.perf_counter()
        try:
            return super().reset(seed=seed, options=options)
        finally:
            TimedShield.spent[0] += time.perf_counter() - t0


def _shielded_copy(n: int, model: str, max_cycles: int) -> TimedShield:
    return TimedShield(aeroground_env.parallel_env(n_pairs=n, uav_model=model,
                                                   max_cycles=max_cycles), ShieldConfig())


def _builders(n: int, model: str, cfg: VectorBenchConfig) -> list[tuple[str, int, Callable]]:
    """(path, copies, make) of every row at one N and model (``AeroGroundVecEnv`` of shielded
    copies is what ``vector_env(b, n_pairs=n, ...)`` builds, with the timed shield)."""
    from train.vec import make_vec_env

    rows: list[tuple[str, int, Callable]] = [
        ("supersuit", cfg.copies,
         partial(make_vec_env, partial(_shielded_copy, n, model, cfg.max_cycles), cfg.copies, 0))]
    for b in cfg.batches:
        if b >= 64 and n >= 10 and not cfg.full:
            continue
        rows.append(("vector_env", b, partial(AeroGroundVecEnv, partial(
            _shielded_copy, n, model, cfg.max_cycles), b, seed=0)))
    return rows


class _Timer:
    """Steps one vector env with random actions; ``run(seconds)`` -> agent-steps/s."""

    def __init__(self, venv: Any, copies: int, seed: int) -> None:
        self.venv, self.copies = venv, copies
        self.rng = np.random.default_rng(seed)
        venv.reset()
        self.steps = 0
        self.overhead: list[float] = []  # seconds per copy-step outside the shield, per slice

    def step(self) -> float:
        """One vector step with fresh random actions -> its seconds (drawing them excluded)."""
        actions = self.rng.uniform(-1.0, 1.0, (self.venv.num_envs, 3)).astype(np.float32)
        t0 = time.perf_counter()
        self.venv.step(actions)
        self.steps += 1
        return time.perf_counter() - t0

    def run(self, seconds: float) -> float:
        steps, elapsed, t0 = 0, 0.0, time.perf_counter()
        TimedShield.spent[0] = 0.0
        while steps < 1 or time.perf_counter() - t0 < seconds:
            elapsed += self.step()
            steps += 1
        self.overhead.append((elapsed - TimedShield.spent[0]) / (steps * self.copies))
        return steps * self.venv.num_envs / elapsed


def measure(n: int, model: str, cfg: VectorBenchConfig) -> list[dict[str, Any]]:
    """Every row at one N and model, timed in alternating slices."""
    specs = _builders(n, model, cfg)
    timers = []
    for _, copies, make in specs:
        timer = _Timer(make(), copies, seed=0)
        for _ in range(cfg.warmup):
            timer.step()
        timers.append(timer)
    best = [0.0] * len(specs)
    for _ in range(cfg.rounds):
        for i, timer in enumerate(timers):
            best[i] = max(best[i], timer.run(cfg.seconds / cfg.rounds))
    base = best[0]
    rows = []
    for (path, copies, _), rate, timer in zip(specs, best, timers, strict=True):
        timer.venv.close()
        rows.append({"pairs": n, "model": model, "path": path, "copies": copies,
                     "slots": timer.venv.num_envs, "steps": timer.steps,
                     "agent_steps_per_s": rate, "vs_supersuit": rate / base,
                     "overhead_us_per_copy_step": 1e6 * float(np.median(timer.overhead))})
    return rows


def run(cfg: VectorBenchConfig) -> dict[str, Any]:
    rows = [row for n in cfg.pairs for model in cfg.models for row in measure(n, model, cfg)]
    return {"machine": machine(), "config": asdict(cfg), "rows": rows}


def table(result: dict[str, Any]) -> str:
    """Plain-text report, one line per row."""
    head = ("N", "model", "path", "copies", "slots", "steps", "agent-steps/s", "vs (a)",
            "overhead us")
    lines = ["  ".join(f"{h:>13}" for h in head)]
    for r in result["rows"]:
        label = "(a) supersuit" if r["path"] == "supersuit" else "(b) vector_env"
        vals = (r["pairs"], r["model"], label, r["copies"], r["slots"], r["steps"],
                f"{r['agent_steps_per_s']:.0f}", f"{r['vs_supersuit']:.2f}",
                f"{r['overhead_us_per_copy_step']:.0f}")
        lines.append("  ".join(f"{v:>13}" for v in vals))
    m, c = result["machine"], result["config"]
    lines.append(f"random actions, shield on, max_cycles={c['max_cycles']}; best of "
                 f"{c['rounds']} slices of {c['seconds'] / c['rounds']:.2f} s per row; overhead: "
                 f"us per copy-step outside CBFShield step/reset (median over slices)")
    lines.append(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
                 f"NumPy {m['numpy']}")
    return "\n".join(lines)


QUICK = VectorBenchConfig(pairs=(3,), batches=(1, 8), seconds=0.6, rounds=2, warmup=1)


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.vector", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a small run (N = 3, B in 1, 8)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--seconds", type=float, help="timed seconds per row")
    p.add_argument("--all", action="store_true", help="also B = 64 at N >= 10")
    args = p.parse_args(argv)
    cfg = QUICK if args.quick else VectorBenchConfig()
    if args.seconds is not None:
        cfg = replace(cfg, seconds=args.seconds)
    cfg = replace(cfg, full=args.all)
    result = run(cfg)
    print(json.dumps(result, indent=2) if args.json else table(result))


if __name__ == "__main__":
    main()
