"""Shielded PPO on Ray RLlib (new API stack): one RLModule for the UAVs, one for the UGVs.

Read top to bottom: the config, the env each env runner builds, the callback that turns the
shield's and the env's records into metrics, then :func:`train` and the command-line glue
(``aeroground train --engine rllib``)::

    aeroground train --engine rllib --env-runners 2 --pairs 3 --timesteps 500000 --out runs/rllib

Design
------
*Two policies, mapped by kind.* Unlike the SB3 path (one shared network, actions padded to 3),
each agent kind gets its own RLModule with its own action size: ``uav_i -> "uav"`` (Box (3,)),
``ugv_i -> "ugv"`` (Box (2,)) by :func:`module_of` (the agent id's prefix). Both see the same
observation layout.

*The env.* Each env runner builds :func:`make_rllib_env`: the SB3 path's training env
(:func:`train.ppo.make_env`: ``CBFShield(parallel_env(...))`` in :class:`train.ppo.TeamTelemetry`,
with the random landing time) behind RLlib's ``ParallelPettingZooEnv``. RLlib ends an episode when
every agent in a step's dicts is terminated, or every one truncated: the env truncates every agent
still active on the step that reaches ``max_cycles``, also one that docks on that step, so an
episode that ends with a docking is not mistaken for one that goes on with no agents.

*Residual mode* (``residual=s``): the command sent to the shield is
``clip(nominal(obs) + s * action, -1, 1)``, i.e. the modules learn a correction of the paper's
controller (:class:`agents.NominalPolicy`). ``s = 0`` runs the nominal controller exactly, which
the tests use to make episodes end with a docking on the last step.

*What is logged* (TensorBoard under ``OUT/tb``, same ``aeroground/...`` names as the SB3 path):
collisions by kind (cumulative events), episodes, episode return, length, collisions and landing
rate (running means over 100 episodes), the share of agent-steps the shield corrected, the mean
correction, the mean active rows, relaxed and fallback QP counts (per iteration). The records
come from :class:`train.ppo.TeamTelemetry` in the step infos, read by :class:`ShieldMetrics`.

*Ray.* ``address=None`` (and no ``RAY_ADDRESS`` in the environment) starts a local Ray with
``env_runners + 1`` logical CPUs, no dashboard, no worker logs on the driver and no usage
reporting: it works offline on a 2-core machine. ``address="auto"``, ``"ray://host:10001"`` or
the ``RAY_ADDRESS`` environment variable use an existing cluster instead. A Ray session that was
already running when :func:`train` was called is left running.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from aeroground_env.collisions import KINDS
from agents.nominal import NominalPolicy
from agents.rllib_policy import CONFIG_FILE, MODULE_IDS, module_of, residual_command
from train.ppo import EPISODE_KEY, STEP_KEY, TrainConfig, make_env

Array = np.ndarray


# -------------------------------------------------------------------------------------------------
# 1. configuration
# -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RLlibConfig:
    """Everything one RLlib training run depends on (frozen; variants via ``dataclasses.replace``).

    The env fields mean what they mean in :class:`train.ppo.TrainConfig` (same defaults, same
    validation).
    """

    pairs: int = 3
    """Number of UAV-UGV pairs N in each training env."""
    uav_model: str = "kinematic"
    """UAV dynamics: 'kinematic' (p' = u) or 'dynamic' (quadrotor)."""
    shield: bool = True
    """Filter the actions through the CBF shield (off: same wrapper, actions unfiltered)."""
    intervention_penalty: float = 0.0
    """lambda: each reward loses lambda * |u_safe - u_nominal|^2."""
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
    """K: RLlib env runners (one Ray actor and one env copy each) sampling in parallel."""
    seed: int = 0
    """Seed of RLlib; env runner k's env starts from seed + k."""
    out: str = "runs/rllib"
    """Output folder: checkpoints, TensorBoard logs, rllib_result.json."""
    landing_time: float = TrainConfig.landing_time
    """Time of the landing signal in the training envs, s."""
    landing_time_jitter: float = TrainConfig.landing_time_jitter
    """Each episode draws its signal time from [max(0, landing_time - this), landing_time +
    this], s (0: always landing_time)."""
    max_cycles: int = TrainConfig.max_cycles
    """Episode length limit, steps of dt = 0.05 s."""
    stop_when_landed: bool = TrainConfig.stop_when_landed
    """End an episode once every UAV has docked (off: the UGVs drive on until max_cycles)."""
    track_weight: float = TrainConfig.track_weight
    """Per-step penalty per metre of task tracking error."""
    landing_bonus: float = TrainConfig.landing_bonus
    """Reward of a UAV on the step it docks."""
    approach_weight: float = TrainConfig.approach_weight
    """Per-step penalty per metre from the landing point after the signal."""
    checkpoint_every: int = 10
    """Save a checkpoint every this many iterations (0: only the final one)."""
    tensorboard: bool = True
    """Write TensorBoard logs under OUT/tb."""
    address: str | None = None
    """Ray cluster to use: None starts a local Ray (unless the RAY_ADDRESS environment variable
    names a cluster); 'auto' or 'ray://host:port' connects to an existing one."""
    num_cpus: int | None = None
    """Logical CPUs of a local Ray (None: env_runners + 1; ignored on an existing cluster)."""

    def __post_init__(self) -> None:
        self.train_config()  # validates the env fields with TrainConfig's rules
        for name, minimum in (("iterations", 1), ("train_batch_size", 1), ("minibatch_size", 1),
                              ("num_epochs", 1), ("env_runners", 0), ("checkpoint_every", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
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

    def train_config(self) -> TrainConfig:
        """The :class:`TrainConfig` of the same env (what :func:`train.ppo.make_env` reads)."""
        shared = {f.name for f in fields(TrainConfig)} & {f.name for f in fields(self)}
        shared -= {"out", "net_arch", "gamma", "checkpoint_every"}
        return TrainConfig(**{name: getattr(self, name) for name in shared})

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["net_arch"] = list(self.net_arch)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RLlibConfig:
        """Inverse of :meth:`as_dict` (unknown keys are an error)."""
        values = dict(data)
        values["net_arch"] = tuple(values.get("net_arch", cls.net_arch))
        return cls(**values)


# -------------------------------------------------------------------------------------------------
# 2. the env of each env runner
# -------------------------------------------------------------------------------------------------
class ResidualNominal(BaseParallelWrapper):
    """Send ``clip(nominal(obs) + scale * action, -1, 1)`` instead of ``action`` (residual RL).

    Parameters
    ----------
    env : the (telemetry-wrapped, shielded) AeroGround env.
    scale : s, the weight of the policy's action.
    """

    def __init__(self, env: BaseParallelWrapper, scale: float) -> None:
        super().__init__(env)
        self.scale = scale
        self.nominal = NominalPolicy(env)
        self._obs: dict[str, Array] = {}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        self._obs, infos = self.env.reset(seed=seed, options=options)
        return self._obs, infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        command = residual_command(self.nominal, self._obs, actions, self.scale)
        self._obs, *rest = self.env.step(command)
        return (self._obs, *rest)  # type: ignore[return-value]


ENV_ID = "aeroground_shielded"
"""The name :func:`train` registers :func:`make_rllib_env` under (``ray.tune.register_env``)."""


def make_rllib_env(env_config: Mapping[str, Any]) -> Any:
    """The env of one env runner: ``ParallelPettingZooEnv([ResidualNominal](make_env(...)))``.

    ``env_config["config"]`` is the :class:`RLlibConfig` (RLlib's env creator signature).
    """
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    config: RLlibConfig = env_config["config"]
    env = make_env(config.train_config())
    if config.residual is not None:
        env = ResidualNominal(env, config.residual)
    return ParallelPettingZooEnv(env)


# -------------------------------------------------------------------------------------------------
# 3. metrics: the TeamTelemetry records of the infos, summed on the env runners
# -------------------------------------------------------------------------------------------------
_PREFIX = "aeroground"
_STEP_SUMS = ("agents", "intervened", "intervention", "rows", "relaxed", "fallback")
_EPISODE_MEANS = ("return", "length", "collisions", "landing_rate")
_WINDOW = 100


def _callback_class() -> type:
    """:class:`ShieldMetrics`, defined on first use so that this module imports without Ray."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class ShieldMetrics(RLlibCallback):
        """Log each env step's ``info["team"]`` (sums per iteration) and each episode's
        ``info["team_episode"]`` (running means over 100 episodes) to the env runner's
        MetricsLogger, under ``aeroground/...``."""

        def on_episode_step(self, *, episode: Any, metrics_logger: Any, **kwargs: Any) -> None:
            record = _find(episode.get_infos(-1), STEP_KEY)
            if record is None:
                return
            for kind, count in zip(KINDS, np.asarray(record["collisions"]).tolist(), strict=True):
                metrics_logger.log_value(f"{_PREFIX}/collisions/{kind}", count, reduce="sum")
            for key in _STEP_SUMS:
                metrics_logger.log_value(f"{_PREFIX}/step/{key}", float(record[key]),
                                         reduce="sum")
            record = _find(episode.get_infos(-1), EPISODE_KEY)
            if record is None:
                return
            values = {**record, "landing_rate": record["landed"] / record["n_pairs"]}
            metrics_logger.log_value(f"{_PREFIX}/episodes", 1, reduce="sum")
            for key in _EPISODE_MEANS:
                metrics_logger.log_value(f"{_PREFIX}/episode/{key}", float(values[key]),
                                         reduce="mean", window=_WINDOW)

    return ShieldMetrics


def _number(value: Any) -> float:
    """A value of RLlib's results: missing or NaN (no env runner reported it) is 0."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        return 0.0
    return value if math.isfinite(value) else 0.0


def _count(value: Any) -> int:
    return int(_number(value))


def _find(infos: Mapping[str, Any], key: str) -> Mapping[str, Any] | None:
    """The record under ``key`` in one step's infos (it is in the first acting agent's)."""
    for info in infos.values():
        if isinstance(info, Mapping) and key in info:
            return info[key]
    return None


@dataclass
class _Totals:
    """Driver-side totals over the run (the env runners report per iteration)."""

    collisions: dict[str, float] = dataclasses.field(default_factory=lambda: dict.fromkeys(KINDS,
                                                                                           0.0))
    episodes: float = 0.0
    landing_rate: float = float("nan")

    def scalars(self, runners: Mapping[str, Any]) -> dict[str, float]:
        """TensorBoard scalars (the SB3 path's names) from one iteration's env-runner results."""
        for kind in KINDS:
            self.collisions[kind] += _number(runners.get(f"{_PREFIX}/collisions/{kind}"))
        self.episodes += _number(runners.get(f"{_PREFIX}/episodes"))
        out = {f"{_PREFIX}/collisions/{k}": v for k, v in self.collisions.items()}
        out[f"{_PREFIX}/collisions/total"] = sum(self.collisions.values())
        out[f"{_PREFIX}/episodes"] = self.episodes
        for key in _EPISODE_MEANS:
            value = runners.get(f"{_PREFIX}/episode/{key}")
            if value is not None and math.isfinite(float(value)):  # none before an episode
                out[f"{_PREFIX}/episode/{key}"] = float(value)
        self.landing_rate = out.get(f"{_PREFIX}/episode/landing_rate", self.landing_rate)
        step = {key: _number(runners.get(f"{_PREFIX}/step/{key}")) for key in _STEP_SUMS}
        agents = max(step["agents"], 1.0)
        out[f"{_PREFIX}/shield/intervened_share"] = step["intervened"] / agents
        out[f"{_PREFIX}/shield/intervention_mean"] = step["intervention"] / agents
        out[f"{_PREFIX}/shield/active_rows_mean"] = step["rows"] / agents
        out[f"{_PREFIX}/shield/relaxed"] = step["relaxed"]
        out[f"{_PREFIX}/shield/fallback"] = step["fallback"]
        return out


# -------------------------------------------------------------------------------------------------
# 4. training
# -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IterationStats:
    """One ``algo.train()`` call: env_steps and agent_steps sampled (all env runners),
    episodes finished, seconds, and the logged scalars."""

    iteration: int
    env_steps: int
    agent_steps: int
    episodes: int
    seconds: float
    scalars: dict[str, float]


@dataclass(frozen=True)
class RLlibResult:
    """What :func:`train` did.

    iterations run; env_steps_per_iteration (env steps sampled in each, all env runners);
    agent_steps total; wall_seconds of the training loop, total_seconds of the whole call
    (Ray start included); checkpoint the final ``algo.save`` directory (load it with
    :meth:`agents.rllib_policy.RLlibPolicy.load`); checkpoints the periodic ones; collisions by
    kind (events over all training steps) and landing_rate (last 100 episodes, NaN before the
    first); history one :class:`IterationStats` per iteration.
    """

    config: RLlibConfig
    iterations: int
    env_steps_per_iteration: tuple[int, ...]
    agent_steps: int
    episodes: int
    wall_seconds: float
    total_seconds: float
    checkpoint: str
    checkpoints: tuple[str, ...]
    tensorboard_dir: str | None
    collisions: dict[str, int]
    landing_rate: float
    history: tuple[IterationStats, ...] = ()

    @property
    def env_steps(self) -> int:
        return sum(self.env_steps_per_iteration)

    def summary(self) -> str:
        """A few lines for the terminal (``as_dict`` has everything)."""
        kinds = "  ".join(f"{k} {v}" for k, v in self.collisions.items())
        rate = "-" if math.isnan(self.landing_rate) else f"{self.landing_rate:.0%}"
        lines = [
            f"RLlib PPO (uav + ugv modules), {self.config.env_runners} env runners: "
            f"{self.iterations} iterations, {self.env_steps} env steps ({self.agent_steps} "
            f"agent-steps, {self.episodes} episodes) in {self.wall_seconds:.0f} s; landing "
            f"rate, last 100 episodes: {rate}",
            f"collisions during training (events)  {kinds}",
            f"checkpoint    {self.checkpoint}",
        ]
        if self.tensorboard_dir is not None:
            lines.append(f"tensorboard   {self.tensorboard_dir}")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly view (NaN as None)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["config"] = self.config.as_dict()
        out["env_steps_per_iteration"] = list(self.env_steps_per_iteration)
        out["env_steps"] = self.env_steps
        out["checkpoints"] = list(self.checkpoints)
        out["landing_rate"] = None if math.isnan(self.landing_rate) else self.landing_rate
        out["history"] = [dataclasses.asdict(h) for h in self.history]
        return out


def algorithm_config(config: RLlibConfig) -> Any:
    """The RLlib ``PPOConfig``: two modules mapped by kind, ``config.env_runners`` env runners,
    the local learner in the driver."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    return (
        PPOConfig()
        .environment(env=ENV_ID, env_config={"config": config})
        .framework("torch")
        .env_runners(num_env_runners=config.env_runners, num_envs_per_env_runner=1,
                     num_cpus_per_env_runner=1)
        .learners(num_learners=0)
        .multi_agent(policies=set(MODULE_IDS), policy_mapping_fn=module_of)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(rl_module_specs={m: RLModuleSpec()
                                                              for m in MODULE_IDS}),
            model_config=DefaultModelConfig(fcnet_hiddens=list(config.net_arch),
                                            fcnet_activation="tanh", vf_share_layers=False),
        )
        .training(train_batch_size_per_learner=config.train_batch_size,
                  minibatch_size=config.minibatch_size, num_epochs=config.num_epochs,
                  lr=config.learning_rate, gamma=config.gamma, lambda_=config.gae_lambda,
                  clip_param=config.clip_param, entropy_coeff=config.entropy_coeff,
                  vf_clip_param=100.0)
        .callbacks(_callback_class())
        .debugging(seed=config.seed, log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=_WINDOW)
    )


def start_ray(config: RLlibConfig) -> bool:
    """Start (or connect to) Ray unless it is running; True when this call started it
    (:func:`train.campaign.start_ray` with ``env_runners + 1`` CPUs unless ``num_cpus``)."""
    from train.campaign import start_ray as start

    return start(config.num_cpus or config.env_runners + 1, config.address)


def train(config: RLlibConfig) -> RLlibResult:
    """Train the two PPO modules on shielded AeroGround env runners; save and report them.

    Writes under ``config.out``: ``checkpoints/iter_<i>/`` (every ``checkpoint_every``
    iterations), ``final/`` (the last ``algo.save``, with ``aeroground_rllib.json``),
    ``tb/`` (TensorBoard), ``resume/state.json`` (the latest resume point: see :func:`resume`)
    and ``rllib_result.json`` (``RLlibResult.as_dict()``).

    SIGINT / SIGTERM stop the run after the current iteration (sampling and update): it saves
    ``checkpoints/iter_<i>/`` and a resume point, then raises
    :class:`train.interrupt.TrainingInterrupted`. Each periodic checkpoint is a resume point too.

    Raises RuntimeError when an iteration samples no env step (its env runners failed: RLlib
    logs their errors and restarts them, which would otherwise train on nothing).
    """
    return _train(config, None)


def resume(out: str | Path) -> RLlibResult:
    """Continue the run saved under ``out`` (stopped, or killed after a checkpoint) to its
    iteration count: ``algo.restore`` of the latest resume point (modules, optimizers,
    connector states), the same TensorBoard folder (steps go on) and ``rllib_result.json``.

    Raises :class:`train.resume.ResumeFileError` (naming the file) for a missing, truncated or
    corrupt resume point, one of another version or engine, and a run that is complete.
    """
    from train.resume import read_run

    state, config = read_run(out, "rllib", RLlibConfig.from_dict,
                             lambda c: f"{c.iterations} iterations")
    return _train(dataclasses.replace(config, out=str(out)), state)


def _train(config: RLlibConfig, state: Any) -> RLlibResult:
    """:func:`train` from scratch (``state`` None) or from a :class:`train.resume.ResumeState`."""
    import ray
    from ray.rllib.utils.metrics import (
        ENV_RUNNER_RESULTS,
        NUM_AGENT_STEPS_SAMPLED,
        NUM_ENV_STEPS_SAMPLED,
    )
    from ray.tune.registry import register_env

    from train.interrupt import Interrupted, StopRequest, TrainingInterrupted
    from train.resume import ResumeState, write_state

    started = time.perf_counter()
    out = Path(config.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    before: dict[str, Any] = {} if state is None else state.progress
    owns_ray = start_ray(config)
    register_env(ENV_ID, make_rllib_env)
    writer = _tensorboard(out / "tb") if config.tensorboard else None
    algo = algorithm_config(config).build_algo()
    totals = _Totals(**before["totals"]) if state else _Totals()
    history = [IterationStats(**h) for h in before.get("history", [])]
    saved: list[str] = list(before.get("checkpoints", []))
    first = 1 if state is None else state.done + 1
    t0 = time.perf_counter()

    def save_point(i: int, checkpoint: str, complete: bool = False) -> None:
        """A resume point after iteration i, at its ``algo.save`` folder ``checkpoint``."""
        progress = {"totals": dataclasses.asdict(totals), "checkpoints": saved,
                    "history": [dataclasses.asdict(h) for h in history],
                    "wall_seconds": before.get("wall_seconds", 0.0) + time.perf_counter() - t0,
                    "total_seconds": before.get("total_seconds", 0.0)
                    + time.perf_counter() - started}
        write_state(out, ResumeState(engine="rllib", config=config.as_dict(), done=i,
                                     complete=complete, progress=progress,
                                     files={"algo": str(Path(checkpoint).relative_to(out))}))

    try:
        if state is not None:
            _restore(algo, out / state.files["algo"])
        with StopRequest() as stop:  # after ray.init, which installs its own SIGTERM handler
            for i in range(first, config.iterations + 1):
                t_iter = time.perf_counter()
                results = algo.train()
                runners = results.get(ENV_RUNNER_RESULTS, {})
                scalars = totals.scalars(runners)
                agent_steps = runners.get(NUM_AGENT_STEPS_SAMPLED, {})
                stats = IterationStats(
                    iteration=i, env_steps=_count(runners.get(NUM_ENV_STEPS_SAMPLED)),
                    agent_steps=_count(sum(agent_steps.values())
                                       if isinstance(agent_steps, Mapping) else agent_steps),
                    episodes=_count(runners.get(f"{_PREFIX}/episodes")),
                    seconds=time.perf_counter() - t_iter, scalars=scalars)
                history.append(stats)
                if stats.env_steps == 0:  # RLlib restarts failed env runners and goes on
                    raise RuntimeError(f"iteration {i} sampled no env steps: the env runners "
                                       "failed (their errors are in the Ray logs)")
                if writer is not None:
                    step = sum(h.env_steps for h in history)  # goes on across a resume
                    for key, value in scalars.items():
                        writer.add_scalar(key, value, step)
                    writer.flush()
                periodic = config.checkpoint_every and i % config.checkpoint_every == 0
                if periodic or (stop and i < config.iterations):
                    saved.append(_save(algo, config, out / "checkpoints" / f"iter_{i:04d}"))
                    save_point(i, saved[-1])
                if stop and i < config.iterations:
                    raise TrainingInterrupted(Interrupted(
                        command="aeroground train --engine rllib",
                        signal_name=stop.signal_name or "signal",
                        progress=f"{i}/{config.iterations} iterations", saved=saved[-1],
                        resume=f"aeroground train --engine rllib --resume {out}",
                        exit_status=stop.exit_status()))
        wall = before.get("wall_seconds", 0.0) + time.perf_counter() - t0
        final = _save(algo, config, out / "final")
        save_point(config.iterations, final, complete=True)
    finally:
        algo.stop()  # also when an iteration failed or a signal stopped the run
        if writer is not None:
            writer.close()
        if owns_ray:
            ray.shutdown()
    result = RLlibResult(
        config=config, iterations=len(history),
        env_steps_per_iteration=tuple(h.env_steps for h in history),
        agent_steps=sum(h.agent_steps for h in history), episodes=int(totals.episodes),
        wall_seconds=wall,
        total_seconds=before.get("total_seconds", 0.0) + time.perf_counter() - started,
        checkpoint=final, checkpoints=tuple(saved),
        tensorboard_dir=str(out / "tb") if writer else None,
        collisions={k: int(v) for k, v in totals.collisions.items()},
        landing_rate=totals.landing_rate, history=tuple(history))
    (out / "rllib_result.json").write_text(json.dumps(result.as_dict(), indent=2) + "\n")
    return result


def _restore(algo: Any, path: Path) -> None:
    """``algo.restore(path)``; a checkpoint RLlib cannot read is a ResumeFileError naming it."""
    from train.resume import ResumeFileError

    try:
        algo.restore(str(path))
    except (OSError, ValueError, KeyError, RuntimeError, EOFError, TypeError) as err:
        raise ResumeFileError(f"{path} is not a readable RLlib checkpoint: {err}") from None


def _save(algo: Any, config: RLlibConfig, path: Path) -> str:
    """``algo.save(path)`` plus the config that :class:`agents.rllib_policy.RLlibPolicy` reads."""
    path.mkdir(parents=True, exist_ok=True)
    algo.save(str(path))
    (path / CONFIG_FILE).write_text(json.dumps(config.as_dict(), indent=2) + "\n")
    return str(path)


def _tensorboard(path: Path) -> Any:
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(str(path))


# -------------------------------------------------------------------------------------------------
# 5. command line (``aeroground train --engine rllib``)
# -------------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the rllib engine that ``aeroground train`` does not already have (the
    shared ones come from :func:`train.ppo.add_arguments`)."""
    group = parser.add_argument_group("rllib engine (--engine rllib)")
    group.add_argument("--env-runners", type=int, default=RLlibConfig.env_runners, metavar="K",
                       help="RLlib env runners sampling in parallel (default: "
                       f"{RLlibConfig.env_runners})")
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
