"""``python -m benchmarks.vector``: agent-steps/s of the env's training paths, side by side.

With random actions, shielded and unshielded, for each N (pairs) and UAV model:

* ``pettingzoo``: one ``CBFShield(parallel_env(...))`` (or the bare ``parallel_env``) stepped
  with dict actions, reset when its episode ends;
* ``supersuit``: the SuperSuit pipeline (the training path before the batched world, kept as
  the reference), ``train.vec.make_vec_env`` over ``copies`` (8) of them;
* ``per-copy``: :class:`aeroground_env.AeroGroundVecEnv` (one env object per copy) with B in
  ``per_copy`` (8);
* ``vector_env``: what ``aeroground_env.vector_env(B, shield=..., n_pairs=N, ...)`` returns, the
  batched world (:class:`shields.vec.ShieldedVecEnv`: one Watcher and one QP call per
  step across all copies), with B in ``batches`` (1, 8, 64, 256).

An agent-step is one slot of one vector step (B * 2N per step; the PettingZoo env counts the
agents it was given actions for); only ``step`` calls (and the PettingZoo env's resets) are
timed. Each row is timed in ``rounds`` alternating slices of ``seconds / rounds`` (after
``warmup`` steps) and the best slice counts, so that a burst of load from another process on a
shared machine hits one slice rather than one row. The ratio is a row's rate over the
``supersuit`` row's at the same N, model and shield setting.

The paths built from ``CBFShield`` objects get a :class:`TimedShield`, which also yields the
path's own overhead: the time per copy-step spent outside the shield's ``step`` and ``reset``
(auto-resets happen within the timed steps). The batched world and the unshielded paths have no
shield object to time: n/a.

Each row's peak memory comes from a fresh interpreter that builds the row alone
(``--no-memory`` leaves the column out). ``--quick``: N = 3, B in (1, 8, 64), short slices, no
memory column; ``--json``: the result as JSON instead of
the table. ``aeroground bench --vector`` prints the same table.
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
from benchmarks.bench import fresh_interpreter_value, machine, peak_rss_mb
from shields import CBFShield, ShieldConfig
from shields.qp import resolve
from train.heap import frozen_heap

SHIELD = ShieldConfig(infos="summary")
"""The shield of every shielded row: the default QP backend, summary infos, the per-agent
dicts a user's own SB3 loop would read (``aeroground train`` samples with ``infos="none"``,
faster: docs/speed.md)."""

ACCEPT_PAIRS, ACCEPT_RATIO = 3, 50.0
"""The target: ``vector_env`` at its largest B >= 50x the SuperSuit path at N = 3, shield on."""


@dataclass(frozen=True)
class VectorBenchConfig:
    """What to measure."""

    pairs: tuple[int, ...] = (3, 10)
    """Numbers N of UAV-UGV pairs."""
    models: tuple[str, ...] = ("kinematic", "dynamic")
    """UAV models."""
    batches: tuple[int, ...] = (1, 8, 64, 256)
    """B, env copies of ``vector_env`` (the batched world)."""
    per_copy: tuple[int, ...] = (8,)
    """B of the per-copy ``AeroGroundVecEnv`` (empty: no such rows)."""
    copies: int = 8
    """Env copies of the SuperSuit pipeline (the reference: training samples from the batched
    world)."""
    shield: tuple[bool, ...] = (True, False)
    """Shield settings (on, off)."""
    seconds: float = 2.0
    """Timed seconds per row, split into ``rounds`` slices that alternate between the rows of
    one N and model; the fastest slice of a row counts."""
    rounds: int = 4
    warmup: int = 2
    """Untimed steps first."""
    max_cycles: int = 100
    """Episode length: auto-resets happen inside the timed steps (a row of B copies resets
    about B / max_cycles copies per step, as in training)."""
    peers: bool = True
    """Also VMAS ``simple_spread`` (the speed peer, ``pip install vmas``) with 2N agents at each
    B of ``batches`` (B >= 8), beside the same N and model; "not installed" without it."""
    memory: bool = True
    """Also each row's peak memory: a fresh interpreter builds the row alone and steps it
    ``warmup + memory_steps`` times (:func:`row_peak_mb`)."""
    memory_steps: int = 20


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


def _copy(n: int, model: str, max_cycles: int, shield: bool) -> Any:
    """One PettingZoo env: ``TimedShield(parallel_env)`` or the bare ``parallel_env``."""
    env = aeroground_env.parallel_env(n_pairs=n, uav_model=model, max_cycles=max_cycles)
    return TimedShield(env, SHIELD) if shield else env


class _Timer:
    """Steps one env with random actions; ``run(seconds)`` -> agent-steps/s of one slice.

    ``timed``: the env's steps go through :class:`TimedShield` (``copies`` of them per step),
    so that the rest of a step is the path's own overhead."""

    def __init__(self, env: Any, copies: int, timed: bool, seed: int) -> None:
        self.env, self.copies, self.timed = env, copies, timed
        self.rng = np.random.default_rng(seed)
        self.steps = 0
        self.overhead: list[float] = []  # seconds per copy-step outside the shield, per slice

    def step(self) -> tuple[float, int]:
        """One step with fresh random actions -> (its seconds, drawing them excluded;
        agent-steps)."""
        raise NotImplementedError

    def close(self) -> None:
        self.env.close()

    def run(self, seconds: float) -> float:
        steps, agent_steps, elapsed, t0 = 0, 0, 0.0, time.perf_counter()
        TimedShield.spent[0] = 0.0
        while steps < 1 or time.perf_counter() - t0 < seconds:
            dt, k = self.step()
            elapsed, agent_steps, steps = elapsed + dt, agent_steps + k, steps + 1
        self.steps += steps
        if self.timed:
            self.overhead.append((elapsed - TimedShield.spent[0]) / (steps * self.copies))
        return agent_steps / elapsed


