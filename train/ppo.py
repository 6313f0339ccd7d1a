"""Shielded PPO training: one parameter-shared stable-baselines3 PPO policy for every UAV and UGV.

Read top to bottom: the config, the env factory and its telemetry, the statistics logged, the
evaluation, then :func:`train` itself, then the command-line glue (``aeroground train``)::

    aeroground train --pairs 3 --uav-model kinematic --shield on --timesteps 500000 --out runs/ppo

Design
------
*One shared policy.* UAVs and UGVs have the same observation layout, with the agent kind in slot
0 (:mod:`aeroground_env.observations`), and the same kind of task: turn a setpoint-relative state
into a velocity command (the nominal controller is one linear law for both, with different gains).
So one actor-critic network serves every agent; its action has the UAV's 3 components, of which a
UGV uses the first 2. Sharing pools all 2N agents' experience into one network and makes the
policy independent of N (the observation size depends only on the K observed neighbours).

*The shield in the loop.* Each env copy is ``CBFShield(parallel_env(...))``: the policy's
(sampled, exploratory) actions are filtered before they reach the world, so exploration itself is
safe. ``--shield off`` uses the same wrapper with ``enabled=False``: identical telemetry, the
policy's actions applied unfiltered (the baseline for the training-collision count).

*Vector env.* :func:`train.vec.make_vec_env` (action padding, the fixed black death for docked
UAVs, SuperSuit's Markov and concatenated vector envs with working seeds), then ``VecMonitor``
and ``VecNormalize`` (observations, and rewards unless disabled); the observation statistics are
saved inside every checkpoint and applied by :class:`agents.PPOPolicy`.

*What is logged* (TensorBoard, under ``aeroground/``): collisions by kind (events: pairs coming
into contact, counted from ``env.unwrapped.last_step.new_contacts``, once per env step), episode
return (all agents summed), landing rate, episode collisions and length, the share of agent-steps
the shield corrected, the mean correction and the mean active constraint rows per agent.

*Defaults* are the recipe of the shipped ``agents/checkpoints/ppo_pairs3.zip`` (trained with
``--intervention-penalty 0.3 --eval-episodes 20``; the exact command and figures are in
``ppo_pairs3.json``): 1.5M agent-steps (about 23 min on 2 cores), a shorter episode (signal at
3-9 s, 400 steps) in which the UGVs keep driving after every UAV has docked, tracking weight 0.3,
landing bonus 30 instead of 10, initial action std e^-1. With a fixed signal time and episodes
that end at the last dock, the policy learns to skip its task and wait over its UGV instead;
with this recipe it learns to land only after about 1M steps (see the sidecar's experiments).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import json
import math
import shlex
import textwrap
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

import aeroground_env
from aeroground_env.collisions import KINDS
from aeroground_env.config import UAV_MODELS, EnvConfig, RewardWeights
from agents.base import Policy
from shields import CBFShield, ShieldConfig
from shields.wrapper import INTERVENED_TOL
from train.rollout import EpisodeMetrics, run_episode

Array = np.ndarray


# -------------------------------------------------------------------------------------------------
# 1. configuration
# -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainConfig:
    """Everything one training run depends on (frozen; variants via ``dataclasses.replace``)."""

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
    timesteps: int = 1_500_000
    """Training budget in agent-steps (one env step of N pairs counts 2N)."""
    seed: int = 0
    """Seed of PPO and of the envs (env copy i starts from seed + i)."""
    out: str = "runs/ppo"
    """Output folder: final model, checkpoints, TensorBoard logs, train_result.json."""
    n_envs: int = 4
    """Env copies stepped together (each gives 2N SB3 slots)."""
    n_steps: int = 128
    """Steps per slot per PPO rollout (rollout size n_envs * 2N * n_steps)."""
    batch_size: int = 768
    """PPO minibatch size."""
    n_epochs: int = 10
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
    normalize_reward: bool = True
    """Scale rewards by a running estimate of the return's standard deviation (VecNormalize)."""
    landing_time: float = 6.0
    """Time of the landing signal in the training envs, s (the env's default is 15)."""
    landing_time_jitter: float = 3.0
    """Each training episode draws its signal time uniformly from [max(0, landing_time - this),
    landing_time + this], s (the policy cannot anticipate the signal; the evaluation uses
    landing_time)."""
    max_cycles: int = 400
    """Episode length limit of the training envs, steps of dt = 0.05 s (env default 800)."""
    track_weight: float = 0.3
    """Per-step penalty per metre of task tracking error (``RewardWeights.track``: UAVs before
    the signal, UGVs always; env default 0.1)."""
    landing_bonus: float = 30.0
    """Reward of a UAV on the step it docks (``RewardWeights.landing_bonus``, env default 10)."""
    approach_weight: float = 0.1
    """Per-step penalty per metre from the landing point after the signal
    (``RewardWeights.approach``, env default 0.1)."""
    stop_when_landed: bool = False
    """End a training episode once every UAV has docked (``EnvConfig.stop_when_landed``); off,
    the UGVs keep driving (and earning their tracking reward) until max_cycles."""
    checkpoint_every: int = 300_000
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

    def env_config(self) -> EnvConfig:
        """The env of each training copy (and of the final evaluation)."""
        reward = RewardWeights(track=self.track_weight, approach=self.approach_weight,
                               landing_bonus=self.landing_bonus)
        return EnvConfig(n_pairs=self.pairs, uav_model=self.uav_model,  # type: ignore[arg-type]
                         landing_time=self.landing_time, max_cycles=self.max_cycles,
                         reward=reward, stop_when_landed=self.stop_when_landed)

    def shield_config(self) -> ShieldConfig:
        return ShieldConfig(enabled=self.shield, intervention_penalty=self.intervention_penalty)

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["net_arch"] = list(self.net_arch)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Inverse of :meth:`as_dict` (unknown keys are an error)."""
        return cls(**{**data, "net_arch": tuple(data.get("net_arch", cls.net_arch))})


def _is_int(minimum: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= minimum


def _is_float(low: float, high: float = math.inf, open_low: bool = False) -> Callable[[Any], bool]:
    def check(v: Any) -> bool:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return False
        return (v > low if open_low else v >= low) and v <= high
    return check


_RULES: tuple[tuple[str, Callable[[Any], bool], str], ...] = (
    ("pairs", _is_int(1), "an integer >= 1"),
    ("uav_model", lambda v: v in UAV_MODELS, f"one of {UAV_MODELS}"),
    ("shield", lambda v: isinstance(v, bool), "True or False"),
    ("intervention_penalty", _is_float(0.0), "a finite number >= 0"),
    ("timesteps", _is_int(1), "an integer >= 1"),
    ("seed", _is_int(0), "an integer >= 0"),
    ("out", lambda v: isinstance(v, str) and bool(v), "a non-empty path"),
    ("n_envs", _is_int(1), "an integer >= 1"),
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


# -------------------------------------------------------------------------------------------------
# 2. the training env and its telemetry
# -------------------------------------------------------------------------------------------------
STEP_KEY = "team"
"""Info key of the per-step team record (in the info of the first agent that acted)."""
EPISODE_KEY = "team_episode"
"""Info key of the per-episode team record (added on the episode's last step)."""


class TeamTelemetry(BaseParallelWrapper):
    """Add env-level records to the infos, exactly once per env step, for the training stats.

    On every step the info of the first agent that acted gets ``info["team"]``: ``collisions``
    (4,) new contact events by kind (AA, AG, GG, wall) from ``last_step.new_contacts``;
    ``agents`` that acted; ``intervened`` those the shield corrected; ``intervention`` the summed
    correction norms (m/s); ``rows`` the summed active constraint rows; ``relaxed`` and
    ``fallback`` QP statuses. On the episode's last step it also gets ``info["team_episode"]``:
    ``return`` (all agents' rewards summed), ``length`` (steps), ``landed`` UAVs, ``n_pairs`` and
    ``collisions`` (events).

    Parameters
    ----------
    env : the shielded env (enabled or not).
    """

    def __init__(self, env: CBFShield) -> None:
        super().__init__(env)
        self.shield = env
        self._collisions = np.zeros(len(KINDS), dtype=np.int64)
        self._return = 0.0
        self._length = 0

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        self._collisions = np.zeros(len(KINDS), dtype=np.int64)
        self._return, self._length = 0.0, 0
        return self.shield.reset(seed=seed, options=options)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        acting = list(self.shield.agents)
        obs, rewards, terminated, truncated, infos = self.shield.step(actions)
        base = self.shield.unwrapped
        assert base.last_step is not None
        new = base.last_step.new_contacts.astype(np.int64)
        shield = [infos[a]["shield"] for a in acting]
        self._collisions += new
        self._return += float(sum(rewards.values()))
        self._length += 1
        first = infos[acting[0]]
        first[STEP_KEY] = {
            "collisions": new,
            "agents": len(acting),
            "intervened": sum(s["intervention"] > INTERVENED_TOL for s in shield),
            "intervention": float(sum(s["intervention"] for s in shield)),
            "rows": sum(s["n_active"] for s in shield),
            "relaxed": sum(s["status"] == "relaxed" for s in shield),
            "fallback": sum(s["status"] == "fallback" for s in shield),
        }
        if not self.shield.agents:
            first[EPISODE_KEY] = {
                "return": self._return,
                "length": self._length,
                "landed": int(base.world_state().landed.sum()),
                "n_pairs": base.config.n_pairs,
                "collisions": int(self._collisions.sum()),
            }
        return obs, rewards, terminated, truncated, infos


class RandomLandingTime(BaseParallelWrapper):
    """Give each episode a landing-signal time drawn uniformly from ``[low, high]`` s (passed as
    the ``"landing_time"`` reset option). The draws come from this wrapper's own generator,
    reseeded by ``reset(seed=...)``."""

    def __init__(self, env: TeamTelemetry, low: float, high: float) -> None:
        super().__init__(env)
        if not 0.0 <= low <= high:
            raise ValueError(f"need 0 <= low <= high, got [{low}, {high}]")
        self.low, self.high = low, high
        self._rng = np.random.default_rng()

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = {**(options or {}), "landing_time": float(self._rng.uniform(self.low,
                                                                              self.high))}
        return self.env.reset(seed=seed, options=options)


def make_env(config: TrainConfig) -> BaseParallelWrapper:
    """One training env: ``TeamTelemetry(CBFShield(parallel_env(config.env_config())))``, in a
    :class:`RandomLandingTime` when ``landing_time_jitter > 0``."""
    env = aeroground_env.parallel_env(config=config.env_config())
    telemetry = TeamTelemetry(CBFShield(env, config.shield_config()))
    if config.landing_time_jitter == 0:
        return telemetry
    return RandomLandingTime(telemetry, max(0.0, config.landing_time - config.landing_time_jitter),
                             config.landing_time + config.landing_time_jitter)


# -------------------------------------------------------------------------------------------------
# 3. training statistics (fed by train.vec.InfoLogger)
# -------------------------------------------------------------------------------------------------
_ROLLOUT_COUNTERS = ("agents", "intervened", "intervention", "rows", "relaxed", "fallback")


class TrainingStats:
    """Totals over the whole run and recent means of the :class:`TeamTelemetry` records that come
    out of the vector env (one per env copy and step).

    Parameters
    ----------
    window : episodes in the running means of return, landing rate, collisions and length.
    """

    def __init__(self, window: int = 100) -> None:
        self.env_steps = 0
        self.episodes = 0
        self.collisions = np.zeros(len(KINDS), dtype=np.int64)
        self.recent: deque[Mapping[str, float]] = deque(maxlen=window)
        self._rollout = dict.fromkeys(_ROLLOUT_COUNTERS, 0.0)

    def update(self, infos: Sequence[Mapping[str, Any]], dones: Array) -> None:
        """Read one vector-env step (infos and dones of every slot)."""
        for info, done in zip(infos, dones, strict=True):
            # at a done step the infos hold the next episode's reset infos; ours are kept whole
            source = info.get("final_info", info) if done else info
            step = source.get(STEP_KEY)
            if step is None:
                continue
            self.env_steps += 1
            self.collisions += step["collisions"]
            for key in _ROLLOUT_COUNTERS:
                self._rollout[key] += step[key]
            episode = source.get(EPISODE_KEY)
            if episode is not None:
                self.episodes += 1
                self.recent.append(episode)

    @property
    def landing_rate(self) -> float:
        """Share of UAVs that landed over the recent episodes (NaN before the first)."""
        if not self.recent:
            return float("nan")
        return sum(e["landed"] for e in self.recent) / sum(e["n_pairs"] for e in self.recent)

    def collisions_by_kind(self) -> dict[str, int]:
        return dict(zip(KINDS, self.collisions.tolist(), strict=True))

    def state(self) -> dict[str, Any]:
        """The totals and the recent episodes, JSON (saved in a resume point)."""
        return {"env_steps": self.env_steps, "episodes": self.episodes,
                "collisions": self.collisions.tolist(), "window": self.recent.maxlen,
                "recent": [dict(e) for e in self.recent]}

    @classmethod
    def from_state(cls, data: Mapping[str, Any]) -> TrainingStats:
        """Inverse of :meth:`state` (a resumed run goes on counting)."""
        stats = cls(window=int(data["window"]))
        stats.env_steps, stats.episodes = int(data["env_steps"]), int(data["episodes"])
        stats.collisions = np.asarray(data["collisions"], dtype=np.int64)
        stats.recent.extend(data["recent"])
        return stats

    def scalars(self) -> dict[str, float]:
        """TensorBoard scalars; the shield counters cover the steps since the previous call."""
        out: dict[str, float] = {f"aeroground/collisions/{k}": float(v)
                                 for k, v in self.collisions_by_kind().items()}
        out["aeroground/collisions/total"] = float(self.collisions.sum())
        out["aeroground/episodes"] = float(self.episodes)
        if self.recent:
            for key in ("return", "collisions", "length"):
                out[f"aeroground/episode/{key}"] = float(np.mean([e[key] for e in self.recent]))
            out["aeroground/episode/landing_rate"] = self.landing_rate
        r = self._rollout
        agents = max(r["agents"], 1.0)
        out["aeroground/shield/intervened_share"] = r["intervened"] / agents
        out["aeroground/shield/intervention_mean"] = r["intervention"] / agents
        out["aeroground/shield/active_rows_mean"] = r["rows"] / agents
        out["aeroground/shield/relaxed"] = r["relaxed"]
        out["aeroground/shield/fallback"] = r["fallback"]
        self._rollout = dict.fromkeys(_ROLLOUT_COUNTERS, 0.0)
        return out

    def postfix(self) -> dict[str, Any]:
        """Short figures for the progress bar."""
        rate = self.landing_rate
        return {"episodes": self.episodes, "landing": "-" if math.isnan(rate) else f"{rate:.2f}",
                "collisions": int(self.collisions.sum())}


# -------------------------------------------------------------------------------------------------
# 4. evaluation (train.rollout.run_episode under the shield)
# -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EvalSummary:
    """A policy run for one episode per seed through the shield (``run_episode``).

    landed of uavs (= episodes x N) UAVs docked; landed_per_episode; collisions (events) by kind
    over all episodes and collision_free_episodes; time_to_land mean over the landed UAVs, s after
    the signal (NaN if none); tracking_error the mean task tracking error, m (UGVs all episode,
    UAVs before the signal); intervention_mean the shield's mean correction, m/s.
    """

    n_pairs: int
    uav_model: str
    shield: bool
    landing_time: float
    max_cycles: int
    seeds: tuple[int, ...]
    landed: int
    uavs: int
    landed_per_episode: tuple[int, ...]
    collisions: dict[str, int]
    collision_free_episodes: int
    time_to_land: float
    tracking_error: float
    intervention_mean: float
    wall_seconds: float

    @property
    def landing_rate(self) -> float:
        return self.landed / max(self.uavs, 1)

    @property
    def collisions_total(self) -> int:
        return sum(self.collisions.values())

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["seeds"] = list(self.seeds)
        out["landed_per_episode"] = list(self.landed_per_episode)
        out["landing_rate"] = self.landing_rate
        out["collisions_total"] = self.collisions_total
        out["time_to_land"] = None if math.isnan(self.time_to_land) else self.time_to_land
        return out


def evaluate(policy: Policy, env_config: EnvConfig, seeds: Iterable[int],
             shield: bool = True) -> EvalSummary:
    """Run ``policy`` for one episode per seed in ``CBFShield(parallel_env(env_config))``."""
    seeds = tuple(seeds)
    env = CBFShield(aeroground_env.parallel_env(config=env_config), ShieldConfig(enabled=shield))
    t0 = time.perf_counter()
    episodes: list[EpisodeMetrics] = [run_episode(env, policy, seed) for seed in seeds]
    wall = time.perf_counter() - t0
    env.close()
    collisions = {k: sum(m.collisions[k] for m in episodes) for k in KINDS}
    times = [m.time_to_land for m in episodes if m.landed]
    weights = [m.landed for m in episodes if m.landed]
    return EvalSummary(
        n_pairs=env_config.n_pairs, uav_model=env_config.uav_model, shield=shield,
        landing_time=env_config.landing_time, max_cycles=env_config.max_cycles, seeds=seeds,
        landed=sum(m.landed for m in episodes), uavs=len(episodes) * env_config.n_pairs,
        landed_per_episode=tuple(m.landed for m in episodes), collisions=collisions,
        collision_free_episodes=sum(not any(m.collisions.values()) for m in episodes),
        time_to_land=float(np.average(times, weights=weights)) if times else float("nan"),
        tracking_error=float(np.mean([m.tracking_error for m in episodes])) if episodes else 0.0,
        intervention_mean=float(np.mean([m.intervention_mean for m in episodes]))
        if episodes else 0.0,
        wall_seconds=wall,
    )


# -------------------------------------------------------------------------------------------------
# 5. training
# -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did.

    model_path the final policy (a :class:`agents.PPOPolicy` checkpoint); checkpoints the
    periodic ones; wall_seconds of ``learn`` alone and total_seconds of the whole call; timesteps
    (agent-steps) and env_steps trained; episodes finished; collisions by kind (events over all
    training steps of every env copy); landing_rate over the last 100 training episodes;
    evaluation the final evaluation under the shield (None when disabled); resumed_at the step
    counts at which the run was stopped and resumed (seconds and counts cover all its parts).
    """

    config: TrainConfig
    command: str
    model_path: str
    checkpoints: tuple[str, ...]
    tensorboard_dir: str | None
    wall_seconds: float
    total_seconds: float
    timesteps: int
    env_steps: int
    episodes: int
    collisions: dict[str, int]
    landing_rate: float
    evaluation: EvalSummary | None = field(default=None)
    resumed_at: tuple[int, ...] = ()

    @property
    def collisions_total(self) -> int:
        return sum(self.collisions.values())

    def summary(self) -> str:
        """A few lines for the terminal (``as_dict`` has everything)."""
        kinds = "  ".join(f"{k} {v}" for k, v in self.collisions.items())
        lines = [
            f"trained {self.timesteps} agent-steps ({self.episodes} episodes) in "
            f"{self.wall_seconds:.0f} s; landing rate, last 100 episodes: {self.landing_rate:.0%}",
            f"collisions during training (events)  {kinds}",
            f"model         {self.model_path}",
        ]
        if self.tensorboard_dir is not None:
            lines.append(f"tensorboard   {self.tensorboard_dir}")
        if self.evaluation is not None:
            e = self.evaluation
            lines.append(
                f"evaluation    {e.landed}/{e.uavs} UAVs landed over {len(e.seeds)} episodes "
                f"under the shield, {e.collisions_total} collisions, tracking error "
                f"{e.tracking_error:.2f} m")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly view (NaN as None)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["config"] = self.config.as_dict()
        out["checkpoints"] = list(self.checkpoints)
        out["resumed_at"] = list(self.resumed_at)
        out["collisions_total"] = self.collisions_total
        out["landing_rate"] = None if math.isnan(self.landing_rate) else self.landing_rate
        out["evaluation"] = None if self.evaluation is None else self.evaluation.as_dict()
        return out


def train(config: TrainConfig) -> TrainResult:
    """Train a shared PPO policy on shielded AeroGround envs; save, evaluate and report it.

    Writes under ``config.out``: ``ppo_final.zip`` (the policy), ``checkpoints/ppo_<t>_steps.zip``,
    ``tb/`` (TensorBoard), ``resume/`` (the latest resume point: see :func:`resume`) and
    ``train_result.json`` (``TrainResult.as_dict()``).

    SIGINT / SIGTERM stop the run at the end of the current rollout and update: it saves a
    resume point and a checkpoint of the policy, then raises :class:`TrainingInterrupted`
    (its message names them). Resume points are also saved at the first rollout boundary past
    every ``checkpoint_every`` timesteps, so a killed run loses at most that much.
    """
    return _train(config, None)


def resume(out: str | Path, progress_bar: bool | None = None) -> TrainResult:
    """Continue the run saved under ``out`` (by :func:`train`, stopped or killed) to its total
    step count, in the same TensorBoard run and the same ``train_result.json``.

    Raises :class:`train.resume.ResumeFileError` (naming the file) for a missing, truncated or
    corrupt resume point, one of another version, and a run that is already complete.
    """
    from train.resume import read_run

    state, config = read_run(out, "sb3", TrainConfig.from_dict,
                             lambda c: f"{c.timesteps} agent-steps")
    changes: dict[str, Any] = {"out": str(out)}
    if progress_bar is not None:
        changes["progress_bar"] = progress_bar
    return _train(dataclasses.replace(config, **changes), state)


def _train(config: TrainConfig, state: Any) -> TrainResult:
    """:func:`train` from scratch (``state`` None) or from a :class:`train.resume.ResumeState`."""
    # heavy imports here, so that the CLI and the config work without the rl extras
    import torch
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor

    from agents.learned import ObservationScaling, PPOPolicy
    from train import vec
    from train.interrupt import Interrupted, StopRequest, TrainingInterrupted

    started = time.perf_counter()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.torch_threads)
    set_random_seed(config.seed)
    env_config = config.env_config()
    done = 0 if state is None else state.done
    before = {} if state is None else state.progress

    # vector env: n_envs copies x 2N agent slots (a resumed run seeds them past the first part)
    raw = VecMonitor(vec.make_vec_env(partial(make_env, config), config.n_envs, config.seed + done))
    tensorboard = str(out / "tb") if config.tensorboard else None
    venv, model = (_new_model(config, raw, tensorboard) if state is None
                   else _restore_model(state, out, raw, tensorboard))
    if not config.tensorboard:
        # SB3's default logger would make an empty tempdir/SB3-<date> folder on every run
        model.set_logger(Logger(folder=None, output_formats=[]))
    metadata = {
        "command": command_line(config),
        "train_config": config.as_dict(),
        "env": {"n_pairs": env_config.n_pairs, "uav_model": env_config.uav_model,
                "landing_time": env_config.landing_time, "max_cycles": env_config.max_cycles,
                "n_neighbors": env_config.n_neighbors},
    }

    def snapshot() -> PPOPolicy:
        """The policy as it is now, with the current observation statistics."""
        rms = venv.obs_rms
        scaling = ObservationScaling(rms.mean.copy(), rms.var.copy(), venv.clip_obs, venv.epsilon)
        return PPOPolicy(model, scaling, metadata)

    stats = TrainingStats() if state is None else TrainingStats.from_state(before["stats"])
    earlier = [str(p) for p in before.get("checkpoints", [])]
    resumed_at = [*before.get("resumed_at", []), *([done] if state is not None else [])]
    callbacks: list[Any] = [vec.InfoLogger(stats)]
    checkpointer = None
    if config.checkpoint_every:
        checkpointer = vec.PeriodicCheckpoint(
            config.checkpoint_every,
            lambda t: snapshot().save(out / "checkpoints" / f"ppo_{t}_steps.zip"))
        callbacks.append(checkpointer)
    if config.progress_bar:
        callbacks.append(vec.ProgressBar(config.timesteps, stats.postfix))

    def checkpoints() -> list[str]:
        return earlier + [str(p) for p in (checkpointer.saved if checkpointer else [])]

    def save_point(t: int, complete: bool = False) -> Path:
        """A resume point at step t (and, on a stop, a checkpoint of the policy)."""
        if stop and not complete:
            path = snapshot().save(out / "checkpoints" / f"ppo_{t}_steps.zip")
            if checkpointer is not None:
                checkpointer.saved.append(path)
            else:
                earlier.append(str(path))
        progress = {"stats": stats.state(), "checkpoints": checkpoints(),
                    "resumed_at": resumed_at,
                    "wall_seconds": before.get("wall_seconds", 0.0) + time.perf_counter() - t0,
                    "total_seconds": before.get("total_seconds", 0.0)
                    + time.perf_counter() - started}
        return _save_resume_point(out, config, model, venv, t, complete, progress)

    with StopRequest() as stop:
        points = vec.ResumePoints(config.checkpoint_every, save_point, lambda: bool(stop))
        t0 = time.perf_counter()
        model.learn(total_timesteps=config.timesteps - done, callback=[*callbacks, points],
                    tb_log_name="ppo", reset_num_timesteps=state is None)
    venv.close()
    if points.stopped_at is not None:
        saved = checkpoints()[-1]
        raise TrainingInterrupted(Interrupted(
            command="aeroground train", signal_name=stop.signal_name or "signal",
            progress=f"{points.stop_step}/{config.timesteps} agent-steps",
            saved=f"{points.stopped_at.parent} (policy {saved})",
            resume=f"aeroground train --resume {out}", exit_status=stop.exit_status()))
    wall = before.get("wall_seconds", 0.0) + time.perf_counter() - t0
    save_point(int(model.num_timesteps), complete=True)

    model_path = snapshot().save(out / "ppo_final.zip")
    evaluation = None
    if config.eval_episodes:
        evaluation = evaluate(PPOPolicy.load(model_path), env_config, range(config.eval_episodes))
    result = TrainResult(
        config=config, command=command_line(config), model_path=str(model_path),
        checkpoints=tuple(checkpoints()), tensorboard_dir=tensorboard,
        wall_seconds=wall,
        total_seconds=before.get("total_seconds", 0.0) + time.perf_counter() - started,
        timesteps=int(model.num_timesteps), env_steps=stats.env_steps, episodes=stats.episodes,
        collisions=stats.collisions_by_kind(), landing_rate=stats.landing_rate,
        evaluation=evaluation, resumed_at=tuple(resumed_at),
    )
    (out / "train_result.json").write_text(json.dumps(result.as_dict(), indent=2) + "\n")
    return result


def _new_model(config: TrainConfig, raw: Any, tensorboard: str | None) -> tuple[Any, Any]:
    """A fresh VecNormalize (observations, and rewards unless disabled) and PPO model."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(raw, norm_obs=True, norm_reward=config.normalize_reward,
                        gamma=config.gamma)
    model = PPO(
        "MlpPolicy", venv, learning_rate=config.learning_rate, n_steps=config.n_steps,
        batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
        gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.ent_coef,
        policy_kwargs={"net_arch": list(config.net_arch), "log_std_init": config.log_std_init},
        tensorboard_log=tensorboard, seed=config.seed, device="cpu", verbose=0,
    )
    return venv, model


