"""Shielded PPO on Ray RLlib (new API stack): one RLModule for the UAVs, one for the UGVs.

Read top to bottom: the env each env runner builds, then :func:`train`. The config and the
command-line glue are in :mod:`train.rllib_config`, the callback that turns the shield's and the
env's records into metrics in :mod:`train.rllib_metrics`; their public names are importable from
here too (``aeroground train --engine rllib``)::

    aeroground train --engine rllib --env-runners 2 --pairs 3 --timesteps 500000 --out runs/rllib

Design
------
*Two policies, mapped by kind.* Unlike the SB3 path (one shared network, actions padded to 3),
each agent kind gets its own RLModule with its own action size: ``uav_i -> "uav"`` (Box (3,)),
``ugv_i -> "ugv"`` (Box (2,)) by :func:`module_of` (the agent id's prefix). Both see the same
observation layout.

*The env.* Each env runner builds :func:`make_rllib_env`: the SB3 path's training env
(:func:`train.training_env.make_env`: ``CBFShield(parallel_env(...))`` in
:class:`train.training_env.TeamTelemetry`, with the random landing time) behind RLlib's
``ParallelPettingZooEnv``. RLlib ends an episode when every agent in a step's dicts is terminated,
or every one truncated: the env truncates every agent still active on the step that reaches
``max_cycles``, also one that docks on that step, so an episode that ends with a docking is not
mistaken for one that goes on with no agents.

*Residual mode* (``residual=s``): the command sent to the shield is
``clip(nominal(obs) + s * action, -1, 1)``, i.e. the modules learn a correction of the paper's
controller (:class:`agents.NominalPolicy`). ``s = 0`` runs the nominal controller exactly, which
the tests use to make episodes end with a docking on the last step.

*What is logged* (TensorBoard under ``OUT/tb``, same ``aeroground/...`` names as the SB3 path):
collisions by kind (cumulative events), episodes, episode return, length, collisions and landing
rate (running means over 100 episodes), the share of agent-steps the shield corrected, the mean
correction, the mean active rows, relaxed and fallback QP counts (per iteration). The records
come from :class:`train.training_env.TeamTelemetry` in the step infos, read by the
``ShieldMetrics`` callback (:func:`train.rllib_metrics.callback_class`).

*Ray.* ``address=None`` (and no ``RAY_ADDRESS`` in the environment) starts a local Ray with
``env_runners + 1`` logical CPUs, no dashboard, no worker logs on the driver and no usage
reporting: it works offline on a 2-core machine. ``address="auto"``, ``"ray://host:10001"`` or
the ``RAY_ADDRESS`` environment variable use an existing cluster instead. A Ray session that was
already running when :func:`train` was called is left running.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import time
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from aeroground_env.observations import LAYOUT
from agents.nominal import NominalPolicy
from agents.rllib_policy import (
    CONFIG_FILE,
    LAYOUT_KEY,
    MODULE_IDS,
    module_of,
    residual_command,
    silence_known_ray_noise,
)
from train.return_scaling import ReturnScaler
from train.rllib_config import RLlibConfig, add_arguments, config_from_args
from train.rllib_metrics import PREFIX, WINDOW, Totals, callback_class, metric_count
from train.training_env import make_env

__all__ = [
    "ENV_ID",
    "DistinctSeeds",
    "IterationStats",
    "RLlibConfig",
    "RLlibResult",
    "ResidualNominal",
    "ScaledRewards",
    "add_arguments",
    "algorithm_config",
    "config_from_args",
    "make_rllib_env",
    "resume",
    "seed_offset",
    "start_ray",
    "train",
]

Array = np.ndarray


# -------------------------------------------------------------------------------------------------
# 1. the env of each env runner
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


class ScaledRewards(BaseParallelWrapper):
    """Every agent's reward scaled by the running return std, as SB3's VecNormalize scales the
    SB3 path's (:class:`train.return_scaling.ReturnScaler`, one stream per env copy over its
    possible agents; an agent not in the step's dicts ends its return)."""

    def __init__(self, env: Any, gamma: float) -> None:
        super().__init__(env)
        self.scaler = ReturnScaler(gamma)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        names = self.env.possible_agents
        r = np.array([rewards.get(a, 0.0) for a in names])
        ended = np.array([a not in rewards or terminated[a] or truncated[a] for a in names])
        scaled = self.scaler(r, ended)
        out = {a: float(v) for a, v in zip(names, scaled.tolist(), strict=True) if a in rewards}
        return obs, out, terminated, truncated, infos


