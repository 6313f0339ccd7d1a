"""The configuration of an SB3 PPO training run (:class:`TrainConfig`) and its validation rules.

The defaults are the from-scratch recipe (no demonstrations; docs/learning.md, "Learning from
scratch"); the shipped ``agents/checkpoints/ppo_{dynamic,kinematic}.zip`` were made by the
commands in their sidecars. The other engines' configs share the env fields, their defaults and
their rules (:class:`TrainingEnvFields`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from aeroground_env.config import UAV_MODELS, EnvConfig, RewardWeights
from shields import ShieldConfig

VEC_BACKENDS: tuple[str, ...] = ("batched", "per_copy")
"""How the training vector env is built (:attr:`TrainConfig.vec_backend`)."""


@dataclass(frozen=True)
class TrainingEnvFields:
    """What the training env (:func:`train.training_env.make_env`) depends on: the fields every
    engine's config shares (:class:`TrainConfig`, :class:`train.rllib_config.RLlibConfig`,
    :class:`train.benchmarl_config.BenchmarlConfig`), with :class:`TrainConfig`'s rules."""

    pairs: int = 3
    """Number of UAV-UGV pairs N in each training env."""
    uav_model: str = "kinematic"
    """UAV dynamics: 'kinematic' (p' = u, what the CBF assumes) or 'dynamic' (quadrotor)."""
    shield: bool = True
    """Filter the policy's actions through the CBF shield during training (off: same wrapper,
    actions applied unfiltered)."""
    intervention_penalty: float = 0.0
    """lambda: each reward loses lambda * |u_safe - u_nominal|^2 (teaches the policy to need the
    shield less)."""
    landing_time: float = 6.0
    """Time of the landing signal in the training envs, s (the env's default is 15)."""
    landing_time_jitter: float = 3.0
    """Each training episode draws its signal time uniformly from [max(0, landing_time - this),
    landing_time + this], s (the policy cannot anticipate the signal; the evaluation uses
    landing_time)."""
    max_cycles: int = 400
    """Episode length limit of the training envs, steps of dt = 0.05 s (env default 800)."""
    track_weight: float = 3.0
    """Per-step penalty per metre of task tracking error (``RewardWeights.track``: UAVs before
    the signal, UGVs always; env default 0.1). At 1 or less a policy learned from scratch
    leaves its task and waits by its platform for the signal (docs/learning.md)."""
    landing_bonus: float = 30.0
    """Reward of a UAV on the step it docks (``RewardWeights.landing_bonus``, env default 10)."""
    approach_weight: float = 1.0
    """Per-step penalty per metre from the landing point after the signal
    (``RewardWeights.approach``, env default 0.1). At 0.3 or less a policy learned from scratch
    never finds the landing (docs/learning.md)."""
    stop_when_landed: bool = True
    """End a training episode once every UAV has docked (``EnvConfig.stop_when_landed``); off,
    the UGVs keep driving (and earning their tracking reward) until max_cycles."""

    def train_config(self) -> TrainConfig:
        """The :class:`TrainConfig` of the same env (what :func:`train.training_env.make_env`
        reads); building it checks these fields with its rules."""
        return TrainConfig(**{f.name: getattr(self, f.name)
                              for f in dataclasses.fields(TrainingEnvFields)})


