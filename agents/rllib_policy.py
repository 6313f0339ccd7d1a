"""``RLlibPolicy``: the two RLModules trained by ``train.rllib`` behind ``act(observations)``.

A checkpoint is the directory ``algo.save`` wrote (``OUT/final`` or ``OUT/checkpoints/iter_<i>``),
with ``aeroground_rllib.json`` (the :class:`train.rllib.RLlibConfig` it was trained with, plus the
observation layout under ``"observation_layout"``) beside RLlib's files. ``load`` refuses a
checkpoint whose layout places a field elsewhere than the env's
(:data:`aeroground_env.observations.LAYOUT`); one without a layout entry (saved before layouts
were recorded) is taken to use the current layout.

Each kind's module is read with ``RLModule.from_checkpoint`` from
``learner_group/learner/rl_module/<uav|ugv>``: no Ray cluster is started to act. ``act`` makes
one forward pass per kind (the observations of all UAVs stacked, then all UGVs) and returns the
mean of the action distribution, clipped to [-1, 1]; a residual policy adds it to the nominal
controller's action (``residual_command``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from aeroground_env.observations import LAYOUT
from agents.base import Array, stack_observations
from agents.nominal import NominalPolicy

MODULE_IDS: tuple[str, ...] = ("uav", "ugv")
"""RLModule ids, one per agent kind (the agent id's prefix)."""
CONFIG_FILE = "aeroground_rllib.json"
"""The training config that ``train.rllib`` writes into each checkpoint directory."""
LAYOUT_KEY = "observation_layout"
"""The entry of :data:`CONFIG_FILE` that holds the observation layout (``LAYOUT.as_dict()``)."""
MODULES_DIR = Path("learner_group") / "learner" / "rl_module"
"""Where ``algo.save`` puts the RLModules, relative to the checkpoint directory."""


def module_of(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """RLlib's ``policy_mapping_fn``: ``"uav_3" -> "uav"``, ``"ugv_0" -> "ugv"``."""
    kind = agent_id.split("_", 1)[0]
    if kind not in MODULE_IDS:
        raise ValueError(f"agent id {agent_id!r} is neither a uav_i nor a ugv_i")
    return kind


def residual_command(nominal: NominalPolicy, observations: Mapping[str, Array],
                     actions: Mapping[str, Any], scale: float) -> dict[str, Array]:
    """``clip(nominal(obs) + scale * action, -1, 1)`` for every agent in ``actions`` (float32)."""
    base = nominal.act({a: observations[a] for a in actions})
    return {a: np.clip(base[a] + scale * np.asarray(u, dtype=np.float32), -1.0,
                       1.0).astype(np.float32)
            for a, u in actions.items()}


class RLlibPolicy:
    """A trained two-module RLlib PPO policy for every agent of an AeroGround env (same interface
    as :class:`agents.NominalPolicy`).

    Parameters
    ----------
    modules : ``{"uav": RLModule, "ugv": RLModule}`` (torch, inference).
    config : the training config as a dict (``RLlibConfig.as_dict()``); its ``residual`` decides
        whether the modules' action is a correction of the nominal controller.
    env : the env to act in; needed (for the nominal controller's config) by residual policies.
    """

    def __init__(self, modules: Mapping[str, Any], config: Mapping[str, Any] | None = None,
                 env: object | None = None) -> None:
        missing = [m for m in MODULE_IDS if m not in modules]
        if missing:
            raise ValueError(f"RLlibPolicy needs modules {MODULE_IDS}, missing {missing}")
        self.modules = dict(modules)
        self.config = dict(config or {})
        self.residual: float | None = self.config.get("residual")
        self.nominal: NominalPolicy | None = None
        if self.residual is not None:
            if env is None:
                raise ValueError("a residual RLlib policy needs the env (nominal controller)")
            self.nominal = NominalPolicy(env)

    @classmethod
    def load(cls, path: str | Path, env: object | None = None) -> RLlibPolicy:
        """Read the modules of the checkpoint directory ``path`` (``algo.save``'s output).

        Raises FileNotFoundError when ``path`` holds no module of either kind, and ValueError
        when its observation layout differs from the env's (naming the first differing field).
        """
        from ray.rllib.core.rl_module.rl_module import RLModule

        silence_known_ray_noise()
        root = Path(path).resolve()  # RLlib reads a relative path as a URI without a scheme
        dirs = {m: root / MODULES_DIR / m for m in MODULE_IDS}
        absent = [str(d) for d in dirs.values() if not d.is_dir()]
        if absent:
            raise FileNotFoundError(f"no RLlib checkpoint at {root} (missing {absent})")
        config_file = root / CONFIG_FILE
        config = json.loads(config_file.read_text()) if config_file.is_file() else {}
        LAYOUT.check(config.pop(LAYOUT_KEY, None), str(root))
        modules = {m: RLModule.from_checkpoint(d) for m, d in dirs.items()}
        for module in modules.values():
            module.eval()
        return cls(modules, config, env)

    def reset(self, seed: int | None = None) -> None:
        """Deterministic and stateless: nothing to reset."""

    def act(self, observations: Mapping[str, Array]) -> dict[str, Array]:
        """Mean actions (UAV (3,), UGV (2,), float32 in [-1, 1]) for the agents present."""
        actions: dict[str, Array] = {}
        for kind in MODULE_IDS:
            names, obs = stack_observations({a: o for a, o in observations.items()
                                             if module_of(a) == kind})
            if names:
                actions.update(zip(names, self.act_module(kind, obs), strict=True))
        if self.nominal is not None and self.residual is not None:
            return residual_command(self.nominal, observations, actions, self.residual)
        return {a: actions[a] for a in observations}

    def act_module(self, kind: str, obs: Array) -> Array:
        """Mean actions (n, 3 or 2) of module ``kind`` for stacked observations (n, D)."""
        import torch

        module = self.modules[kind]
        with torch.no_grad():
            out = module.forward_inference({"obs": torch.as_tensor(obs, dtype=torch.float32)})
            dist = module.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
            mean = dist.to_deterministic().sample().numpy()
        return np.clip(mean, -1.0, 1.0).astype(np.float32)


_KNOWN_NOISE: tuple[tuple[str, str], ...] = (
    ("ray.rllib.algorithms.algorithm_config", "on the new API stack!"),
    ("ray._common.deprecation", "RLModuleConfig"),
)
"""(logger, text) of RLlib's log lines that say nothing about this run: the notice that the
new API stack is its default, and the deprecation of ``RLModuleConfig``, which RLlib builds
itself when it makes or loads a module."""


class _DropLine(logging.Filter):
    def __init__(self, text: str) -> None:
        super().__init__()
        self.text = text

    def filter(self, record: logging.LogRecord) -> bool:
        return self.text not in record.getMessage()


def silence_known_ray_noise() -> None:
    """Drop :data:`_KNOWN_NOISE` from Ray's loggers (once; every other line stays)."""
    for name, text in _KNOWN_NOISE:
        log = logging.getLogger(name)
        if not any(isinstance(f, _DropLine) and f.text == text for f in log.filters):
            log.addFilter(_DropLine(text))