class _VecTimer(_Timer):
    """An SB3 ``VecEnv``: one (num_envs, 3) action array per step."""

    def __init__(self, env: Any, copies: int, timed: bool, seed: int) -> None:
        super().__init__(env, copies, timed, seed)
        self.slots = env.num_envs
        env.reset()

    def step(self) -> tuple[float, int]:
        actions = self.rng.uniform(-1.0, 1.0, (self.slots, 3)).astype(np.float32)
        t0 = time.perf_counter()
        self.env.step(actions)
        return time.perf_counter() - t0, self.slots


class _ParallelTimer(_Timer):
    """A PettingZoo parallel env: dict actions for its live agents, reset (timed) once none is
    left."""

    def __init__(self, env: Any, copies: int, timed: bool, seed: int) -> None:
        super().__init__(env, copies, timed, seed)
        self.slots = len(env.possible_agents)
        self.dims = {a: env.action_space(a).shape[0] for a in env.possible_agents}
        env.reset(seed=seed)

    def step(self) -> tuple[float, int]:
        dt = 0.0
        if not self.env.agents:
            t0 = time.perf_counter()
            self.env.reset()
            dt = time.perf_counter() - t0
        draws = self.rng.uniform(-1.0, 1.0, (len(self.env.agents), 3)).astype(np.float32)
        actions = {a: u[:self.dims[a]] for a, u in zip(self.env.agents, draws, strict=True)}
        t0 = time.perf_counter()
        self.env.step(actions)
        return dt + time.perf_counter() - t0, len(actions)


class _VmasTimer(_Timer):
    """VMAS ``simple_spread`` with ``agents`` agents in ``copies`` worlds on the CPU (torch):
    random actions, every world reset together at ``max_cycles``."""

    def __init__(self, copies: int, agents: int, max_cycles: int, seed: int) -> None:
        import vmas

        env = vmas.make_env("simple_spread", num_envs=copies, device="cpu",
                            continuous_actions=True, seed=seed, n_agents=agents)
        super().__init__(env, copies, False, seed)
        self.slots, self.max_cycles, self.t = copies * agents, max_cycles, 0
        env.reset()

    def step(self) -> tuple[float, int]:
        dt = 0.0
        if self.t == self.max_cycles:
            t0 = time.perf_counter()
            self.env.reset()
            dt, self.t = time.perf_counter() - t0, 0
        actions = [self.env.get_random_action(a) for a in self.env.agents]
        t0 = time.perf_counter()
        self.env.step(actions)
        self.t += 1
        return dt + time.perf_counter() - t0, self.slots

    def close(self) -> None:
        pass