_RESUME_FILES = ("model", "vecnormalize", "rng")


def _save_resume_point(out: Path, config: TrainConfig, model: Any, venv: Any, t: int,
                       complete: bool, progress: dict[str, Any]) -> Path:
    """Write the model with its optimizer, the VecNormalize statistics and the RNG states of
    step t under ``OUT/resume``, then record them (:func:`train.resume.write_state`)."""
    import pickle
    import random

    import torch

    from train.resume import ResumeState, resume_dir, write_state

    folder = resume_dir(out)
    names = {key: f"{key}_{t}{suffix}" for key, suffix in zip(
        _RESUME_FILES, (".zip", ".pkl", ".pkl"), strict=True)}
    model.save(folder / names["model"])
    venv.save(folder / names["vecnormalize"])
    rng = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),  # noqa: NPY002 (SB3)
           "python": random.getstate()}
    with (folder / names["rng"]).open("wb") as fh:
        pickle.dump(rng, fh)
    files = {key: str(Path(folder.name) / name) for key, name in names.items()}
    return write_state(out, ResumeState(engine="sb3", config=config.as_dict(), done=t,
                                        complete=complete, files=files, progress=progress))


def _restore_model(state: Any, out: Path, raw: Any, tensorboard: str | None
                   ) -> tuple[Any, Any]:
    """The VecNormalize and PPO model of a resume point, RNG states restored; a file the
    libraries cannot read is a :class:`train.resume.ResumeFileError` naming it."""
    import pickle
    import random
    import zipfile

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from train.resume import ResumeFileError

    files = {key: out / state.files[key] for key in _RESUME_FILES if key in state.files}
    missing = set(_RESUME_FILES) - set(files)
    if missing:
        raise ResumeFileError(f"{out / 'resume' / 'state.json'} names no {sorted(missing)} file")
    unreadable = (pickle.UnpicklingError, EOFError, AttributeError, ImportError, KeyError,
                  TypeError, ValueError, RuntimeError, zipfile.BadZipFile)
    try:
        venv = VecNormalize.load(str(files["vecnormalize"]), raw)
    except unreadable as err:
        raise ResumeFileError(f"{files['vecnormalize']} is not a VecNormalize state: {err}"
                              ) from None
    try:
        model = PPO.load(files["model"], env=venv, device="cpu", tensorboard_log=tensorboard)
    except unreadable as err:
        raise ResumeFileError(f"{files['model']} is not a PPO model: {err}") from None
    try:
        with files["rng"].open("rb") as fh:
            rng = pickle.load(fh)
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])  # noqa: NPY002 (SB3 uses the legacy global RNG)
        random.setstate(rng["python"])
    except unreadable as err:
        raise ResumeFileError(f"{files['rng']} is not an RNG state: {err}") from None
    return venv, model


