"""A native stable-baselines3 ``VecEnv`` of AeroGround copies: :func:`vector_env`.

Needs the ``rl`` extra (stable-baselines3); no SuperSuit. Every copy is stepped in one loop in
this process, everything else is kept in preallocated arrays.

Slot layout
-----------
B copies (``num_envs``) of a parallel env with the M = 2N possible agents
``uav_0..uav_{N-1}, ugv_0..ugv_{N-1}``; SB3's ``num_envs`` of the result is B * M::

    slot  c * M + k  =  agent possible_agents[k] of copy c        (c < B, k < M)

Observations (B * M, D) float32 (the env's shared Box); actions (B * M, 3) in
``Box(-1, 1, (3,), float32)``, the widest agent box (bounds: the union of the agents' boxes).

Semantics (those of :func:`train.vec.make_vec_env`, the SuperSuit pipeline it replaces)
----------------------------------------------------------------------------------------
* Actions are cast to float32 (as SuperSuit does); agent k of copy c receives
  ``actions[c * M + k, :own_dim]`` (a UGV ignores the third column). Only the agents still
  acting get an entry in the copy's action dict; the rows of finished agents are ignored, and
  only the columns an acting agent uses must be finite.
* A finished agent (a docked UAV) keeps its slot until its copy's episode ends: observation
  zeros, reward 0, done False, and the info the copy gives for it at this step
  (``env.agent_infos([agent])``: the same keys as an acting agent's; ``{}`` from a copy without
  that method), so every slot has the same keys every step.
* On a copy's real last step (the env has no agent left) every slot of that copy is done.
  Agents the env truncated (time limit) without terminating them get
  ``info["TimeLimit.truncated"] = True`` (PPO bootstraps their value), all others are
  terminations. Every done slot's info also holds ``"terminal_observation"`` (its last
  observation, zeros for an agent that had finished before) and ``"final_info"`` (a copy of the
  info without ``terminal_observation``). The copy is then reset at once, without a seed (its
  random stream goes on): the returned observations of its slots are the next episode's first
  ones and its reset infos are in ``reset_infos`` (SB3's auto-reset convention).
* Infos of acting agents are the env's own info dicts (not copied; on a done step a copy that
  gets the keys above). SuperSuit's pipeline overlays the next episode's reset infos on the
  done step's info; here they are kept apart in ``reset_infos``. ``info.get("final_info", info)``
  on done slots (what :class:`train.ppo_stats.TrainingStats` reads) is the same in both.
* Seeding: ``seed(s)`` (and the constructor's ``seed``) makes the next ``reset()`` reset copy i
  with ``s + i`` (None: a random base seed); later resets continue each copy's own stream. The
  copies are built by calling ``env_fn`` once per copy (SuperSuit clones one env; same result,
  since every copy is seeded at its first reset). ``set_options`` options are passed to the
  copy of the slot they were set for (the first slot of each copy counts).

Errors: actions of the wrong shape, non-numeric or non-finite (in a used column of an acting
agent) raise ``ValueError`` naming the slot, the copy and the agent.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from aeroground_env.env import AeroGroundEnv
from aeroground_env.slots import CopySlotsVecEnv

__all__ = ["AeroGroundVecEnv", "vector_env"]

Array = np.ndarray


class AeroGroundVecEnv(CopySlotsVecEnv):
    """SB3 ``VecEnv`` with one slot per (env copy, possible agent); see the module docstring.

    Parameters
    ----------
    env_fn : makes the parallel env of one copy (called ``num_envs`` times), e.g. a
        ``CBFShield`` or any wrapper of it (train's telemetry env): its agents must all have the
        same Box observation space and 1-D Box action spaces of one dtype.
    num_envs : B, the number of env copies (SB3's ``num_envs`` is B times the agents).
    seed : copy i is reset with ``seed + i`` at the first ``reset()`` (None: a random base).
    """

    def __init__(self, env_fn: Callable[[], ParallelEnv], num_envs: int,
                 seed: int | None = None) -> None:
        self.envs: list[ParallelEnv] = [env_fn() for _ in range(self.check_copies(num_envs))]
        self.possible_agents: list[str] = list(self.envs[0].possible_agents)
        for c, env in enumerate(self.envs):
            if list(env.possible_agents) != self.possible_agents:
                raise ValueError(f"copy {c} has other agents than copy 0: "
                                 f"{list(env.possible_agents)[:4]}...")
        obs_space, act_space, dims = _shared_spaces(self.envs[0])
        self.n_copies = len(self.envs)
        self.slots_per_copy = m = len(self.possible_agents)
        self._index = {a: k for k, a in enumerate(self.possible_agents)}
        self._dims = dims.tolist()
        self._used = np.arange(act_space.shape[0]) < dims[:, None]  # (M, A) columns read
        self._obs = np.zeros((self.n_copies, m, obs_space.shape[0]), obs_space.dtype)
        self._zero_row = np.zeros(obs_space.shape[0], obs_space.dtype)
        self._acting = np.zeros((self.n_copies, m), dtype=bool)  # agents acting next step
        self._actions: Array | None = None
        self._started = False
        super().__init__(self.n_copies * m, obs_space, act_space)
        self.seed(seed)

    # ---------------------------------------------------------------------------------------------
    # the VecEnv API
    # ---------------------------------------------------------------------------------------------
    def reset(self) -> Array:
        """Reset every copy (seeds and options from ``seed`` / ``set_options``, then cleared).
        -> observations (B * M, D)."""
        m = self.slots_per_copy
        for c, env in enumerate(self.envs):
            obs, infos = env.reset(seed=self._seeds[c * m], options=self._options[c * m] or None)
            self._load(c, obs, infos)
        self._reset_seeds()
        self._reset_options()
        self._actions = None
        self._started = True
        return self._obs.reshape(self.num_envs, -1).copy()

    def step_async(self, actions: Array) -> None:
        """Check and keep ``actions`` (B * M, A) for :meth:`step_wait`."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        width = self.action_space.shape[0]
        try:
            acts = np.asarray(actions, dtype=self.action_space.dtype)
        except (TypeError, ValueError) as err:
            raise ValueError(f"actions must be a numeric array of shape ({self.num_envs}, "
                             f"{width}), got {type(actions).__name__}") from err
        if acts.shape != (self.num_envs, width):
            raise ValueError(f"actions must have shape ({self.num_envs}, {width}): one row per "
                             f"slot (copy * {self.slots_per_copy} + agent), got {acts.shape}")
        finite = np.isfinite(acts)
        if not finite.all():
            read = (self._acting[:, :, None] & self._used[None]).reshape(acts.shape)
            bad = np.flatnonzero((read & ~finite).any(axis=1))
            if len(bad):
                slot = int(bad[0])
                raise ValueError(f"action of slot {slot} ({self._describe(slot)}) is not "
                                 f"finite: {acts[slot]}")
        self._actions = acts.reshape(self.n_copies, self.slots_per_copy, width)

    def step_wait(self) -> VecEnvStepReturn:
        """Step every copy with the kept actions. -> observations (B * M, D), rewards (B * M,)
        float32, dones (B * M,) bool, infos (B * M dicts); see the module docstring."""
        if self._actions is None:
            raise RuntimeError("step_wait() needs step_async(actions) first")
        actions, self._actions = self._actions, None
        m, index, dims = self.slots_per_copy, self._index, self._dims
        rewards = np.zeros((self.n_copies, m), dtype=np.float32)
        dones = np.zeros((self.n_copies, m), dtype=bool)
        infos: list[dict[str, Any]] = [None] * self.num_envs  # type: ignore[list-item]
        for c, env in enumerate(self.envs):
            acting = list(env.agents)
            ks = [index[a] for a in acting]
            rows = actions[c]
            obs, rew, terms, truncs, step_infos = env.step(
                {a: rows[k, : dims[k]] for a, k in zip(acting, ks, strict=True)})
            buffer, first = self._obs[c], c * m
            if len(ks) < m:  # agents finished before this step: blacked out
                dead = ~self._acting[c]
                buffer[dead] = 0.0
                self._dead_infos(c, np.flatnonzero(dead).tolist(), infos)
            buffer[ks] = [obs.get(a, self._zero_row) for a in acting]
            rewards[c, ks] = [rew.get(a, 0.0) for a in acting]
            for a, k in zip(acting, ks, strict=True):
                infos[first + k] = step_infos.get(a, {})
            if env.agents:
                self._mark_acting(c, env.agents)
                continue
            dones[c] = True  # the copy's real last step
            for k, a in enumerate(self.possible_agents):
                info = dict(infos[first + k])
                if bool(truncs.get(a, False)) and not bool(terms.get(a, False)):
                    info["TimeLimit.truncated"] = True
                info["final_info"] = dict(info)
                info["terminal_observation"] = buffer[k].copy()
                infos[first + k] = info
            self._load(c, *env.reset())
        return (self._obs.reshape(self.num_envs, -1).copy(), rewards.reshape(-1),
                dones.reshape(-1), infos)

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_images(self) -> Sequence[Array | None]:
        """One frame per copy (``env.render()``; None without a render_mode)."""
        return [env.render() for env in self.envs]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """Whether each slot's copy is, or wraps (through ``.env``), a ``wrapper_class``."""
        return [_wraps(self.envs[c], wrapper_class) for c in self._copies(indices)]

    # ---------------------------------------------------------------------------------------------
    def _mark_acting(self, c: int, agents: Sequence[str]) -> None:
        if len(agents) == self.slots_per_copy:
            self._acting[c] = True
            return
        self._acting[c] = False
        self._acting[c, [self._index[a] for a in agents]] = True

    def _dead_infos(self, c: int, ks: list[int], infos: list[dict[str, Any]]) -> None:
        """Infos of copy c's finished agents ``ks`` (slot offsets): the copy's
        ``agent_infos`` of them (found on the wrapper chain through ``.env``, no forwarded
        attribute), else ``{}``."""
        source = _agent_infos_of(self.envs[c])
        names = [self.possible_agents[k] for k in ks]
        given = {} if source is None else source(names)
        first = c * self.slots_per_copy
        for k, name in zip(ks, names, strict=True):
            infos[first + k] = given.get(name, {})

    def _load(self, c: int, obs: dict[str, Array], infos: dict[str, dict[str, Any]]) -> None:
        """Copy c was reset: its observations (zeros for an agent without one), reset infos and
        acting agents."""
        buffer, first = self._obs[c], c * self.slots_per_copy
        for k, a in enumerate(self.possible_agents):
            buffer[k] = obs.get(a, 0.0)
            self.reset_infos[first + k] = infos.get(a, {})
        self._mark_acting(c, self.envs[c].agents)


def _shared_spaces(env: ParallelEnv) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box, Array]:
    """The agents' common observation Box, the padded action Box (the widest, with the union of
    the bounds) and every agent's own action width (M,)."""
    agents = env.possible_agents
    obs_space = env.observation_space(agents[0])
    if not isinstance(obs_space, gymnasium.spaces.Box) or len(obs_space.shape) != 1:
        raise TypeError(f"the vector env needs 1-D Box observations, got {obs_space}")
    for a in agents:
        if env.observation_space(a) != obs_space:
            raise TypeError(f"agents need one observation space: {a} has "
                            f"{env.observation_space(a)}, {agents[0]} {obs_space}")
    spaces = [env.action_space(a) for a in agents]
    if not all(isinstance(s, gymnasium.spaces.Box) and len(s.shape) == 1 for s in spaces):
        raise TypeError("the vector env needs 1-D Box action spaces for every agent")
    if len({s.dtype for s in spaces}) != 1:
        raise TypeError("the vector env needs action spaces of one dtype")
    dims = np.array([s.shape[0] for s in spaces])
    width = int(dims.max())
    bounds = np.full((2, len(spaces), width), np.nan)
    for k, s in enumerate(spaces):
        bounds[0, k, : dims[k]], bounds[1, k, : dims[k]] = s.low, s.high
    dtype = spaces[0].dtype
    padded = gymnasium.spaces.Box(np.nanmin(bounds[0], axis=0).astype(dtype),
                                  np.nanmax(bounds[1], axis=0).astype(dtype), (width,), dtype)
    return obs_space, padded, dims


def _shielded_builder(shield: Any) -> Callable[..., VecEnv]:
    """The vector-env builder ``shield`` names in its class's ``vector_env_entry_point``
    ("module:function", loaded by name as gymnasium loads env entry points: the env package
    imports nothing above it)."""
    entry = getattr(type(shield), "vector_env_entry_point", None)
    if not isinstance(entry, str) or ":" not in entry:
        raise TypeError(f"shield must be a ShieldConfig or None, got {type(shield).__name__}")
    module, _, name = entry.partition(":")
    return getattr(importlib.import_module(module), name)


def _agent_infos_of(env: Any) -> Callable[[list[str]], dict[str, dict[str, Any]]] | None:
    """The ``agent_infos`` method of the outermost env on ``env``'s wrapper chain that defines
    one in its class (None: none does)."""
    seen: set[int] = set()
    while env is not None and id(env) not in seen:
        if callable(getattr(type(env), "agent_infos", None)):
            return env.agent_infos
        seen.add(id(env))
        env = getattr(env, "__dict__", {}).get("env")
    return None


def _wraps(env: Any, wrapper_class: type) -> bool:
    seen: set[int] = set()
    while env is not None and id(env) not in seen:
        if isinstance(env, wrapper_class):
            return True
        seen.add(id(env))
        env = getattr(env, "__dict__", {}).get("env")  # the wrapped env, not a forwarded one
    return False


def _make_copy(env_kwargs: dict[str, Any]) -> ParallelEnv:
    return AeroGroundEnv(**env_kwargs)


def vector_env(num_envs: int, *, shield: Any = None, seed: int | None = None,
               infos: str | None = None, **env_kwargs: Any) -> VecEnv:
    """SB3 vector env of ``num_envs`` AeroGround copies, one slot per (copy, agent).

    Parameters
    ----------
    num_envs : B, the number of env copies (>= 1); the result has B * 2N slots.
    shield : None, the plain env; a ``shields.ShieldConfig``: every copy shielded, by the
        builder the shield names (``vector_env_entry_point``: :func:`shields.vec.vector_env`).
    seed : copy i is reset with ``seed + i`` at the first ``reset()`` (None: a random base).
    infos : the plain batched env's info dicts (:data:`aeroground_env.batched.INFO_LEVELS`):
        ``"env"`` (None: the default), each agent's env info; ``"none"``, empty dicts, the step's
        arrays in ``last_outcome``. A shield's come from its ``ShieldConfig.infos``.
    env_kwargs : EnvConfig fields and/or ``config=EnvConfig(...)`` (and ``render_mode``), as for
        :func:`aeroground_env.parallel_env`; bad ones raise the env's own error.

    Returns the batched world (:class:`aeroground_env.batched.BatchedVecEnv`: all copies as
    arrays) unless a ``render_mode`` is asked for; then :class:`AeroGroundVecEnv`, one env
    object per copy. Both give the same observations, rewards, dones and infos
    (tests/aeroground_env/test_batched.py). For another env per copy use
    ``AeroGroundVecEnv(env_fn, num_envs, seed)``.
    """
    if shield is not None:
        if infos is not None:
            raise ValueError(f"infos={infos!r} is the plain env's: a shielded vector env's infos "
                             f"are its ShieldConfig.infos ({getattr(shield, 'infos', None)!r})")
        return _shielded_builder(shield)(num_envs, shield=shield, seed=seed, **env_kwargs)
    if env_kwargs.get("render_mode") is None:
        from aeroground_env.batched import BatchedVecEnv

        config = AeroGroundEnv(**{k: v for k, v in env_kwargs.items()
                                  if k != "render_mode"}).config
        return BatchedVecEnv(config, num_envs, seed=seed, infos=infos or "env")
    if infos not in (None, "env"):
        raise ValueError(f"infos={infos!r} needs the batched env, which has no render_mode "
                         f"(got render_mode={env_kwargs['render_mode']!r})")
    return AeroGroundVecEnv(partial(_make_copy, dict(env_kwargs)), num_envs, seed=seed)
