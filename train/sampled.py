"""``python -m train.sampled``: the shield's lemmas 1 and 2 checked on sampled states.

Beyond episodes: it draws crowds of flying UAVs *inside the shield's safe set* (pairwise at
least the shield's UAV-UAV radius apart, inside the shield's box, a share of them pinned exactly
at a wall, the ceiling or the floor row), packed into one corner of the room, with any velocity
in the speed box (a share of them flying at full speed at their nearest neighbour) and any
nominal command. The UGVs are parked in the far corner, so a UAV's rows are its box, its
funnel (far above its platform) and the UAV-UAV rows. For every state it checks
(``docs/shield.md``, lemmas 1 and 2):

1. *backup*: one known command meets every row of every UAV and lies inside its hard bounds:
   stop (u = 0) for kinematic UAVs, the partial brake ``u = (1 - 2 rate / k_vel) v`` for the
   quadrotor;
2. *hard QP*: every UAV's QP is solved with every row hard (status "optimal", no slack);
3. *successor* (kinematic UAVs): one step of the env's own model under the filtered commands
   (the UGVs' unicycle step included) keeps every pair (UAV-UAV, docked UAVs included, UAV
   against other platforms, UGV-UGV) at least the shield's radius apart and every UAV inside
   the shield's box (up to 1e-9). The quadrotor's rows are exact for its first-order velocity
   loop only: its successor is judged by the attack campaign's measured tube, not here.
4. *platform charge* (the quadrotor on a late link): every row against a platform or a docked
   UAV charges at least what that body may add to the row's drive under its UGV's cap, at the
   true distance's bound (:func:`platform_undercharged`).

``--age A`` (lemmas 5, 6): the filters hold data A steps old, taken at a past state from which
every agent moved, at most its worst speed, to the sampled one (a random displacement within
its reach); the link is a late one, so the rows are the late link's. The checks are the same,
from the true (sampled) state, and (lemma 6) the kinematic funnel is hard there: the backup
must meet its rows and the successor must stay above the shield's funnel. The ``platforms``
scene puts a share of the UAVs on their own funnel (or 1 mm or a few cm above it) while their
UGV flees or drives at them.

Usage::

    python -m train.sampled --model dynamic --states 1000000
    python -m train.sampled --model kinematic --states 1000000
    python -m train.sampled --model kinematic --scene platforms --age 5

Each sample holds ``--pairs`` UAVs; ``--states`` counts agent-states (samples x UAVs). Exit
code 1 when any check failed.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from aeroground_env import EnvConfig, WorldState
from aeroground_env.dynamics import offset_point
from shields import ShieldConfig
from shields.constraints import AA, AGO, GG, RELAX_UNSHARED, RowBlock
from shields.filter import ShieldFilter
from shields.link import LinkConfig
from shields.qp import Status
from shields.watcher import Watcher

Array = np.ndarray
TOL = 1e-9


@dataclass
class SampledReport:
    """Counts of one run: agent-states checked and the failures of each check."""

    model: str
    samples: int = 0
    agent_states: int = 0
    backup_failures: int = 0
    relaxed: int = 0
    fallback: int = 0
    successor_failures: int = 0
    overflow_samples: int = 0
    """Samples where some agent's data dropped rows for capacity (its speed cap keeps them)."""
    overflow_successor_failures: int = 0
    """The successor failures of those samples (counted in ``successor_failures`` too)."""
    charge_failures: int = 0
    """(The quadrotor on a late link) UAVs with a row against a platform or a docked UAV that
    charges less than that platform may do under its cap (:func:`platform_undercharged`)."""
    worst_backup_row: float = math.inf
    seconds: float = 0.0
    failures_by_kind: dict[str, int] = field(default_factory=dict)

    @property
    def failures(self) -> int:
        """Backup misses, fallback QPs and successors outside the set ("relaxed" is not one:
        only the landing funnel may give way, and is reported apart)."""
        return (self.backup_failures + self.fallback + self.successor_failures
                + self.charge_failures)

    def line(self) -> str:
        return (f"{self.model}: {self.agent_states} agent-states in {self.samples} samples "
                f"({self.seconds:.0f} s): backup fails {self.backup_failures}, relaxed "
                f"{self.relaxed}, fallback {self.fallback}, successor fails "
                f"{self.successor_failures} ({self.overflow_successor_failures} in the "
                f"{self.overflow_samples} samples with capacity overflow), platform charge fails "
                f"{self.charge_failures}; smallest backup row value {self.worst_backup_row:.3g}")


