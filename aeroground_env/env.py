"""The AeroGround PettingZoo parallel environment (glue: state, step order, dicts)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from aeroground_env import observations, tasks
from aeroground_env.actions import ActionBatch, agent_names, array_actions, stack_actions
from aeroground_env.collisions import KINDS, Contacts
from aeroground_env.config import EnvConfig
from aeroground_env.dynamics import UgvPlan
from aeroground_env.infos import EnvInfoArrays, env_infos
from aeroground_env.state import WorldState
from aeroground_env.world import NonFiniteStateError, World, reset_options

__all__ = ["AeroGroundEnv", "NonFiniteStateError", "StepTelemetry"]

Array = np.ndarray


@dataclass(frozen=True)
class StepTelemetry:
    """Array view of the last step for loggers and runners (``possible_agents`` order).

    contacts: the bodies in contact (see :class:`~aeroground_env.collisions.Contacts`);
    new_contacts (4,) collision events of this step: pairs per kind that came into contact
    (walls: agents that reached a wall);
    tracking_error (2N,), clipped (2N,) bool, just_docked (N,) bool, wheel_saturated (N,) bool.
    """

    contacts: Contacts
    new_contacts: Array
    tracking_error: Array
    clipped: Array
    just_docked: Array
    wheel_saturated: Array


class AeroGroundEnv(ParallelEnv[str, np.ndarray, np.ndarray]):
    """N UAV-UGV pairs in a walled room ("Barriers on the EDGE", PettingZoo parallel API).

    UGVs (differential-drive unicycles) drive closed task loops; UAVs (rigid-body quadrotors with a
    velocity-tracking low-level controller, or ``uav_model="kinematic"``: p' = u) fly theirs. At
    the landing signal each UAV must return to its own *moving* UGV and land on it while the UGV
    keeps driving. A UAV that touches down docks (rides on its platform) and its agent terminates.

    Agents: ``uav_0 .. uav_{N-1}, ugv_0 .. ugv_{N-1}``; pair i is uav_i and ugv_i.

    Action spaces (normalized velocity commands, clipped to [-1, 1] with ``info["clipped"]``):

    | agent | shape | meaning                                                    | scale      |
    |-------|-------|------------------------------------------------------------|------------|
    | uav_i | (3,)  | commanded velocity (x, y, z), world frame                  | v_max      |
    | ugv_i | (2,)  | velocity of the NID offset point (``eq:NID``), world frame | v_ugv_max  |

    The env maps a UGV command through ``eq:NID_inv`` to (v, omega) and through ``eq:ugv_model``
    to wheel speeds R1, R2 (saturated at ``wheel_speed_max``).

    Observation space: ``Box(-B, B, (31 + 8K,), float32)``, the same layout for both kinds (B is
    twice the room's largest extent plus 10, a bound no position or velocity reaches);
    see :mod:`aeroground_env.observations` for the table. Rewards: see
    :mod:`aeroground_env.rewards`.

    Episode end: a UAV terminates when it docks; with ``stop_when_landed`` the UGVs terminate once
    every UAV has docked; on the step that reaches ``max_cycles`` every agent still active is
    truncated, including one that terminates on that very step (it is then ``terminated`` and
    ``truncated``, as PettingZoo allows), so that clients that end an episode when all agents
    are truncated (RLlib) or read the time limit from the flags (TorchRL) see it end.

    ``reset(options=...)`` keys: ``"landing_time"`` (float, this episode's signal time) and
    ``"landing_signal"`` (bool, start with the signal given). Other keys are ignored, as in
    Gymnasium (PettingZoo's API tests pass arbitrary options).

    Infos, per agent: ``collisions`` (dict kind -> bodies overlapped this step, kinds AA, AG, GG,
    wall), ``cost`` (number of those overlaps, > 0 in collision), ``clipped`` (bool),
    ``tracking_error`` (m), ``landed`` (bool) and ``landing_time`` (s, or None): plain dicts
    (:mod:`aeroground_env.infos`). :meth:`agent_infos` gives them for finished agents too.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "aeroground_v0",
        "render_modes": ["human", "rgb_array"],
        "is_parallelizable": True,
        "render_fps": 20,
    }

    def __init__(
        self, config: EnvConfig | None = None, render_mode: str | None = None, **overrides: Any
    ) -> None:
        config = config if config is not None else EnvConfig()
        if overrides:
            valid = {f.name for f in dataclasses.fields(EnvConfig)}
            unknown = sorted(set(overrides) - valid)
            if unknown:
                raise TypeError(f"unknown EnvConfig field(s) {unknown}; valid: {sorted(valid)}")
            config = dataclasses.replace(config, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.config = config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / config.dt)}
        n = config.n_pairs
        self.possible_agents = agent_names(n)
        self.agents: list[str] = []
        self.agent_index = {name: i for i, name in enumerate(self.possible_agents)}
        self.max_cycles = config.max_cycles
        dim = observations.observation_dim(config.n_neighbors)
        bound = observations.observation_bound(config)
        obs_space = gymnasium.spaces.Box(-bound, bound, (dim,), np.float32)
        uav_space = gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32)
        ugv_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._observation_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self._action_spaces = {
            name: uav_space if i < n else ugv_space for i, name in enumerate(self.possible_agents)
        }
        self.state_space = gymnasium.spaces.Box(-np.inf, np.inf, (16 * n + 2,), np.float64)
        self._world = World(config)
        self.is_uav = self._world.is_uav
        self.partner = self._world.partner
        self.last_step: StepTelemetry | None = None
        self._acting = np.zeros(2 * n, dtype=bool)
        self._all_rows = np.arange(2 * config.n_pairs)
        self._info_arrays: EnvInfoArrays | None = None
        """What builds the last reset's or step's infos (wrappers extend it)."""
        self.np_random, self.np_random_seed = seeding.np_random()
        self._renderer: Any = None

    # ---------------------------------------------------------------------------------------------
    # PettingZoo API
    # ---------------------------------------------------------------------------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, dict[str, Any]]]:
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        landing_time, signal = reset_options(options, self.config.landing_time)
        world = self._world
        world.reset(np.zeros(1, dtype=np.intp), [self.np_random], np.array([landing_time]),
                    np.array([signal]))
        self.agents = self.possible_agents[:]
        self._acting = np.ones(len(self.possible_agents), dtype=bool)  # rows of self.agents
        sensed = world.sense()
        n = self.config.n_pairs
        zeros2n = np.zeros(2 * n, dtype=bool)
        self.last_step = StepTelemetry(sensed.contacts, np.zeros(len(KINDS), dtype=np.int64),
                                       sensed.tracking_error, zeros2n, zeros2n[:n], zeros2n[:n])
        infos = self._infos(self.agents, self.last_step)
        obs = sensed.obs
        return {a: obs[self.agent_index[a]] for a in self.agents}, infos

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, Array], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]
    ]:
        self._check_running()
        return self._advance(stack_actions(actions, self.agents, self.agent_index,
                                           self.config.n_pairs, self.agent_rows))

    def step_arrays(
        self, uav: Array, ugv: Array, plan: UgvPlan | None = None
    ) -> tuple[
        dict[str, Array], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]
    ]:
        """``step`` with the actions as arrays in ``possible_agents`` order: uav (N, 3), ugv
        (N, 2) normalized commands (rows of finished agents are ignored). For wrappers that
        already hold their actions as arrays; the same checks (finite, clipped and flagged).
        ``plan``: the UGVs' step a wrapper already computed for these commands (a shield's
        forecast), used if it is exactly this step's (else the env computes its own)."""
        self._check_running()
        return self._advance(array_actions(uav, ugv, self._acting.copy(), self.possible_agents),
                             plan)

    @property
    def agent_rows(self) -> Array:
        """The rows (len(agents),) of ``agents`` in ``possible_agents`` (``agent_index``'s
        values), ascending. Read-only."""
        rows = self._all_rows if self._acting.all() else np.flatnonzero(self._acting)
        rows.setflags(write=False)
        return rows

    def _check_running(self) -> None:
        if self._world.tasks is None:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode is over (no active agents): call reset()")

    def _advance(
        self, batch: ActionBatch, plan: UgvPlan | None = None
    ) -> tuple[
        dict[str, Array], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]
    ]:
        """Physics, bookkeeping and the five dicts of one step."""
        world = self._world
        moved = world.advance(batch, plan)
        sensed = world.sense()
        rewards = world.rewards(sensed, moved.just_docked)
        self.last_step = StepTelemetry(sensed.contacts, sensed.new_contacts[0],
                                       sensed.tracking_error, batch.clipped, moved.just_docked,
                                       moved.wheel_saturated)
        acting = self.agents
        done, cut = world.done_flags(self.config.stop_when_landed, self.max_cycles)
        # truncated also when it terminates on that step (RLlib, TorchRL)
        obs, done_l, cut_l, rew = sensed.obs, done.tolist(), cut.tolist(), rewards.tolist()
        if acting == self.possible_agents:  # everyone acts: rows in agent order
            terminated = dict(zip(acting, done_l, strict=True))
            truncated = dict(zip(acting, cut_l, strict=True))
            obs_d = dict(zip(acting, obs, strict=True))
            rew_d = dict(zip(acting, rew, strict=True))
        else:
            rows = [self.agent_index[a] for a in acting]
            terminated = {a: done_l[i] for a, i in zip(acting, rows, strict=True)}
            truncated = {a: cut_l[i] for a, i in zip(acting, rows, strict=True)}
            obs_d = {a: obs[i] for a, i in zip(acting, rows, strict=True)}
            rew_d = {a: rew[i] for a, i in zip(acting, rows, strict=True)}
        finished = done | cut
        if finished[self._acting].any():
            self.agents = [a for a in acting if not (terminated[a] or truncated[a])]
        else:  # nobody finished (most steps)
            self.agents = list(acting)
        self._acting &= ~finished
        infos = self._infos(acting, self.last_step)
        if self.render_mode == "human":
            self.render()
        return obs_d, rew_d, terminated, truncated, infos

    def state(self) -> Array:
        """Global state (16N + 2,): UAV pos, vel, att; UGV pose, centre velocity, omega; landed;
        landing signal; t / (max_cycles dt)."""
        self._require_reset("state()")
        return self._world.state_vector(0)

    def world_state(self) -> WorldState:
        """Read-only snapshot of the ground truth (see :class:`WorldState`); the same object
        until the world changes."""
        self._require_reset("world_state()")
        return self._world.world_state()

    def trigger_landing(self) -> None:
        """Give the landing signal now (it takes effect in the next observation)."""
        self._require_reset("trigger_landing()")
        self._world.trigger_landing(np.zeros(1, dtype=np.intp))

    @property
    def signal_time(self) -> float:
        """When the landing signal was given this episode, s (NaN: not yet)."""
        return float(self._world.signal_at[0])

    @property
    def landing_times(self) -> Array:
        """(N,) time each UAV docked, NaN while airborne."""
        return self._world.landed_at.copy()

    @property
    def tasks(self) -> tasks.Tasks:
        if self._world.tasks is None:
            raise RuntimeError("call reset() first")
        return self._world.tasks

    @property
    def world(self) -> World:
        """The simulated world (one copy) this env steps."""
        return self._world

    def render(self) -> Array | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; returning None")
            return None
        frame = self.render_frame()
        return frame if self.render_mode == "rgb_array" else None

    def render_frame(self, highlight: Array | None = None, title: str | None = None) -> Array:
        """Draw the scene (top and side views) whatever the render_mode. -> (H, W, 3) uint8.

        ``highlight`` (2N,) bool marks agents (e.g. those a shield is correcting)."""
        self._require_reset("rendering")
        from aeroground_env.render import SceneRenderer

        if self._renderer is None:
            self._renderer = SceneRenderer(self.config, interactive=self.render_mode == "human")
        return self._renderer.draw(self.world_state(), self.tasks, highlight=highlight,
                                   title=title)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def setpoints(self) -> tuple[Array, Array]:
        """Current setpoint of every agent's controlled point (2N, 3) and its velocity (2N, 3).

        UAV: its task loop, or after the landing signal its landing point gamma above its moving
        platform (velocity: the platform's). UGV: its task loop for the offset point."""
        self._require_reset("setpoints()")
        return self._world.setpoints()

    def _require_reset(self, what: str) -> None:
        if self._world.tasks is None:
            raise RuntimeError(f"call reset() before {what}")

    @property
    def info_arrays(self) -> EnvInfoArrays | None:
        """The arrays the last step's (or reset's) infos were built from, for readers of many
        agents (None before the first reset)."""
        return self._info_arrays

    def agent_infos(self, names: Sequence[str]) -> dict[str, dict[str, Any]]:
        """The last step's (or the reset's) info dicts of ``names``, any possible agents: those
        of the acting agents are the ones the step returned (new dicts, equal); a finished
        agent's describes it at this step (a docked UAV: landed, no contact). For vector envs
        that give every slot the same keys."""
        self._require_reset("agent_infos()")
        assert self._info_arrays is not None
        rows = self._all_rows if names == self.possible_agents else [self.agent_index[a]
                                                                     for a in names]
        return dict(zip(names, env_infos(self._info_arrays, rows), strict=True))

    def _infos(self, names: list[str], telemetry: StepTelemetry) -> dict[str, dict[str, Any]]:
        """The step's infos of ``names`` (:mod:`aeroground_env.infos`), built now."""
        self._info_arrays = EnvInfoArrays(telemetry.contacts.counts, telemetry.tracking_error,
                                          telemetry.clipped, self._world.landed.copy(),
                                          self._world.landed_at.copy())
        return self.agent_infos(names)
