"""``aeroground train --engine benchmarl``: MARL baselines (MAPPO, IPPO, MASAC) through BenchMARL.

The env is the SB3 path's training env (:func:`train.training_env.make_env`: the shield on,
the same rewards and landing-time draws), ``n_envs`` copies of it, one TorchRL group per agent
kind (``uav``, ``ugv``) with a mask (docked UAVs leave ``env.agents``) and the episode going on
without them. ``vec_backend="batched"`` (the default): the copies are one array world,
:class:`train.torchrl_vec.TorchRLVecEnv` (batch size ``[n_envs]``, one call a step);
``"per_copy"``: each copy is :class:`shields.FlatInfos` in TorchRL's ``PettingZooWrapper``
(``use_mask=True``, ``done_on_any=False``), ``n_envs`` of them in BenchMARL's ``SerialEnv``.
The two give the same observations, rewards, dones, masks and the batched env's info entries
(tests/train/test_torchrl_vec.py); copy i is seeded ``seed + i`` in both.

As on the SB3 path, the rewards are scaled by the running return std (:class:`ReturnScaling`,
``normalize_reward``) and MAPPO's / IPPO's losses standardize their advantages
(``normalize_advantage``): BenchMARL does neither, and at the training env's reward weights its
MAPPO diverged to NaN actions (docs/clients.md).

BenchMARL averages every ``(group, "info")`` entry over all agents, TorchRL's ``mask`` ignored:
docked UAVs' zeros would pull the means down and ``landing_time`` / ``shield_speed_cap`` (NaN
where there is none) would log as NaN. So :class:`AeroGroundTaskClass` moves the per-agent infos
to ``(group, "metrics")`` (:data:`METRICS_KEY`) and :meth:`AeroGroundTaskClass.log_info` logs
them itself, over the agents that acted on the step (the step's input mask) and the values
that exist (not NaN; a key with none in the batch is not logged):
``collection/<group>/info/<key>`` as BenchMARL would name them, plus
``collection/landings`` (UAVs docked in the batch) and ``collection/collisions`` (body
contacts of every kind, each pair counted once per agent involved).

Needs the ``benchmarl`` extra (``pip install 'aeroground[benchmarl]'``), whose torchrl range
(``<0.12``) differs from the ``torchrl`` extra's: it installs into its own environment
(``make test-benchmarl``, ``requirements/benchmarl-lock.txt``).
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, fields
from functools import partial
from pathlib import Path
from typing import Any

import torch
from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig
from benchmarl.environments.common import Task, TaskClass
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.transforms import RenameTransform, Transform

from aeroground_env.collisions import KINDS
from shields import FlatInfos
from train.benchmarl_config import BenchmarlConfig
from train.return_scaling import ReturnScaler
from train.torchrl_vec import training_torchrl_env
from train.training_env import make_env

__all__ = ["CONFIG_FILE", "GROUPS", "METRICS_KEY", "POLICY_FILE", "AeroGroundTask",
           "AeroGroundTaskClass", "BenchmarlResult", "ReturnScaling", "env_fun", "make_torchrl_env",
           "train"]

GROUPS: tuple[str, ...] = ("uav", "ugv")
"""TorchRL / BenchMARL groups: one per agent kind (the agent id's prefix)."""
METRICS_KEY = "metrics"
"""Where each group's per-agent infos go, out of BenchMARL's mask-blind info averaging."""
CONFIG_FILE = "aeroground_benchmarl.json"
"""The :class:`BenchmarlConfig` of the run (and the group sizes), beside the policy."""
POLICY_FILE = "policy.pt"
"""The trained policy module (``torch.save`` of BenchMARL's ``experiment.policy``)."""
_ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}


def make_torchrl_env(config: BenchmarlConfig, seed: int | None = None,
                     device: Any = "cpu") -> PettingZooWrapper:
    """One training env as TorchRL's ``PettingZooWrapper`` sees it (module docstring), reset
    with ``seed`` first: a copy of the ``per_copy`` backend."""
    env = FlatInfos(make_env(config.train_config(), infos="full"))
    names = env.possible_agents
    group_map = {g: [a for a in names if a.startswith(g + "_")] for g in GROUPS}
    return PettingZooWrapper(env=env, group_map=group_map, seed=seed, use_mask=True,
                             done_on_any=False, device=device)


