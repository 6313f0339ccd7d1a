"""The configuration of a BenchMARL training run (:class:`BenchmarlConfig`) and its command-line
glue (the options ``aeroground train --engine benchmarl`` adds, and the config of parsed
arguments). Importing this module needs no BenchMARL (``train.benchmarl_engine`` does)."""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from train.ppo_config import VEC_BACKENDS, TrainConfig, TrainingEnvFields

ALGORITHMS: tuple[str, ...] = ("mappo", "ippo", "masac")
"""BenchMARL algorithms ``--algorithm`` accepts (continuous actions: the env's)."""


@dataclass(frozen=True)
class BenchmarlConfig(TrainingEnvFields):
    """Everything one BenchMARL training run depends on (frozen; variants via
    ``dataclasses.replace``).

    The env fields are :class:`train.ppo_config.TrainingEnvFields` (TrainConfig's defaults and
    validation): the same training env (:func:`train.training_env.make_env`), ``n_envs`` copies
    of it, one TorchRL group per agent kind (:mod:`train.benchmarl_engine`).
    """

    algorithm: str = "mappo"
    """BenchMARL algorithm: 'mappo' (centralised critic), 'ippo' or 'masac' (off-policy)."""
    frames: int = 100_000
    """Env steps to train for (each gives 2N agent-steps), rounded up to whole batches."""
    n_envs: int = TrainConfig.n_envs
    """Env copies collected from together (a batch is frames_per_batch / n_envs steps of each)."""
    vec_backend: str = TrainConfig.vec_backend
    """How the copies are stepped: 'batched' (one array world, ``train.torchrl_vec``, one call
    a step) or 'per_copy' (one ``FlatInfos`` env in TorchRL's ``PettingZooWrapper`` per copy,
    in BenchMARL's ``SerialEnv``)."""
    frames_per_batch: int = 4_096
    """Env steps collected per iteration, over all copies (on-policy algorithms; masac: per
    collection); a multiple of n_envs."""
    minibatch_size: int = 400
    """Minibatch size, env steps (on-policy: per PPO epoch pass; masac: train batch)."""
    minibatch_iters: int = 10
    """PPO epochs over each batch (on-policy) / optimizer steps per collection (masac)."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor."""
    normalize_reward: bool = TrainConfig.normalize_reward
    """Scale the rewards by the running standard deviation of the discounted return, as the
    SB3 path's VecNormalize does (``train.return_scaling``); BenchMARL has no scaling of its
    own, and at the training env's reward weights its PPO diverges without it."""
    normalize_advantage: bool = True
    """Standardize each minibatch's advantages in MAPPO's / IPPO's loss, as SB3's PPO does
    (BenchMARL builds TorchRL's ``ClipPPOLoss`` without it; the engine turns it on): with the
    reward scaling, the policy's step no longer depends on the rewards' size. MASAC: unused."""
    seed: int = 0
    """Seed of BenchMARL (torch) and of the env."""
    out: str = "runs/benchmarl"
    """Output folder: BenchMARL's experiment folder, the final checkpoint, benchmarl_result.json."""
    progress_bar: bool = True
    """Show BenchMARL's tqdm bar over the iterations (mean return beside it)."""
    torch_threads: int = TrainConfig.torch_threads
    """torch CPU threads (1: two runs side by side on two cores do not oversubscribe them)."""

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got "
                             f"{self.algorithm!r}")
        self.train_config()  # validates the env fields with TrainConfig's rules
        for name in ("frames", "n_envs", "frames_per_batch", "minibatch_size",
                     "minibatch_iters", "torch_threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        for name in ("normalize_reward", "normalize_advantage"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.vec_backend not in VEC_BACKENDS:
            raise ValueError(f"vec_backend must be one of {', '.join(VEC_BACKENDS)}, got "
                             f"{self.vec_backend!r}")
        if self.frames_per_batch % self.n_envs:
            raise ValueError(f"frames_per_batch ({self.frames_per_batch}) must be a multiple of "
                             f"n_envs ({self.n_envs}): a batch is the same number of steps of "
                             "every copy")
        if self.minibatch_size > self.frames_per_batch:
            raise ValueError(f"minibatch_size ({self.minibatch_size}) must be <= "
                             f"frames_per_batch ({self.frames_per_batch})")
        for name in ("learning_rate", "gamma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value <= 1):
                raise ValueError(f"{name} must be in (0, 1], got {value!r}")

    @property
    def iterations(self) -> int:
        """Training iterations: ``frames`` in batches of ``frames_per_batch``, rounded up."""
        return math.ceil(self.frames / self.frames_per_batch)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BenchmarlConfig:
        """Inverse of :meth:`as_dict` (unknown keys are an error)."""
        return cls(**dict(data))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the benchmarl engine that ``aeroground train`` does not already have (the
    shared ones come from :func:`train.ppo.add_arguments`)."""
    group = parser.add_argument_group("benchmarl engine (--engine benchmarl)")
    group.add_argument("--algorithm", choices=ALGORITHMS, default=BenchmarlConfig.algorithm,
                       help=f"BenchMARL algorithm (default: {BenchmarlConfig.algorithm})")
    group.add_argument("--frames-per-batch", type=int, default=BenchmarlConfig.frames_per_batch,
                       metavar="STEPS", help="env steps collected per iteration (default: "
                       f"{BenchmarlConfig.frames_per_batch})")


def config_from_args(args: argparse.Namespace) -> BenchmarlConfig:
    """The :class:`BenchmarlConfig` of ``aeroground train`` arguments: the shared options keep
    their meaning; ``--timesteps`` (agent-steps) becomes env steps (frames, 2N agent-steps
    each), ``--n-epochs`` the PPO epochs and ``--batch-size`` (agent-steps) the minibatch."""
    agents = 2 * args.pairs
    frames_per_batch = args.frames_per_batch
    names = {f.name for f in fields(BenchmarlConfig)} - {"frames", "minibatch_size",
                                                         "minibatch_iters"}
    values = {name: getattr(args, name) for name in names if hasattr(args, name)}
    if values.get("out") == TrainConfig.out:  # the SB3 default folder: use ours
        values["out"] = BenchmarlConfig.out
    return BenchmarlConfig(
        **values, frames=max(1, math.ceil(args.timesteps / agents)),
        minibatch_size=max(1, min(frames_per_batch, math.ceil(args.batch_size / agents))),
        minibatch_iters=args.n_epochs)