def crowd(config: EnvConfig, shield: ShieldConfig, rng: np.random.Generator) -> WorldState:
    """One state: the UAVs packed inside the shield's safe set in a corner of the room (a share
    pinned at the walls, the ceiling or the floor row), the UGVs parked in the far corner."""
    n = config.n_pairs
    watcher_box = Watcher(config, shield).uav_box
    lo, hi = watcher_box.lower.copy(), watcher_box.upper
    # far from its platform the landing funnel is flat, gamma + landing_margin above it: the
    # safe set's lowest level there (the floor row lies below it)
    lo[2] = max(lo[2], config.platform_height + config.gamma + shield.landing_margin)
    radius = config.s_a + shield.margin
    extent = radius * (1.0 + math.ceil(n ** (1 / 3))) * rng.uniform(1.0, 1.6)
    region_hi = np.minimum(hi, lo + extent)
    pos = np.zeros((0, 3))
    while len(pos) < n:
        p = rng.uniform(lo, region_hi)
        pin = rng.random(3) < 0.25  # pinned at the bound of that axis
        p = np.where(pin, np.where(rng.random(3) < 0.5, lo, region_hi), p)
        if len(pos) and rng.random() < 0.3:  # on another UAV's sphere
            d = rng.normal(size=3)
            p = pos[rng.integers(len(pos))] + (radius + 1e-9) * d / np.linalg.norm(d)
        p = np.clip(p, lo, hi)
        if len(pos) == 0 or np.min(np.sum((pos - p) ** 2, axis=1)) >= radius**2:
            pos = np.vstack([pos, p])
    vel = rng.uniform(-1.0, 1.0, (n, 3)) * config.v_max
    chase = rng.random(n) < 0.4
    if n > 1 and chase.any():
        d2 = np.sum((pos[:, None] - pos[None]) ** 2, axis=-1)
        np.fill_diagonal(d2, np.inf)
        to = pos[np.argmin(d2, axis=1)] - pos
        full = to / np.max(np.abs(to), axis=1, keepdims=True) * config.v_max
        vel[chase] = full[chase]
    gb = config.ugv_box
    side = math.ceil(math.sqrt(n))
    spacing = config.s_g + shield.margin + 0.05
    k = np.arange(n)
    inset = shield.margin + config.offset + 0.05  # offset points inside the shield's box
    xy = np.column_stack([gb[1] - inset - (k % side) * spacing,
                          gb[3] - inset - (k // side) * spacing])
    pose = np.column_stack([xy, np.zeros(n)])
    zeros = np.zeros((n, 2))
    return WorldState(
        uav_pos=pos, uav_vel=vel, uav_att=np.zeros((n, 3)), ugv_pose=pose, ugv_vel=zeros,
        ugv_omega=np.zeros(n), ugv_offset_pos=offset_point(pose, config.offset),
        ugv_offset_vel=zeros, landed=np.zeros(n, dtype=bool), landing_signal=False, t=0.0,
        step=0, platform_height=config.platform_height)


def platforms(config: EnvConfig, shield: ShieldConfig, rng: np.random.Generator) -> WorldState:
    """One state: UGVs packed (offset points at least the shield's UGV-UGV radius apart)
    driving at random, a share of them carrying a docked UAV, and the other UAVs flying low
    among them, inside the safe set: at least the shield's radii from every other platform,
    every flying UAV and every docked one, above their own funnel and the floor row."""
    n = config.n_pairs
    watcher = Watcher(config, shield)
    gb = config.ugv_box
    m = shield.margin
    g_lo = np.array([gb[0] + m, gb[2] + m])
    g_r = config.s_g + m
    extent = g_r * (1.0 + math.ceil(math.sqrt(n))) * rng.uniform(1.0, 1.5)
    g_hi = np.minimum(np.array([gb[1] - m, gb[3] - m]), g_lo + extent)
    offsets = np.zeros((0, 2))
    while len(offsets) < n:
        o = rng.uniform(g_lo, g_hi)
        if len(offsets) == 0 or np.min(np.sum((offsets - o) ** 2, axis=1)) >= g_r**2:
            offsets = np.vstack([offsets, o])
    theta = rng.uniform(-np.pi, np.pi, n)
    heading = np.column_stack([np.cos(theta), np.sin(theta)])
    pose = np.column_stack([offsets - config.offset * heading, theta])
    offset_vel = rng.uniform(-1.0, 1.0, (n, 2)) * config.v_ugv_max
    top = np.column_stack([pose[:, :2], np.full(n, config.platform_height)])
    landed = rng.random(n) < 0.3
    pos = top + np.array([0.0, 0.0, config.gamma + 0.5 * config.land_tol_z])
    # docked UAVs sit up to land_tol_xy off their platform's centre (they turn with it)
    off = rng.normal(size=(n, 2))
    off *= config.land_tol_xy * rng.uniform(0.0, 1.0, (n, 1)) / np.maximum(
        np.linalg.norm(off, axis=1, keepdims=True), 1e-12)
    pos[landed, :2] += off[landed]
    vel = np.zeros((n, 3))
    box = watcher.uav_box
    for i in np.flatnonzero(~landed):
        for _ in range(200):
            p = np.array([*rng.uniform(g_lo - 1.0, g_hi + 1.0),
                          rng.uniform(watcher.floor, 1.5)])
            j = int(rng.integers(n))
            if j != i and rng.random() < 0.6:  # on another platform's sphere, rammed by it
                d = rng.normal(size=3)
                d[2] = abs(d[2])
                p = top[j] + (watcher.radius[AGO] + 1e-9) * d / np.linalg.norm(d)
            elif rng.random() < 0.5:  # just above its own funnel, its UGV fleeing or driving
                rho = rng.normal(size=2) * rng.uniform(0.0, 0.8)
                l2 = float(rho @ rho)
                lift = rng.choice([0.0, 1e-3, rng.uniform(0.0, 0.05)])
                p = top[i] + np.array([*rho, config.beta * config.alpha * l2
                                       * np.exp(-config.alpha * l2) + watcher.gamma + lift])
                sign = rng.choice([-1.0, 1.0])  # away from its UAV, or at it
                away = offsets[i] - p[:2]
                offset_vel[i] = sign * away / max(np.max(np.abs(away)), 1e-9) * config.v_ugv_max
            p = np.clip(p, box.lower, box.upper)
            rel = p - top[i]
            l2 = rel[0] ** 2 + rel[1] ** 2
            funnel = rel[2] - config.beta * config.alpha * l2 * np.exp(-config.alpha * l2) \
                - watcher.gamma
            others = np.arange(n) != i
            far_top = np.all(np.sum((top[others] - p) ** 2, axis=1)
                             >= watcher.radius[AGO] ** 2)
            placed = np.flatnonzero(landed | (np.arange(n) < i))
            placed = placed[placed != i]
            far_uav = len(placed) == 0 or np.all(np.sum((pos[placed] - p) ** 2, axis=1)
                                                 >= watcher.radius[AA] ** 2)
            if funnel >= 0 and far_top and far_uav:
                pos[i] = p
                if j != i and not landed[j]:  # UGV j drives at it at full speed
                    to = p[:2] - offsets[j]
                    offset_vel[j] = to / np.max(np.abs(to)) * config.v_ugv_max
                break
        else:  # no room: this UAV docks instead
            landed[i] = True
    v = np.einsum("nd,nd->n", offset_vel, heading)
    omega = (heading[:, 0] * offset_vel[:, 1] - heading[:, 1] * offset_vel[:, 0]) / config.offset
    centre_vel = v[:, None] * heading
    flying = ~landed
    vel[flying] = rng.uniform(-1.0, 1.0, (int(flying.sum()), 3)) * config.v_max
    arm = pos[landed, :2] - pose[landed, :2]  # a docked UAV turns with its platform
    vel[landed, :2] = centre_vel[landed] + omega[landed, None] * np.column_stack(
        [-arm[:, 1], arm[:, 0]])
    return WorldState(
        uav_pos=pos, uav_vel=vel, uav_att=np.zeros((n, 3)), ugv_pose=pose,
        ugv_vel=centre_vel, ugv_omega=omega, ugv_offset_pos=offset_point(pose, config.offset),
        ugv_offset_vel=offset_vel, landed=landed, landing_signal=True, t=0.0, step=0,
        platform_height=config.platform_height)


SCENES = {"crowd": crowd, "platforms": platforms}
"""The samplers by name."""


def past_state(state: WorldState, watcher: Watcher, age: int,
               rng: np.random.Generator) -> WorldState:
    """A state ``age`` steps before ``state`` from which every agent reaches its point in
    ``state`` at no more than its worst speed: each flying UAV displaced by a random vector
    within its reach (a kinematic one's box of ``v_max`` per axis, often at its faces and
    corners; the quadrotor's ball of its worst speed); each UGV turned by up to
    ``omega_max`` times the age and its centre translated by what is left of its worst travel
    once its offset point's turn is counted (both stay within their reach); docked UAVs ride
    along, turning with their platform."""
    cfg = watcher.env_config
    n, e = state.n_pairs, age * cfg.dt

    def within(count: int, d: int, reach: float | Array) -> Array:
        v = rng.normal(size=(count, d))
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
        return v * np.reshape(reach, (-1, 1)) * rng.uniform(0.0, 1.0, (count, 1)) ** (1.0 / d)

    turn = rng.uniform(-1.0, 1.0, n) * min(cfg.omega_max * e, math.pi)
    chord = 2.0 * cfg.offset * np.abs(np.sin(0.5 * turn))  # the offset point's turn
    shift = within(n, 2, np.maximum(min(watcher.platform_speed, watcher.ugv_speed) * e - chord,
                                    0.0))
    now = np.asarray(state.ugv_pose)
    pose = now.copy()
    pose[:, :2] -= shift
    pose[:, 2] -= turn
    pos = np.asarray(state.uav_pos).copy()
    landed = np.asarray(state.landed)
    flying = int((~landed).sum())
    if watcher.dynamic:  # the quadrotor's velocity is not clipped per axis: its speed's ball
        pos[~landed] -= within(flying, 3, watcher.uav_speed * e)
    else:  # a kinematic UAV's is (its box); half of them at a corner or on a face of it
        step = rng.uniform(-1.0, 1.0, (flying, 3))
        edge = rng.random((flying, 3)) < 0.5
        step[edge] = np.sign(step[edge])
        pos[~landed] -= step * cfg.v_max * e
    arm = pos[landed, :2] - now[landed, :2]
    c, s = np.cos(turn[landed]), np.sin(turn[landed])  # turned back by the platform's turn
    pos[landed, :2] = pose[landed, :2] + np.column_stack([c * arm[:, 0] + s * arm[:, 1],
                                                          -s * arm[:, 0] + c * arm[:, 1]])
    return WorldState(
        uav_pos=pos, uav_vel=state.uav_vel, uav_att=state.uav_att, ugv_pose=pose,
        ugv_vel=state.ugv_vel, ugv_omega=state.ugv_omega,
        ugv_offset_pos=offset_point(pose, cfg.offset),
        ugv_offset_vel=state.ugv_offset_vel, landed=landed,
        landing_signal=state.landing_signal, t=state.t, step=state.step,
        platform_height=state.platform_height)


def check_state(state: WorldState, shield_filter: ShieldFilter, rng: np.random.Generator,
                report: SampledReport, age: int = 0) -> None:
    """Run the checks of the module docstring on one state, counting into ``report``
    (the filters' data ``age`` steps old: :func:`past_state`)."""
    cfg, watcher = shield_filter.env_config, shield_filter.watcher
    n = state.n_pairs
    ages = np.full(2 * n, age, dtype=int)
    if age:
        data = watcher.select(past_state(state, watcher, age, rng)).data
        sel = watcher.rows(state, data, ages, shield_filter.config.link.age_margin)
    else:
        sel = watcher.select(state)
    u_nominal = np.zeros((2 * n, 3))
    u_nominal[:n] = rng.uniform(-1.0, 1.0, (n, 3)) * cfg.v_max
    u_nominal[n:, :2] = state.ugv_offset_vel  # the UGVs keep driving (rammers ram)
    result, _ = shield_filter.filter(state, u_nominal, sel, ages)
    stages = shield_filter.stages(state, u_nominal, sel, ages)
    for stage in (stages.uav, stages.ugv):  # the very problems the filter solves
        p = stage.problem
        # the lemmas' command itself (stop, or the partial brake), not clipped into the bounds
        backup = (shield_filter.backup(state, stage.rows) if stage is stages.uav
                  else np.zeros((len(stage.rows), 3)))
        value = np.einsum("mcd,md->mc", p.A, backup) + p.b
        real = (np.abs(p.A).sum(axis=2) > 0) & ~stage.soft  # the funnel may give way
        inside = np.all((backup >= p.lo - TOL) & (backup <= p.hi + TOL), axis=1)
        bad_row = real & (value < -TOL)
        report.backup_failures += int(np.count_nonzero(bad_row.any(axis=1) | ~inside))
        if real.any():
            report.worst_backup_row = min(report.worst_backup_row, float(value[real].min()))
        for what, count in (("row", bad_row.any(axis=1)), ("bounds", ~inside)):
            if count.any():
                report.failures_by_kind[what] = report.failures_by_kind.get(what, 0) + int(
                    np.count_nonzero(count))
    status = result.status[result.filtered]
    report.relaxed += int(np.count_nonzero(status == Status.RELAXED))
    report.fallback += int(np.count_nonzero(status == Status.FALLBACK))
    overflow = bool(np.any(sel.data.overflow))
    report.overflow_samples += overflow
    if watcher.dynamic and age:  # the rows against platforms cover what their caps allow
        caps = np.minimum(sel.data.speed_cap, shield_filter.platform_caps(state, sel, ages))
        report.charge_failures += int(np.count_nonzero(platform_undercharged(
            state, shield_filter, stages.used.uav, caps, age)))
    if cfg.uav_model == "kinematic":
        outside = int(np.count_nonzero(successor_outside(state, shield_filter, result.u_safe)))
        report.successor_failures += outside
        report.overflow_successor_failures += outside if overflow else 0
    report.samples += 1
    report.agent_states += int(np.count_nonzero(result.filtered))


def platform_undercharged(state: WorldState, shield_filter: ShieldFilter, block: RowBlock,
                          caps: Array, age: int) -> Array:
    """(M,) the quadrotors of ``block`` (a late link's UAV rows, data ``age`` steps old) with a
    row against a platform or a docked UAV that charges less than its body may do under the
    UGVs' ``caps`` (2N,) m/s (``docs/shield.md``, section 7). A row ``grad.u + b >= 0`` charges
    the other body's velocity ``c = 2 rate grad.v + rate^2 h - k_vel (b + grad.v)`` (v the
    UAV's velocity, h >= 0 the row's level; no curvature term on a late link); over the true
    distance, at most ``|r| + rho`` (rho the body's reach over the age), that body adds at most
    ``4 rate (|r| + rho) V`` to the drive, V its speed bound: the cap (a docked UAV: times
    ``sqrt(1 + (land_tol_xy / offset)^2)``, it swings with the turn), and never more than it
    can move at all."""
    cfg, watcher = shield_filter.env_config, shield_filter.watcher
    n, rate = state.n_pairs, watcher.rate
    yielding = ((block.kind == AGO) | (block.kind == AA)) & (block.relax == RELAX_UNSHARED)
    m, c = np.nonzero(yielding)
    if len(m) == 0:
        return np.zeros(len(block.agents), dtype=bool)
    grad = block.A[m, c]
    mine = np.asarray(state.uav_vel)[block.agents[m]]
    g_v = np.einsum("pd,pd->p", grad, mine)
    level = np.maximum(block.h[m, c], 0.0)
    charge = 2.0 * rate * g_v + rate**2 * level - cfg.quad.k_vel * (block.b[m, c] + g_v)
    kind, other = block.kind[m, c], block.other[m, c]
    docked = kind == AA
    reach = watcher.reach(kind, docked, age * cfg.dt)
    ugv = np.where(docked, other + n, other)
    speed = np.where(docked, np.minimum(caps[ugv] * math.hypot(1.0, cfg.land_tol_xy / cfg.offset),
                                        watcher.docked_top_speed),
                     np.minimum(caps[ugv], watcher.platform_speed))
    far = 0.5 * np.linalg.norm(grad, axis=1) + reach
    short = charge < 4.0 * rate * far * speed - 1e-6 * (1.0 + charge)
    out = np.zeros(len(block.agents), dtype=bool)
    out[m[short]] = True
    return out


def successor_outside(state: WorldState, shield_filter: ShieldFilter, u_safe: Array) -> Array:
    """(2N,) agents whose successor under the commands u_safe (2N, 3) m/s (kinematic UAVs; the
    UGVs' unicycle step as the env takes it) leaves the shield's set: a flying UAV closer than
    the shield's radius to another UAV (docked ones included) or another platform, or outside
    the shield's box; a UGV's offset point closer than its radius to another's."""
    cfg, watcher = shield_filter.env_config, shield_filter.watcher
    n = state.n_pairs
    applied = shield_filter.env_velocity(u_safe[n:, :2], cfg.v_ugv_max)
    move = shield_filter._forecast(state, applied, u_safe[:n])
    flying = ~np.asarray(state.landed)
    uav = np.asarray(state.uav_pos) + np.where(flying[:, None], u_safe[:n] * cfg.dt, move.docked)
    moved = move.plan.step.pose  # type: ignore[union-attr]
    top = np.column_stack([moved[:, :2], np.full(n, cfg.platform_height)])
    offset = offset_point(moved, cfg.offset)
    out = np.zeros(2 * n, dtype=bool)

    def close(a: Array, b: Array, radius: float) -> Array:
        d2 = np.sum((a[:, None] - b[None]) ** 2, axis=-1)
        np.fill_diagonal(d2, np.inf)
        return d2 < radius**2 - TOL

    aa = close(uav, uav, watcher.radius[AA]) & (flying[:, None] | flying[None, :])
    ago = close(uav, top, watcher.radius[AGO])  # the own platform is the diagonal
    box = watcher.uav_box
    out[:n] = flying & (aa.any(axis=1) | ago.any(axis=1) | np.any(
        (uav < box.lower - TOL) | (uav > box.upper + TOL), axis=1))
    if watcher.platform_yields(shield_filter.config.link.age_margin):  # its funnel is hard
        rel = uav - top
        l2 = rel[:, 0] ** 2 + rel[:, 1] ** 2
        funnel = rel[:, 2] - cfg.beta * cfg.alpha * l2 * np.exp(-cfg.alpha * l2) - watcher.gamma
        out[:n] |= flying & (funnel < -TOL)
    out[n:] = close(offset, offset, watcher.radius[GG]).any(axis=1)
    return out


def run(model: str, agent_states: int, n_pairs: int, seed: int = 0,
        scene: str = "crowd", age: int = 0, capacity: int | None = None) -> SampledReport:
    """Check at least ``agent_states`` filtered agent-states of ``scene`` states of
    ``n_pairs`` pairs, the filters' data ``age`` steps old (a late link), at the shield's
    ``capacity`` (None: its default for the link)."""
    config = EnvConfig(n_pairs=n_pairs, uav_model=model)
    shield = ShieldConfig(capacity=capacity,
                          link=LinkConfig(latency=age) if age else LinkConfig())
    shield_filter = ShieldFilter(config, shield, Watcher(config, shield))
    rng = np.random.default_rng(seed)
    report = SampledReport(f"{model} {scene}" + (f" age {age}" if age else ""))
    sample = SCENES[scene]
    start = time.perf_counter()
    while report.agent_states < agent_states:
        check_state(sample(config, shield, rng), shield_filter, rng, report, age)
    report.seconds = time.perf_counter() - start
    return report


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.sampled", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", choices=("kinematic", "dynamic"), default="dynamic")
    p.add_argument("--states", type=int, default=100_000, help="agent-states to check")
    p.add_argument("--pairs", type=int, default=16, help="UAVs per sampled crowd")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene", choices=tuple(SCENES), default="crowd")
    p.add_argument("--age", type=int, default=0, help="steps of age of the filters' data")
    p.add_argument("--capacity", type=int, default=None,
                   help="ShieldConfig.capacity (default: the shield's for the link)")
    a = p.parse_args(argv)
    if a.age < 0:
        p.error(f"--age must be >= 0, got {a.age}")
    report = run(a.model, a.states, a.pairs, a.seed, a.scene, a.age, a.capacity)
    print(report.line())
    if report.failures_by_kind:
        print("backup failures by row kind:", report.failures_by_kind)
    return 1 if report.failures else 0


if __name__ == "__main__":
    sys.exit(main())