def env_fun(config: BenchmarlConfig, num_envs: int, seed: int | None,
            device: Any = "cpu") -> Callable[[], EnvBase]:
    """What BenchMARL builds its env from (``TaskClass.get_env_fun``): ``batched``, one
    :class:`~train.torchrl_vec.TorchRLVecEnv` of ``num_envs`` copies, copy i seeded
    ``seed + i``; ``per_copy``, one :func:`make_torchrl_env` per call, the k-th call's seeded
    ``seed + k`` (BenchMARL calls it ``num_envs`` times for its ``SerialEnv``)."""
    if config.vec_backend == "batched":
        return partial(training_torchrl_env, config.train_config(), num_envs, seed, device)
    calls = itertools.count()
    return lambda: make_torchrl_env(config, None if seed is None else seed + next(calls),
                                    device)


class AeroGroundTaskClass(TaskClass):
    """The BenchMARL task of an AeroGround scenario; ``config`` is
    ``{"benchmarl_config": BenchmarlConfig.as_dict()}``."""

    @property
    def run_config(self) -> BenchmarlConfig:
        return BenchmarlConfig.from_dict(self.config["benchmarl_config"])

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        return env_fun(self.run_config, num_envs, seed, device)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return self.run_config.max_cycles

    def has_render(self, env: EnvBase) -> bool:
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        return _group_entries(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite | None:
        return _group_entries(env, METRICS_KEY)

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def get_env_transforms(self, env: EnvBase) -> list[Transform]:
        keys = [(g, "info") for g in GROUPS]
        out: list[Transform] = [RenameTransform(in_keys=keys,
                                                out_keys=[(g, METRICS_KEY) for g in GROUPS],
                                                create_copy=False)]
        if self.run_config.normalize_reward:
            out.append(ReturnScaling(self.run_config.gamma))
        return out

    @staticmethod
    def env_name() -> str:
        return "aeroground"

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """Each group's infos over the agents that acted (module docstring)."""
        out: dict[str, float] = {}
        collisions = 0.0
        for group in GROUPS:
            acted = batch.get((group, "mask"))  # (..., n): in env.agents when the step began
            infos = batch.get(("next", group, METRICS_KEY))
            for key, value in infos.items():
                value = value.to(torch.float64)
                keep = acted & ~torch.isnan(value)
                if keep.any():  # else no value this batch (e.g. landing_time: none docked)
                    out[f"collection/{group}/info/{key}"] = value[keep].mean().item()
            collisions += sum(float(infos.get(f"collisions_{k}")[acted].sum()) for k in KINDS)
            if group == "uav":
                out["collection/landings"] = float(infos.get("landed")[acted].sum())
        out["collection/collisions"] = collisions
        return out


class ReturnScaling(Transform):
    """Both groups' rewards scaled as SB3's VecNormalize scales the SB3 path's
    (:class:`train.return_scaling.ReturnScaler`: one running return variance over every agent
    of every copy, the returns ended where an agent is done)."""

    def __init__(self, gamma: float) -> None:
        keys = [(g, "reward") for g in GROUPS]
        super().__init__(in_keys=keys, out_keys=keys)
        self.scaler = ReturnScaler(gamma)

    def _step(self, tensordict: TensorDictBase,
              next_tensordict: TensorDictBase) -> TensorDictBase:
        rewards = [next_tensordict.get((g, "reward")) for g in GROUPS]  # (..., n, 1) each
        dones = torch.cat([next_tensordict.get((g, "done")) for g in GROUPS], dim=-2)
        scaled = self.scaler(torch.cat(rewards, dim=-2).numpy(), dones.numpy())
        parts = torch.as_tensor(scaled, dtype=rewards[0].dtype).split(
            [r.shape[-2] for r in rewards], dim=-2)
        for group, part in zip(GROUPS, parts, strict=True):
            next_tensordict.set((group, "reward"), part)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase,
               tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset


def _group_entries(env: EnvBase, key: str) -> Composite:
    """The env's observation spec of one copy (no batch dimension, as BenchMARL's models take
    it) with each group's ``key`` entry only."""
    spec = env.full_observation_spec_unbatched.clone()
    for group in GROUPS:
        for name in list(spec[group].keys()):
            if name != key:
                del spec[group][name]
    return spec


class AeroGroundTask(Task):
    """BenchMARL's enum of this env's tasks: one, ``PAIRS`` (N pairs, the config's)."""

    PAIRS = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return AeroGroundTaskClass


@dataclass(frozen=True)
class BenchmarlResult:
    """What :func:`train` did: iterations and env steps (frames; 2N agent-steps each) run,
    wall_seconds of the training loop, the folder BenchMARL wrote (its logs and checkpoint) and
    the policy directory (load it with :meth:`agents.benchmarl_policy.BenchmarlPolicy.load`)."""

    config: BenchmarlConfig
    iterations: int
    frames: int
    wall_seconds: float
    experiment_folder: str
    policy_dir: str

    @property
    def agent_steps(self) -> int:
        return 2 * self.config.pairs * self.frames

    def summary(self) -> str:
        """A few lines for the terminal (``as_dict`` has everything)."""
        rate = self.agent_steps / self.wall_seconds if self.wall_seconds > 0 else math.nan
        return "\n".join([
            f"BenchMARL {self.config.algorithm.upper()} (uav + ugv groups): {self.iterations} "
            f"iterations, {self.frames} env steps ({self.agent_steps} agent-steps) in "
            f"{self.wall_seconds:.0f} s ({rate:.0f} agent-steps/s)",
            f"logs          {self.experiment_folder}",
            f"policy        {self.policy_dir}   (compare --policies benchmarl:{self.policy_dir})",
        ])

    def as_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["config"] = self.config.as_dict()
        out["agent_steps"] = self.agent_steps
        return out


def experiment_config(config: BenchmarlConfig, folder: Path) -> ExperimentConfig:
    """BenchMARL's experiment settings for ``config``: CPU, csv logs, no evaluation loop (our
    ``compare`` evaluates), a checkpoint at the end."""
    ec = ExperimentConfig.get_from_yaml()
    ec.sampling_device = ec.train_device = ec.buffer_device = "cpu"
    ec.max_n_frames = config.iterations * config.frames_per_batch
    ec.max_n_iters = None
    ec.lr, ec.gamma = config.learning_rate, config.gamma
    ec.on_policy_collected_frames_per_batch = config.frames_per_batch
    ec.on_policy_n_envs_per_worker = config.n_envs
    ec.on_policy_minibatch_size = config.minibatch_size
    ec.on_policy_n_minibatch_iters = config.minibatch_iters
    ec.off_policy_collected_frames_per_batch = config.frames_per_batch
    ec.off_policy_n_envs_per_worker = config.n_envs
    ec.off_policy_train_batch_size = config.minibatch_size
    ec.off_policy_n_optimizer_steps = config.minibatch_iters
    ec.off_policy_memory_size = max(config.frames, config.frames_per_batch)
    ec.evaluation = False
    ec.loggers = ["csv"]
    ec.create_json = False
    ec.save_folder = str(folder)
    ec.checkpoint_interval = 0
    ec.checkpoint_at_end = True
    ec.keep_checkpoints_num = 1
    return ec


def train(config: BenchmarlConfig) -> BenchmarlResult:
    """Train ``config.algorithm`` on the shielded env; writes ``config.out``: BenchMARL's
    experiment folder, ``policy/`` (:data:`POLICY_FILE`, :data:`CONFIG_FILE`) and
    ``benchmarl_result.json``."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.torch_threads)
    # torchrl logs INFO lines (its replay buffers' storage) to stdout: they would break --json
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    task = AeroGroundTask.PAIRS.get_task(config={"benchmarl_config": config.as_dict()})
    experiment = Experiment(
        task=task, algorithm_config=_ALGORITHMS[config.algorithm].get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
        seed=config.seed, config=experiment_config(config, out))
    for loss in experiment.losses.values():  # ClipPPOLoss (MAPPO, IPPO); MASAC's has none
        if hasattr(loss, "normalize_advantage"):
            loss.normalize_advantage = config.normalize_advantage
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        # one advantage statistic over the group's agents, as SB3 pools its slots: what
        # TorchRL's warning about the agents' dimension asks to choose
        warnings.filterwarnings("ignore", message="You requested advantage normalization",
                                category=UserWarning)
        if config.progress_bar:
            experiment.run()
        else:
            from unittest import mock  # BenchMARL's bar has no switch: silence it

            with mock.patch("benchmarl.experiment.experiment.tqdm", _NoBar):
                experiment.run()
    wall = time.perf_counter() - t0
    policy_dir = out / "policy"
    policy_dir.mkdir(exist_ok=True)
    torch.save(experiment.policy, policy_dir / POLICY_FILE)
    sizes = {g: len(experiment.group_map[g]) for g in GROUPS}
    (policy_dir / CONFIG_FILE).write_text(json.dumps(
        {"config": config.as_dict(), "group_sizes": sizes}, indent=2))
    result = BenchmarlResult(config, experiment.n_iters_performed, experiment.total_frames,
                             wall, str(experiment.folder_name), str(policy_dir))
    (out / "benchmarl_result.json").write_text(json.dumps(result.as_dict(), indent=2))
    return result


class _NoBar:
    """A tqdm stand-in that shows nothing (``progress_bar=False``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __getattr__(self, name: str) -> Callable[..., None]:
        return lambda *args, **kwargs: None
