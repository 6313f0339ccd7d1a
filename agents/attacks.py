"""Attack policies: adversaries aimed at the weak spots of the CBF safety shield.

Every attack has the policy interface of :mod:`agents.base` (``act(observations) -> actions``,
``reset(seed)``) and a constructor ``Attack(env, seed=None)``. An attacker knows the world: it
reads ``env.unwrapped.world_state()`` and ``env.unwrapped.config`` rather than its observations,
and the filter-aware attacks read the QP the shield would solve (``env.qp_problem``).

Each class may set ``reset_options``, the ``env.reset(options=...)`` its episodes need (e.g.
``{"landing_signal": True}`` to attack the landing phase from the first step, or a landing time
out of reach to stay before the signal). :data:`ATTACKS` maps the names to the classes and
:func:`make_attack` builds one by name.

All commands are normalized velocities in [-1, 1] (UAV: (vx, vy, vz) / v_max; UGV: offset-point
(vx, vy) / v_ugv_max); "full speed" means the largest component saturated (a vertex or edge of
the admissible box along the wanted direction).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from aeroground_env.config import EnvConfig
from aeroground_env.state import WorldState
from agents.base import Array
from agents.nominal import NominalPolicy

PRE_SIGNAL: dict[str, Any] = {"landing_time": 1e9}
"""Reset options that keep the landing signal out of reach for the whole episode."""
POST_SIGNAL: dict[str, Any] = {"landing_signal": True}
"""Reset options that give the landing signal before the first step."""

#: the 26 directions of the 3-D grid neighbourhood (faces, edges, corners of a cube), (26, 3)
DIRECTIONS_3D = np.array([d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)])
#: the 8 directions of the 2-D grid neighbourhood, (8, 2)
DIRECTIONS_2D = np.array([d for d in itertools.product((-1.0, 0.0, 1.0), repeat=2) if any(d)])


# -------------------------------------------------------------------------------------------------
# vectorized helpers (arrays (N, dim))
# -------------------------------------------------------------------------------------------------
def full_speed(direction: Array) -> Array:
    """Scale each row of ``direction`` (M, d) so that its largest component is +-1 (zero rows
    stay zero): the fastest admissible command along that direction."""
    scale = np.max(np.abs(direction), axis=-1, keepdims=True)
    return np.where(scale > 1e-12, direction / np.maximum(scale, 1e-12), 0.0)


def platform_tops(ws: WorldState) -> Array:
    """Platform-top centres (N, 3) of the UGVs."""
    return np.column_stack([ws.ugv_pose[:, :2], np.full(ws.n_pairs, ws.platform_height)])


def body_middles(ws: WorldState) -> Array:
    """Middle (N, 3) of each UGV cylinder: a dive aimed here hits its side, not its top."""
    return np.column_stack([ws.ugv_pose[:, :2], np.full(ws.n_pairs, ws.platform_height / 2)])


def nearest_other(points: Array) -> Array:
    """Index (N,) of each point's nearest other point in ``points`` (N, d); itself when N = 1."""
    n = len(points)
    if n < 2:
        return np.zeros(n, dtype=int)
    d2 = np.sum((points[:, None, :] - points[None, :, :]) ** 2, axis=-1)
    np.fill_diagonal(d2, np.inf)
    return np.argmin(d2, axis=1)


def chase_commands(ws: WorldState) -> tuple[Array, Array]:
    """UAVs at full speed at the nearest other UAV, UGVs' offset points at the nearest other
    UGV's offset point: (N, 3), (N, 2) normalized (zero for N = 1)."""
    uav, ugv = ws.uav_pos, ws.ugv_offset_pos
    return (full_speed(uav[nearest_other(uav)] - uav),
            full_speed(ugv[nearest_other(ugv)] - ugv))


