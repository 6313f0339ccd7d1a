"""BenchMARL's training speed on the two env backends side by side in one run.

    .venv-benchmarl/bin/python -m benchmarks.benchmarl_speed [--pairs 3] [--n-envs 16]
        [--agent-steps 48000] [--algorithm mappo] [--json]

One process, one after the other, the same budget at N pairs (kinematic UAVs, shield on, the
``aeroground train`` defaults otherwise, ``--n-envs`` copies, batches of 64 steps of each):

* ``batched``: the copies as one array world, one TorchRL env (``train.torchrl_vec``);
* ``per_copy``: one ``FlatInfos`` + ``PettingZooWrapper`` env per copy in BenchMARL's
  ``SerialEnv`` (the engine's only path before the batched one).

Prints each run's training wall time (BenchMARL's loop, start-up excluded), agent-steps/s and
the ratio. Needs BenchMARL (``make install-benchmarl``). Machines are noisy: compare the ratio
of one run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Sequence
from typing import Any

BACKENDS: tuple[str, ...] = ("batched", "per_copy")


def measure(pairs: int, n_envs: int, agent_steps: int, algorithm: str = "mappo",
            steps_per_batch: int = 64) -> dict[str, Any]:
    """Train ``algorithm`` on each backend for ``agent_steps`` (rounded up to whole batches);
    -> the seconds, agent-steps and agent-steps/s of each, and ``ratio`` (batched over
    per_copy, agent-steps/s)."""
    from train.benchmarl_config import BenchmarlConfig
    from train.benchmarl_engine import train

    frames_per_batch = n_envs * steps_per_batch
    frames = max(frames_per_batch, -(-agent_steps // (2 * pairs)))
    out: dict[str, Any] = {"pairs": pairs, "n_envs": n_envs, "algorithm": algorithm}
    with tempfile.TemporaryDirectory() as tmp:
        for backend in BACKENDS:
            config = BenchmarlConfig(algorithm=algorithm, pairs=pairs, n_envs=n_envs,
                                     vec_backend=backend, frames=frames,
                                     frames_per_batch=frames_per_batch,
                                     minibatch_size=min(frames_per_batch, 683),
                                     minibatch_iters=5, progress_bar=False,
                                     out=f"{tmp}/{backend}")
            result = train(config)
            out[backend] = {"seconds": round(result.wall_seconds, 2),
                            "agent_steps": result.agent_steps,
                            "agent_steps_per_s": round(result.agent_steps
                                                       / result.wall_seconds)}
    out["ratio"] = round(out["batched"]["agent_steps_per_s"]
                         / out["per_copy"]["agent_steps_per_s"], 2)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--agent-steps", type=int, default=48_000)
    parser.add_argument("--algorithm", default="mappo", choices=("mappo", "ippo", "masac"))
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    out = measure(args.pairs, args.n_envs, args.agent_steps, args.algorithm)
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"BenchMARL {args.algorithm.upper()}, N = {args.pairs}, {args.n_envs} copies:")
    for backend in BACKENDS:
        row = out[backend]
        print(f"  {backend:9s} {row['agent_steps']:>8d} agent-steps in {row['seconds']:7.1f} s "
              f"({row['agent_steps_per_s']:>6d} agent-steps/s)")
    print(f"  batched / per_copy: {out['ratio']}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
