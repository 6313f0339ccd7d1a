"""The batched vector env: B env copies as one :class:`~aeroground_env.world.World`, stepped as
arrays (and, through :class:`shields.vec.ShieldedVecEnv`, shielded in one Watcher call and one
QP call per agent kind across all copies).

:func:`aeroground_env.vector_env` builds it (the per-copy :class:`~aeroground_env.vector.
AeroGroundVecEnv` stays for what it does not cover: a lossy link, a render mode, a custom env per
copy). Slots, actions, dones, auto-reset, ``terminal_observation``, ``final_info`` and
``TimeLimit.truncated`` follow :mod:`aeroground_env.vector` exactly: slot ``c * M + k`` is agent
``possible_agents[k]`` of copy c (M = 2N), a docked UAV keeps its slot (zeros, reward 0, its info
below) until its copy's episode ends, and then every slot of the copy is done and the copy is
reset at once.

The same model as the PettingZoo env, not a second one: the physics, sensing and rewards are the
World's (the env is a World of one copy). With the same seeds and actions every copy reproduces
``parallel_env(...)`` step for step, and the shielded subclass ``CBFShield(parallel_env(...))``
(tests/shields/test_vec.py).

Infos
-----
Every slot gets the same keys every step, finished agents' slots included: the env's info of
its agent (:mod:`aeroground_env.infos`, a docked UAV's from its row of the step's arrays), plain
dicts built when the step returns; a subclass adds its keys through :meth:`BatchedVecEnv.
_extend_infos` (the shield's, :class:`shields.vec.ShieldedVecEnv`). On a copy's last step every
slot also gets ``final_info``, ``terminal_observation`` and, when the time limit cut it,
``TimeLimit.truncated``. With ``infos="none"`` the agents' dicts are empty (those keys stay):
readers take the step's arrays (:attr:`BatchedVecEnv.last_outcome`), and the step saves
building B * 2N dicts (two fifths of an unshielded step at N = 3, B = 1024; docs/speed.md).

This env is the world's face; it builds no shield (the env package imports nothing above it):
``aeroground_env.vector_env(..., shield=ShieldConfig())`` asks the shield for its vector env.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from aeroground_env.actions import ActionBatch, agent_names, array_actions
from aeroground_env.config import EnvConfig
from aeroground_env.dynamics import UgvPlan
from aeroground_env.env import AeroGroundEnv
from aeroground_env.infos import EnvInfoArrays, env_infos
from aeroground_env.slots import CopySlotsVecEnv
from aeroground_env.state import WorldState
from aeroground_env.world import Sensed, World, reset_options

__all__ = ["BatchedVecEnv", "CopyView", "LastStep", "StepOutcome"]

Array = np.ndarray


class CopyView:
    """Copy ``copy`` of a :class:`BatchedVecEnv` as the parallel env's read-only attributes
    (what ``get_attr`` and ``env_method`` reach): ``agents`` (acting now), ``possible_agents``,
    ``config``, ``max_cycles``, ``state()``, ``world_state()``."""

    def __init__(self, venv: BatchedVecEnv, copy: int) -> None:
        self._venv, self.copy = venv, copy
        self.render_mode = None
        self.config = venv.config
        self.max_cycles = venv.config.max_cycles
        self.possible_agents = venv.possible_agents

    @property
    def agents(self) -> list[str]:
        venv, m = self._venv, self._venv.slots_per_copy
        acting = venv._acting[venv._slot_agent[self.copy * m:(self.copy + 1) * m]]
        return [a for a, on in zip(self.possible_agents, acting.tolist(), strict=True) if on]

    def state(self) -> Array:
        """The parallel env's ``state()`` of this copy (16N + 2,)."""
        return self._venv.world.state_vector(self.copy)

    def world_state(self) -> WorldState:
        """The snapshot of this copy's pairs (as the parallel env's ``world_state()``)."""
        world = self._venv.world
        return world.world_state(world.pair_rows(np.array([self.copy])))


