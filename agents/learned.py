"""``PPOPolicy``: a stable-baselines3 PPO policy behind the ``act(observations)`` interface.

One network is shared by every agent (parameter sharing): both kinds have the same observation
layout with slot 0 = is_uav (:mod:`aeroground_env.observations`), and the actions are padded to the
UAV's 3 components, a UGV using the first 2 (:func:`agents.base.split_actions`). ``act`` makes one
forward pass for all agents.

A checkpoint is one ``.zip`` file: SB3's own archive (``PPO.load`` reads it) plus an entry
``aeroground.json`` holding the observation normalization the policy was trained with (the
running mean and variance of SB3's ``VecNormalize``), the observation layout it was trained on
(:meth:`aeroground_env.observations.ObservationLayout.as_dict`: the version and every field's
span) and metadata about its training (observation size, env settings, the training command).
``PPOPolicy`` applies that normalization itself, so a loaded policy acts on raw env observations.

``PPOPolicy.load`` refuses a checkpoint whose layout places a field elsewhere than the env's
(:data:`aeroground_env.observations.LAYOUT`). A checkpoint without a layout entry (a plain SB3
zip, or one saved before layouts were recorded) is taken to use the current layout: the layout
has not changed since the first checkpoints were written.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO

from aeroground_env.observations import LAYOUT
from agents.base import Array, MatrixPolicy

METADATA_ENTRY = "aeroground.json"
"""Name of the entry that ``PPOPolicy.save`` adds to SB3's zip archive."""
_ROLLOUT_STATE = ("_last_obs", "_last_original_obs", "_last_episode_starts", "ep_info_buffer",
                  "ep_success_buffer")
"""SB3 model attributes a policy checkpoint leaves out (rollout state, not the policy)."""

# Inference-only load: the training schedules are not needed (and are cloudpickled functions that
# may not unpickle on another Python version).
_INFERENCE_OBJECTS = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0,
                      "clip_range": lambda _: 0.0}


@dataclass(frozen=True)
class ObservationScaling:
    """The affine normalization of SB3's ``VecNormalize``: ``clip((x - mean) / sqrt(var + eps))``.

    mean, var (D,) float64; clip: bound of the normalized value; epsilon: added to var.
    """

    mean: Array
    var: Array
    clip: float = 10.0
    epsilon: float = 1e-8

    @classmethod
    def identity(cls, dim: int) -> ObservationScaling:
        """No normalization (mean 0, variance 1, no clipping) for D = dim."""
        return cls(np.zeros(dim), np.ones(dim), clip=np.inf, epsilon=0.0)

    def __call__(self, obs: Array) -> Array:
        """Normalized float32 observations (n, D) from raw ones (n, D)."""
        scaled = (obs - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def as_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(),
                "clip": None if not np.isfinite(self.clip) else self.clip,
                "epsilon": self.epsilon}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ObservationScaling:
        clip = data.get("clip")
        return cls(np.asarray(data["mean"], dtype=float), np.asarray(data["var"], dtype=float),
                   clip=np.inf if clip is None else float(clip),
                   epsilon=float(data.get("epsilon", 1e-8)))