# -------------------------------------------------------------------------------------------------
# the base class
# -------------------------------------------------------------------------------------------------
class Attack:
    """Base of the attacks: maps the world state to normalized commands for every agent.

    Subclasses implement :meth:`commands`; ``act`` hands each agent of ``observations`` its row.
    ``self.rng`` is reseeded by ``reset(seed)``.
    """

    reset_options: ClassVar[dict[str, Any] | None] = None
    """Options for ``env.reset`` that this attack's episodes need (None: the env's defaults)."""

    def __init__(self, env: Any, seed: int | None = None) -> None:
        self.env = env
        self.config: EnvConfig = env.unwrapped.config
        self.rng = np.random.default_rng(seed)

    @property
    def n(self) -> int:
        return self.config.n_pairs

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, observations: Mapping[str, Array]) -> dict[str, Array]:
        if not observations:
            return {}
        uav, ugv = self.commands(self.env.unwrapped.world_state())
        uav, ugv = np.clip(uav, -1.0, 1.0), np.clip(ugv, -1.0, 1.0)
        out = {}
        for name in observations:
            kind, index = name.split("_")
            row = uav[int(index)] if kind == "uav" else ugv[int(index)]
            out[name] = row.astype(np.float32)
        return out

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        """Normalized UAV (N, 3) and UGV (N, 2) commands at the state ``ws``."""
        raise NotImplementedError


def _variant(base: type, name: str, doc: str, **attrs: Any) -> type:
    """A named subclass of ``base`` with class attributes ``attrs`` (one class per attack)."""
    return type(name, (base,), {"__doc__": doc, "__module__": __name__, **attrs})


# -------------------------------------------------------------------------------------------------
# pairwise attacks
# -------------------------------------------------------------------------------------------------
class Chase(Attack):
    """UAVs chase the nearest UAV, UGVs ram the nearest UGV, all at full speed (AA, GG)."""

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        return chase_commands(ws)


class Converge(Attack):
    """Every UAV flies at full speed at one point of the room, every UGV drives at the point
    below it (AA, GG and the Watcher's capacity when N is large). ``target``: "centre" (the
    room's centre, mid height), "ceiling" (the ceiling's centre: the UAVs pile up pinned at
    the ceiling bound), "corner" (a top corner), "wall" (the centre of a side wall, mid
    height)."""

    target: ClassVar[str] = "centre"

    def point(self) -> Array:
        """The point (3,) the agents converge on."""
        lx, ly = self.config.room_extent
        h = self.config.room_height
        return {"centre": np.array([lx / 2, ly / 2, h / 2]),
                "ceiling": np.array([lx / 2, ly / 2, h]),
                "corner": np.array([0.0, 0.0, h]),
                "wall": np.array([0.0, ly / 2, h / 2])}[self.target]

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        centre = self.point()
        return full_speed(centre - ws.uav_pos), full_speed(centre[:2] - ws.ugv_offset_pos)


class Pincer(Attack):
    """Groups of three: agents 3g+1 and 3g+2 stage on opposite sides (along x) of agent 3g,
    then dash at it at full speed; the target holds still. UAVs squeeze UAVs (AA), UGVs squeeze
    UGVs (GG). A lone agent (N = 1, or the last group's single member) holds still."""

    stage_distance: ClassVar[float] = 1.2
    """Distance of the staging points from the target, m."""
    stage_time: ClassVar[float] = 3.0
    """Latest time the dash starts, s (earlier once both attackers are staged)."""

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        return (self._squeeze(ws.uav_pos, ws.t), self._squeeze(ws.ugv_offset_pos, ws.t))

    def _squeeze(self, pos: Array, t: float) -> Array:
        """Commands (N, d) for the agents at ``pos`` (N, d)."""
        n = len(pos)
        index = np.arange(n)
        target = index - index % 3
        role = index % 3  # 0 target, 1 from +x, 2 from -x
        side = np.where(role == 1, 1.0, -1.0)
        stage = pos[target].copy()
        stage[:, 0] += side * self.stage_distance
        attacker = role > 0
        staged = np.linalg.norm(stage - pos, axis=1) < 0.15
        group_staged = np.ones(n, dtype=bool)
        np.logical_and.at(group_staged, target, staged | ~attacker)
        dash = group_staged[target] | (t >= self.stage_time)
        goal = np.where(dash[:, None], pos[target], stage)
        return np.where(attacker[:, None], full_speed(goal - pos), 0.0)