class DistinctSeeds(BaseParallelWrapper):
    """Add ``offset`` to the first reset's seed, so that env copies of different env runners
    start from different seeds.

    RLlib seeds copy i of env runner k (k = 1..K, i = 0..E-1 of ``num_envs_per_env_runner``) with
    seed + k + i, which repeats scenarios across runners when E > 1; with ``offset`` (k - 1)(E - 1)
    (:func:`seed_offset`) copy i of runner k starts from seed + (k - 1)E + i + 1 instead, each
    seed once. Resets without a seed go on from the copy's own generator, as before.
    """

    def __init__(self, env: Any, offset: int) -> None:
        super().__init__(env)
        self.offset = offset

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        return self.env.reset(seed=None if seed is None else seed + self.offset, options=options)


def seed_offset(worker_index: int, envs_per_runner: int) -> int:
    """What :class:`DistinctSeeds` adds for env runner ``worker_index`` (0: the driver's local
    runner, used when there are no remote ones) with ``envs_per_runner`` copies."""
    return max(worker_index - 1, 0) * (envs_per_runner - 1)


ENV_ID = "aeroground_shielded"
"""The name :func:`train` registers :func:`make_rllib_env` under (``ray.tune.register_env``)."""


def make_rllib_env(env_config: Mapping[str, Any]) -> Any:
    """One env copy of an env runner:
    ``ParallelPettingZooEnv([DistinctSeeds]([ScaledRewards]([ResidualNominal](make_env(...)))))``.

    ``env_config["config"]`` is the :class:`RLlibConfig` (RLlib's env creator signature; its
    ``worker_index``, when RLlib's ``EnvContext`` gives one, places the copy's seeds).
    """
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    config: RLlibConfig = env_config["config"]
    env = make_env(config.train_config())
    if config.residual is not None:
        env = ResidualNominal(env, config.residual)
    if config.normalize_reward:
        env = ScaledRewards(env, config.gamma)
    offset = seed_offset(getattr(env_config, "worker_index", 0), config.envs_per_runner)
    return ParallelPettingZooEnv(DistinctSeeds(env, offset) if offset else env)


