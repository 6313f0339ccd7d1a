"""Sampling speed of the learning clients on the shielded env, side by side in one run.

Agent-steps per second (one env step of N pairs is 2N agent-steps) of random actions at N pairs,
shield on, for:

* ``loop``: ``CBFShield(parallel_env(...))`` stepped in a plain Python loop (the reference);
* ``sb3``: the SuperSuit pipeline SB3 trained on before the batched world,
  :func:`train.vec.make_vec_env` of ``copies`` env copies of
  :func:`train.ppo.make_env` (action padding, black death, SuperSuit's vector env, one process);
* ``rllib``: RLlib's env runners (``copies`` Ray actors, one env each, the env of
  :func:`train.rllib.make_rllib_env`) sampling with ``random_actions=True``, and ``rllib-ppo``
  the same runners sampling with their (untrained) PPO modules, as in training;
* ``torchrl``: TorchRL's ``PettingZooWrapper(env=FlatInfos(shielded), group_map=...)`` (one group
  per agent kind, ``use_mask``), ``rollout(break_when_any_done=False)`` with random actions.

Each client is timed ``repeats`` times over ``env_steps`` env steps (per env copy for sb3 and
per env runner for rllib, after a warm-up); the table gives the median rate and its ratio to
``loop``. Machines are noisy: compare the ratios of one run, not figures of different runs::

    python -m benchmarks.clients               # N = 3, 2 copies / env runners
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

import numpy as np

import aeroground_env
from shields import CBFShield, ShieldConfig


@dataclass(frozen=True)
class ClientsConfig:
    """What to measure."""

    pairs: int = 3
    """N pairs (2N agents)."""
    uav_model: str = "kinematic"
    """UAV model of the env."""
    env_steps: int = 400
    """Timed env steps per repeat (per env copy / env runner)."""
    repeats: int = 3
    """Timed repeats per client (the table gives the median)."""
    copies: int = 2
    """SB3 env copies and RLlib env runners."""
    max_cycles: int = 400
    """Episode length (resets are part of the sampling cost)."""
    landing_time: float = 6.0
    """Landing signal, s."""
    seed: int = 0
    """Seed of the envs and of the random actions."""
    clients: tuple[str, ...] = ("loop", "sb3", "rllib", "rllib-ppo", "torchrl")
    """Which clients to run (in this order)."""


@dataclass(frozen=True)
class ClientRow:
    """One client: processes stepping envs, agent-steps per repeat, median seconds per repeat
    and agent-steps per second (median over repeats, and every repeat)."""

    client: str
    processes: int
    agent_steps: int
    seconds: float
    agent_steps_per_s: float
    rates: tuple[float, ...]


def _median_rate(client: str, processes: int, run_once: Callable[[], int],
                 repeats: int) -> ClientRow:
    """Time ``run_once`` (returns the agent-steps it made) ``repeats`` times."""
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        steps = run_once()
        runs.append((steps, time.perf_counter() - t0))
    rates = tuple(s / t for s, t in runs)
    return ClientRow(client, processes, runs[0][0], statistics.median(t for _, t in runs),
                     statistics.median(rates), rates)


def _shielded(config: ClientsConfig) -> CBFShield:
    env = aeroground_env.parallel_env(n_pairs=config.pairs, uav_model=config.uav_model,
                                      max_cycles=config.max_cycles,
                                      landing_time=config.landing_time, stop_when_landed=False)
    return CBFShield(env, ShieldConfig())


def _random_actions(env: Any, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32)
            for a in env.agents}


def measure_loop(config: ClientsConfig) -> ClientRow:
    env, rng = _shielded(config), np.random.default_rng(config.seed)
    env.reset(seed=config.seed)

    def run_once() -> int:
        agent_steps = 0
        for _ in range(config.env_steps):
            if not env.agents:
                env.reset()
            agent_steps += len(env.agents)
            env.step(_random_actions(env, rng))
        return agent_steps

    return _median_rate("loop", 1, run_once, config.repeats)


def _train_config(config: ClientsConfig) -> Any:
    from train.ppo import TrainConfig

    return TrainConfig(pairs=config.pairs, uav_model=config.uav_model,
                       max_cycles=config.max_cycles, landing_time=config.landing_time,
                       landing_time_jitter=0.0, seed=config.seed)


def measure_sb3(config: ClientsConfig) -> ClientRow:
    from train import vec
    from train.ppo import make_env

    venv = vec.make_vec_env(partial(make_env, _train_config(config)), config.copies, config.seed)
    venv.reset()
    rng = np.random.default_rng(config.seed)
    shape = (venv.num_envs, *venv.action_space.shape)

    def run_once() -> int:
        for _ in range(config.env_steps):
            venv.step(rng.uniform(-1, 1, shape).astype(np.float32))
        return config.env_steps * venv.num_envs

    try:
        return _median_rate("sb3", 1, run_once, config.repeats)
    finally:
        venv.close()


def measure_rllib(config: ClientsConfig) -> list[ClientRow]:
    """Both rllib rows (random actions, then the PPO modules) on one set of env runners."""
    import ray
    from ray.tune.registry import register_env

    from train.rllib import ENV_ID, RLlibConfig, algorithm_config, make_rllib_env, start_ray

    rl_config = RLlibConfig(pairs=config.pairs, uav_model=config.uav_model,
                            env_runners=config.copies, seed=config.seed,
                            max_cycles=config.max_cycles, landing_time=config.landing_time,
                            landing_time_jitter=0.0, tensorboard=False)
    owns_ray = start_ray(rl_config)
    register_env(ENV_ID, make_rllib_env)
    algo = algorithm_config(rl_config).build_algo()
    try:
        rows = []
        for name, random_actions in (("rllib", True), ("rllib-ppo", False)):
            def run_once(random_actions: bool = random_actions) -> int:
                batches = algo.env_runner_group.foreach_env_runner(
                    lambda runner, r=random_actions: sum(
                        e.agent_steps() for e in runner.sample(num_timesteps=config.env_steps,
                                                               random_actions=r)),
                    local_env_runner=False)
                return int(sum(batches))

            run_once()  # warm-up: the first sample resets the envs
            rows.append(_median_rate(name, config.copies, run_once, config.repeats))
        return rows
    finally:
        algo.stop()
        if owns_ray:
            ray.shutdown()


def measure_torchrl(config: ClientsConfig) -> ClientRow:
    import torch
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    from shields import FlatInfos

    flat = FlatInfos(_shielded(config))
    names = flat.possible_agents
    group_map = {kind: [a for a in names if a.startswith(kind)] for kind in ("uav", "ugv")}
    env = PettingZooWrapper(env=flat, group_map=group_map, use_mask=True, done_on_any=False,
                            seed=config.seed)
    torch.manual_seed(config.seed)
    env.rollout(10, break_when_any_done=False)  # warm-up

    def run_once() -> int:
        td = env.rollout(config.env_steps, break_when_any_done=False)
        return int(sum(td[kind, "mask"].sum() for kind in group_map))

    try:
        return _median_rate("torchrl", 1, run_once, config.repeats)
    finally:
        env.close()


def run(config: ClientsConfig | None = None) -> dict[str, Any]:
    """Measure every client of ``config.clients`` in this process; returns ``{"config",
    "machine", "rows"}`` (rows as dicts of :class:`ClientRow`, plus ``ratio_to_loop``)."""
    config = config or ClientsConfig()
    measures: dict[str, Callable[[ClientsConfig], Any]] = {
        "loop": measure_loop, "sb3": measure_sb3, "torchrl": measure_torchrl}
    rows: list[ClientRow] = []
    rllib_rows: list[ClientRow] | None = None
    for client in config.clients:
        if client in ("rllib", "rllib-ppo"):
            rllib_rows = rllib_rows or measure_rllib(config)
            rows.extend(r for r in rllib_rows if r.client == client)
        elif client in measures:
            rows.append(measures[client](config))
        else:
            raise ValueError(f"unknown client {client!r}: use {ClientsConfig.clients}")
    loop = next((r.agent_steps_per_s for r in rows if r.client == "loop"), None)
    return {
        "config": asdict(config),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "processor": platform.processor()},
        "rows": [{**asdict(r), "ratio_to_loop": r.agent_steps_per_s / loop if loop else None}
                 for r in rows],
    }


def table(result: dict[str, Any]) -> str:
    """The result of :func:`run` as a small text table."""
    c = result["config"]
    lines = [f"random actions, shield on, N = {c['pairs']} pairs ({2 * c['pairs']} agents), "
             f"{c['uav_model']} UAVs, {c['env_steps']} env steps x {c['repeats']} repeats, "
             f"{result['machine']['cpus']} CPUs",
             f"{'client':<10} {'procs':>5} {'agent-steps/s':>14} {'vs loop':>8}"]
    for r in result["rows"]:
        ratio = "-" if r["ratio_to_loop"] is None else f"{r['ratio_to_loop']:.2f}"
        lines.append(f"{r['client']:<10} {r['processes']:>5} {r['agent_steps_per_s']:>14.0f} "
                     f"{ratio:>8}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.clients",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=ClientsConfig.pairs)
    parser.add_argument("--env-steps", type=int, default=ClientsConfig.env_steps)
    parser.add_argument("--repeats", type=int, default=ClientsConfig.repeats)
    parser.add_argument("--copies", type=int, default=ClientsConfig.copies)
    parser.add_argument("--clients", default=",".join(ClientsConfig.clients))
    args = parser.parse_args(argv)
    result = run(ClientsConfig(pairs=args.pairs, env_steps=args.env_steps, repeats=args.repeats,
                               copies=args.copies, clients=tuple(args.clients.split(","))))
    print(table(result))
    return result


if __name__ == "__main__":
    main()