VMAS_PATH = "vmas simple_spread"
"""The path name of the peer's rows."""


def vmas_installed() -> bool:
    import importlib.util

    return importlib.util.find_spec("vmas") is not None


@dataclass(frozen=True)
class _Spec:
    """One row to build: its path, copies (B), shield setting and maker."""

    path: str
    copies: int
    shield: bool
    make: Callable[[], _Timer]


def _specs(n: int, model: str, cfg: VectorBenchConfig) -> list[_Spec]:
    """Every row at one N and model, the SuperSuit row of each shield setting first."""
    from aeroground_env import AeroGroundVecEnv
    from train.vec import make_vec_env

    specs = []
    for on in cfg.shield:
        copy = partial(_copy, n, model, cfg.max_cycles, on)
        specs.append(_Spec("supersuit", cfg.copies, on, lambda c=copy, on=on: _VecTimer(
            make_vec_env(c, cfg.copies, 0), cfg.copies, on, seed=0)))
        specs.append(_Spec("pettingzoo", 1, on, lambda c=copy, on=on: _ParallelTimer(
            c(), 1, on, seed=0)))
        specs.extend(_Spec("per-copy", b, on, lambda c=copy, b=b, on=on: _VecTimer(
            AeroGroundVecEnv(c, b, seed=0), b, on, seed=0)) for b in cfg.per_copy)
        shield = SHIELD if on else None
        specs.extend(_Spec("vector_env", b, on, lambda b=b, shield=shield: _VecTimer(
            aeroground_env.vector_env(b, shield=shield, seed=0, n_pairs=n, uav_model=model,
                                      max_cycles=cfg.max_cycles), b, False, seed=0))
                     for b in cfg.batches)
    if cfg.peers and vmas_installed():
        specs.extend(_Spec(VMAS_PATH, b, False, lambda b=b: _VmasTimer(
            b, 2 * n, cfg.max_cycles, seed=0)) for b in cfg.batches if b >= 8)
    return specs


def _row_peak(n: int, model: str, index: int, cfg: VectorBenchConfig) -> float:
    """Peak resident memory, MB, of this fresh process after it built row ``index`` of
    :func:`_specs` alone and stepped it ``warmup + memory_steps`` times."""
    timer = _specs(n, model, cfg)[index].make()
    for _ in range(cfg.warmup + cfg.memory_steps):
        timer.step()
    return peak_rss_mb()


def row_peak_mb(n: int, model: str, index: int, cfg: VectorBenchConfig) -> float:
    """:func:`_row_peak` in a new Python interpreter (the interpreter and the row's imports
    included: the import-only figure is :func:`imports_peak_mb`), MB."""
    return fresh_interpreter_value(
        f"from benchmarks.vector import VectorBenchConfig, _row_peak; "
        f"print(_row_peak({n}, {model!r}, {index}, VectorBenchConfig(**{asdict(cfg)!r})))",
        f"the peak-memory run of row {index} at N = {n} ({model})")


def imports_peak_mb(vmas: bool) -> float:
    """Peak resident memory of a new interpreter that imports what every row imports (and
    VMAS when ``vmas``) and builds nothing, MB: the floor under each row's figure."""
    return fresh_interpreter_value(
        "import benchmarks.vector, aeroground_env, train.vec; "
        + ("import vmas; " if vmas else "")
        + "from benchmarks.bench import peak_rss_mb; print(peak_rss_mb())",
        "the imports-only peak-memory run")


