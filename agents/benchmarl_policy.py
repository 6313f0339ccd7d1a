"""``BenchmarlPolicy``: a policy trained by ``aeroground train --engine benchmarl`` behind
``act(observations)``.

A policy directory (``OUT/policy``) holds ``policy.pt`` (BenchMARL's ``experiment.policy``, a
TensorDict module with one actor per group, ``uav`` and ``ugv``) and ``aeroground_benchmarl.json``
(the :class:`train.benchmarl_config.BenchmarlConfig` and each group's size). BenchMARL's actors
are built for their group's size, so the policy acts in envs of the N it was trained on
(``load`` refuses another N by name). ``act`` makes one deterministic forward pass (the mean
of the action distribution): the agents present are stacked in their group's order, docked
ones get zeros (their actions are dropped).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Array

GROUPS: tuple[str, ...] = ("uav", "ugv")
CONFIG_FILE = "aeroground_benchmarl.json"
POLICY_FILE = "policy.pt"


class BenchmarlPolicy:
    """A BenchMARL policy for every agent of an AeroGround env of ``n_pairs`` pairs (same
    interface as :class:`agents.NominalPolicy`)."""

    def __init__(self, module: Any, config: Mapping[str, Any], n_pairs: int) -> None:
        self.module = module
        self.config = dict(config)
        self.n_pairs = n_pairs

    @classmethod
    def load(cls, path: str | Path, env: object | None = None) -> BenchmarlPolicy:
        """Read the policy directory ``path`` (``OUT/policy``, or ``OUT`` itself).

        Raises FileNotFoundError when it holds no policy, and ValueError when ``env`` has
        another number of pairs than the policy was trained for.
        """
        import torch

        root = Path(path)
        if not (root / POLICY_FILE).is_file() and (root / "policy" / POLICY_FILE).is_file():
            root = root / "policy"
        if not (root / POLICY_FILE).is_file() or not (root / CONFIG_FILE).is_file():
            raise FileNotFoundError(f"no BenchMARL policy at {path} (needs {POLICY_FILE} and "
                                    f"{CONFIG_FILE}, as aeroground train --engine benchmarl "
                                    f"writes under OUT/policy)")
        saved = json.loads((root / CONFIG_FILE).read_text())
        n_pairs = int(saved["group_sizes"]["uav"])
        if env is not None:
            base = getattr(env, "unwrapped", env)
            n = base.config.n_pairs  # type: ignore[attr-defined]
            if n != n_pairs:
                raise ValueError(f"the BenchMARL policy at {path} was trained for n_pairs = "
                                 f"{n_pairs} (its actors have one slot per agent); the env has "
                                 f"n_pairs = {n}")
        module = torch.load(root / POLICY_FILE, weights_only=False)
        module.eval()
        return cls(module, saved["config"], n_pairs)

    def reset(self, seed: int | None = None) -> None:
        """Deterministic and stateless: nothing to reset."""

    def act(self, observations: Mapping[str, Array]) -> dict[str, Array]:
        """Mean actions (UAV (3,), UGV (2,), float32 in [-1, 1]) for the agents present."""
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        groups = {}
        for group in GROUPS:
            present = {int(a.split("_", 1)[1]): o for a, o in observations.items()
                       if a.startswith(group + "_")}
            dim = len(next(iter(present.values()), next(iter(observations.values()))))
            obs = np.zeros((self.n_pairs, dim), dtype=np.float32)
            for i, o in present.items():
                obs[i] = o
            groups[group] = TensorDict({"observation": torch.as_tensor(obs)},
                                       batch_size=[self.n_pairs])
        td = TensorDict(groups, batch_size=[])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            out = self.module(td)
        actions: dict[str, Array] = {}
        for group in GROUPS:
            values = np.clip(out[group, "action"].numpy(), -1.0, 1.0).astype(np.float32)
            for name in observations:
                if name.startswith(group + "_"):
                    actions[name] = values[int(name.split("_", 1)[1])]
        return {a: actions[a] for a in observations}