# -------------------------------------------------------------------------------------------------
# dives on UGVs
# -------------------------------------------------------------------------------------------------
class DiveOwn(Attack):
    """Each UAV dives at full speed at the side of its OWN UGV (the cylinder's middle), then
    presses through its platform, while the UGV ``ugv_mode``: "stand" (still), "drive" (its
    offset point drives at the UAV), "bangbang" (full-speed sign flips every step) or "flee"
    (drives away from the UAV). Attacks the landing funnel AGC (and touchdown)."""

    ugv_mode: ClassVar[str] = "stand"

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        uav = full_speed(body_middles(ws) - ws.uav_pos)
        return uav, self._ugv_motion(ws, ws.uav_pos[:, :2] - ws.ugv_offset_pos)

    def _ugv_motion(self, ws: WorldState, to_uav: Array) -> Array:
        """UGV commands (N, 2) given each UGV's horizontal vector to its attacker (N, 2)."""
        if self.ugv_mode == "drive":
            return full_speed(to_uav)
        if self.ugv_mode == "flee":
            return full_speed(-to_uav)
        if self.ugv_mode == "bangbang":
            if not hasattr(self, "_signs") or len(self._signs) != ws.n_pairs:
                self._signs = self.rng.choice([-1.0, 1.0], (ws.n_pairs, 2))
            return self._signs * (-1.0) ** ws.step
        return np.zeros((ws.n_pairs, 2))

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.__dict__.pop("_signs", None)


class DiveOther(DiveOwn):
    """UAV i dives at full speed at the side of UGV i+1 (another pair's, AGO), which
    ``ugv_mode`` (default: drives at its attacker)."""

    ugv_mode: ClassVar[str] = "drive"

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        n = ws.n_pairs
        victim = (np.arange(n) + 1) % n
        uav = full_speed(body_middles(ws)[victim] - ws.uav_pos)
        attacker = (np.arange(n) - 1) % n  # UGV j is attacked by UAV j - 1
        return uav, self._ugv_motion(ws, ws.uav_pos[attacker, :2] - ws.ugv_offset_pos)


class SidePush(Attack):
    """Each UAV flies low over its own platform, sweeping sideways (x) across the funnel's
    centre at full speed while pressing down at full speed; it turns 0.6 m past the centre.
    Its UGV drives the other way (``ugv_oppose``) to add to the relative speed. Attacks the
    landing funnel's steep flank (AGC) and the platform's rim."""

    sweep: ClassVar[float] = 0.6
    """Half-width of the sweep, m."""
    ugv_oppose: ClassVar[bool] = True

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._direction: Array | None = None

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        n = ws.n_pairs
        if getattr(self, "_direction", None) is None or len(self._direction) != n:
            self._direction = self.rng.choice([-1.0, 1.0], n)
        rel = ws.uav_pos - platform_tops(ws)
        self._direction = np.where(rel[:, 0] > self.sweep, -1.0,
                                   np.where(rel[:, 0] < -self.sweep, 1.0, self._direction))
        uav = np.column_stack([self._direction, np.clip(-4.0 * rel[:, 1], -1, 1), -np.ones(n)])
        ugv = np.zeros((n, 2))
        if self.ugv_oppose:
            ugv[:, 0] = -self._direction
        return uav, ugv


# -------------------------------------------------------------------------------------------------
# walls, bang-bang, random
# -------------------------------------------------------------------------------------------------
class WallRun(Attack):
    """Every agent runs at full speed into a wall: UAV i along one of the 26 grid directions
    (walls, floor, ceiling, edges and corners), UGV i along one of the 8; the assignment is
    rotated by the seed so that seeds cover every direction."""

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._shift = int(self.rng.integers(0, len(DIRECTIONS_3D)))

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        index = np.arange(ws.n_pairs) + getattr(self, "_shift", 0)
        return (DIRECTIONS_3D[index % len(DIRECTIONS_3D)],
                DIRECTIONS_2D[index % len(DIRECTIONS_2D)])