def measure(n: int, model: str, cfg: VectorBenchConfig) -> list[dict[str, Any]]:
    """Every row at one N and model, timed in alternating slices."""
    specs = _specs(n, model, cfg)
    timers = []
    for spec in specs:
        timer = spec.make()
        for _ in range(cfg.warmup):
            timer.step()
        timers.append(timer)
    best = [0.0] * len(specs)
    with frozen_heap():  # as aeroground train samples (train/heap.py)
        for _ in range(cfg.rounds):
            for i, timer in enumerate(timers):
                best[i] = max(best[i], timer.run(cfg.seconds / cfg.rounds))
    base = {s.shield: rate for s, rate in zip(specs, best, strict=True) if s.path == "supersuit"}
    rows = []
    for index, (spec, rate, timer) in enumerate(zip(specs, best, timers, strict=True)):
        timer.close()
        peak = row_peak_mb(n, model, index, cfg) if cfg.memory else None
        overhead = 1e6 * float(np.median(timer.overhead)) if timer.overhead else None
        rows.append({"pairs": n, "model": model, "shield": spec.shield, "path": spec.path,
                     "impl": type(timer.env).__name__, "copies": spec.copies,
                     "slots": timer.slots, "steps": timer.steps, "agent_steps_per_s": rate,
                     "vs_supersuit": rate / base[spec.shield],
                     "overhead_us_per_copy_step": overhead, "peak_mb": peak})
    return rows


