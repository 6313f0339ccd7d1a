"""SuperSuit 3.11 / stable-baselines3 plumbing for training one shared policy on a ParallelEnv.

The pipeline built by :func:`make_vec_env` turns a PettingZoo parallel env into an SB3 ``VecEnv``
with one slot per (env copy, possible agent)::

    ParallelEnv -> PadActions -> BlackDeath -> ss.pettingzoo_env_to_vec_env_v1
                -> ss.concat_vec_envs_v1(num_cpus=0) -> SB3VecEnv

Three of these pieces replace SuperSuit 3.11.0 code that is wrong for training:

1. :class:`BlackDeath` replaces ``ss.black_death_v3``, which decides the end of an episode with
   ``(terminations & truncations).all()`` instead of ``|``: the real last step is reported as
   not done and one bogus extra step follows, and a time limit looks like a termination. Here the
   episode ends on its real last step; agents still alive at the time limit are *truncated* (with
   ``info["TimeLimit.truncated"] = True`` so that PPO bootstraps their value), the others
   terminated. ``ss.pettingzoo_env_to_vec_env_v1`` merges the next episode's *reset* infos into
   the infos of the done step, so the real final infos are also kept under
   ``info["final_info"]``.
2. :class:`SB3VecEnv` replaces SuperSuit's ``SB3VecEnvWrapper``, whose ``seed()`` raises
   ``AttributeError``: the env copies are cloudpickled clones of one env and stay identical
   unless seeded. ``seed(s)`` makes the next reset give copy i the seed ``s + i``.
3. :class:`PadActions` replaces ``ss.pad_action_space_v0``, which on a ParallelEnv converts to
   AEC and back (about 3x slower per step). Same semantics: every agent gets the widest Box and
   the env receives ``action[:own_dim]``.

``num_cpus=0`` keeps every copy in this process (the shield and env are numpy code; on a small
machine subprocesses cost more than they gain).

It is the reference the batched world (:func:`aeroground_env.vector_env`, what ``aeroground
train`` samples from) is tested and benchmarked against, not the training path; the SB3
callbacks are in :mod:`train.callbacks`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium
import numpy as np
import supersuit as ss
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

Array = np.ndarray


class PadActions(BaseParallelWrapper):
    """Give every agent the same action Box (the widest one); each agent's env receives the
    first ``own_dim`` components of its padded action.

    Parameters
    ----------
    env : a parallel env whose action spaces are all 1-D ``Box`` spaces of one dtype.
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        spaces = [env.action_space(a) for a in env.possible_agents]
        if not all(isinstance(s, gymnasium.spaces.Box) and len(s.shape) == 1 for s in spaces):
            raise TypeError("PadActions needs 1-D Box action spaces for every agent")
        if len({s.dtype for s in spaces}) != 1:
            raise TypeError("PadActions needs action spaces of one dtype")
        dim = max(s.shape[0] for s in spaces)
        dtype = spaces[0].dtype
        low, high = np.full(dim, np.inf, dtype), np.full(dim, -np.inf, dtype)
        for s in spaces:
            d = s.shape[0]
            low[:d] = np.minimum(low[:d], s.low)
            high[:d] = np.maximum(high[:d], s.high)
        self._padded = gymnasium.spaces.Box(low, high, (dim,), dtype)
        self._dims = {a: s.shape[0] for a, s in zip(env.possible_agents, spaces, strict=True)}

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._padded

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        return self.env.step(
            {a: np.asarray(u)[: self._dims[a]] for a, u in actions.items()}
        )