@dataclass(frozen=True)
class LastStep:
    """The last step of the copies whose episode ended (sensed before their reset): copies
    (K,), their pairs (KN,) and agents (2KN,) in world numbering, the sensing, rewards (2KN,),
    the state, landed_at (KN,) and the episode lengths (K,)."""

    copies: Array
    pairs: Array
    agents: Array
    sensed: Sensed
    rewards: Array
    state: WorldState
    landed_at: Array
    length: Array


@dataclass(frozen=True)
class StepOutcome:
    """One step of every copy, for the infos: the env's info arrays (world numbering, the ended
    copies' rows from their last step), ``new_contacts`` (B, 4) events by kind, ``ended`` (B,)
    bool, ``last`` (None: no copy ended), ``policy_clipped`` (2P,) the policy's actions clipped,
    ``returns`` and ``collisions`` (B,) the episode sums so far (this step included);
    ``acting`` (2P,) the agents that acted (in ``env.agents`` when the step began) and
    ``terminated`` / ``truncated`` (2P,) the env's flags of the step (meaningful where acting)."""

    arrays: EnvInfoArrays
    new_contacts: Array
    ended: Array
    last: LastStep | None
    policy_clipped: Array
    returns: Array
    collisions: Array
    acting: Array
    terminated: Array
    truncated: Array


INFO_LEVELS: tuple[str, ...] = ("env", "none")
"""The bare batched env's ``infos``: the env's info dict per slot, or empty dicts."""