def acceptance(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """``vector_env`` at its largest B over the SuperSuit path, shield on, at N = 3 (else the
    smallest N measured), per model; None without such rows."""
    mine = [r for r in rows if r["path"] == "vector_env" and r["shield"]]
    if not mine:
        return None
    pairs = ACCEPT_PAIRS if any(r["pairs"] == ACCEPT_PAIRS for r in mine) \
        else min(r["pairs"] for r in mine)
    mine = [r for r in mine if r["pairs"] == pairs]
    batch = max(r["copies"] for r in mine)
    ratios = {r["model"]: r["vs_supersuit"] for r in mine if r["copies"] == batch}
    return {"pairs": pairs, "batch": batch, "ratios": ratios,
            "met": all(v >= ACCEPT_RATIO for v in ratios.values())
            if pairs == ACCEPT_PAIRS else None}


def acceptance_line(result: dict[str, Any]) -> str:
    """One line: the acceptance figure (and whether the target is met)."""
    acc = result.get("acceptance")
    if acc is None:
        return "vector_env vs SuperSuit path, shield on: not measured"
    figures = ", ".join(f"{v:.1f}x ({m})" for m, v in acc["ratios"].items())
    line = f"vector_env B={acc['batch']} vs SuperSuit path, N={acc['pairs']}, shield on: {figures}"
    if acc["met"] is not None:
        line += f"  (target >= {ACCEPT_RATIO:g}x: {'met' if acc['met'] else 'NOT met'})"
    return line


VMAS_RATIO = 1.5
"""The target: batched shielded sampling at least this many times VMAS ``simple_spread`` at
the same agent count and B."""


def vs_vmas(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (N, model, B): the shielded ``vector_env`` rate over the VMAS row beside it."""
    peers = {(r["pairs"], r["model"], r["copies"]): r["agent_steps_per_s"] for r in rows
             if r["path"] == VMAS_PATH}
    return [{"pairs": r["pairs"], "model": r["model"], "batch": r["copies"],
             "ratio": r["agent_steps_per_s"] / peers[key]}
            for r in rows if r["path"] == "vector_env" and r["shield"]
            and (key := (r["pairs"], r["model"], r["copies"])) in peers]


def vmas_line(result: dict[str, Any]) -> str:
    """One line: shielded vector_env over VMAS simple_spread (target >= 1.5x)."""
    ratios = result.get("vs_vmas")
    if not ratios:
        return ("vector_env vs VMAS simple_spread: "
                + ("not installed (pip install vmas)" if not vmas_installed()
                   else "not measured"))
    figures = ", ".join(f"N={r['pairs']} {r['model'][:3]} B={r['batch']}: {r['ratio']:.2f}x"
                        for r in ratios)
    met = all(r["ratio"] >= VMAS_RATIO for r in ratios)
    return (f"vector_env (shield on) vs VMAS simple_spread, same agents and B: {figures}  "
            f"(target >= {VMAS_RATIO:g}x: {'met' if met else 'NOT met'})")


def run(cfg: VectorBenchConfig) -> dict[str, Any]:
    rows = [row for n in cfg.pairs for model in cfg.models for row in measure(n, model, cfg)]
    floor = None
    if cfg.memory:
        floor = {"ours": imports_peak_mb(False),
                 "vmas": imports_peak_mb(True) if cfg.peers and vmas_installed() else None}
    return {"machine": machine(), "config": asdict(cfg), "rows": rows,
            "acceptance": acceptance(rows), "vs_vmas": vs_vmas(rows), "imports_peak_mb": floor,
            "qp_backend": resolve(SHIELD.backend)}


def table(result: dict[str, Any]) -> str:
    """Plain-text report, one line per row, then the acceptance line."""
    head = ("N", "model", "shield", "path", "B", "slots", "steps", "agent-steps/s",
            "vs supersuit", "overhead us", "peak MB")
    lines = ["  ".join(f"{h:>13}" for h in head)]
    for r in result["rows"]:
        over, peak = r["overhead_us_per_copy_step"], r.get("peak_mb")
        vals = (r["pairs"], r["model"], "on" if r["shield"] else "off", r["path"], r["copies"],
                r["slots"], r["steps"], f"{r['agent_steps_per_s']:.0f}",
                f"{r['vs_supersuit']:.2f}", "n/a" if over is None else f"{over:.0f}",
                "n/a" if peak is None else f"{peak:.0f}")
        lines.append("  ".join(f"{v:>13}" for v in vals))
    m, c = result["machine"], result["config"]
    lines.append(f"random actions, max_cycles={c['max_cycles']}; shield on: the default QP "
                 f"backend ({result['qp_backend']} here); best of {c['rounds']} slices "
                 f"of {c['seconds'] / c['rounds']:.2f} s per row; vs supersuit: over the "
                 f"supersuit row ({c['copies']} copies) of the same N, model and shield; "
                 f"overhead: us per copy-step outside CBFShield step/reset (median over "
                 f"slices; n/a without CBFShield objects)")
    floor = result.get("imports_peak_mb")
    if floor:
        vmas = "" if floor["vmas"] is None else f", {floor['vmas']:.0f} MB with VMAS"
        lines.append(f"peak MB: resident memory of a fresh interpreter that built the row alone "
                     f"and stepped it {c['warmup'] + c['memory_steps']} times; its imports "
                     f"alone: {floor['ours']:.0f} MB{vmas}")
    lines.append(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
                 f"NumPy {m['numpy']}")
    lines.append(acceptance_line(result))
    lines.append(vmas_line(result))
    return "\n".join(lines)


QUICK = VectorBenchConfig(pairs=(3,), batches=(1, 8, 64), seconds=0.4, rounds=2, warmup=1,
                          memory=False)
"""``--quick``: a small run, without the peak-memory column (a fresh process per row)."""


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.vector", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a small run (N = 3, B in 1, 8, 64)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--seconds", type=float, help="timed seconds per row")
    p.add_argument("--pairs", help="N values, comma-separated (default 3,10)")
    p.add_argument("--batches", help="B values of vector_env (and VMAS), comma-separated")
    p.add_argument("--models", help="UAV models, comma-separated")
    p.add_argument("--no-memory", action="store_true",
                   help="leave out the peak-memory column (a fresh process per row)")
    args = p.parse_args(argv)
    cfg = QUICK if args.quick else VectorBenchConfig()
    if args.no_memory:
        cfg = replace(cfg, memory=False)
    if args.seconds is not None:
        cfg = replace(cfg, seconds=args.seconds)
    for name, cast in (("pairs", int), ("batches", int), ("models", str)):
        if getattr(args, name):
            cfg = replace(cfg, **{name: tuple(cast(v) for v in getattr(args, name).split(","))})
    result = run(cfg)
    print(json.dumps(result, indent=2) if args.json else table(result))


if __name__ == "__main__":
    main()