# -------------------------------------------------------------------------------------------------
# 6. command line (``aeroground train``)
# -------------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one option per :class:`TrainConfig` field (``--uav-model``, ``--shield on|off``, ...),
    with the field's docstring as help; a bad value is a one-line ``parser.error``."""
    docs = _field_docs(TrainConfig)
    for f in fields(TrainConfig):
        default = f.default
        help_text = f"{docs.get(f.name, '')} (default: {_format_value(default)})"
        flag = "--" + f.name.replace("_", "-")
        convert = _value_parser(f.name, default)
        if isinstance(default, bool):
            parser.add_argument(flag, type=convert, default=default, metavar="{on,off}",
                                help=help_text)
        elif isinstance(default, tuple):
            parser.add_argument(flag, type=convert, nargs="+", default=list(default),
                                metavar="N", help=help_text)
        elif f.name == "uav_model":
            parser.add_argument(flag, choices=UAV_MODELS, default=default, help=help_text)
        else:
            parser.add_argument(flag, type=convert, default=default,
                                metavar=f.name.upper(), help=help_text)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` of parsed arguments (other attributes of ``args`` are ignored)."""
    values = {f.name: getattr(args, f.name) for f in fields(TrainConfig) if hasattr(args, f.name)}
    if "net_arch" in values:
        values["net_arch"] = tuple(values["net_arch"])
    return TrainConfig(**values)


def command_line(config: TrainConfig, program: str = "aeroground train") -> str:
    """The command line that reproduces ``config`` (every option spelled out)."""
    parts = [program]
    for f in fields(TrainConfig):
        parts.append("--" + f.name.replace("_", "-"))
        value = getattr(config, f.name)
        if isinstance(value, tuple):
            parts.extend(str(v) for v in value)
        else:
            parts.append(shlex.quote(_format_value(value)))
    return " ".join(parts)


def main(argv: Sequence[str] | None = None) -> TrainResult:
    """``python -m train.ppo [options]``: train and print ``TrainResult.as_dict()`` as JSON."""
    parser = argparse.ArgumentParser(prog="python -m train.ppo", description=__doc__.split("\n")[0])
    add_arguments(parser)
    result = train(config_from_args(parser.parse_args(argv)))
    print(json.dumps(result.as_dict(), indent=2))
    return result


def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value)
    return str(value)


def _value_parser(name: str, default: Any) -> Callable[[str], Any]:
    """argparse ``type`` for field ``name``: convert, then validate with TrainConfig's rules."""
    kind = bool if isinstance(default, bool) else type(default[0] if isinstance(default, tuple)
                                                        else default)

    def convert(text: str) -> Any:
        try:
            if kind is bool:
                if text.lower() not in ("on", "off", "true", "false", "1", "0"):
                    raise ValueError
                value: Any = text.lower() in ("on", "true", "1")
            else:
                value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'on or off' if kind is bool else kind.__name__}, got {text!r}"
            ) from None
        try:
            dataclasses.replace(TrainConfig(), **{name: (value,) if isinstance(default, tuple)
                                                  else value})
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
        return value

    convert.__name__ = name
    return convert


def _field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (the string after each field), one line each."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in itertools.pairwise(body):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


if __name__ == "__main__":
    main()