class BatchedVecEnv(CopySlotsVecEnv):
    """SB3 ``VecEnv`` of B AeroGround copies stepped as one world (module docstring).

    Parameters
    ----------
    config : the scenario of every copy.
    num_envs : B >= 1 copies; SB3's ``num_envs`` is B * 2N slots.
    seed : copy i is reset with ``seed + i`` at the first ``reset()`` (None: a random base).
    landing_window : (low, high) s: each episode's signal time drawn uniformly from it by the
        copy's own generator (reseeded with the copy's seed), as
        :class:`train.training_env.RandomLandingTime`; None: ``config.landing_time``.
    infos : ``"env"``, every slot's info dict is its agent's env info; ``"none"``, empty dicts
        (the copy keys at an episode's end stay), the step's arrays in :attr:`last_outcome`.
    """

    def __init__(self, config: EnvConfig, num_envs: int, seed: int | None = None,
                 landing_window: tuple[float, float] | None = None, infos: str = "env") -> None:
        num_envs = self.check_copies(num_envs)
        if infos not in INFO_LEVELS:
            raise ValueError(f"infos must be one of {INFO_LEVELS}, got {infos!r}")
        self.infos = infos
        self.last_outcome: StepOutcome | None = None
        """The last step's arrays behind the infos (world numbering); None before one."""
        self.reset_arrays: EnvInfoArrays | None = None
        """The env info arrays of the last reset's sensing (world numbering; the rows of the
        copies reset then, :attr:`reset_infos`' source); None before the first reset."""
        if landing_window is not None and not 0.0 <= landing_window[0] <= landing_window[1]:
            raise ValueError(f"landing_window needs 0 <= low <= high, got {landing_window}")
        self.world = World(config, num_envs)
        self.config, self.landing_window = config, landing_window
        self.n_copies = b = self.world.n_copies
        n = config.n_pairs
        self.slots_per_copy = m = 2 * n
        self.possible_agents = agent_names(n)
        probe = AeroGroundEnv(config)  # the env's own spaces
        obs_space = probe.observation_space(self.possible_agents[0])
        act_space = gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32)
        p = self.world.n_total
        c, k = np.arange(b)[:, None], np.arange(m)[None, :]
        self._slot_agent = np.where(k < n, c * n + k, p + c * n + k - n).ravel()
        self._used = np.arange(3)[None, :] < np.where(self.world.is_uav, 3, 2)[:, None]
        self._names = [self.world.agent_name(a) for a in range(2 * p)]
        self._all_agents = np.arange(2 * p)
        self._acting = np.zeros(2 * p, dtype=bool)
        self._return = np.zeros(b)
        self._collisions = np.zeros(b, dtype=np.int64)
        self._rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(b)]
        self._landing_rngs = [np.random.default_rng() for _ in range(b)]
        self._actions: Array | None = None
        self._started = False
        self.render_mode = None
        self.envs = [CopyView(self, c) for c in range(b)]
        super().__init__(b * m, obs_space, act_space)
        self.seed(seed)

    # ---------------------------------------------------------------------------------------------
    # the VecEnv API
    # ---------------------------------------------------------------------------------------------
    def reset(self) -> Array:
        """Reset every copy (seeds and options from ``seed`` / ``set_options``, then cleared).
        -> observations (B * M, D)."""
        m = self.slots_per_copy
        copies = np.arange(self.n_copies)
        for c in copies.tolist():
            seed = self._seeds[c * m]
            if seed is not None:  # else the copy's streams go on (as env.reset())
                self._rngs[c] = seeding.np_random(seed)[0]
                self._landing_rngs[c] = np.random.default_rng(seed)
        times, signals = zip(*(self._episode_options(c, self._options[c * m])
                               for c in copies.tolist()), strict=True)
        self.world.reset(copies, self._rngs, np.array(times), np.array(signals))
        sensed = self.world.sense()
        self._acting[:] = True
        self._return[:], self._collisions[:] = 0.0, 0
        self._after_reset()
        self._reset_seeds()
        self._reset_options()
        self._actions = None
        self._started = True
        self._set_reset_infos(copies, sensed.contacts.counts, sensed.tracking_error)
        return sensed.obs[self._slot_agent]

    def step_async(self, actions: Array) -> None:
        """Check and keep ``actions`` (B * M, 3) for :meth:`step_wait`."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        try:
            acts = np.asarray(actions, dtype=np.float32)
        except (TypeError, ValueError) as err:
            raise ValueError(f"actions must be a numeric array of shape ({self.num_envs}, 3), "
                             f"got {type(actions).__name__}") from err
        if acts.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3): one row per slot "
                             f"(copy * {self.slots_per_copy} + agent), got {acts.shape}")
        world_acts = np.empty_like(acts)
        world_acts[self._slot_agent] = acts
        read = self._acting[:, None] & self._used
        bad = np.flatnonzero((read & ~np.isfinite(world_acts)).any(axis=1))
        if len(bad):
            slot = int(np.flatnonzero(self._slot_agent == bad[0])[0])
            raise ValueError(f"action of slot {slot} ({self._describe(slot)}) is not finite: "
                             f"{acts[slot]}")
        self._actions = np.where(read, world_acts, 0.0)

    def step_wait(self) -> VecEnvStepReturn:
        """Step every copy with the kept actions. -> observations (B * M, D), rewards (B * M,)
        float32, dones (B * M,) bool, infos (B * M); see the module docstring."""
        if self._actions is None:
            raise RuntimeError("step_wait() needs step_async(actions) first")
        acts, self._actions = self._actions, None
        world, p, m = self.world, self.world.n_total, self.slots_per_copy
        acting = self._acting
        policy = array_actions(acts[:p], acts[p:, :2], acting, self._names)
        commands, plan, env_clipped = self._commands(policy)
        moved = world.advance(array_actions(commands[:p], commands[p:, :2], acting, self._names),
                              plan)
        term, trunc = world.done_flags(self.config.stop_when_landed, self.config.max_cycles)
        still = acting & ~(term | trunc)
        ended = ~still.reshape(2, self.n_copies, -1).any(axis=(0, 2))
        ending = np.flatnonzero(ended)
        last = None
        if len(ending):  # the copies' last step: sense it before they are reset
            last = self._last_step(ending, moved.just_docked)
            self._reset_copies(ending)
        sensed = world.sense()
        rewards = world.rewards(sensed, moved.just_docked)
        error, counts, new_contacts = (sensed.tracking_error, sensed.contacts.counts,
                                       sensed.new_contacts)
        fresh = (counts, error.copy())  # the reset copies' first sensing, for reset_infos
        if last is not None:  # the ended copies' rows: their last step, not the new episode
            rewards[last.agents], error[last.agents] = last.rewards, last.sensed.tracking_error
            counts = counts.copy()
            counts[last.agents] = last.sensed.contacts.counts
            new_contacts[ending] = last.sensed.new_contacts
        rewards = np.where(acting, self._shape_rewards(rewards), 0.0)
        slot_rewards = rewards[self._slot_agent].reshape(self.n_copies, -1)
        # summed in slot order, as TeamTelemetry sums a step: accumulate is sequential (a
        # Python loop over the 2N columns took 3.5 ms at N = 1000); the zeros it is added to
        # make a sum of -0.0s +0.0, as the loop from zeros did
        step_return = np.zeros(self.n_copies)
        step_return += np.add.accumulate(slot_rewards, axis=1)[:, -1]
        self._return += step_return
        self._collisions += new_contacts.sum(axis=1)
        landed, landed_at = world.landed.copy(), world.landed_at.copy()
        if last is not None:
            landed[last.pairs], landed_at[last.pairs] = last.state.landed, last.landed_at
        self._after_step(last)
        outcome = StepOutcome(EnvInfoArrays(counts, error, env_clipped, landed, landed_at),
                              new_contacts, ended, last, policy.clipped, self._return.copy(),
                              self._collisions.copy(), acting.copy(), term, trunc)
        self.last_outcome = outcome
        infos = self._slot_infos(outcome, acting, term, trunc)
        self._acting = still
        if len(ending):
            self._acting[last.agents] = True
            self._return[ending], self._collisions[ending] = 0.0, 0
            self._set_reset_infos(ending, *fresh)
        out_obs = sensed.obs[self._slot_agent]
        out_obs[~acting[self._slot_agent] & ~ended.repeat(m)] = 0.0
        return (out_obs, rewards[self._slot_agent].astype(np.float32), ended.repeat(m), infos)

    def close(self) -> None:
        pass

    def get_images(self) -> Sequence[Array | None]:
        raise NotImplementedError("the batched vector env does not render; use "
                                  "AeroGroundVecEnv (vector_env(..., render_mode=...))")

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """False for every slot: the copies are arrays of one world, not wrapped env objects."""
        return [False for _ in self._copies(indices)]

    # ---------------------------------------------------------------------------------------------
    # what a subclass (the shield's face) changes
    # ---------------------------------------------------------------------------------------------
    def _commands(self, policy: ActionBatch) -> tuple[Array, UgvPlan | None, Array]:
        """The normalized commands (2P, 3) to apply for the policy's checked actions, the UGVs'
        step already computed for them (None: the world computes it) and the env's ``clipped``
        flags (2P,). Here: the policy's own."""
        cmd = np.zeros((len(self._acting), 3))
        p = self.world.n_total
        cmd[:p], cmd[p:, :2] = policy.uav, policy.ugv
        return cmd, None, policy.clipped

    def _shape_rewards(self, rewards: Array) -> Array:
        """The rewards (2P,) of the step, changed by a subclass (a penalty); here unchanged."""
        return rewards

    def _after_reset(self) -> None:
        """Called after every copy was reset."""

    def _after_step(self, last: LastStep | None) -> None:
        """Called after the world stepped and the ended copies were reset (``last``)."""

    def _extend_infos(self, infos: list[dict[str, Any]], agents: Array,
                      outcome: StepOutcome | None) -> None:
        """Add keys to the env's info dicts of ``agents`` (K,) (world rows) in place (``outcome``
        None: a reset's)."""

    def _copy_keys(self, outcome: StepOutcome) -> list[dict[str, Any]] | None:
        """Keys every slot of each copy (B,) gets this step (None: none)."""
        return None

    def _builds_infos(self) -> bool:
        """Whether each agent's info dict is built (False: empty dicts; readers take the
        arrays)."""
        return self.infos != "none"

    # ---------------------------------------------------------------------------------------------
    def _episode_options(self, copy: int, options: dict[str, Any] | None) -> tuple[float, bool]:
        """(signal time, signal at once) of copy ``copy``'s next episode."""
        default = self.config.landing_time
        if self.landing_window is not None:
            low, high = self.landing_window
            default = float(self._landing_rngs[copy].uniform(low, high))
        return reset_options(options, default)

    def _reset_copies(self, copies: Array) -> None:
        """Auto-reset of the copies whose episode ended (no seed: their streams go on)."""
        times, signals = zip(*(self._episode_options(c, None) for c in copies.tolist()),
                             strict=True)
        self.world.reset(copies, [self._rngs[c] for c in copies.tolist()], np.array(times),
                         np.array(signals))

    def _last_step(self, ending: Array, just_docked: Array) -> LastStep:
        """The last step of the copies ``ending`` (K,), sensed before they are reset."""
        world = self.world
        pairs = world.pair_rows(ending)
        sensed = world.sense(ending)
        return LastStep(ending, pairs, np.concatenate([pairs, pairs + world.n_total]), sensed,
                        world.rewards(sensed, just_docked[pairs], ending),
                        world.world_state(pairs), world.landed_at[pairs].copy(),
                        world.steps[ending].copy())

    def _agent_infos(self, arrays: EnvInfoArrays, outcome: StepOutcome | None,
                     agents: Array | None = None) -> list[dict]:
        """The info dicts of ``agents`` (K,) (world rows; None: every agent, 2P): the env's,
        extended by :meth:`_extend_infos` (empty dicts when :meth:`_builds_infos` says so)."""
        agents = self._all_agents if agents is None else agents
        if not self._builds_infos():
            return [{} for _ in range(len(agents))]
        infos = env_infos(arrays, agents)
        self._extend_infos(infos, agents, outcome)
        return infos

    def _set_reset_infos(self, copies: Array, counts: Array, error: Array) -> None:
        """``reset_infos`` of the slots of ``copies`` (just reset). counts (2P, 4), error (2P,)
        the world's sensing after the reset."""
        no = np.zeros(len(self._acting), dtype=bool)
        arrays = EnvInfoArrays(counts, error, no, self.world.landed.copy(),
                               self.world.landed_at.copy())
        self.reset_arrays = arrays
        m = self.slots_per_copy
        slots = (copies[:, None] * m + np.arange(m)).ravel()  # only theirs: a few copies a step
        for slot, info in zip(slots.tolist(), self._agent_infos(arrays, None,
                                                                self._slot_agent[slots]),
                              strict=True):
            self.reset_infos[slot] = info

    def _slot_infos(self, outcome: StepOutcome, acting: Array, term: Array,
                    trunc: Array) -> list[dict[str, Any]]:
        """The infos (B * M,) of a step (module docstring)."""
        m = self.slots_per_copy
        infos = self._agent_infos(outcome.arrays, outcome, self._slot_agent)  # in slot order
        copy_keys = self._copy_keys(outcome)
        if copy_keys is not None:
            for c, keys in enumerate(copy_keys):
                for info in infos[c * m:(c + 1) * m]:
                    info.update(keys)
        last = outcome.last
        if last is None:
            return infos
        obs = last.sensed.obs
        n = self.world.n
        for i, c in enumerate(last.copies.tolist()):
            for k in range(m):
                slot, agent = c * m + k, int(self._slot_agent[c * m + k])
                row = i * n + k if k < n else (len(last.copies) + i) * n + k - n
                info = infos[slot]
                if acting[agent] and trunc[agent] and not term[agent]:
                    info["TimeLimit.truncated"] = True
                info["final_info"] = dict(info)
                info["terminal_observation"] = (obs[row].copy() if acting[agent]
                                                else np.zeros_like(obs[row]))
        return infos
