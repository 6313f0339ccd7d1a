"""Where the bare env's step goes at scale: timers around its parts, and the PettingZoo dicts
alone.

    python benchmarks/env_parts.py [N] [MODEL]

N pairs (default 1000), MODEL (default kinematic), the nominal policy's actions. (1) 40 steps
after 10, each as ``ParallelEnv.step`` does it, a timer around each part: stacking the action
dict, the physics (``World.advance``), sensing (contacts, neighbours, observations), rewards and
dones, the four PettingZoo dicts, the info dicts. (2) 30 steps alternated with 30 loops that
only stack the action dict and build the five dicts from the last step's arrays: the step's
floor under the PettingZoo API. Prints one JSON line of medians, ms.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np


def main(argv: list[str]) -> None:
    n = int(argv[0]) if argv else 1000
    model = argv[1] if len(argv) > 1 else "kinematic"
    import aeroground_env
    from aeroground_env.actions import stack_actions
    from aeroground_env.env import StepTelemetry
    from aeroground_env.infos import env_infos
    from agents import NominalPolicy

    env = aeroground_env.parallel_env(n_pairs=n, uav_model=model, landing_time=2.0)
    policy = NominalPolicy(env)
    world = env.unwrapped.world
    obs, _ = env.reset(seed=0)
    parts: dict[str, list[float]] = {k: [] for k in (
        "stack", "advance", "sense", "rewards", "dicts", "infos", "step")}
    for t in range(50):
        actions = policy.act(obs)
        marks = [time.perf_counter()]
        batch = stack_actions(actions, env.agents, env.agent_index, n, env.agent_rows)
        marks.append(time.perf_counter())
        moved = world.advance(batch)
        marks.append(time.perf_counter())
        sensed = world.sense()
        marks.append(time.perf_counter())
        rewards = world.rewards(sensed, moved.just_docked)
        done, cut = world.done_flags(env.config.stop_when_landed, env.max_cycles)
        marks.append(time.perf_counter())
        acting = env.agents
        obs = dict(zip(acting, sensed.obs, strict=True))
        _ = (dict(zip(acting, rewards.tolist(), strict=True)),
             dict(zip(acting, done.tolist(), strict=True)),
             dict(zip(acting, cut.tolist(), strict=True)))
        marks.append(time.perf_counter())
        env.last_step = StepTelemetry(sensed.contacts, sensed.new_contacts[0],
                                      sensed.tracking_error, batch.clipped, moved.just_docked,
                                      moved.wheel_saturated)
        env._infos(acting, env.last_step)
        marks.append(time.perf_counter())
        if t >= 10:
            for key, a, b in zip(parts, marks, marks[1:], strict=False):
                parts[key].append(b - a)
            parts["step"].append(marks[-1] - marks[0])
    arrays, rows = env.info_arrays, np.arange(2 * n)
    matrix, zeros = np.stack([obs[a] for a in env.agents]), np.zeros(2 * n)
    floor: dict[str, list[float]] = {"dicts only": [], "env.step": []}
    for r in range(60):
        actions = policy.act(obs)
        t0 = time.perf_counter()
        if r % 2:
            acting = env.agents
            stack_actions(actions, acting, env.agent_index, n, env.agent_rows)
            _ = (dict(zip(acting, matrix, strict=True)),
                 *(dict(zip(acting, zeros.tolist(), strict=True)) for _ in range(3)),
                 dict(zip(acting, env_infos(arrays, rows), strict=True)))
            floor["dicts only"].append(time.perf_counter() - t0)
        else:
            obs, *_ = env.step(actions)
            floor["env.step"].append(time.perf_counter() - t0)
    med = {k: round(1e3 * float(np.median(v)), 4) for k, v in {**parts, **floor}.items()}
    print(json.dumps({"pairs": n, "model": model, "ms": med}))


if __name__ == "__main__":
    main(sys.argv[1:])
