"""``python -m benchmarks.sampled``: the shield's lemmas 1 and 2 checked on sampled states.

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
3. *successor* (kinematic UAVs): one step of the env's own model under the filtered command
   keeps every pair at least the shield's radius apart and every UAV inside the shield's box
   (up to 1e-9). The quadrotor's rows are exact for its first-order velocity loop only: its
   successor is judged by the attack campaign's measured tube, not here.

Usage::

    python -m benchmarks.sampled --model dynamic --states 1000000
    python -m benchmarks.sampled --model kinematic --states 1000000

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
from shields.filter import ShieldFilter, box_bounds
from shields.qp import Status
from shields.watcher import AA, PAD, Watcher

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
    worst_backup_row: float = math.inf
    seconds: float = 0.0
    failures_by_kind: dict[str, int] = field(default_factory=dict)

    @property
    def failures(self) -> int:
        return self.backup_failures + self.relaxed + self.fallback + self.successor_failures

    def line(self) -> str:
        return (f"{self.model}: {self.agent_states} agent-states in {self.samples} samples "
                f"({self.seconds:.0f} s): backup fails {self.backup_failures}, relaxed "
                f"{self.relaxed}, fallback {self.fallback}, successor fails "
                f"{self.successor_failures}; smallest backup row value "
                f"{self.worst_backup_row:.3g}")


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
    xy = np.column_stack([gb[1] - (k % side) * spacing, gb[3] - (k // side) * spacing])
    pose = np.column_stack([xy, np.zeros(n)])
    zeros = np.zeros((n, 2))
    return WorldState(
        uav_pos=pos, uav_vel=vel, uav_att=np.zeros((n, 3)), ugv_pose=pose, ugv_vel=zeros,
        ugv_omega=np.zeros(n), ugv_offset_pos=offset_point(pose, config.offset),
        ugv_offset_vel=zeros, landed=np.zeros(n, dtype=bool), landing_signal=False, t=0.0,
        step=0, platform_height=config.platform_height)


def check_state(state: WorldState, shield_filter: ShieldFilter, rng: np.random.Generator,
                report: SampledReport) -> None:
    """Run the three checks of the module docstring on one state, counting into ``report``."""
    cfg, watcher = shield_filter.env_config, shield_filter.watcher
    n = state.n_pairs
    sel = watcher.select(state)
    u_nominal = np.zeros((2 * n, 3))
    u_nominal[:n] = rng.uniform(-1.0, 1.0, (n, 3)) * cfg.v_max
    result, used = shield_filter.filter(state, u_nominal, sel, np.zeros(2 * n, dtype=int))
    block = used.uav
    if cfg.uav_model == "dynamic":
        backup = (1.0 - 2.0 * watcher.rate / cfg.quad.k_vel) * state.uav_vel[block.agents]
    else:
        backup = np.zeros((len(block.agents), 3))
    value = np.einsum("mcd,md->mc", block.A, backup) + block.b
    real = block.kind != PAD
    lo, hi = box_bounds(block, cfg.v_max, used.data.speed_cap[block.agents])
    inside = np.all((backup >= lo - TOL) & (backup <= hi + TOL), axis=1)
    bad_row = real & (value < -TOL)
    failed = bad_row.any(axis=1) | ~inside
    report.backup_failures += int(np.count_nonzero(failed))
    if real.any():
        report.worst_backup_row = min(report.worst_backup_row, float(value[real].min()))
    for code in np.unique(block.kind[bad_row]):
        name = ("pad", "box", "AGC", "AA", "AGO", "GG")[int(code)]
        report.failures_by_kind[name] = report.failures_by_kind.get(name, 0) + int(
            np.count_nonzero(block.kind[bad_row] == code))
    status = result.status[:n]
    report.relaxed += int(np.count_nonzero(status == Status.RELAXED))
    report.fallback += int(np.count_nonzero(status == Status.FALLBACK))
    if cfg.uav_model == "kinematic":
        nxt = state.uav_pos + result.u_safe[:n] * cfg.dt
        radius = watcher.radius[AA]
        d2 = np.sum((nxt[:, None] - nxt[None]) ** 2, axis=-1)
        np.fill_diagonal(d2, np.inf)
        box = watcher.uav_box
        out = (np.min(d2, axis=1) < radius**2 - TOL) | np.any(
            (nxt < box.lower - TOL) | (nxt > box.upper + TOL), axis=1)
        report.successor_failures += int(np.count_nonzero(out))
    report.samples += 1
    report.agent_states += n


def run(model: str, agent_states: int, n_pairs: int, seed: int = 0) -> SampledReport:
    """Check at least ``agent_states`` agent-states of crowds of ``n_pairs`` UAVs."""
    config = EnvConfig(n_pairs=n_pairs, uav_model=model)
    shield = ShieldConfig()
    shield_filter = ShieldFilter(config, shield, Watcher(config, shield))
    rng = np.random.default_rng(seed)
    report = SampledReport(model)
    start = time.perf_counter()
    while report.agent_states < agent_states:
        check_state(crowd(config, shield, rng), shield_filter, rng, report)
    report.seconds = time.perf_counter() - start
    return report


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.sampled", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", choices=("kinematic", "dynamic"), default="dynamic")
    p.add_argument("--states", type=int, default=100_000, help="agent-states to check")
    p.add_argument("--pairs", type=int, default=16, help="UAVs per sampled crowd")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    report = run(a.model, a.states, a.pairs, a.seed)
    print(report.line())
    if report.failures_by_kind:
        print("backup failures by row kind:", report.failures_by_kind)
    return 1 if report.failures else 0


if __name__ == "__main__":
    sys.exit(main())
