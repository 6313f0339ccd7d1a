"""Training speed of the SB3 and RLlib paths side by side in one run, and where RLlib's time goes.

    python -m benchmarks.learner_speed [--pairs 3] [--agent-steps 72000] [--json]

One process, one after the other, the same budget of agent-steps at N pairs (kinematic UAVs,
shield on, the ``aeroground train`` defaults otherwise):

* ``sb3``: :func:`train.ppo.train` (4 batched copies, PPO 10 epochs);
* ``rllib``: :func:`train.rllib.train` (2 env runners, 4 000 env steps per iteration, PPO 10
  epochs of 512-sample minibatches per module);
* ``rllib, 1 epoch``: the same with one epoch over the whole batch as one minibatch: about the
  sampling alone (plus one small update), so ``rllib`` minus this is the cost of its updates.

Prints each run's wall time of training (Ray's start excluded), agent-steps/s and, for RLlib,
the share of its time in PPO's updates. Machines are noisy: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
from collections.abc import Sequence
from typing import Any


def measure(pairs: int, agent_steps: int) -> dict[str, Any]:
    from train.ppo import train as train_sb3
    from train.ppo_config import TrainConfig
    from train.rllib import train as train_rllib
    from train.rllib_config import RLlibConfig

    out: dict[str, Any] = {"pairs": pairs, "agent_steps": agent_steps}
    with tempfile.TemporaryDirectory() as tmp:
        sb3 = train_sb3(TrainConfig(pairs=pairs, timesteps=agent_steps, out=f"{tmp}/sb3",
                                    progress_bar=False, eval_episodes=0,
                                    checkpoint_every=0))
        out["sb3"] = {"seconds": sb3.wall_seconds, "agent_steps": sb3.timesteps}
        batch = 4000
        iterations = max(1, math.ceil(agent_steps / (batch * 2 * pairs)))
        base = RLlibConfig(pairs=pairs, iterations=iterations, train_batch_size=batch,
                           progress_bar=False, tensorboard=False, checkpoint_every=0,
                           out=f"{tmp}/rllib")
        for name, config in (("rllib", base),
                             ("rllib, 1 epoch", dataclasses.replace(
                                 base, num_epochs=1, minibatch_size=batch,
                                 out=f"{tmp}/rllib1"))):
            result = train_rllib(config)
            out[name] = {"seconds": result.wall_seconds, "agent_steps": result.agent_steps}
    for name in ("sb3", "rllib", "rllib, 1 epoch"):
        run = out[name]
        run["agent_steps_per_s"] = run["agent_steps"] / run["seconds"]
    out["rllib_update_share"] = 1.0 - (out["rllib, 1 epoch"]["seconds"]
                                       / out["rllib"]["seconds"])
    out["sb3_vs_rllib"] = out["sb3"]["agent_steps_per_s"] / out["rllib"]["agent_steps_per_s"]
    return out


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.learner_speed",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--agent-steps", type=int, default=72_000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = measure(args.pairs, args.agent_steps)
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"N = {args.pairs}, {args.agent_steps} agent-steps per run")
    print(f"{'run':<16} {'seconds':>8} {'agent-steps':>12} {'agent-steps/s':>14}")
    for name in ("sb3", "rllib", "rllib, 1 epoch"):
        run = result[name]
        print(f"{name:<16} {run['seconds']:8.1f} {run['agent_steps']:12d} "
              f"{run['agent_steps_per_s']:14.0f}")
    print(f"SB3 / RLlib speed: {result['sb3_vs_rllib']:.2f}; RLlib's share of time in PPO "
          f"updates (10 epochs vs 1): {result['rllib_update_share']:.0%}")


if __name__ == "__main__":
    main()
