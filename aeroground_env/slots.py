"""The slot numbering both vector envs of copies share (:mod:`aeroground_env.vector`,
:mod:`aeroground_env.batched`): slot ``c * M + k`` is agent ``possible_agents[k]`` of copy c."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices

__all__ = ["CopySlotsVecEnv", "chosen_slots"]


def chosen_slots(num_envs: int, indices: VecEnvIndices) -> list[int]:
    """The slots SB3's ``indices`` name among ``num_envs`` (None: all; an int: that one;
    negative slots count from the end; IndexError out of range)."""
    slots = range(num_envs)
    if indices is None:
        return list(slots)
    if isinstance(indices, (int, np.integer)):
        return [slots[indices]]
    return [slots[i] for i in indices]


class CopySlotsVecEnv(VecEnv):
    """What the vector envs of copies share: slot ``c * M + k`` is agent k of copy c, seeds
    per copy, and the attribute methods reaching each slot's copy (``self.envs[c]``).
    Subclasses set ``envs``, ``possible_agents`` and ``slots_per_copy`` (M) before
    ``VecEnv.__init__``."""

    envs: Sequence[Any]
    possible_agents: list[str]
    slots_per_copy: int

    @staticmethod
    def check_copies(num_envs: Any) -> int:
        """``num_envs`` (copies) checked: an integer >= 1."""
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
                or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        return int(num_envs)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next ``reset()``: copy i gets ``seed + i`` (None: a random base seed).
        Returns the seed of every slot (B * M,)."""
        base = super().seed(seed)[0]
        assert base is not None
        m = self.slots_per_copy
        self._seeds = [base + slot // m for slot in range(self.num_envs)]
        return self._seeds

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``getattr`` of each slot's copy (the env ``env_fn`` returned), one value per slot."""
        return [getattr(self.envs[c], attr_name) for c in self._copies(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """``setattr`` on the copies of the slots (once per copy: its slots share it)."""
        for c in dict.fromkeys(self._copies(indices)):
            setattr(self.envs[c], attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method of the slots' copies, once per copy (its slots share it); the copy's
        result is returned for each of its slots."""
        copies = self._copies(indices)
        results = {c: getattr(self.envs[c], method_name)(*method_args, **method_kwargs)
                   for c in dict.fromkeys(copies)}
        return [results[c] for c in copies]

    # ---------------------------------------------------------------------------------------------
    def _copies(self, indices: VecEnvIndices) -> list[int]:
        """The copy of every slot in ``indices`` (None: all; negative slots count from the
        end; IndexError out of range)."""
        return [slot // self.slots_per_copy for slot in chosen_slots(self.num_envs, indices)]

    def _describe(self, slot: int) -> str:
        c, k = divmod(slot, self.slots_per_copy)
        return f"copy {c}, agent {self.possible_agents[k]!r}"