class BlackDeath(BaseParallelWrapper):
    """Keep every possible agent in the dicts until the whole episode ends (the fixed
    ``black_death_v3``, see the module docstring).

    A finished agent gets a zero observation, reward 0, empty infos and ``False`` flags until the
    env has no agents left; on that step (the env's real last step) every agent is done: the
    agents truncated by the env are reported truncated (``info["TimeLimit.truncated"]``), all
    others terminated, and each info carries a copy of itself under ``"final_info"``.
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        for agent in env.possible_agents:
            if not isinstance(env.observation_space(agent), gymnasium.spaces.Box):
                raise TypeError(f"BlackDeath needs Box observations, {agent} has "
                                f"{env.observation_space(agent)}")
        self._zeros = {a: np.zeros_like(env.observation_space(a).low)
                       for a in env.possible_agents}
        self._agents: list[str] = []

    @property
    def possible_agents(self) -> list[str]:  # type: ignore[override]
        return self.env.possible_agents

    @property
    def agents(self) -> list[str]:  # type: ignore[override]
        return self._agents

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        self._agents = list(self.env.possible_agents)
        return {a: obs.get(a, self._zeros[a]) for a in self._agents}, infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        obs, rewards, terms, truncs, infos = self.env.step(
            {a: actions[a] for a in self.env.agents}
        )
        done = not self.env.agents
        o, r, te, tr, inf = {}, {}, {}, {}, {}
        for a in self._agents:
            o[a] = obs.get(a, self._zeros[a])
            r[a] = float(rewards.get(a, 0.0))
            inf[a] = dict(infos.get(a, {}))
            truncated = done and bool(truncs.get(a, False)) and not bool(terms.get(a, False))
            tr[a], te[a] = truncated, done and not truncated
            if truncated:
                inf[a]["TimeLimit.truncated"] = True
            if done:
                inf[a]["final_info"] = dict(inf[a])
        if done:
            self._agents = []
        return o, r, te, tr, inf


class SB3VecEnv(VecEnv):
    """Adapt SuperSuit's gymnasium-style concatenated vector env to SB3's ``VecEnv`` (with a
    working ``seed``, unlike SuperSuit's ``SB3VecEnvWrapper``).

    ``seed(s)`` (called by ``PPO(seed=s)``) makes the next ``reset`` seed env copy i with
    ``s + i``; later episodes continue each copy's own random stream.

    Parameters
    ----------
    venv : the result of ``ss.concat_vec_envs_v1(..., base_class="gymnasium")``.
    slots_per_copy : slots of one env copy (its number of possible agents).
    """

    def __init__(self, venv: Any, slots_per_copy: int) -> None:
        if slots_per_copy < 1 or venv.num_envs % slots_per_copy:
            raise ValueError(f"{venv.num_envs} slots do not split into copies of "
                             f"{slots_per_copy}")
        self.venv = venv
        self.slots_per_copy = slots_per_copy
        super().__init__(venv.num_envs, venv.observation_space, venv.action_space)
        self._actions: Array | None = None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next reset: copy i gets ``seed + i`` (None: a random base seed). Returns the
        seed of every slot."""
        base = super().seed(seed)[0]
        assert base is not None
        self._seeds = [base + slot // self.slots_per_copy for slot in range(self.num_envs)]
        return self._seeds

    def reset(self) -> Array:
        seed = self._seeds[0]
        obs, infos = self.venv.reset(seed=seed)
        self.reset_infos = list(infos)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: Array) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        dones = np.logical_or(terminated, truncated)
        return obs, np.asarray(rewards, dtype=np.float32), dones, list(infos)

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attributes of the concatenated vector env (the same for every slot)."""
        value = getattr(self.venv, attr_name)
        return [value] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError("SB3VecEnv slots share one env per copy: set_attr is not "
                                  "supported")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        raise NotImplementedError("SB3VecEnv slots share one env per copy: env_method is not "
                                  "supported")

    def env_is_wrapped(self, wrapper_class: type[gymnasium.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)


def make_vec_env(env_fn: Callable[[], ParallelEnv], n_copies: int, seed: int | None) -> SB3VecEnv:
    """Build the SB3 vector env of ``n_copies`` copies of ``env_fn()`` (see the module docstring).

    Slot ``c * n_agents + k`` is agent ``possible_agents[k]`` of copy ``c``.

    Parameters
    ----------
    env_fn : makes the parallel env (called once; the copies are cloudpickled clones).
    n_copies : number of env copies.
    seed : copy i is reset with ``seed + i`` first (None: a random base seed).
    """
    if n_copies < 1:
        raise ValueError(f"n_copies must be >= 1, got {n_copies}")
    env = BlackDeath(PadActions(env_fn()))
    markov = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = SB3VecEnv(ss.concat_vec_envs_v1(markov, n_copies, num_cpus=0, base_class="gymnasium"),
                     slots_per_copy=len(env.possible_agents))
    venv.seed(seed)
    return venv
