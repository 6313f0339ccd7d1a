"""Behaviour-cloning warm start: the PPO actor imitates the paper's nominal controller before PPO.

``aeroground train --pretrain-steps K`` first rolls the nominal controller
(:class:`agents.NominalPolicy`, with ``--pretrain-gains``' gains: the paper's by default)
through the training vector env (shield and all) for K vector steps, then fits the PPO actor's
mean action to the controller's actions on those observations (mean squared error, normalized
observations as PPO sees them), and only then starts PPO. The critic is not pretrained (PPO
fits it from the first rollout on). What the warm start did is recorded in the training
result (:class:`CloneReport`).

Why: PPO from scratch with one shared network learns the landing slowly and tracks its tasks
coarsely (the shipped from-scratch checkpoint: 86 % landed at N = 3, 0.41 m tracking error); the
controller's actions are a linear function of the observation (a gain times the setpoint
offset plus the setpoint velocity) that the actor can represent, so imitation gets the actor
close at once and PPO then improves it under the shield.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from aeroground_env.config import EnvConfig
from agents.nominal import NominalGains, NominalPolicy

Array = np.ndarray


@dataclass(frozen=True)
class CloneReport:
    """What the warm start did: vector steps rolled, agent-steps (slots with an acting agent)
    kept as samples, epochs, the final mean squared error of the actor's mean action
    (normalized actions), and its wall time, s."""

    steps: int
    samples: int
    epochs: int
    mse: float
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def demonstrations(venv: Any, config: EnvConfig, steps: int,
                   gains: NominalGains | None = None) -> tuple[Array, Array]:
    """Roll the nominal controller of ``config`` (with ``gains``; None: the defaults) through
    ``venv`` (a ``VecNormalize`` over the training vector env, in training mode: its observation
    statistics are updated as PPO's would be) for ``steps`` vector steps. -> raw observations
    (S, D) and the controller's normalized actions (S, 3) of every acting slot (finished agents'
    zero rows left out)."""
    policy = NominalPolicy(SimpleNamespace(unwrapped=SimpleNamespace(config=config)), gains)
    venv.reset()
    obs_rows, act_rows = [], []
    for _ in range(steps):
        raw = venv.get_original_obs()
        actions = policy.act_matrix(raw.astype(float))
        live = np.any(raw != 0.0, axis=1)
        obs_rows.append(raw[live])
        act_rows.append(actions[live])
        venv.step(actions.astype(np.float32))
    return np.concatenate(obs_rows), np.concatenate(act_rows)


def clone(model: Any, venv: Any, config: EnvConfig, steps: int, epochs: int,
          batch_size: int = 4096, learning_rate: float = 1e-3, seed: int = 0,
          gains: NominalGains | None = None) -> CloneReport:
    """Fit ``model``'s (SB3 PPO) actor mean to the nominal controller's actions (``gains``;
    None: the defaults) on ``steps`` vector steps of demonstrations from ``venv`` (module
    docstring; ``config`` the env's).
    ``epochs`` passes over the samples in shuffled minibatches of ``batch_size``."""
    import torch

    started = time.perf_counter()
    raw, target = demonstrations(venv, config, steps, gains)
    obs = venv.normalize_obs(raw)  # the final statistics, as PPO's first rollout will see them
    policy = model.policy
    optimizer = torch.optim.Adam(
        [p for name, p in policy.named_parameters() if not name.startswith(("value_net",
                                                                            "log_std"))],
        lr=learning_rate)
    x = torch.as_tensor(obs, dtype=torch.float32)
    y = torch.as_tensor(target, dtype=torch.float32)
    gen = torch.Generator().manual_seed(seed)
    mse = float("nan")
    policy.set_training_mode(True)
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=gen)
        total = 0.0
        for start in range(0, len(x), batch_size):
            idx = order[start:start + batch_size]
            mean = policy.get_distribution(x[idx]).distribution.mean
            loss = torch.mean((mean - y[idx]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(idx)
        mse = total / len(x)
    policy.set_training_mode(False)
    return CloneReport(steps, len(x), epochs, mse, time.perf_counter() - started)