class PPOPolicy(MatrixPolicy):
    """A trained PPO policy for every agent of an AeroGround env (same interface as
    :class:`agents.NominalPolicy`).

    Parameters
    ----------
    model : the SB3 PPO model (observation Box (D,), action Box (3,)).
    scaling : the observation normalization it was trained with (None: raw observations).
    metadata : free-form JSON-serializable facts about the training, saved with the policy.
    deterministic : act with the mean action (True) or sample the Gaussian policy, seeded by
        ``reset(seed)``.
    """

    def __init__(self, model: PPO, scaling: ObservationScaling | None = None,
                 metadata: Mapping[str, Any] | None = None, deterministic: bool = True) -> None:
        shape = model.observation_space.shape
        if shape is None or len(shape) != 1:
            raise ValueError(f"PPOPolicy needs a flat Box observation space, got "
                             f"{model.observation_space}")
        self.model = model
        self.observation_dim = int(shape[0])
        self.scaling = scaling or ObservationScaling.identity(self.observation_dim)
        if self.scaling.mean.shape != (self.observation_dim,):
            raise ValueError(f"observation scaling has size {self.scaling.mean.shape[0]}, the "
                             f"model's observations have size {self.observation_dim}")
        self.metadata = dict(metadata or {})
        self.deterministic = deterministic
        self._rng = np.random.default_rng()

    # ---------------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, device: str = "cpu", env: object | None = None,
             deterministic: bool = True) -> PPOPolicy:
        """Load a checkpoint written by :meth:`save` (or a plain SB3 PPO zip: no normalization).

        ``env`` (optional): check now that its observation size matches the checkpoint's.

        Raises
        ------
        FileNotFoundError : no file at ``path``.
        ValueError : the file is not a PPO checkpoint, its observation layout differs from the
            env's (the message names the first differing field), or its observation size
            differs from ``env``'s.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"PPO checkpoint not found: {path}")
        try:
            with zipfile.ZipFile(path) as archive:
                names = archive.namelist()
                meta = (json.loads(archive.read(METADATA_ENTRY))
                        if METADATA_ENTRY in names else {})
            if "data" not in names:
                raise ValueError("no SB3 'data' entry")
            model = PPO.load(path, device=device, custom_objects=_INFERENCE_OBJECTS)
        except (zipfile.BadZipFile, ValueError, KeyError, RuntimeError, json.JSONDecodeError) as e:
            raise ValueError(f"{path} is not a valid PPO checkpoint: {e}") from e
        LAYOUT.check(meta.get("observation_layout"), str(path))
        scaling = (ObservationScaling.from_dict(meta["observation_scaling"])
                   if "observation_scaling" in meta else None)
        policy = cls(model, scaling, meta.get("metadata"), deterministic=deterministic)
        if env is not None:
            policy.check_env(env)
        return policy

    def save(self, path: str | Path) -> Path:
        """Write the checkpoint (SB3 zip + ``aeroground.json``) to ``path``; returns the path
        (SB3 adds ``.zip`` when missing)."""
        path = Path(path)
        if path.suffix != ".zip":
            path = path.with_name(path.name + ".zip")
        path.parent.mkdir(parents=True, exist_ok=True)
        # the last rollout's observations (one row per training slot: MBs at thousands of
        # slots) restart training, not acting; loaded policies act without them
        self.model.save(path, exclude=list(_ROLLOUT_STATE))
        entry = {"observation_dim": self.observation_dim,
                 "observation_layout": LAYOUT.as_dict(),
                 "observation_scaling": self.scaling.as_dict(),
                 "metadata": self.metadata}
        with zipfile.ZipFile(path, mode="a") as archive:
            archive.writestr(METADATA_ENTRY, json.dumps(entry))
        return path

    def check_env(self, env: object) -> None:
        """Raise ValueError when ``env``'s observations (any agent's) differ in size from the
        checkpoint's."""
        possible = env.possible_agents  # type: ignore[attr-defined]
        space = env.observation_space(possible[0])  # type: ignore[attr-defined]
        self._check_dim(int(np.prod(space.shape)))

    # ---------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Reseed the action sampling (used when ``deterministic`` is False)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act_matrix(self, obs: Array) -> Array:
        """Normalized actions (n, 3) in [-1, 1] for raw stacked observations (n, D), one forward
        pass; UGV rows use the first 2 columns."""
        self._check_dim(obs.shape[1])
        x = self.scaling(obs)
        if self.deterministic:
            actions, _ = self.model.predict(x, deterministic=True)
            return np.asarray(actions, dtype=float)
        policy = self.model.policy
        with torch.no_grad():
            tensor, _ = policy.obs_to_tensor(x)
            dist = policy.get_distribution(tensor).distribution
            mean, std = dist.mean.cpu().numpy(), dist.stddev.cpu().numpy()
        return np.clip(mean + std * self._rng.standard_normal(mean.shape), -1.0, 1.0)

    def _check_dim(self, dim: int) -> None:
        if dim != self.observation_dim:
            raise ValueError(f"observation size mismatch: the env gives {dim} values per agent, "
                             f"the PPO checkpoint expects {self.observation_dim}")
