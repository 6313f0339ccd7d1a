"""The configuration of an RLlib training run (:class:`RLlibConfig`) and its command-line glue
(the options ``aeroground train --engine rllib`` adds, and the config of parsed arguments)."""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from train.ppo_config import TrainConfig, TrainingEnvFields


@dataclass(frozen=True)
class RLlibConfig(TrainingEnvFields):
    """Everything one RLlib training run depends on (frozen; variants via ``dataclasses.replace``).

    The env fields are :class:`train.ppo_config.TrainingEnvFields` (TrainConfig's defaults and
    validation).
    """

    iterations: int = 50
    """Training iterations (``algo.train()`` calls), each sampling ``train_batch_size`` env
    steps and updating both modules."""
    train_batch_size: int = 4000
    """Env steps sampled per iteration, over all env runners (each env step gives up to 2N
    agent-steps, split between the two modules)."""
    minibatch_size: int = 512
    """PPO minibatch size (agent-steps of one module)."""
    num_epochs: int = 10
    """PPO epochs over each iteration's batch."""
    learning_rate: float = 3e-4
    """Adam learning rate of both modules."""
    gamma: float = 0.99
    """Discount factor."""
    normalize_reward: bool = TrainConfig.normalize_reward
    """Scale each env copy's rewards by the running standard deviation of the discounted
    return, as the SB3 path's VecNormalize does (``train.rllib.ScaledRewards``); RLlib's PPO
    has none of its own."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_param: float = 0.2
    """PPO clipping range."""
    entropy_coeff: float = 0.0
    """Entropy bonus coefficient."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of each module's policy and value networks (separate, tanh)."""
    residual: float | None = None
    """None: the action is the velocity command. A number s: the command is
    clip(nominal(obs) + s * action, -1, 1), a learned correction of the nominal controller
    (s = 0 runs the nominal controller exactly)."""
    env_runners: int = 2
    """K: RLlib env runners (one Ray actor each) sampling in parallel."""
    envs_per_runner: int = 1
    """Env copies each env runner steps together (RLlib's ``num_envs_per_env_runner``: one
    batched forward pass of the modules per step for all of them)."""
    seed: int = 0
    """Seed of RLlib; env runner k's env starts from seed + k (with E envs per runner, copy i
    of runner k from seed + (k - 1)E + i + 1: :func:`train.rllib.seed_offset`)."""
    out: str = "runs/rllib"
    """Output folder: checkpoints, TensorBoard logs, rllib_result.json."""
    checkpoint_every: int = 10
    """Save a checkpoint every this many iterations (0: only the final one)."""
    tensorboard: bool = True
    """Write TensorBoard logs under OUT/tb."""
    progress_bar: bool = True
    """Show a tqdm bar over the iterations (env steps, landing rate, collisions beside it)."""
    address: str | None = None
    """Ray cluster to use: None starts a local Ray (unless the RAY_ADDRESS environment variable
    names a cluster); 'auto' or 'ray://host:port' connects to an existing one."""
    num_cpus: int | None = None
    """Logical CPUs of a local Ray (None: env_runners + 1; ignored on an existing cluster)."""

    def __post_init__(self) -> None:
        self.train_config()  # validates the env fields with TrainConfig's rules
        for name, minimum in (("iterations", 1), ("train_batch_size", 1), ("minibatch_size", 1),
                              ("num_epochs", 1), ("env_runners", 0), ("envs_per_runner", 1),
                              ("checkpoint_every", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
        if not isinstance(self.normalize_reward, bool):
            raise ValueError(f"normalize_reward must be a bool, got {self.normalize_reward!r}")
        if self.minibatch_size > self.train_batch_size:
            raise ValueError(f"minibatch_size ({self.minibatch_size}) must be <= "
                             f"train_batch_size ({self.train_batch_size})")
        if not (isinstance(self.net_arch, tuple) and self.net_arch
                and all(isinstance(x, int) and x >= 1 for x in self.net_arch)):
            raise ValueError(f"net_arch must be a non-empty tuple of integers >= 1, got "
                             f"{self.net_arch!r}")
        if self.residual is not None and not (math.isfinite(self.residual)
                                              and self.residual >= 0):
            raise ValueError(f"residual must be None or a finite number >= 0, got "
                             f"{self.residual!r}")
        if self.num_cpus is not None and self.num_cpus < 1:
            raise ValueError(f"num_cpus must be None or >= 1, got {self.num_cpus!r}")

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["net_arch"] = list(self.net_arch)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RLlibConfig:
        """Inverse of :meth:`as_dict` (unknown keys are an error)."""
        values = dict(data)
        values["net_arch"] = tuple(values.get("net_arch", cls.net_arch))
        # a run saved before the field existed trained on unscaled rewards: resume it so
        values.setdefault("normalize_reward", False)
        return cls(**values)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the rllib engine that ``aeroground train`` does not already have (the
    shared ones come from :func:`train.ppo.add_arguments`)."""
    group = parser.add_argument_group("rllib engine (--engine rllib)")
    group.add_argument("--env-runners", type=int, default=RLlibConfig.env_runners, metavar="K",
                       help="RLlib env runners sampling in parallel (default: "
                       f"{RLlibConfig.env_runners})")
    group.add_argument("--envs-per-runner", type=int, default=RLlibConfig.envs_per_runner,
                       metavar="E", help="env copies each env runner steps together, one "
                       f"batched forward pass (default: {RLlibConfig.envs_per_runner})")
    group.add_argument("--iterations", type=int, default=None, metavar="I",
                       help="training iterations (default: --timesteps / agent-steps per "
                       "iteration, rounded up)")
    group.add_argument("--train-batch-size", type=int, default=RLlibConfig.train_batch_size,
                       metavar="STEPS", help="env steps sampled per iteration (default: "
                       f"{RLlibConfig.train_batch_size})")
    group.add_argument("--residual", type=float, default=None, metavar="S",
                       help="learn a correction of the nominal controller: command = "
                       "nominal + S * action (default: off)")
    group.add_argument("--address", default=None,
                       help="Ray cluster ('auto', 'ray://host:port'; default: local Ray, or "
                       "RAY_ADDRESS)")


def config_from_args(args: argparse.Namespace) -> RLlibConfig:
    """The :class:`RLlibConfig` of ``aeroground train`` arguments: the shared options keep their
    meaning; ``--timesteps`` and ``--checkpoint-every`` (agent-steps) become iterations."""
    per_iteration = args.train_batch_size * 2 * args.pairs
    iterations = args.iterations or max(1, math.ceil(args.timesteps / per_iteration))
    every = math.ceil(args.checkpoint_every / per_iteration) if args.checkpoint_every else 0
    names = {f.name for f in fields(RLlibConfig)} - {"iterations", "checkpoint_every",
                                                     "net_arch"}
    values = {name: getattr(args, name) for name in names if hasattr(args, name)}
    if values.get("out") == TrainConfig.out:  # the SB3 default folder: use ours
        values["out"] = RLlibConfig.out
    values["minibatch_size"] = min(RLlibConfig.minibatch_size, args.train_batch_size)
    return RLlibConfig(**values, iterations=iterations, checkpoint_every=every,
                       net_arch=tuple(getattr(args, "net_arch", RLlibConfig.net_arch)))
