"""The AeroGround PettingZoo parallel environment (glue: state, step order, dicts)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from numbers import Real
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from scipy.spatial import cKDTree

from aeroground_env import dynamics, observations, tasks
from aeroground_env.actions import ActionBatch, agent_names, stack_actions
from aeroground_env.collisions import KINDS, Contacts, detect_contacts
from aeroground_env.config import EnvConfig
from aeroground_env.rewards import compute_rewards
from aeroground_env.state import WorldState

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


class NonFiniteStateError(FloatingPointError):
    """The simulated state became NaN or infinite (the message names the agents and the step)."""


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
    ``tracking_error`` (m), ``landed`` (bool) and ``landing_time`` (s, or None).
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
        self.is_uav = np.arange(2 * n) < n
        self.partner = np.concatenate([np.arange(n) + n, np.arange(n)])
        self.last_step: StepTelemetry | None = None
        self.np_random, self.np_random_seed = seeding.np_random()
        self._tasks: tasks.Tasks | None = None
        self._snapshot: WorldState | None = None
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
        options = options or {}
        cfg, n = self.config, self.config.n_pairs
        landing_time = options.get("landing_time", cfg.landing_time)
        signal = options.get("landing_signal", False)
        if (isinstance(landing_time, (bool, np.bool_)) or not isinstance(landing_time, Real)
                or not np.isfinite(landing_time) or landing_time < 0):
            raise ValueError(f"options['landing_time'] must be a number >= 0, got "
                             f"{landing_time!r}")
        if not isinstance(signal, (bool, np.bool_)):
            raise ValueError(f"options['landing_signal'] must be True or False, got {signal!r}")
        self._landing_time = float(landing_time)
        self._tasks = tasks.make_tasks(cfg, self.np_random)
        self._snapshot = None
        ugv_pos, ugv_vel = tasks.ugv_setpoint(self._tasks, 0.0)
        heading = np.arctan2(ugv_vel[:, 1], ugv_vel[:, 0])
        centre = ugv_pos - cfg.offset * np.column_stack([np.cos(heading), np.sin(heading)])
        self._ugv_pose = np.column_stack([centre, heading])
        self._ugv_v = np.zeros(n)
        self._ugv_omega = np.zeros(n)
        uav_pos, _ = tasks.uav_setpoint(self._tasks, 0.0)
        self._quad = dynamics.QuadState.hover(uav_pos)
        self._landed = np.zeros(n, dtype=bool)
        self._dock_offset = np.zeros((n, 3))
        self._landed_at = np.full(n, np.nan)
        self._t = 0.0
        self._steps = 0
        self._landing_signal = bool(signal) or self._landing_time <= 0
        self._signal_at = 0.0 if self._landing_signal else float("nan")
        self._contact_keys = np.zeros(0, dtype=np.int64)
        self.agents = self.possible_agents[:]
        points, tree = self._body_tree()
        contacts = detect_contacts(tree, points, self._landed, cfg)
        self._contact_keys = self._pair_keys(contacts)
        self._at_wall = contacts.counts[:, 3] > 0
        obs, error = self._observe(points, tree)
        zeros2n = np.zeros(2 * n, dtype=bool)
        self.last_step = StepTelemetry(contacts, np.zeros(len(KINDS), dtype=np.int64), error,
                                       zeros2n, zeros2n[:n], zeros2n[:n])
        infos = self._infos(self.agents, self.last_step)
        return {a: obs[self.agent_index[a]] for a in self.agents}, infos

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, Array], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]
    ]:
        self._check_running()
        return self._advance(stack_actions(actions, self.agents, self.agent_index,
                                           self.config.n_pairs))

    def step_arrays(
        self, uav: Array, ugv: Array
    ) -> tuple[
        dict[str, Array], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]
    ]:
        """``step`` with the actions as arrays in ``possible_agents`` order: uav (N, 3), ugv
        (N, 2) normalized commands (rows of finished agents are ignored). For wrappers that
        already hold their actions as arrays; the same checks (finite, clipped and flagged)."""
        self._check_running()
        n = self.config.n_pairs
        uav, ugv = np.asarray(uav, dtype=float), np.asarray(ugv, dtype=float)
        if uav.shape != (n, 3) or ugv.shape != (n, 2):
            raise ValueError(f"step_arrays needs uav ({n}, 3) and ugv ({n}, 2), got "
                             f"{uav.shape} and {ugv.shape}")
        given = np.zeros(2 * n, dtype=bool)
        given[[self.agent_index[a] for a in self.agents]] = True
        raw = np.zeros((2 * n, 3))
        raw[:n], raw[n:, :2] = uav, ugv
        raw[~given] = 0.0
        bad = ~np.isfinite(raw).all(axis=1)
        if bad.any():
            name = self.possible_agents[int(np.argmax(bad))]
            raise ValueError(f"action of {name!r} is not finite: {raw[bad][0]}")
        clipped = np.any(np.abs(raw) > 1.0, axis=1)
        raw = np.clip(raw, -1.0, 1.0)
        return self._advance(ActionBatch(raw[:n], raw[n:, :2], given, clipped))

    def _check_running(self) -> None:
        if self._tasks is None:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode is over (no active agents): call reset()")

    def _advance(
        self, batch: ActionBatch
    ) -> tuple[
        dict[str, Array], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]
    ]:
        """Physics, bookkeeping and the five dicts of one step."""
        cfg, n = self.config, self.config.n_pairs
        self._snapshot = None  # the world changes from here on
        ugv = self._move_ugvs(batch)
        self._move_uavs(batch)
        self._t = (self._steps + 1) * cfg.dt
        self._steps += 1
        if not self._landing_signal and self._t >= self._landing_time - 1e-9:
            self._landing_signal = True
            self._signal_at = self._t
        just_docked = self._touchdown()
        self._ride_docked()
        self._check_finite()

        points, tree = self._body_tree()
        contacts = detect_contacts(tree, points, self._landed, cfg)
        keys = self._pair_keys(contacts)
        onset = ~np.isin(keys, self._contact_keys)
        new = np.bincount(contacts.pair_kind[onset], minlength=len(KINDS)).astype(np.int64)
        at_wall = contacts.counts[:, 3] > 0
        new[3] = int(np.count_nonzero(at_wall & ~self._at_wall))  # agents reaching a wall
        self._contact_keys, self._at_wall = keys, at_wall
        obs, error = self._observe(points, tree)
        docked_rows = np.concatenate([just_docked, np.zeros(n, dtype=bool)])
        rewards = compute_rewards(
            cfg.reward, error, self.is_uav, self._landing_signal, docked_rows,
            contacts.counts.sum(axis=1),
        )
        self.last_step = StepTelemetry(contacts, new, error, batch.clipped, just_docked,
                                       ugv.saturated)

        acting = self.agents
        all_landed = bool(self._landed.all())
        truncate = self._steps >= self.max_cycles
        terminated, truncated = {}, {}
        for name in acting:
            i = self.agent_index[name]
            done = bool(self._landed[i]) if i < n else (cfg.stop_when_landed and all_landed)
            terminated[name] = done
            truncated[name] = truncate  # also when it terminates on that step (RLlib, TorchRL)
        self.agents = [a for a in acting if not (terminated[a] or truncated[a])]
        obs_d = {a: obs[self.agent_index[a]] for a in acting}
        rew_d = {a: float(rewards[self.agent_index[a]]) for a in acting}
        infos = self._infos(acting, self.last_step)
        if self.render_mode == "human":
            self.render()
        return obs_d, rew_d, terminated, truncated, infos

    def state(self) -> Array:
        """Global state (16N + 2,): UAV pos, vel, att; UGV pose, centre velocity, omega; landed;
        landing signal; t / (max_cycles dt)."""
        if self._tasks is None:
            raise RuntimeError("call reset() before state()")
        q = self._quad
        parts = [q.pos, q.vel, q.att, self._ugv_pose, self._centre_velocity(),
                 self._ugv_omega[:, None], self._landed[:, None].astype(float)]
        flat = np.concatenate([p.ravel() for p in parts])
        return np.concatenate([flat, [float(self._landing_signal), self._progress()]])

    def world_state(self) -> WorldState:
        """Read-only snapshot of the ground truth (see :class:`WorldState`); the same object
        until the world changes."""
        if self._tasks is None:
            raise RuntimeError("call reset() before world_state()")
        if self._snapshot is None:
            self._snapshot = self._take_snapshot()
        return self._snapshot

    def _take_snapshot(self) -> WorldState:
        cfg = self.config
        c, s = np.cos(self._ugv_pose[:, 2]), np.sin(self._ugv_pose[:, 2])
        centre_vel = self._centre_velocity()
        offset_vel = centre_vel + cfg.offset * self._ugv_omega[:, None] * np.column_stack([-s, c])
        return WorldState(
            uav_pos=self._quad.pos, uav_vel=self._quad.vel, uav_att=self._quad.att,
            ugv_pose=self._ugv_pose, ugv_vel=centre_vel, ugv_omega=self._ugv_omega,
            ugv_offset_pos=dynamics.offset_point(self._ugv_pose, cfg.offset),
            ugv_offset_vel=offset_vel, landed=self._landed,
            landing_signal=self._landing_signal, t=self._t, step=self._steps,
            platform_height=cfg.platform_height,
        )

    def trigger_landing(self) -> None:
        """Give the landing signal now (it takes effect in the next observation)."""
        if self._tasks is None:
            raise RuntimeError("call reset() before trigger_landing()")
        if not self._landing_signal:
            self._landing_signal = True
            self._signal_at = self._t
            self._snapshot = None

    @property
    def signal_time(self) -> float:
        """When the landing signal was given this episode, s (NaN: not yet)."""
        return self._signal_at

    @property
    def landing_times(self) -> Array:
        """(N,) time each UAV docked, NaN while airborne."""
        return self._landed_at.copy()

    @property
    def tasks(self) -> tasks.Tasks:
        if self._tasks is None:
            raise RuntimeError("call reset() first")
        return self._tasks

    def render(self) -> Array | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; returning None")
            return None
        frame = self.render_frame()
        return frame if self.render_mode == "rgb_array" else None

    def render_frame(self, highlight: Array | None = None, title: str | None = None) -> Array:
        """Draw the scene (top and side views) whatever the render_mode. -> (H, W, 3) uint8.

        ``highlight`` (2N,) bool marks agents (e.g. those a shield is correcting)."""
        if self._tasks is None:
            raise RuntimeError("call reset() before rendering")
        from aeroground_env.render import SceneRenderer

        if self._renderer is None:
            self._renderer = SceneRenderer(self.config, interactive=self.render_mode == "human")
        return self._renderer.draw(self.world_state(), self._tasks, highlight=highlight,
                                   title=title)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---------------------------------------------------------------------------------------------
    # physics
    # ---------------------------------------------------------------------------------------------
    def _move_ugvs(self, batch: ActionBatch) -> dynamics.UgvStep:
        cfg = self.config
        result = dynamics.step_ugv(
            self._ugv_pose, batch.ugv * cfg.v_ugv_max, offset=cfg.offset,
            half_track=cfg.half_track, wheel_speed_max=cfg.wheel_speed_max,
            omega_max=cfg.omega_max, dt=cfg.dt, n_substeps=cfg.ugv_substeps,
        )
        self._ugv_pose, self._ugv_v, self._ugv_omega = result.pose, result.v, result.omega
        return result

    def _move_uavs(self, batch: ActionBatch) -> None:
        cfg = self.config
        flying = ~self._landed
        if not flying.any():
            return
        u = batch.uav[flying] * cfg.v_max
        q = self._quad
        if cfg.uav_model == "kinematic":
            moved = dynamics.QuadState(dynamics.step_kinematic(q.pos[flying], u, cfg.dt), u,
                                       q.att[flying], q.att_rate[flying])
        else:
            sub = dynamics.QuadState(q.pos[flying], q.vel[flying], q.att[flying],
                                     q.att_rate[flying])
            moved = dynamics.step_quadrotor(sub, u, cfg.quad, cfg.dt)
        for name in ("pos", "vel", "att", "att_rate"):
            getattr(q, name)[flying] = getattr(moved, name)

    def _check_finite(self) -> None:
        """Raise at once if the physics produced a non-finite state (naming the agent and the
        step), instead of letting NaN reach the observations, the k-d trees or a policy."""
        q = self._quad
        uav = np.isfinite(np.hstack([q.pos, q.vel, q.att, q.att_rate])).all(axis=1)
        ugv = np.isfinite(self._ugv_pose).all(axis=1)
        if uav.all() and ugv.all():
            return
        bad = [f"uav_{i}" for i in np.flatnonzero(~uav)] + [f"ugv_{i}"
                                                              for i in np.flatnonzero(~ugv)]
        raise NonFiniteStateError(
            f"the simulation diverged at step {self._steps} (t = {self._t:.2f} s): non-finite "
            f"state of {', '.join(bad[:6])}{' ...' if len(bad) > 6 else ''}; check dt and "
            f"quad.n_substeps against the quadrotor's gains"
        )

    def _touchdown(self) -> Array:
        """Dock the flying UAVs that meet the touchdown conditions. -> just docked (N,) bool."""
        cfg = self.config
        if not self._landing_signal:
            return np.zeros(cfg.n_pairs, dtype=bool)
        rel = self._quad.pos - self._platform_points()
        rel_vel = self._quad.vel - np.column_stack([self._centre_velocity(),
                                                    np.zeros(cfg.n_pairs)])
        ok = (
            ~self._landed
            & (np.hypot(rel[:, 0], rel[:, 1]) <= cfg.land_tol_xy)
            & (rel[:, 2] <= cfg.gamma + cfg.land_tol_z)
            & (rel[:, 2] >= cfg.uav_radius)
            & (np.linalg.norm(rel_vel, axis=1) <= cfg.land_tol_v)
        )
        if ok.any():
            th = self._ugv_pose[ok, 2]
            c, s = np.cos(th), np.sin(th)
            x, y = rel[ok, 0], rel[ok, 1]
            self._dock_offset[ok] = np.column_stack([c * x + s * y, -s * x + c * y, rel[ok, 2]])
            self._landed[ok] = True
            self._landed_at[ok] = self._t
            self._quad.att[ok] = 0.0
            self._quad.att_rate[ok] = 0.0
        return ok

    def _ride_docked(self) -> None:
        """Docked UAVs move with their platform (rigidly attached)."""
        docked = self._landed
        if not docked.any():
            return
        pose = self._ugv_pose[docked]
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        off = self._dock_offset[docked]
        wx, wy = c * off[:, 0] - s * off[:, 1], s * off[:, 0] + c * off[:, 1]
        self._quad.pos[docked] = np.column_stack(
            [pose[:, 0] + wx, pose[:, 1] + wy, self.config.platform_height + off[:, 2]]
        )
        vel = self._centre_velocity()[docked]
        omega = self._ugv_omega[docked]
        self._quad.vel[docked] = np.column_stack(
            [vel[:, 0] - omega * wy, vel[:, 1] + omega * wx, np.zeros(len(omega))]
        )

    # ---------------------------------------------------------------------------------------------
    # observation helpers
    # ---------------------------------------------------------------------------------------------
    def _centre_velocity(self) -> Array:
        th = self._ugv_pose[:, 2]
        return self._ugv_v[:, None] * np.column_stack([np.cos(th), np.sin(th)])

    def _platform_points(self) -> Array:
        return np.column_stack(
            [self._ugv_pose[:, :2], np.full(self.config.n_pairs, self.config.platform_height)]
        )

    def _progress(self) -> float:
        return self._steps / self.max_cycles

    def _body_tree(self) -> tuple[Array, cKDTree]:
        ws = self.world_state()
        return ws.body_points, ws.body_tree

    def _pair_keys(self, contacts: Contacts) -> Array:
        return np.sort(contacts.pairs[:, 0] * (2 * self.config.n_pairs) + contacts.pairs[:, 1])

    def setpoints(self) -> tuple[Array, Array]:
        """Current setpoint of every agent's controlled point (2N, 3) and its velocity (2N, 3).

        UAV: its task loop, or after the landing signal its landing point gamma above its moving
        platform (velocity: the platform's). UGV: its task loop for the offset point."""
        cfg, n = self.config, self.config.n_pairs
        if self._landing_signal:
            uav_sp = self._platform_points() + np.array([0.0, 0.0, cfg.gamma])
            uav_sv = np.column_stack([self._centre_velocity(), np.zeros(n)])
        else:
            uav_sp, uav_sv = tasks.uav_setpoint(self.tasks, self._t)
        ugv_sp, ugv_sv = tasks.ugv_setpoint(self.tasks, self._t)
        h = np.full((n, 1), cfg.platform_height)
        pos = np.concatenate([uav_sp, np.hstack([ugv_sp, h])])
        vel = np.concatenate([uav_sv, np.hstack([ugv_sv, np.zeros((n, 1))])])
        return pos, vel

    def _observe(self, points: Array, tree: cKDTree) -> tuple[Array, Array]:
        """All 2N observation rows and tracking errors."""
        cfg, n = self.config, self.config.n_pairs
        ws = self.world_state()
        h = np.full((n, 1), cfg.platform_height)
        control_pos = np.concatenate([ws.uav_pos, np.hstack([ws.ugv_offset_pos, h])])
        control_vel = np.concatenate([ws.uav_vel, np.hstack([ws.ugv_offset_vel, 0 * h])])
        body_vel = np.concatenate([ws.uav_vel, np.hstack([ws.ugv_vel, 0 * h])])
        yaw = np.concatenate([ws.uav_att[:, 2], ws.ugv_pose[:, 2]])
        heading = np.column_stack([np.cos(yaw), np.sin(yaw)])
        setpoint_pos, setpoint_vel = self.setpoints()
        box = np.zeros((2 * n, 5))
        ub, gb = cfg.uav_box, cfg.ugv_box
        box[:n] = np.column_stack([ws.uav_pos[:, 0] - ub[0], ub[1] - ws.uav_pos[:, 0],
                                   ws.uav_pos[:, 1] - ub[2], ub[3] - ws.uav_pos[:, 1],
                                   ub[4] - ws.uav_pos[:, 2]])
        o = ws.ugv_offset_pos
        box[n:, :4] = np.column_stack([o[:, 0] - gb[0], gb[1] - o[:, 0], o[:, 1] - gb[2],
                                       gb[3] - o[:, 1]])
        inp = observations.ObservationInputs(
            is_uav=self.is_uav, control_pos=control_pos, control_vel=control_vel,
            heading=heading, body_pos=points, body_vel=body_vel, setpoint_pos=setpoint_pos,
            setpoint_vel=setpoint_vel, partner=self.partner,
            docked=np.concatenate([ws.landed, ws.landed]), box_dist=box,
            landing_signal=ws.landing_signal, progress=self._progress(),
        )
        neighbours = observations.nearest_neighbours(tree, points, self.partner, cfg.n_neighbors)
        error = np.linalg.norm(setpoint_pos - control_pos, axis=1)
        error[:n][ws.landed] = 0.0
        return observations.build_observations(inp, neighbours), error

    def _infos(self, names: list[str], telemetry: StepTelemetry) -> dict[str, dict[str, Any]]:
        # plain Python values gathered once: this runs for every agent on every step
        n = self.config.n_pairs
        counts = telemetry.contacts.counts.tolist()
        cost = telemetry.contacts.counts.sum(axis=1).astype(float).tolist()
        clipped = telemetry.clipped.tolist()
        error = telemetry.tracking_error.tolist()
        landed = self._landed.tolist()
        landed_at = [None if np.isnan(t) else t for t in self._landed_at.tolist()]
        index = self.agent_index
        infos = {}
        for name in names:
            i = index[name]
            aa, ag, gg, wall = counts[i]  # KINDS order; a literal is 5x faster than dict(zip())
            infos[name] = {
                "collisions": {"AA": aa, "AG": ag, "GG": gg, "wall": wall},
                "cost": cost[i],
                "clipped": clipped[i],
                "tracking_error": error[i],
                "landed": landed[i % n],
                "landing_time": landed_at[i % n],
            }
        return infos
