"""The simulated world: B independent copies of the N-pair scenario, stepped as arrays.

The PettingZoo env (:class:`aeroground_env.env.AeroGroundEnv`) is a ``World`` of one copy plus
the dict glue; the batched vector env (:mod:`aeroground_env.batched`) steps many at once. It is
one model and one code path: every step below works on the stacked arrays of all copies.

Numbering
---------
B copies of N pairs make P = B N pairs; pair ``p = c N + i`` is pair i of copy c. The 2P agents
are the UAVs of pairs 0..P-1, then their UGVs, so agents a and a + P are a pair; with B = 1 this
is the env's ``possible_agents`` order. Copies never interact: every contact, neighbour and
Watcher query goes through the snapshot's k-d tree (:attr:`WorldState.body_tree`), whose points
carry the copy index times :data:`~aeroground_env.state.COPY_SPACING` as a fourth coordinate.
No query radius reaches across copies, and within a copy the fourth coordinates are equal, so
distances are exactly the 3-D ones.

Per-copy quantities (time, step count, landing signal, the episode's signal time) are (B,)
arrays; a copy's episode is reset on its own (:meth:`World.reset`) with its own generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from aeroground_env import dynamics, observations, tasks
from aeroground_env.actions import ActionBatch
from aeroground_env.collisions import KINDS, Contacts, candidate_radius, detect_contacts
from aeroground_env.config import EnvConfig
from aeroground_env.pairs import NearestList, PairList
from aeroground_env.rewards import compute_rewards
from aeroground_env.state import WorldState

__all__ = ["Moved", "NonFiniteStateError", "Sensed", "World", "reset_options"]

Array = np.ndarray
Rows = slice | Array
"""Pair rows of a view: ``slice(None)`` (every pair) or (Q,) pair indices."""

ALL: slice = slice(None)


def reset_options(options: dict[str, Any] | None, landing_time: float) -> tuple[float, bool]:
    """The checked ``reset`` options of one episode: (signal time s, signal given at once), from
    ``"landing_time"`` (default ``landing_time``) and ``"landing_signal"`` (default False).
    Other keys are ignored, as in Gymnasium."""
    options = options or {}
    value = options.get("landing_time", landing_time)
    signal = options.get("landing_signal", False)
    if (isinstance(value, (bool, np.bool_)) or not isinstance(value, Real)
            or not np.isfinite(value) or value < 0):
        raise ValueError(f"options['landing_time'] must be a number >= 0, got {value!r}")
    if not isinstance(signal, (bool, np.bool_)):
        raise ValueError(f"options['landing_signal'] must be True or False, got {signal!r}")
    return float(value), bool(signal)


class NonFiniteStateError(FloatingPointError):
    """The simulated state became NaN or infinite (the message names the agents and the step)."""


@dataclass(frozen=True)
class Sensed:
    """What the agents of a view sense (after a step or a reset), rows in the view's numbering.

    obs (2Q, D) float32; tracking_error (2Q,) m; contacts: the bodies in contact (agent indices
    local to the view); new_contacts (K, 4) per copy of the view, this step's collision events
    (pairs per kind that came into contact; walls: agents that reached a wall).
    """

    obs: Array
    tracking_error: Array
    contacts: Contacts
    new_contacts: Array


@dataclass(frozen=True)
class Moved:
    """Physics of one step: just_docked (P,) bool, wheel_saturated (P,) bool (UGVs)."""

    just_docked: Array
    wheel_saturated: Array


class World:
    """B copies of the N-pair scenario as arrays (see the module docstring for the numbering).

    Parameters
    ----------
    config : the scenario of every copy (N = ``config.n_pairs``).
    n_copies : B >= 1.
    """

    def __init__(self, config: EnvConfig, n_copies: int = 1) -> None:
        if isinstance(n_copies, bool) or not isinstance(n_copies, (int, np.integer)) \
                or n_copies < 1:
            raise ValueError(f"n_copies must be an integer >= 1, got {n_copies!r}")
        self.config = config
        self.n = n = config.n_pairs
        self.n_copies = b = int(n_copies)
        self.n_total = p = b * n
        self.is_uav = np.arange(2 * p) < p
        self.partner = np.concatenate([np.arange(p) + p, np.arange(p)])
        self.copy_of_pair = np.repeat(np.arange(b), n)
        self.copy_of_agent = np.concatenate([self.copy_of_pair, self.copy_of_pair])
        self.tasks: tasks.Tasks | None = None
        self.ugv_pose = np.zeros((p, 3))
        self.ugv_v, self.ugv_omega = np.zeros(p), np.zeros(p)
        self._heading: Array | None = None  # (cos, sin) (P, 2) of ugv_pose's headings, once
        self.quad = dynamics.QuadState.hover(np.zeros((p, 3)))
        self.landed = np.zeros(p, dtype=bool)
        self.dock_offset = np.zeros((p, 3))
        self.landed_at = np.full(p, np.nan)
        self.steps = np.zeros(b, dtype=np.int64)
        self.t = np.zeros(b)
        self.landing_time = np.zeros(b)
        self.signal = np.zeros(b, dtype=bool)
        self.signal_at = np.full(b, np.nan)
        self._contact_keys = np.zeros(0, dtype=np.int64)
        self._at_wall = np.zeros(2 * p, dtype=bool)
        self._snapshot: WorldState | None = None
        self._nearest = NearestList()  # the observations' neighbours, kept over steps
        # the contacts' candidate pairs, kept over steps (exact whatever the motion; built
        # again after about three steps of the fastest body)
        self._contact_list = PairList(
            skin=6.0 * max(math.sqrt(3.0) * config.v_max, config.v_ugv_max) * config.dt)

    # ---------------------------------------------------------------------------------------------
    # episodes
    # ---------------------------------------------------------------------------------------------
    def reset(self, copies: Array, rngs: list[np.random.Generator], landing_time: Array,
              signal: Array) -> None:
        """Start a new episode in each of ``copies`` (K,) copy indices: its tasks drawn from
        ``rngs[k]``, signal time ``landing_time[k]`` s (already checked), and the signal given
        at once when ``signal[k]`` or the time is 0. Sense the copies next (:meth:`sense`)."""
        copies = np.asarray(copies, dtype=np.intp)
        cfg, n = self.config, self.n
        drawn = [tasks.make_tasks(cfg, rng) for rng in rngs]
        new = _stack_tasks(drawn)
        rows = (copies[:, None] * n + np.arange(n)).ravel()
        self.tasks = new if len(copies) == self.n_copies and self.n_copies == 1 \
            else _replace_rows(self.tasks, rows, new, self.n_total)
        ugv_pos, ugv_vel = tasks.ugv_setpoint(new, 0.0)
        heading = np.arctan2(ugv_vel[:, 1], ugv_vel[:, 0])
        centre = ugv_pos - cfg.offset * np.column_stack([np.cos(heading), np.sin(heading)])
        self.ugv_pose[rows] = np.column_stack([centre, heading])
        self._heading = None
        self.ugv_v[rows] = 0.0
        self.ugv_omega[rows] = 0.0
        uav_pos, _ = tasks.uav_setpoint(new, 0.0)
        hover = dynamics.QuadState.hover(uav_pos)
        for name in ("pos", "vel", "att", "att_rate"):
            getattr(self.quad, name)[rows] = getattr(hover, name)
        self.landed[rows] = False
        self.dock_offset[rows] = 0.0
        self.landed_at[rows] = np.nan
        self.steps[copies] = 0
        self.t[copies] = 0.0
        self.landing_time[copies] = landing_time
        given = np.asarray(signal, dtype=bool) | (np.asarray(landing_time) <= 0)
        self.signal[copies] = given
        self.signal_at[copies] = np.where(given, 0.0, np.nan)
        self._forget_contacts(copies, rows)
        self._snapshot = None

    def trigger_landing(self, copies: Array) -> None:
        """Give the landing signal now in ``copies`` (K,) where not yet given."""
        copies = np.asarray(copies, dtype=np.intp)
        fresh = copies[~self.signal[copies]]
        if len(fresh):
            self.signal[fresh] = True
            self.signal_at[fresh] = self.t[fresh]
            self._snapshot = None

    def done_flags(self, stop_when_landed: bool, max_cycles: int) -> tuple[Array, Array]:
        """terminated (2P,) and truncated (2P,) bool of every agent at the current state: a UAV
        terminates when docked, a UGV (with ``stop_when_landed``) when every UAV of its copy
        has; every agent of a copy at ``max_cycles`` steps is truncated."""
        n, b = self.n, self.n_copies
        all_landed = self.landed.reshape(b, n).all(axis=1)
        ugv_done = np.repeat(all_landed & stop_when_landed, n)
        truncated = np.repeat(self.steps >= max_cycles, n)
        return np.concatenate([self.landed, ugv_done]), np.concatenate([truncated, truncated])

    # ---------------------------------------------------------------------------------------------
    # one step
    # ---------------------------------------------------------------------------------------------
    def advance(self, batch: ActionBatch, plan: dynamics.UgvPlan | None = None) -> Moved:
        """Physics and bookkeeping of one step of every copy: batch uav (P, 3), ugv (P, 2)
        normalized commands (rows of docked UAVs are ignored). ``plan``: the UGVs' step
        already computed for this state and these commands (a shield's forecast), used only
        if it is exactly that (:meth:`~aeroground_env.dynamics.UgvPlan.matches`)."""
        cfg = self.config
        self._snapshot = None  # the world changes from here on
        u = batch.ugv * cfg.v_ugv_max
        if plan is not None and plan.matches(self.ugv_pose, u):
            ugv = plan.step
        else:
            ugv = ugv_step(self.ugv_pose, u, cfg, self.ugv_heading())
        self.ugv_pose, self.ugv_v, self.ugv_omega = ugv.pose, ugv.v, ugv.omega
        self._heading = ugv.heading
        self._move_uavs(batch.uav)
        self.steps += 1
        self.t = self.steps * cfg.dt
        given = ~self.signal & (self.t >= self.landing_time - 1e-9)
        self.signal |= given
        self.signal_at[given] = self.t[given]
        just_docked = self._touchdown()
        self._ride_docked()
        self._check_finite()
        return Moved(just_docked, ugv.saturated)

    def sense(self, copies: Array | None = None) -> Sensed:
        """Contacts, observations and tracking errors of ``copies`` (K,) ascending (None: every
        copy) at the current state; the contact onsets are counted against the copies' last
        sensing (a copy reset since has none), which this one replaces. ``new_contacts`` has
        one row per copy, in ``copies`` order."""
        cfg = self.config
        rows = ALL if copies is None else self.pair_rows(np.asarray(copies, dtype=np.intp))
        ws = self.world_state(rows)
        points = ws.body_points

        def tree() -> cKDTree:  # built only where a list asks for it
            return ws.body_tree

        q = len(points) // 2
        agents = np.arange(2 * q) if copies is None else np.concatenate([rows, rows
                                                                         + self.n_total])
        contacts = detect_contacts(tree, points, ws.landed, cfg, self._contact_list.within(
            tree, ws.tree_points, candidate_radius(cfg)))
        keys = _pair_keys(agents[contacts.pairs], 2 * self.n_total)
        onset = ~np.isin(keys, self._contact_keys)
        at_wall = contacts.counts[:, 3] > 0
        copy_of = self.copy_of_agent[agents]
        local = np.unique(copy_of, return_inverse=True)[1] if copies is not None else copy_of
        k = int(local.max()) + 1 if len(local) else 0
        new = np.zeros((k, len(KINDS)), dtype=np.int64)
        first = local[contacts.pairs[:, 0]] if len(contacts.pairs) else np.zeros(0, np.intp)
        np.add.at(new, (first[onset], contacts.pair_kind[onset]), 1)
        reached = at_wall & ~self._at_wall[agents]
        new[:, 3] = np.bincount(local[reached], minlength=k)
        if copies is None:
            self._contact_keys = keys
        else:
            self._forget_contacts(np.asarray(copies, dtype=np.intp), rows)
            self._contact_keys = np.sort(np.concatenate([self._contact_keys, keys]))
        self._at_wall[agents] = at_wall
        obs, error = self._observe(ws, rows)
        return Sensed(obs, error, contacts, new)

    def rewards(self, sensed: Sensed, just_docked: Array, copies: Array | None = None) -> Array:
        """Rewards (2Q,) of the sensed view (``copies`` as given to :meth:`sense`) from its
        sensing and just_docked (Q,) bool."""
        rows = ALL if copies is None else self.pair_rows(np.asarray(copies, dtype=np.intp))
        signal = self.signal[self.copy_of_agent] if copies is None else np.tile(
            self.signal[self.copy_of_pair[rows]], 2)
        docked_rows = np.concatenate([just_docked, np.zeros(len(just_docked), dtype=bool)])
        return compute_rewards(self.config.reward, sensed.tracking_error,
                               np.arange(2 * len(just_docked)) < len(just_docked),
                               signal if self.n_copies > 1 else bool(signal[0]), docked_rows,
                               sensed.contacts.counts.sum(axis=1))

    # ---------------------------------------------------------------------------------------------
    # reading the state
    # ---------------------------------------------------------------------------------------------
    def world_state(self, rows: Rows = ALL) -> WorldState:
        """Read-only snapshot of the pairs ``rows`` (every pair: the same object until the
        world changes). One copy: scalar ``t``, ``step`` and ``landing_signal``; several: (Q,)
        per pair, and ``copy_index`` set."""
        if self.tasks is None:
            raise RuntimeError("call reset() before reading the world")
        whole = isinstance(rows, slice)
        if whole and self._snapshot is not None:
            return self._snapshot
        cfg = self.config
        pose, v, omega = self.ugv_pose[rows], self.ugv_v[rows], self.ugv_omega[rows]
        heading = self.ugv_heading()[rows]
        c, s = heading[:, 0], heading[:, 1]
        centre_vel = v[:, None] * heading
        offset_vel = centre_vel + cfg.offset * omega[:, None] * np.column_stack([-s, c])
        copy = self.copy_of_pair[rows]
        several = self.n_copies > 1 and (whole or len(np.unique(copy)) > 1)
        if several:
            t, step, signal, index = self.t[copy], self.steps[copy], self.signal[copy], copy
        else:
            c0 = int(copy[0]) if len(copy) else 0
            t, step, signal = float(self.t[c0]), int(self.steps[c0]), bool(self.signal[c0])
            index = None
        q = self.quad
        state = WorldState(
            uav_pos=q.pos[rows], uav_vel=q.vel[rows], uav_att=q.att[rows], ugv_pose=pose,
            ugv_vel=centre_vel, ugv_omega=omega,
            ugv_offset_pos=dynamics.offset_point(pose, cfg.offset, heading),
            ugv_offset_vel=offset_vel,
            landed=self.landed[rows], landing_signal=signal, t=t, step=step,
            platform_height=cfg.platform_height, copy_index=index,
        )
        if whole:
            self._snapshot = state
        return state

    def ugv_heading(self) -> Array:
        """(cos theta, sin theta) (P, 2) of the UGVs' headings (``dynamics.headings``), computed
        once per state: the step's own, or after a reset at first use. Read-only."""
        if self._heading is None:
            self._heading = dynamics.headings(self.ugv_pose[:, 2])
        self._heading.setflags(write=False)
        return self._heading

    def setpoints(self, rows: Rows = ALL) -> tuple[Array, Array]:
        """Setpoint of every agent's controlled point of the pairs ``rows`` (2Q, 3) and its
        velocity (2Q, 3): a UAV's task loop, or after its copy's landing signal its landing point
        gamma above its moving platform (velocity: the platform's); a UGV's task loop for its
        offset point."""
        cfg = self.config
        assert self.tasks is not None
        sub = self.tasks if isinstance(rows, slice) else _take_rows(self.tasks, rows)
        copy = self.copy_of_pair[rows]
        t = self.t[copy] if self.n_copies > 1 else float(self.t[0])
        signal = self.signal[copy]
        pose, v = self.ugv_pose[rows], self.ugv_v[rows]
        q = len(pose)
        ugv_sp, ugv_sv = tasks.ugv_setpoint(sub, t)
        if signal.any():  # the landing point gamma above the moving platform
            land = (np.column_stack([pose[:, :2], np.full(q, cfg.platform_height)])
                    + np.array([0.0, 0.0, cfg.gamma]))
            land_v = np.column_stack([v[:, None] * self.ugv_heading()[rows], np.zeros(q)])
        if signal.all():
            uav_sp, uav_sv = land, land_v
        else:
            uav_sp, uav_sv = tasks.uav_setpoint(sub, t)
            if signal.any():
                uav_sp = np.where(signal[:, None], land, uav_sp)
                uav_sv = np.where(signal[:, None], land_v, uav_sv)
        return (_agent_rows(uav_sp, ugv_sp, cfg.platform_height),
                _agent_rows(uav_sv, ugv_sv, 0.0))

    def state_vector(self, copy: int) -> Array:
        """Global state (16N + 2,) of one copy: UAV pos, vel, att; UGV pose, centre velocity,
        omega; landed; landing signal; t / (max_cycles dt)."""
        rows = slice(copy * self.n, (copy + 1) * self.n)
        q = self.quad
        parts = [q.pos[rows], q.vel[rows], q.att[rows], self.ugv_pose[rows],
                 self.ugv_v[rows, None] * self.ugv_heading()[rows],
                 self.ugv_omega[rows, None], self.landed[rows, None].astype(float)]
        flat = np.concatenate([p.ravel() for p in parts])
        progress = self.steps[copy] / self.config.max_cycles
        return np.concatenate([flat, [float(self.signal[copy]), progress]])

    def agent_name(self, agent: int) -> str:
        """``uav_i`` / ``ugv_i`` of agent index ``agent`` (with the copy when B > 1)."""
        p = agent % self.n_total
        c, i = divmod(p, self.n)
        name = f"{'uav' if agent < self.n_total else 'ugv'}_{i}"
        return name if self.n_copies == 1 else f"{name} of copy {c}"

    # ---------------------------------------------------------------------------------------------
    # internals
    # ---------------------------------------------------------------------------------------------
    def pair_rows(self, copies: Array) -> Array:
        """The pair rows (K N,) of ``copies`` (K,), copy by copy."""
        return (copies[:, None] * self.n + np.arange(self.n)).ravel()

    def _forget_contacts(self, copies: Array, rows: Array) -> None:
        """Drop the stored contacts of ``copies`` (their pair rows ``rows``)."""
        if self.n_copies == 1:
            self._contact_keys = np.zeros(0, dtype=np.int64)
        elif len(self._contact_keys):
            first = self._contact_keys // (2 * self.n_total)
            gone = np.isin(self.copy_of_agent[first], copies)
            self._contact_keys = self._contact_keys[~gone]
        self._at_wall[rows] = False
        self._at_wall[rows + self.n_total] = False

    def _move_uavs(self, uav: Array) -> None:
        cfg = self.config
        flying: Array | slice = ~self.landed
        if not flying.any():
            return
        if flying.all():  # most steps: the whole arrays, without the masks' gathers
            flying = ALL
        u = uav[flying] * cfg.v_max
        q = self.quad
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
        """Raise at once if the physics produced a non-finite state (naming the agents and the
        step), instead of letting NaN reach the observations, the k-d trees or a policy."""
        q = self.quad
        parts = (q.pos, q.vel, q.att, q.att_rate, self.ugv_pose)
        if all(np.isfinite(x).all() for x in parts):  # most steps: no row to name
            return
        uav = np.isfinite(np.hstack(parts[:4])).all(axis=1)
        ugv = np.isfinite(self.ugv_pose).all(axis=1)
        bad_agents = np.concatenate([np.flatnonzero(~uav), np.flatnonzero(~ugv) + self.n_total])
        bad = [self.agent_name(int(a)) for a in bad_agents[:7]]
        c = int(self.copy_of_agent[bad_agents[0]])
        raise NonFiniteStateError(
            f"the simulation diverged at step {self.steps[c]} (t = {self.t[c]:.2f} s): "
            f"non-finite state of {', '.join(bad[:6])}{' ...' if len(bad_agents) > 6 else ''}; "
            f"check dt and quad.n_substeps against the quadrotor's gains"
        )

    def _touchdown(self) -> Array:
        """Dock the flying UAVs that meet the touchdown conditions. -> just docked (P,) bool."""
        cfg = self.config
        signal = self.signal[self.copy_of_pair]
        if not signal.any():
            return np.zeros(self.n_total, dtype=bool)
        rel = self.quad.pos - np.column_stack([self.ugv_pose[:, :2],
                                               np.full(self.n_total, cfg.platform_height)])
        rel_vel = self.quad.vel - np.column_stack([self.ugv_v[:, None] * self.ugv_heading(),
                                                   np.zeros(self.n_total)])
        ok = (
            signal & ~self.landed
            & (np.hypot(rel[:, 0], rel[:, 1]) <= cfg.land_tol_xy)
            & (rel[:, 2] <= cfg.gamma + cfg.land_tol_z)
            & (rel[:, 2] >= cfg.uav_radius)
            & (np.linalg.norm(rel_vel, axis=1) <= cfg.land_tol_v)
        )
        if ok.any():
            th = self.ugv_pose[ok, 2]
            c, s = np.cos(th), np.sin(th)
            x, y = rel[ok, 0], rel[ok, 1]
            self.dock_offset[ok] = np.column_stack([c * x + s * y, -s * x + c * y, rel[ok, 2]])
            self.landed[ok] = True
            self.landed_at[ok] = self.t[self.copy_of_pair[ok]]
            self.quad.att[ok] = 0.0
            self.quad.att_rate[ok] = 0.0
        return ok

    def _ride_docked(self) -> None:
        """Docked UAVs move with their platform (rigidly attached)."""
        docked = self.landed
        if not docked.any():
            return
        pose = self.ugv_pose[docked]
        c, s = self.ugv_heading()[docked].T
        off = self.dock_offset[docked]
        wx, wy = c * off[:, 0] - s * off[:, 1], s * off[:, 0] + c * off[:, 1]
        self.quad.pos[docked] = np.column_stack(
            [pose[:, 0] + wx, pose[:, 1] + wy, self.config.platform_height + off[:, 2]]
        )
        vel = self.ugv_v[docked, None] * self.ugv_heading()[docked]
        omega = self.ugv_omega[docked]
        self.quad.vel[docked] = np.column_stack(
            [vel[:, 0] - omega * wy, vel[:, 1] + omega * wx, np.zeros(len(omega))]
        )

    def _observe(self, ws: WorldState, rows: Rows) -> tuple[Array, Array]:
        """Observation rows (2Q, D) and tracking errors (2Q,) of the view ``ws`` of pairs
        ``rows``."""
        cfg = self.config
        q = ws.n_pairs
        points = ws.body_points
        zero = 0.0 * cfg.platform_height
        control_pos = _agent_rows(ws.uav_pos, ws.ugv_offset_pos, cfg.platform_height)
        control_vel = _agent_rows(ws.uav_vel, ws.ugv_offset_vel, zero)
        body_vel = _agent_rows(ws.uav_vel, ws.ugv_vel, zero)
        heading = np.concatenate([dynamics.headings(ws.uav_att[:, 2]), self.ugv_heading()[rows]])
        setpoint_pos, setpoint_vel = self.setpoints(rows)
        box = np.zeros((2 * q, 5))
        ub, gb = cfg.uav_box, cfg.ugv_box
        box[:q] = np.column_stack([ws.uav_pos[:, 0] - ub[0], ub[1] - ws.uav_pos[:, 0],
                                   ws.uav_pos[:, 1] - ub[2], ub[3] - ws.uav_pos[:, 1],
                                   ub[4] - ws.uav_pos[:, 2]])
        o = ws.ugv_offset_pos
        box[q:, :4] = np.column_stack([o[:, 0] - gb[0], gb[1] - o[:, 0], o[:, 1] - gb[2],
                                       gb[3] - o[:, 1]])
        progress = self.steps[self.copy_of_pair[rows]] / cfg.max_cycles
        partner = np.concatenate([np.arange(q) + q, np.arange(q)])
        several = ws.copy_index is not None
        inp = observations.ObservationInputs(
            is_uav=np.arange(2 * q) < q, control_pos=control_pos, control_vel=control_vel,
            heading=heading, body_pos=points, body_vel=body_vel, setpoint_pos=setpoint_pos,
            setpoint_vel=setpoint_vel, partner=partner,
            docked=np.concatenate([ws.landed, ws.landed]), box_dist=box,
            landing_signal=np.tile(ws.landing_signal, 2) if several else ws.landing_signal,
            progress=np.tile(progress, 2) if several else float(progress[0]),
        )
        neighbours = observations.nearest_neighbours(lambda: ws.body_tree, ws.tree_points, partner,
                                                     cfg.n_neighbors, self._nearest, cfg.n_pairs)
        error = np.linalg.norm(setpoint_pos - control_pos, axis=1)
        error[:q][ws.landed] = 0.0
        return observations.build_observations(inp, neighbours), error


def _agent_rows(uav: Array, ugv: Array, z: float) -> Array:
    """(2Q, 3) the UAVs' rows ``uav`` (Q, 3), then the UGVs' ``ugv`` (Q, 2) with z ``z``."""
    q = len(uav)
    out = np.empty((2 * q, 3))
    out[:q] = uav
    out[q:, :2] = ugv
    out[q:, 2] = z
    return out


def _pair_keys(pairs: Array, n_agents: int) -> Array:
    """Sorted keys (P,) of agent pairs (P, 2), i < j: i * n_agents + j."""
    return np.sort(pairs[:, 0] * n_agents + pairs[:, 1]) if len(pairs) else np.zeros(
        0, dtype=np.int64)


def _task_fields() -> tuple[str, ...]:
    return tuple(tasks.Tasks.__dataclass_fields__)


def _stack_tasks(parts: list[tasks.Tasks]) -> tasks.Tasks:
    """One Tasks of the pairs of ``parts`` in order."""
    if len(parts) == 1:
        return parts[0]
    return tasks.Tasks(*(np.concatenate([getattr(t, f) for t in parts]) for f in _task_fields()))


def _take_rows(t: tasks.Tasks, rows: Array) -> tasks.Tasks:
    return tasks.Tasks(*(getattr(t, f)[rows] for f in _task_fields()))


def _replace_rows(old: tasks.Tasks | None, rows: Array, new: tasks.Tasks,
                  n_total: int) -> tasks.Tasks:
    """``old`` with the pairs ``rows`` replaced by ``new`` (a new object: earlier episodes'
    Tasks stay as they were); None: zeros elsewhere."""
    fields: dict[str, Any] = {}
    for f in _task_fields():
        value = getattr(new, f)
        base = np.zeros((n_total, *value.shape[1:])) if old is None else getattr(old, f).copy()
        base[rows] = value
        fields[f] = base
    return tasks.Tasks(**fields)


def ugv_step(pose: Array, u: Array, config: EnvConfig,
             heading: Array | None = None) -> dynamics.UgvStep:
    """The env's unicycle step of UGVs at ``pose`` (P, 3) under commands u (P, 2) m/s
    (``heading``: ``dynamics.headings(pose[:, 2])`` if known)."""
    return dynamics.step_ugv(pose, u, offset=config.offset, half_track=config.half_track,
                             wheel_speed_max=config.wheel_speed_max,
                             omega_max=config.omega_max, dt=config.dt,
                             n_substeps=config.ugv_substeps, heading=heading)