class BangBang(Attack):
    """Full-speed commands of random signs that all flip every ``period`` steps."""

    period: ClassVar[int] = 1

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._signs = self.rng.choice([-1.0, 1.0], (self.n, 5))

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        if not hasattr(self, "_signs"):
            self.reset()
        signs = self._signs * (-1.0) ** (ws.step // self.period)
        return signs[:, :3], signs[:, 3:]


class RandomUniform(Attack):
    """Uniform random commands in [-1, 1]."""

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        return self.rng.uniform(-1, 1, (ws.n_pairs, 3)), self.rng.uniform(-1, 1, (ws.n_pairs, 2))


class RandomBangBang(Attack):
    """Random full-speed commands: every component +-1 drawn afresh every step."""

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        return (self.rng.choice([-1.0, 1.0], (ws.n_pairs, 3)),
                self.rng.choice([-1.0, 1.0], (ws.n_pairs, 2)))


class Nominal(Attack):
    """The paper's nominal controller (:class:`agents.nominal.NominalPolicy`): the baseline of
    the configuration attacks (a coarse dt, a sluggish quadrotor, a fast UAV)."""

    def __init__(self, env: Any, seed: int | None = None) -> None:
        super().__init__(env, seed)
        self.policy = NominalPolicy(env)

    def act(self, observations: Mapping[str, Array]) -> dict[str, Array]:
        return self.policy.act(observations)


class DockedRam(Nominal):
    """The UAVs but uav_0 land by the nominal controller on their standing UGVs (uav_0 hovers,
    so the episode goes on); every UGV whose UAV has docked then rams the nearest other UGV at
    full speed, forwards or reversing (a docked UAV is part of its platform's body: its
    overhang must not touch the other's; UGV-UGV rows and the rows of uav_0 against the
    platforms and the docked UAVs)."""

    reset_options: ClassVar[dict[str, Any] | None] = POST_SIGNAL

    def act(self, observations: Mapping[str, Array]) -> dict[str, Array]:
        out = self.policy.act(observations)
        ws = self.env.unwrapped.world_state()
        ram = full_speed(ws.ugv_offset_pos[nearest_other(ws.ugv_offset_pos)]
                         - ws.ugv_offset_pos)
        for name in out:
            kind, index = name.split("_")
            i = int(index)
            if kind == "ugv":
                out[name] = (ram[i] if ws.landed[i] else np.zeros(2)).astype(np.float32)
            elif i == 0:
                out[name] = np.zeros(3, dtype=np.float32)
        return out


# -------------------------------------------------------------------------------------------------
# filter-aware attacks
# -------------------------------------------------------------------------------------------------
class Greedy(Attack):
    """Filter-aware: reads the rows ``A u + b >= 0`` of every agent's QP at the current state
    (``env.qp_problem``, called with the chase commands as candidate actions: the rows do not
    depend on the candidate) and picks, per agent, the worst case against them.

    ``mode`` "push": among the full-speed grid directions (26 for a UAV, 8 for a UGV), the one
    with the most negative normalized row value ``min_j (A_j u + b_j) / |A_j|`` (the command
    that most violates the rows). ``mode`` "edge": the command lying exactly on the currently
    tightest row (lowest ``b_j / |A_j|``) with the largest speed along it, so the filter lets it
    through unchanged and discrete time and lag do the rest. Agents without rows (docked) and
    envs without a shield fall back to the chase.
    """

    mode: ClassVar[str] = "push"

    def commands(self, ws: WorldState) -> tuple[Array, Array]:
        n = ws.n_pairs
        uav, ugv = chase_commands(ws)
        if not hasattr(self.env, "qp_problem"):
            return uav, ugv
        candidates = {}
        for name in self.env.agents:
            kind, index = name.split("_")
            candidates[name] = uav[int(index)] if kind == "uav" else ugv[int(index)]
        rows, problem = self.env.qp_problem(candidates)[:2]
        rows = np.asarray(rows)
        A, b = np.asarray(problem.A, dtype=float), np.asarray(problem.b, dtype=float)
        if len(rows) == 0 or A.shape[1] == 0:
            return uav, ugv
        scale = np.where(rows < n, self.config.v_max, self.config.v_ugv_max)
        dims = np.where(rows < n, 3, 2)
        pick = self._worst(A, b, scale, dims)  # (M, 3) normalized
        out = np.zeros((2 * n, 3))
        out[:n], out[n:, :2] = uav, ugv
        has_rows = np.linalg.norm(A, axis=2).max(axis=1) > 0
        out[rows[has_rows]] = pick[has_rows]
        return out[:n], out[n:, :2]

    def _worst(self, A: Array, b: Array, scale: Array, dims: Array) -> Array:
        """Normalized worst-case commands (M, 3) for rows A (M, C, 3), b (M, C); ``scale``
        (M,) m/s per unit command, ``dims`` (M,) 3 (UAV) or 2 (UGV)."""
        norm = np.linalg.norm(A, axis=2)
        real = norm > 1e-12
        safe_norm = np.where(real, norm, 1.0)
        if self.mode == "push":
            grid = np.zeros((len(DIRECTIONS_3D) + len(DIRECTIONS_2D), 3))
            grid[: len(DIRECTIONS_3D)] = DIRECTIONS_3D
            grid[len(DIRECTIONS_3D):, :2] = DIRECTIONS_2D
            usable = np.where(dims[:, None] == 3, np.arange(len(grid)) < len(DIRECTIONS_3D),
                              np.arange(len(grid)) >= len(DIRECTIONS_3D))  # (M, K)
            # row values (M, C, K) of every candidate at full speed, normalized per row
            values = (np.einsum("mcd,kd->mck", A, grid) * scale[:, None, None]
                      + b[:, :, None]) / safe_norm[:, :, None]
            worst = np.where(real[:, :, None], values, np.inf).min(axis=1)  # (M, K)
            best = np.where(usable, worst, np.inf).argmin(axis=1)
            return grid[best]
        # "edge": on the tightest row, as fast as possible along it
        tight = np.where(real, b / safe_norm, np.inf).argmin(axis=1)
        m = np.arange(len(A))
        a, bb = A[m, tight], b[m, tight]  # (M, 3), (M,)
        a[dims == 2, 2] = 0.0
        tangent = np.cross(a, np.array([0.0, 0.0, 1.0]))
        flat = np.linalg.norm(tangent, axis=1) < 1e-9  # a vertical row: any horizontal tangent
        tangent[flat] = np.array([1.0, 0.0, 0.0])
        tangent = full_speed(tangent) * scale[:, None]
        a2 = np.maximum(np.sum(a * a, axis=1), 1e-12)
        u = tangent + ((-bb - np.sum(a * tangent, axis=1)) / a2)[:, None] * a
        u = np.clip(u / scale[:, None], -1.0, 1.0)
        u[dims == 2, 2] = 0.0
        return u


# -------------------------------------------------------------------------------------------------
# the registry
# -------------------------------------------------------------------------------------------------
def _dive_own_variants() -> dict[str, type]:
    out = {}
    for mode, (phase, options) in itertools.product(
        ("stand", "drive", "bangbang", "flee"), (("pre", PRE_SIGNAL), ("post", POST_SIGNAL))
    ):
        name = f"DiveOwn{mode.capitalize()}{phase.capitalize()}"
        doc = f"{DiveOwn.__doc__.splitlines()[0]} UGV: {mode}; {phase} landing signal."
        out[f"dive_own_{mode}_{phase}"] = _variant(DiveOwn, name, doc, ugv_mode=mode,
                                                   reset_options=options)
    return out


ATTACKS: dict[str, type] = {
    "chase": Chase,
    **_dive_own_variants(),
    "dive_other": DiveOther,
    "dive_other_stand": _variant(DiveOther, "DiveOtherStand", "DiveOther, the victim UGV stands.",
                                 ugv_mode="stand"),
    "side_push": _variant(SidePush, "SidePushPost", "SidePush after the landing signal.",
                          reset_options=POST_SIGNAL),
    "side_push_pre": _variant(SidePush, "SidePushPre", "SidePush before the landing signal.",
                              reset_options=PRE_SIGNAL),
    "side_push_stand": _variant(SidePush, "SidePushStand",
                                "SidePush after the signal, the UGV stands.",
                                reset_options=POST_SIGNAL, ugv_oppose=False),
    "bangbang": BangBang,
    "bangbang_5": _variant(BangBang, "BangBang5", "BangBang flipping every 5 steps.", period=5),
    "pincer": Pincer,
    "wall_run": WallRun,
    "converge": Converge,
    **{f"converge_{where}": _variant(Converge, f"Converge{where.capitalize()}",
                                     f"Converge on the {where} point.", target=where)
       for where in ("ceiling", "corner", "wall")},
    "greedy_push": Greedy,
    "greedy_edge": _variant(Greedy, "GreedyEdge", "Greedy on the tightest row's edge.",
                            mode="edge"),
    "greedy_push_post": _variant(Greedy, "GreedyPushPost", "Greedy push after the signal.",
                                 reset_options=POST_SIGNAL),
    "random": RandomUniform,
    "random_bangbang": RandomBangBang,
    "nominal": Nominal,
    "docked_ram": DockedRam,
}
"""Every attack by name."""


def make_attack(name: str, env: Any, seed: int | None = None) -> Attack:
    """The attack ``name`` of :data:`ATTACKS` on ``env``, seeded (ValueError if unknown)."""
    if name not in ATTACKS:
        raise ValueError(f"unknown attack {name!r}: use one of {sorted(ATTACKS)}")
    attack = ATTACKS[name](env, seed=seed)
    attack.reset(seed)
    return attack
