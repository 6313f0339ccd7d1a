"""The batched vector env: B env copies as one :class:`~aeroground_env.world.World`, shielded
in one Watcher call and one QP call per agent kind across all copies.

:func:`aeroground_env.vector_env` builds it (the per-copy :class:`~aeroground_env.vector.
AeroGroundVecEnv` stays for what it does not cover: a lossy link, a render mode, a custom env per
copy). Slots, actions, dones, auto-reset, ``terminal_observation``, ``final_info`` and
``TimeLimit.truncated`` follow :mod:`aeroground_env.vector` exactly: slot ``c * M + k`` is agent
``possible_agents[k]`` of copy c (M = 2N), a docked UAV keeps its slot (zeros, reward 0, info
``{}``) until its copy's episode ends, and then every slot of the copy is done and the copy is
reset at once.

The same model as the PettingZoo env, not a second one: the physics, sensing and rewards are the
World's (the env is a World of one copy) and the filter is the shield's own
(:class:`shields.filter.ShieldFilter` on the Watcher's rows); rows never join two copies (see
:mod:`aeroground_env.world`). With the same seeds and actions every copy reproduces
``CBFShield(parallel_env(...))`` step for step (tests/aeroground_env/test_batched.py).

Infos
-----
An acting slot's info is a :class:`~aeroground_env.infos.LazyInfo`: the env's and the shield's
keys of that agent (those of ``CBFShield``'s infos), built for the whole step on the first read
of one of them. The keys SB3 reads (``terminal_observation``, ``TimeLimit.truncated``,
``episode``) and the training records below cost nothing until read. The info of the first
acting slot of every copy holds ``"team"``, the copy's step counts (:data:`TEAM_KEY`), and on
the copy's last step ``"team_episode"`` (:data:`TEAM_EPISODE_KEY`);
:class:`train.ppo_stats.TrainingStats` reads both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from aeroground_env.actions import agent_names, array_actions
from aeroground_env.config import EnvConfig
from aeroground_env.env import (
    ENV_INFO_KEYS,
    TEAM_EPISODE_KEY,
    TEAM_KEY,
    AeroGroundEnv,
    env_infos,
)
from aeroground_env.infos import StepInfos, lazy_info, lazy_infos
from aeroground_env.rewards import intervention_penalty
from aeroground_env.slots import CopySlotsVecEnv
from aeroground_env.state import WorldState
from aeroground_env.world import Sensed, World, reset_options
from shields import telemetry
from shields.config import ShieldConfig
from shields.constraints import ConstraintSet
from shields.filter import ShieldFilter
from shields.qp import Status
from shields.telemetry import INTERVENED_TOL, FilterResult
from shields.watcher import Watcher

__all__ = ["TEAM_EPISODE_KEY", "TEAM_KEY", "BatchedVecEnv", "CopyView"]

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
class _LastStep:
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


class BatchedVecEnv(CopySlotsVecEnv):
    """SB3 ``VecEnv`` of B AeroGround copies stepped as one world (module docstring).

    Parameters
    ----------
    config : the scenario of every copy.
    num_envs : B >= 1 copies; SB3's ``num_envs`` is B * 2N slots.
    shield : the filter of every agent (None: the plain env); its link must be ideal.
    seed : copy i is reset with ``seed + i`` at the first ``reset()`` (None: a random base).
    landing_window : (low, high) s: each episode's signal time drawn uniformly from it by the
        copy's own generator (reseeded with the copy's seed), as
        :class:`train.training_env.RandomLandingTime`; None: ``config.landing_time``.
    team : add the training records :data:`TEAM_KEY` and :data:`TEAM_EPISODE_KEY` to the
        infos (``aeroground train`` does); without them every info is the parallel env's.
    """

    def __init__(self, config: EnvConfig, num_envs: int, shield: ShieldConfig | None = None,
                 seed: int | None = None, landing_window: tuple[float, float] | None = None,
                 team: bool = False) -> None:
        num_envs = self.check_copies(num_envs)
        if shield is not None and not shield.link.ideal:
            raise ValueError("the batched vector env needs an ideal link (ShieldConfig.link); "
                             "use AeroGroundVecEnv for a lossy one")
        if landing_window is not None and not 0.0 <= landing_window[0] <= landing_window[1]:
            raise ValueError(f"landing_window needs 0 <= low <= high, got {landing_window}")
        self.world = World(config, num_envs)
        self.config, self.shield_config = config, shield
        self.landing_window, self.team = landing_window, team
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
        self._slot_agent_list: list[int] = self._slot_agent.tolist()
        self._used = np.arange(3)[None, :] < np.where(self.world.is_uav, 3, 2)[:, None]
        self._names = [self.world.agent_name(a) for a in range(2 * p)]
        self.watcher = None if shield is None else Watcher(config, shield)
        self.filter = None if shield is None else ShieldFilter(config, shield, self.watcher)
        self._acting = np.zeros(2 * p, dtype=bool)
        self._selection: ConstraintSet | None = None
        self._rows_cache = telemetry.AgentRowsCache(2 * p)
        self._return = np.zeros(b)
        self._collisions = np.zeros(b, dtype=np.int64)
        self._rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(b)]
        self._landing_rngs = [np.random.default_rng() for _ in range(b)]
        self._actions: Array | None = None
        self._started = False
        self.last_filter: FilterResult | None = None
        self.render_mode = None
        self.envs = [CopyView(self, c) for c in range(b)]
        self._info_keys = frozenset({*ENV_INFO_KEYS, *(() if shield is None else ("shield",))})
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
        self._reselect()
        self.last_filter = None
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
        applied, filt, used = self._filter(policy.uav, policy.ugv)
        moved = world.advance(array_actions(applied[:p], applied[p:, :2], acting, self._names),
                              None if filt is None else filt.plan)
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
        if filt is not None and self.shield_config.intervention_penalty > 0:
            rewards -= intervention_penalty(self.shield_config.intervention_penalty,
                                            filt.intervention)
        rewards = np.where(acting, rewards, 0.0)
        slot_rewards = rewards[self._slot_agent].reshape(self.n_copies, -1)
        step_return = np.zeros(self.n_copies)
        for k in range(slot_rewards.shape[1]):  # in slot order, as TeamTelemetry sums a step
            step_return += slot_rewards[:, k]
        self._return += step_return
        self._collisions += new_contacts.sum(axis=1)
        landed, landed_at = world.landed.copy(), world.landed_at.copy()
        if last is not None:
            landed[last.pairs], landed_at[last.pairs] = last.state.landed, last.landed_at
        self._reselect()
        after = self._selection
        step = StepInfos(lambda: self._agent_infos(counts, error, policy.clipped, landed,
                                                    landed_at, filt, used, after, last),
                          self._info_keys)
        infos = self._slot_infos(step, acting, term, trunc, ended, last, new_contacts, filt,
                                 used, landed)
        self._acting = still
        if len(ending):
            self._acting[last.agents] = True
            self._return[ending], self._collisions[ending] = 0.0, 0
            self._set_reset_infos(ending, *fresh)
        self.last_filter = filt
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

    def _reselect(self) -> None:
        if self.watcher is not None:
            self._selection = self.watcher.select(self.world.world_state())

    def _filter(self, uav: Array, ugv: Array) -> tuple[Array, FilterResult | None,
                                                       ConstraintSet | None]:
        """The normalized commands to apply (2P, 3) (float32 with the shield, as
        ``CBFShield`` hands them to the env), the filter's result and the rows it used (None
        without a shield). uav (P, 3), ugv (P, 2) the policy's clipped actions."""
        if self.filter is None:
            cmd = np.zeros((len(self._acting), 3))
            p = self.world.n_total
            cmd[:p], cmd[p:, :2] = uav, ugv
            return cmd, None, None
        assert self._selection is not None and self.shield_config is not None
        state = self.world.world_state()
        u_nominal = self.filter.nominal(uav, ugv)
        age = np.zeros(len(self._acting), dtype=int)
        result, used = self.filter.filter(state, u_nominal, self._selection, age)
        applied = result.u_safe if self.shield_config.enabled else result.u_nominal
        return self.filter.normalized(applied), result, used

    def _last_step(self, ending: Array, just_docked: Array) -> _LastStep:
        """The last step of the copies ``ending`` (K,), sensed before they are reset."""
        world = self.world
        pairs = world.pair_rows(ending)
        sensed = world.sense(ending)
        return _LastStep(ending, pairs, np.concatenate([pairs, pairs + world.n_total]), sensed,
                         world.rewards(sensed, just_docked[pairs], ending),
                         world.world_state(pairs), world.landed_at[pairs].copy(),
                         world.steps[ending].copy())

    def _set_reset_infos(self, copies: Array, counts: Array, error: Array) -> None:
        """``reset_infos`` of the slots of ``copies`` (just reset): the env's and the shield's
        reset infos (no filter yet: idle), built on first read. counts (2P, 4), error (2P,)
        the world's sensing after the reset."""
        p = self.world.n_total
        no = np.zeros(2 * p, dtype=bool)
        landed, landed_at = self.world.landed.copy(), self.world.landed_at.copy()
        after = self._selection
        idle = None if after is None else FilterResult.idle(2 * p)
        step = StepInfos(lambda: self._agent_infos(counts, error, no, landed, landed_at, idle,
                                                    after, after, None), self._info_keys)
        m, agents = self.slots_per_copy, self._slot_agent_list
        for c in copies.tolist():
            self.reset_infos[c * m:(c + 1) * m] = lazy_infos(step, agents[c * m:(c + 1) * m])

    def _agent_infos(self, counts: Array, error: Array, policy_clipped: Array, landed: Array,
                     landed_at: Array, filt: FilterResult | None, used: ConstraintSet | None,
                     after: ConstraintSet | None, last: _LastStep | None) -> list[dict]:
        """The env's (and the shield's) info dict of every agent (2P,) of a step, as
        ``CBFShield``/the env build them; the ended copies' barrier values come from the
        Watcher's rows at their last state."""
        n = self.world.n_total
        names = range(2 * n)
        infos = env_infos(names, range(2 * n), n, counts, error,
                          policy_clipped if filt is None else np.zeros(2 * n, dtype=bool),
                          landed, landed_at)
        if filt is None or used is None or after is None or self.watcher is None:
            return infos
        rows_after = self._rows_cache(after)
        if last is not None:
            local = telemetry.agent_rows(self.watcher.select(last.state), len(last.agents))
            rows_after = telemetry.replace_agents(rows_after, last.agents, local)
        layer = telemetry.ShieldInfos(n, filt, used, after, policy_clipped,
                                      rows=lambda: (self._rows_cache(used), rows_after))
        for agent, info in infos.items():
            layer.extend(agent, info)
        return infos

    def _team_records(self, new_contacts: Array, filt: FilterResult | None,
                      used: ConstraintSet | None) -> list[dict[str, Any]]:
        """Every copy's :data:`TEAM_KEY` record of this step."""
        b, copy_of = self.n_copies, self.world.copy_of_agent
        zeros = np.zeros(b)
        agents = inter_n = inter = rows = relaxed = fallback = zeros
        if filt is not None and used is not None:
            f = filt.filtered
            agents = np.bincount(copy_of[f], minlength=b)
            big = f & (filt.intervention > INTERVENED_TOL)
            inter_n = np.bincount(copy_of[big], minlength=b)
            inter = np.bincount(copy_of[f], weights=filt.intervention[f], minlength=b)
            rows = (np.bincount(copy_of[used.uav.agents], weights=used.uav.n_active,
                                minlength=b)
                    + np.bincount(copy_of[used.ugv.agents], weights=used.ugv.n_active,
                                  minlength=b))
            relaxed = np.bincount(copy_of[f & (filt.status == Status.RELAXED)], minlength=b)
            fallback = np.bincount(copy_of[f & (filt.status == Status.FALLBACK)], minlength=b)
        return [{"collisions": new_contacts[c], "agents": int(agents[c]),
                 "intervened": int(inter_n[c]), "intervention": float(inter[c]),
                 "rows": float(rows[c]), "relaxed": int(relaxed[c]),
                 "fallback": int(fallback[c])} for c in range(b)]

    def _slot_infos(self, step: StepInfos, acting: Array, term: Array, trunc: Array,
                    ended: Array, last: _LastStep | None, new_contacts: Array,
                    filt: FilterResult | None, used: ConstraintSet | None,
                    landed: Array) -> list[Any]:
        """The infos (B * M,) of a step (module docstring)."""
        m, n = self.slots_per_copy, self.world.n
        slot_acting = acting[self._slot_agent].reshape(self.n_copies, m)
        first = slot_acting.argmax(axis=1)  # every copy has an acting agent before its step
        if slot_acting.all():
            infos = lazy_infos(step, self._slot_agent_list)
        else:
            infos = [{} for _ in range(self.num_envs)]  # one dict per slot (callers may write)
            for slot in np.flatnonzero(slot_acting.ravel()).tolist():
                infos[slot] = lazy_info(step, self._slot_agent_list[slot])
        team: list[dict[str, Any]] = []
        if self.team:
            team = self._team_records(new_contacts, filt, used)
            for c, k in enumerate(first.tolist()):
                dict.__setitem__(infos[c * m + k], TEAM_KEY, team[c])
        if last is None:
            return infos
        obs = last.sensed.obs
        for i, c in enumerate(last.copies.tolist()):
            episode = {"return": float(self._return[c]), "length": int(last.length[i]),
                       "landed": int(landed[c * n:(c + 1) * n].sum()), "n_pairs": n,
                       "collisions": int(self._collisions[c])}
            for k in range(m):
                slot, agent = c * m + k, int(self._slot_agent[c * m + k])
                row = i * n + k if k < n else (len(last.copies) + i) * n + k - n
                extra: dict[str, Any] = {}
                if self.team and k == first[c]:
                    extra = {TEAM_KEY: team[c], TEAM_EPISODE_KEY: episode}
                if acting[agent] and trunc[agent] and not term[agent]:
                    extra["TimeLimit.truncated"] = True
                info: Any = lazy_info(step, agent, dict(extra)) if acting[agent] else extra
                extra["final_info"] = info if acting[agent] else dict(extra)
                extra["terminal_observation"] = (obs[row].copy() if acting[agent]
                                                 else np.zeros_like(obs[row]))
                infos[slot] = lazy_info(step, agent, extra) if acting[agent] else extra
        return infos