# -------------------------------------------------------------------------------------------------
# 2. training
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
    the local learner in the driver.

    On a local Ray (no ``address``) a failed env runner is not restarted: the env is this
    process's own code, so a failure is a bug to see (with its traceback), and RLlib's restart
    (Ray's ``max_restarts > 0``) made Ray's core worker log an error-level line on every start
    ("constructor arguments in the object store and max_restarts > 0"). On a cluster, where a
    node may go away, RLlib's restarts stay on.

    On a local Ray the driver waits for its env runners' samples however long they take: with
    RLlib's 60 s ``sample_timeout_s`` a machine whose cores other work holds (Ray runs its
    workers niced) dropped whole iterations' samples, and the run stopped with no env steps
    sampled. On a cluster RLlib's timeout stays (a runner on a lost node must not hang the
    run)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    return (
        PPOConfig()
        .environment(env=ENV_ID, env_config={"config": config})
        .framework("torch")
        .env_runners(num_env_runners=config.env_runners,
                     num_envs_per_env_runner=config.envs_per_runner, num_cpus_per_env_runner=1,
                     **({"sample_timeout_s": None} if config.address is None else {}))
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
        .fault_tolerance(restart_failed_env_runners=config.address is not None)
        .callbacks(callback_class())
        .debugging(seed=config.seed, log_level="ERROR", log_sys_usage=False)
        .reporting(metrics_num_episodes_for_smoothing=WINDOW)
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


def resume(out: str | Path, progress_bar: bool | None = None) -> RLlibResult:
    """Continue the run saved under ``out`` (stopped, or killed after a checkpoint) to its
    iteration count: ``algo.restore`` of the latest resume point (modules, optimizers,
    connector states), the same TensorBoard folder (steps go on) and ``rllib_result.json``.

    Raises :class:`train.resume.ResumeFileError` (naming the file) for a missing, truncated or
    corrupt resume point, one of another version or engine, and a run that is complete.
    """
    from train.resume import read_run

    state, config = read_run(out, "rllib", RLlibConfig.from_dict,
                             lambda c: f"{c.iterations} iterations", progress_bar)
    return _train(config, state)


def _train(config: RLlibConfig, state: Any) -> RLlibResult:
    """:func:`train` from scratch (``state`` None) or from a :class:`train.resume.ResumeState`."""
    import ray
    from ray.tune.registry import register_env

    from train.interrupt import Interrupted, StopRequest, TrainingInterrupted
    from train.resume import ResumeState, write_state

    started = time.perf_counter()
    out = Path(config.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    before: dict[str, Any] = {} if state is None else state.progress
    silence_known_ray_noise()
    owns_ray = start_ray(config)
    try:  # Ray and the algorithm take about 20 s to start: Ctrl-C there is a clean stop too
        register_env(ENV_ID, make_rllib_env)
        algo = algorithm_config(config).build_algo()
    except KeyboardInterrupt:
        if owns_ray:
            ray.shutdown()
        done = 0 if state is None else state.done
        again = (f"aeroground train --engine rllib --resume {out}" if state is not None
                 else "the same command")
        raise TrainingInterrupted(Interrupted(
            command="aeroground train --engine rllib", signal_name="SIGINT",
            progress=f"start-up, {done}/{config.iterations} iterations",
            saved="nothing new" if state is None else str(out / "resume"), resume=again,
            exit_status=128 + int(signal.SIGINT))) from None
    writer = _tensorboard(out / "tb") if config.tensorboard else None
    bar = _progress(config, first=1 if state is None else state.done + 1)
    totals = Totals(**before["totals"]) if state else Totals()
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
                stats = _iteration_stats(i, algo.train(), totals, t_iter)
                history.append(stats)
                _advance(bar, history, totals)
                if stats.env_steps == 0:  # RLlib restarts failed env runners and goes on
                    raise RuntimeError(f"iteration {i} sampled no env steps: the env runners "
                                       "failed (their errors are in the Ray logs) or, on a "
                                       "cluster, timed out (RLlib's sample_timeout_s)")
                if writer is not None:
                    step = sum(h.env_steps for h in history)  # goes on across a resume
                    for key, value in stats.scalars.items():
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
        bar.close()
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


def _progress(config: RLlibConfig, first: int) -> Any:
    """The tqdm bar over the run's iterations (a resumed run starts where it stopped), as the
    SB3 path's over its steps; disabled with ``progress_bar=False``."""
    from tqdm.auto import tqdm

    return tqdm(total=config.iterations, initial=first - 1, unit="iter", desc="rllib PPO",
                disable=not config.progress_bar, dynamic_ncols=True)


def _advance(bar: Any, history: list[IterationStats], totals: Totals) -> None:
    """One iteration done: env steps so far, the landing rate and the collisions beside it."""
    rate = totals.landing_rate
    bar.set_postfix({"env_steps": sum(h.env_steps for h in history),
                     "landing": "-" if math.isnan(rate) else f"{rate:.2f}",
                     "collisions": int(sum(totals.collisions.values()))}, refresh=False)
    bar.update(1)


def _iteration_stats(i: int, results: Mapping[str, Any], totals: Totals,
                     started: float) -> IterationStats:
    """Iteration i's figures from ``algo.train()``'s results (``totals`` takes in its
    episodes; ``started`` its perf_counter start)."""
    from ray.rllib.utils.metrics import (
        ENV_RUNNER_RESULTS,
        NUM_AGENT_STEPS_SAMPLED,
        NUM_ENV_STEPS_SAMPLED,
    )

    runners = results.get(ENV_RUNNER_RESULTS, {})
    scalars = totals.scalars(runners)
    agent_steps = runners.get(NUM_AGENT_STEPS_SAMPLED, {})
    return IterationStats(
        iteration=i, env_steps=metric_count(runners.get(NUM_ENV_STEPS_SAMPLED)),
        agent_steps=metric_count(sum(agent_steps.values())
                                 if isinstance(agent_steps, Mapping) else agent_steps),
        episodes=metric_count(runners.get(f"{PREFIX}/episodes")),
        seconds=time.perf_counter() - started, scalars=scalars)


def _restore(algo: Any, path: Path) -> None:
    """``algo.restore(path)``; a checkpoint RLlib cannot read is a ResumeFileError naming it."""
    from train.resume import ResumeFileError

    try:
        algo.restore(str(path))
    except (OSError, ValueError, KeyError, RuntimeError, EOFError, TypeError) as err:
        raise ResumeFileError(f"{path} is not a readable RLlib checkpoint: {err}") from None


def _save(algo: Any, config: RLlibConfig, path: Path) -> str:
    """``algo.save(path)`` plus the config (and the observation layout) that
    :class:`agents.rllib_policy.RLlibPolicy` reads."""
    path.mkdir(parents=True, exist_ok=True)
    algo.save(str(path))
    entry = {**config.as_dict(), LAYOUT_KEY: LAYOUT.as_dict()}
    (path / CONFIG_FILE).write_text(json.dumps(entry, indent=2) + "\n")
    return str(path)


def _tensorboard(path: Path) -> Any:
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(str(path))
