"""Several SB3 vector envs stepped as one: the slots of part 0, then those of part 1, ...

``aeroground train --more-pairs`` trains one policy on crowds of several sizes at once: one
vector env per N (:func:`train.training_env.training_vec_env`), side by side in one rollout.
The parts must share their action space and their observation's shape (AeroGround's do for
every N: the observation holds K neighbours whatever the crowd); the observation space is the
smallest box holding every part's (a larger room bounds its observations wider).
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import accumulate
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from aeroground_env.slots import chosen_slots

__all__ = ["ConcatVecEnv"]

Array = np.ndarray


class ConcatVecEnv(VecEnv):
    """SB3 ``VecEnv`` of ``parts`` side by side: slot ``offsets[j] + k`` is slot k of part j.

    ``seed(s)`` seeds part j with ``s + copies[j]`` (the copies of the parts before it, for
    parts that seed copy i with ``seed + i``), so that no two copies share a seed.
    """

    def __init__(self, parts: Sequence[VecEnv]) -> None:
        if not parts:
            raise ValueError("ConcatVecEnv needs at least one vector env")
        first = parts[0]
        for j, part in enumerate(parts[1:], start=1):
            seen, ours = part.observation_space, first.observation_space
            if (seen.shape, seen.dtype) != (ours.shape, ours.dtype):
                raise ValueError(f"part {j} observes {seen}, part 0 {ours}: the parts must "
                                 "share the observation's shape and dtype")
            if part.action_space != first.action_space:
                raise ValueError(f"part {j} acts in {part.action_space}, part 0 "
                                 f"{first.action_space}: the parts must share their actions")
        self.parts = list(parts)
        sizes = [p.num_envs for p in self.parts]
        self.offsets = [0, *accumulate(sizes)]
        """Slot offsets (J + 1,): part j holds slots offsets[j] .. offsets[j + 1] - 1."""
        self._copies_before = [0, *accumulate(_copies(p) for p in self.parts)]
        super().__init__(self.offsets[-1], _union([p.observation_space for p in self.parts]),
                         first.action_space)

    # the VecEnv API ------------------------------------------------------------------------------
    def reset(self) -> Array:
        return np.concatenate([p.reset() for p in self.parts])

    def step_async(self, actions: Array) -> None:
        for part, (a, b) in zip(self.parts, self._bounds(), strict=True):
            part.step_async(actions[a:b])

    def step_wait(self) -> VecEnvStepReturn:
        results = [p.step_wait() for p in self.parts]
        infos: list[dict[str, Any]] = []
        for r in results:
            infos.extend(r[3])
        return (np.concatenate([r[0] for r in results]),
                np.concatenate([r[1] for r in results]),
                np.concatenate([r[2] for r in results]), infos)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        seeds: list[int | None] = []
        for part, before in zip(self.parts, self._copies_before, strict=False):
            seeds.extend(part.seed(None if seed is None else seed + before))
        return seeds

    def close(self) -> None:
        for part in self.parts:
            part.close()

    def get_images(self) -> Sequence[Array | None]:
        return [image for part in self.parts for image in part.get_images()]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._each("get_attr", indices, attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._each("set_attr", indices, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        return self._each("env_method", indices, method_name, *method_args, **method_kwargs)

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return self._each("env_is_wrapped", indices, wrapper_class)

    # ---------------------------------------------------------------------------------------------
    def _bounds(self) -> list[tuple[int, int]]:
        return list(zip(self.offsets[:-1], self.offsets[1:], strict=True))

    def _each(self, method: str, indices: VecEnvIndices, *args: Any, **kwargs: Any) -> list[Any]:
        """Call ``method`` of every part on its share of ``indices`` (None: all slots;
        negative slots count from the end), results in the order of ``indices``."""
        chosen = chosen_slots(self.num_envs, indices)
        out: dict[int, Any] = {}
        for part, (a, b) in zip(self.parts, self._bounds(), strict=True):
            mine = [s for s in chosen if a <= s < b]
            if not mine:
                continue
            values = getattr(part, method)(*args, indices=[s - a for s in mine], **kwargs)
            if values is not None:
                out.update(zip(mine, values, strict=True))
        return [out[s] for s in chosen] if out else []


def _union(spaces: Sequence[Any]) -> Any:
    """The smallest ``Box`` holding every one of ``spaces`` (Boxes of one shape and dtype: a
    larger room bounds its observations wider)."""
    from gymnasium.spaces import Box

    low = np.min([s.low for s in spaces], axis=0)
    high = np.max([s.high for s in spaces], axis=0)
    return Box(low, high, spaces[0].shape, spaces[0].dtype)


def _copies(part: VecEnv) -> int:
    """Env copies of a part (its slots over its slots per copy, or one copy per slot)."""
    return part.num_envs // getattr(part, "slots_per_copy", 1)