@dataclass(frozen=True)
class TrainConfig(TrainingEnvFields):
    """Everything one training run depends on (frozen; variants via ``dataclasses.replace``)."""

    timesteps: int = 6_000_000
    """Training budget in agent-steps (one env step of N pairs counts 2N)."""
    seed: int = 0
    """Seed of PPO and of the envs (env copy i starts from seed + i)."""
    out: str = "runs/ppo"
    """Output folder: final model, checkpoints, TensorBoard logs, train_result.json."""
    n_envs: int = 64
    """Env copies stepped together (each gives 2N SB3 slots)."""
    more_pairs: tuple[int, ...] = ()
    """Further crowd sizes trained at once, beside ``pairs``: n_envs copies of each N more, all
    in one rollout (one policy for crowds of every size: a policy trained at one N sees
    neighbour blocks of that density only, and tracks its task worse at others). The final
    evaluation (``eval_episodes``) runs at ``pairs``."""
    vec_backend: str = "batched"
    """How the copies are stepped: 'batched' (all of them as one array world,
    ``shields.vec.ShieldedVecEnv``) or 'per_copy' (one ``make_env`` env object per copy,
    ``aeroground_env.vector.AeroGroundVecEnv``). Both give the same observations, rewards, dones
    and infos, so the same training run; 'batched' falls back to 'per_copy' (with a warning) for
    a shield link that is not ideal (see ``train.training_env.training_vec_env``)."""
    n_steps: int = 64
    """Steps per slot per PPO rollout (rollout size n_envs * 2N * n_steps)."""
    batch_size: int = 4096
    """PPO minibatch size."""
    n_epochs: int = 5
    """PPO epochs over each rollout."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clipping parameter."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    log_std_init: float = -1.0
    """Initial log standard deviation of the Gaussian policy (normalized action units)."""
    net_arch: tuple[int, ...] = (128, 128)
    """Hidden layer sizes of the policy and of the value network (separate networks)."""
    pretrain_steps: int = 0
    """Vector steps of the nominal controller rolled through the training env before PPO, for
    a behaviour-cloning warm start of the actor (:mod:`train.pretrain`); 0: PPO from scratch."""
    pretrain_epochs: int = 30
    """Passes of the warm start's regression over its demonstrations."""
    pretrain_gains: str = ""
    """The gains of the controller the warm start imitates, ``NAME=VALUE:...``
    (:meth:`agents.nominal.NominalGains.parse`; ``""``: the paper's controller, the defaults)."""
    normalize_reward: bool = True
    """Scale rewards by a running estimate of the return's standard deviation (VecNormalize)."""
    checkpoint_every: int = 1_000_000
    """Save a checkpoint every this many timesteps (0: only the final model)."""
    eval_episodes: int = 10
    """Episodes (seeds 0, 1, ...) of the final evaluation under the shield, at the training env
    settings (0: no evaluation)."""
    progress_bar: bool = True
    """Show a tqdm progress bar."""
    tensorboard: bool = True
    """Write TensorBoard logs under OUT/tb."""
    torch_threads: int = 1
    """torch CPU threads (1 is fastest for these small networks on a small machine)."""

    def __post_init__(self) -> None:
        for name, ok, rule in _RULES:
            value = getattr(self, name)
            if not ok(value):
                raise ValueError(f"{name} must be {rule}, got {value!r}")
        _check_gains(self.pretrain_gains)
        if self.pairs in self.more_pairs:
            raise ValueError(f"more_pairs {self.more_pairs!r} repeats pairs ({self.pairs}): "
                             "list each crowd size once")

    def train_config(self) -> TrainConfig:
        return self

    def env_config(self) -> EnvConfig:
        """The env of each training copy (and of the final evaluation)."""
        reward = RewardWeights(track=self.track_weight, approach=self.approach_weight,
                               landing_bonus=self.landing_bonus)
        return EnvConfig(n_pairs=self.pairs, uav_model=self.uav_model,  # type: ignore[arg-type]
                         landing_time=self.landing_time, max_cycles=self.max_cycles,
                         reward=reward, stop_when_landed=self.stop_when_landed)

    def shield_config(self) -> ShieldConfig:
        """The training env's shield: no per-agent info keys (``infos="none"``: the learners
        read the team records and the arrays; building the dicts cost a third of a batched
        step at N = 3)."""
        return ShieldConfig(enabled=self.shield, intervention_penalty=self.intervention_penalty,
                            infos="none")

    @property
    def crowds(self) -> tuple[int, ...]:
        """Every N trained on: ``pairs`` first, then ``more_pairs``."""
        return (self.pairs, *self.more_pairs)

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["net_arch"] = list(self.net_arch)
        out["more_pairs"] = list(self.more_pairs)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Inverse of :meth:`as_dict` (unknown keys are an error; runs saved before
        ``more_pairs`` existed train on ``pairs`` only)."""
        return cls(**{**data, "net_arch": tuple(data.get("net_arch", cls.net_arch)),
                      "more_pairs": tuple(data.get("more_pairs", ()))})


def _is_int(minimum: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= minimum


def _is_float(low: float, high: float = math.inf, open_low: bool = False) -> Callable[[Any], bool]:
    def check(v: Any) -> bool:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return False
        return (v > low if open_low else v >= low) and v <= high
    return check


def _check_gains(v: Any) -> None:
    """``pretrain_gains``: text that :meth:`agents.nominal.NominalGains.parse` takes (the error
    says which item is wrong)."""
    from agents.nominal import NominalGains

    rule = "NAME=VALUE items of agents.nominal.NominalGains joined by ':' (e.g. clearance=0.4)"
    if not isinstance(v, str):
        raise ValueError(f"pretrain_gains must be {rule}, got {v!r}")
    try:
        NominalGains.parse(v)
    except ValueError as e:
        raise ValueError(f"pretrain_gains must be {rule}: {e}") from None


_RULES: tuple[tuple[str, Callable[[Any], bool], str], ...] = (
    ("pairs", _is_int(1), "an integer >= 1"),
    ("uav_model", lambda v: v in UAV_MODELS, f"one of {UAV_MODELS}"),
    ("shield", lambda v: isinstance(v, bool), "True or False"),
    ("intervention_penalty", _is_float(0.0), "a finite number >= 0"),
    ("timesteps", _is_int(1), "an integer >= 1"),
    ("seed", _is_int(0), "an integer >= 0"),
    ("out", lambda v: isinstance(v, str) and bool(v), "a non-empty path"),
    ("n_envs", _is_int(1), "an integer >= 1"),
    ("more_pairs", lambda v: isinstance(v, tuple) and all(_is_int(1)(x) for x in v)
     and len(set(v)) == len(v), "a tuple of distinct integers >= 1"),
    ("vec_backend", lambda v: v in VEC_BACKENDS, f"one of {VEC_BACKENDS}"),
    ("n_steps", _is_int(2), "an integer >= 2"),
    ("batch_size", _is_int(2), "an integer >= 2"),
    ("n_epochs", _is_int(1), "an integer >= 1"),
    ("learning_rate", _is_float(0.0, open_low=True), "a finite number > 0"),
    ("gamma", _is_float(0.0, 1.0, open_low=True), "in (0, 1]"),
    ("gae_lambda", _is_float(0.0, 1.0), "in [0, 1]"),
    ("clip_range", _is_float(0.0, open_low=True), "a finite number > 0"),
    ("ent_coef", _is_float(0.0), "a finite number >= 0"),
    ("log_std_init", _is_float(-20.0, 2.0), "in [-20, 2]"),
    ("net_arch", lambda v: isinstance(v, tuple) and len(v) > 0 and all(_is_int(1)(x) for x in v),
     "a non-empty tuple of integers >= 1"),
    ("pretrain_steps", _is_int(0), "an integer >= 0"),
    ("pretrain_epochs", _is_int(1), "an integer >= 1"),
    ("normalize_reward", lambda v: isinstance(v, bool), "True or False"),
    ("landing_time", _is_float(0.0), "a finite number >= 0"),
    ("landing_time_jitter", _is_float(0.0), "a finite number >= 0"),
    ("max_cycles", _is_int(1), "an integer >= 1"),
    ("track_weight", _is_float(0.0), "a finite number >= 0"),
    ("landing_bonus", _is_float(0.0), "a finite number >= 0"),
    ("approach_weight", _is_float(0.0), "a finite number >= 0"),
    ("stop_when_landed", lambda v: isinstance(v, bool), "True or False"),
    ("checkpoint_every", _is_int(0), "an integer >= 0"),
    ("eval_episodes", _is_int(0), "an integer >= 0"),
    ("progress_bar", lambda v: isinstance(v, bool), "True or False"),
    ("tensorboard", lambda v: isinstance(v, bool), "True or False"),
    ("torch_threads", _is_int(1), "an integer >= 1"),
)
