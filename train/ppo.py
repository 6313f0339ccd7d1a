"""Shielded PPO training: one parameter-shared stable-baselines3 PPO policy for every UAV and UGV.

Read top to bottom: :func:`train` itself, then how a run is saved and resumed. The parts it
uses live in one module per job: the config (:mod:`train.ppo_config`), the env factory and its
telemetry (:mod:`train.training_env`), the statistics logged (:mod:`train.ppo_stats`), the
evaluation (:mod:`train.ppo_eval`) and the command-line glue (:mod:`train.ppo_args`); their
public names are importable from here too (``aeroground train``)::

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

*Vector env.* :func:`train.training_env.training_vec_env`: by default an
:class:`shields.vec.ShieldedVecEnv`, the ``n_envs`` copies as one array world shielded
in one call, with the telemetry records and signal times of ``make_env``; ``--vec-backend
per_copy`` (and, with a warning, a shield link that is not ideal) an
:class:`aeroground_env.vector.AeroGroundVecEnv` over ``make_env`` copies. Both have one slot per
agent, actions padded to 3, docked UAVs kept as dead slots until their copy's episode ends and
working seeds (the semantics of the SuperSuit pipeline :func:`train.vec.make_vec_env`, which
they replace and are tested against step for step), and give the same run. Then ``VecMonitor``
and ``VecNormalize`` (observations, and rewards unless disabled); the observation statistics are
saved inside every checkpoint and applied by :class:`agents.PPOPolicy`.

*What is logged* (TensorBoard, under ``aeroground/``): collisions by kind (events: pairs coming
into contact, counted from ``env.unwrapped.last_step.new_contacts``, once per env step), episode
return (all agents summed), landing rate, episode collisions and length, the share of agent-steps
the shield corrected, the mean correction and the mean active constraint rows per agent.

*Defaults* are the from-scratch recipe (no demonstrations, no residual on the nominal): 6M
agent-steps on 64 copies (rollouts of 64 steps, minibatches of 4096, 5 epochs), a signal at 3-9 s
in 400-step episodes that end once every UAV has docked, tracking weight 3, approach weight 1,
landing bonus 30, initial action std e^-1; at N = 3 it lands every UAV of the evaluation on both
UAV models, with no contact in training (docs/learning.md, "Learning from scratch", with the
ablation of each part). The shipped ``agents/checkpoints/ppo_{dynamic,kinematic}.zip`` (one per
UAV model, what ``--policy ppo`` loads for the env's model) are made by another command (exact
command and figures in their JSON sidecars, docs/learning.md): a behaviour-cloning warm start
from the nominal controller (``--pretrain-steps 200``, :mod:`train.pretrain`), then PPO on
N = 3, 10 and 25 at once (``--more-pairs 10 25``) with intervention penalty 30, learning rate
1e-4 and initial action std e^-2, under the shield.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from train.ppo_args import add_arguments, command_line, config_from_args
from train.ppo_config import TrainConfig
from train.ppo_eval import EvalSummary, evaluate
from train.ppo_stats import TrainingStats
from train.training_env import (
    EPISODE_KEY,
    STEP_KEY,
    RandomLandingTime,
    TeamTelemetry,
    make_env,
    training_vec_env,
)

__all__ = [
    "EPISODE_KEY",
    "STEP_KEY",
    "EvalSummary",
    "RandomLandingTime",
    "TeamTelemetry",
    "TrainConfig",
    "TrainResult",
    "TrainingStats",
    "add_arguments",
    "command_line",
    "config_from_args",
    "evaluate",
    "main",
    "make_env",
    "resume",
    "train",
    "training_vec_env",
]


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did.

    model_path the final policy (a :class:`agents.PPOPolicy` checkpoint); checkpoints the
    periodic ones; wall_seconds of ``learn`` alone and total_seconds of the whole call; timesteps
    (agent-steps) and env_steps trained; episodes finished; collisions by kind (events over all
    training steps of every env copy); landing_rate over the last 100 training episodes;
    evaluation the final evaluation under the shield (None when disabled); resumed_at the step
    counts at which the run was stopped and resumed (seconds and counts cover all its parts);
    pretrain the behaviour-cloning warm start (:class:`train.pretrain.CloneReport`, None
    without one; its seconds are in total_seconds, not in wall_seconds).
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
    pretrain: dict[str, Any] | None = None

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
            e = self.evaluation.summary
            lines.append(
                f"evaluation    {e.landed}/{e.uavs} UAVs landed over {e.episodes} episodes "
                f"under the shield, {e.collisions} collisions, tracking error "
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
                             lambda c: f"{c.timesteps} agent-steps", progress_bar)
    return _train(config, state)


def _train(config: TrainConfig, state: Any) -> TrainResult:
    """:func:`train` from scratch (``state`` None) or from a :class:`train.resume.ResumeState`."""
    # heavy imports here, so that the CLI and the config work without the rl extras
    import torch
    from stable_baselines3.common.utils import set_random_seed

    from agents.learned import ObservationScaling, PPOPolicy
    from train import callbacks
    from train.heap import frozen_heap
    from train.interrupt import Interrupted, StopRequest, TrainingInterrupted

    started = time.perf_counter()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.torch_threads)
    set_random_seed(config.seed)
    env_config = config.env_config()
    done = 0 if state is None else state.done
    before = {} if state is None else state.progress

    tensorboard = str(out / "tb") if config.tensorboard else None
    venv, model, warm = _model(config, state, out, tensorboard)
    metadata = _metadata(config, env_config)

    def snapshot() -> PPOPolicy:
        """The policy as it is now, with the current observation statistics."""
        rms = venv.obs_rms
        scaling = ObservationScaling(rms.mean.copy(), rms.var.copy(), venv.clip_obs, venv.epsilon)
        return PPOPolicy(model, scaling, metadata)

    stats = TrainingStats() if state is None else TrainingStats.from_state(before["stats"])
    earlier = [str(p) for p in before.get("checkpoints", [])]
    resumed_at = [*before.get("resumed_at", []), *([done] if state is not None else [])]
    hooks, checkpointer = _hooks(config, stats, out, snapshot)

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
                    "resumed_at": resumed_at, "pretrain": warm,
                    "wall_seconds": before.get("wall_seconds", 0.0) + time.perf_counter() - t0,
                    "total_seconds": before.get("total_seconds", 0.0)
                    + time.perf_counter() - started}
        return _save_resume_point(out, config, model, venv, t, complete, progress)

    with StopRequest() as stop, frozen_heap():  # each step's infos: train/heap.py
        points = callbacks.ResumePoints(config.checkpoint_every, save_point, lambda: bool(stop))
        t0 = time.perf_counter()
        model.learn(total_timesteps=config.timesteps - done, callback=[*hooks, points],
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
    _plot_curve(config, out, warm)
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
        evaluation=evaluation, resumed_at=tuple(resumed_at), pretrain=warm,
    )
    (out / "train_result.json").write_text(json.dumps(result.as_dict(), indent=2) + "\n")
    return result


def _hooks(config: TrainConfig, stats: Any, out: Path,
           snapshot: Callable[[], Any]) -> tuple[list[Any], Any]:
    """The run's SB3 callbacks (the resume points come apart) and its periodic checkpointer
    (None without ``checkpoint_every``); ``snapshot()`` gives the policy to save."""
    from train import callbacks

    hooks: list[Any] = [callbacks.InfoLogger(stats),
                        callbacks.CurveLogger(stats, out / "curve.csv")]
    checkpointer = None
    if config.checkpoint_every:
        checkpointer = callbacks.PeriodicCheckpoint(
            config.checkpoint_every,
            lambda t: snapshot().save(out / "checkpoints" / f"ppo_{t}_steps.zip"))
        hooks.append(checkpointer)
    if config.progress_bar:
        hooks.append(callbacks.ProgressBar(config.timesteps, stats.postfix))
    return hooks, checkpointer


def _model(config: TrainConfig, state: Any, out: Path,
           tensorboard: str | None) -> tuple[Any, Any, Any]:
    """The run's vector env (n_envs copies x 2N agent slots; a resumed run seeds them past the
    first part), its PPO model (new, warm-started if asked, or restored) and the warm start's
    record: (VecNormalize, PPO, dict or None)."""
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import VecMonitor

    done = 0 if state is None else state.done
    raw = VecMonitor(training_vec_env(config, seed=config.seed + done))
    venv, model = (_new_model(config, raw, tensorboard) if state is None
                   else _restore_model(state, out, raw, tensorboard))
    warm = None if state is None else state.progress.get("pretrain")
    if state is None and config.pretrain_steps:
        from agents.nominal import NominalGains
        from train.pretrain import clone

        warm = clone(model, venv, config.env_config(), config.pretrain_steps,
                     config.pretrain_epochs, seed=config.seed,
                     gains=NominalGains.parse(config.pretrain_gains)).as_dict()
    if not config.tensorboard:
        # SB3's default logger would make an empty tempdir/SB3-<date> folder on every run
        model.set_logger(Logger(folder=None, output_formats=[]))
    return venv, model, warm


def _metadata(config: TrainConfig, env_config: Any) -> dict[str, Any]:
    """What a saved policy records about its run: the command, the config, the env."""
    return {
        "command": command_line(config),
        "train_config": config.as_dict(),
        "env": {"n_pairs": env_config.n_pairs, "uav_model": env_config.uav_model,
                "landing_time": env_config.landing_time, "max_cycles": env_config.max_cycles,
                "n_neighbors": env_config.n_neighbors},
    }


def _plot_curve(config: TrainConfig, out: Path, warm: Any) -> None:
    """``OUT/curve.png`` from the run's ``curve.csv`` (every run has a rollout by now)."""
    from train.report import curve_plot

    warm_note = f", warm start {config.pretrain_steps} steps" if warm else ""
    curve_plot(out / "curve.csv", out / "curve.png",
               f"PPO, N = {', '.join(map(str, config.crowds))}, {config.uav_model} UAVs, "
               f"shield {'on' if config.shield else 'off'}{warm_note}")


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


def main(argv: Sequence[str] | None = None) -> TrainResult:
    """``python -m train.ppo [options]``: train and print ``TrainResult.as_dict()`` as JSON."""
    parser = argparse.ArgumentParser(prog="python -m train.ppo", description=__doc__.split("\n")[0])
    add_arguments(parser)
    result = train(config_from_args(parser.parse_args(argv)))
    print(json.dumps(result.as_dict(), indent=2))
    return result


if __name__ == "__main__":
    main()
