"""Configuration of the AeroGround world: one frozen dataclass, validated on construction.

All quantities are SI (metres, seconds, radians, kilograms). Variants are made with
:func:`dataclasses.replace`, which re-runs the validation.

The paper's two assumptions are checked here (``ValueError`` naming the field):

* Assumption 1 (minimum distance): ``s_g > s_ag > s_a``. Because the GG barrier acts on the NID
  offset points, two UGV *centres* may come as close as ``s_g - 2 offset``; a UAV landed on one of
  them must still respect the other's AGO radius, so we check the offset-space form
  ``s_g - 2 offset > s_ag > s_a`` (it implies the paper's).
* Assumption 2 (UGV slower than UAV): the UGV's centre velocity components must stay below the
  UAV's per-axis limit ``v_max``. With the offset point commanded inside
  ``[-v_ugv_max, v_ugv_max]^2`` a centre velocity component reaches at most
  ``(1 + sqrt 2) / 2 * v_ugv_max``, which is what we check.

Each safety radius must also cover the bodies' collision distance (otherwise the barriers could
be satisfied while bodies overlap): ``s_a >= 2 uav_radius``,
``s_ag >= uav_radius + hypot(ugv_radius, platform_height)`` (a sphere around the platform-top
centre that contains the whole UGV cylinder) and ``s_g >= 2 (ugv_radius + offset)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal

UavModel = Literal["dynamic", "kinematic"]
UAV_MODELS: tuple[str, ...] = ("dynamic", "kinematic")

#: largest (rate x sub-step) of the quadrotor's loops the Euler integrator is allowed
SUBSTEP_LIMIT = 0.5
#: bound on a UGV centre velocity component when the offset point moves inside the speed box
UGV_CENTRE_SPEED_FACTOR = (1.0 + math.sqrt(2.0)) / 2.0


@dataclass(frozen=True)
class QuadrotorParams:
    """Rigid-body quadrotor of ``eq:uav_model`` and its cascaded low-level controller."""

    mass: float = 1.0
    """m, kg."""
    inertia: tuple[float, float, float] = (0.01, 0.01, 0.02)
    """Principal moments of inertia (Ixx, Iyy, Izz), kg m^2."""
    gravity: float = 9.81
    """g, m/s^2 (the paper's G = [0, 0, -g])."""
    max_thrust: float = 2.0
    """Thrust limit as a multiple of the weight m g."""
    max_tilt: float = 0.6
    """Largest roll/pitch the controller commands, rad."""
    k_vel: float = 8.0
    """Velocity-loop gain, 1/s: desired acceleration = k_vel (u_cmd - v)."""
    att_freq: float = 30.0
    """Natural frequency of the attitude loop, rad/s (critically damped)."""
    n_substeps: int = 5
    """Physics sub-steps per env step (the low-level controller runs at this rate: 100 Hz with
    the default dt; 40 sub-steps change the velocity response by under 0.01 m/s)."""

    def __post_init__(self) -> None:
        _check_positive(self, ("mass", "gravity", "max_thrust", "max_tilt", "k_vel", "att_freq"))
        if len(self.inertia) != 3 or min(self.inertia) <= 0:
            raise ValueError(f"quad.inertia must be 3 positive moments, got {self.inertia!r}")
        if self.max_thrust <= 1.0:
            raise ValueError(f"quad.max_thrust must exceed 1 (the weight), got {self.max_thrust}")
        if not 0.0 < self.max_tilt < math.pi / 2:
            raise ValueError(f"quad.max_tilt must be in (0, pi/2), got {self.max_tilt}")
        _check_int(self, "n_substeps", 1)


@dataclass(frozen=True)
class RewardWeights:
    """Per-agent shaped reward, see :func:`aeroground_env.rewards.compute_rewards`."""

    track: float = 0.1
    """Per-step penalty per metre of task tracking error (UAV before the signal, UGV always)."""
    approach: float = 0.1
    """Per-step penalty per metre from the landing point after the landing signal (UAV)."""
    landing_bonus: float = 10.0
    """Paid once, on the step a UAV docks on its UGV."""
    collision_penalty: float = 10.0
    """Per body this agent overlaps on a step (any kind, walls included)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if not getattr(self, f.name) >= 0:
                raise ValueError(f"reward.{f.name} must be >= 0, got {getattr(self, f.name)}")


@dataclass(frozen=True)
class EnvConfig:
    """Every parameter of the AeroGround world (SI units). Frozen; validated on construction."""

    # --- scenario ------------------------------------------------------------------------------
    n_pairs: int = 4
    """N, the number of UAV-UGV pairs (agents uav_0..uav_{N-1}, ugv_0..ugv_{N-1})."""
    dt: float = 0.05
    """Control period: one env step, s."""
    max_cycles: int = 800
    """Steps before every agent is truncated."""
    uav_model: UavModel = "dynamic"
    """'dynamic': rigid-body quadrotor + low-level controller; 'kinematic': p' = u exactly."""
    landing_time: float = 15.0
    """Time of the landing signal, s (also triggerable with ``trigger_landing()`` or
    ``reset(options={"landing_time": t})``)."""
    stop_when_landed: bool = True
    """End the episode (UGVs terminate) once every UAV has docked."""

    # --- safety radii of the paper (barrier level sets) -----------------------------------------
    s_a: float = 0.5
    """UAV-UAV safety radius between centres, m (``eq:aa_cons``)."""
    s_ag: float = 0.75
    """UAV vs other UGV safety radius, UAV centre to platform-top centre, m (``eq:ago_cons``)."""
    s_g: float = 1.0
    """UGV-UGV safety radius between NID offset points, m (``eq:gg_cons``)."""
    wall_margin: float = 0.1
    """Clearance kept between a body's surface and a wall or the ceiling, m (``eq:box_cons``)."""

    # --- bodies ---------------------------------------------------------------------------------
    uav_radius: float = 0.15
    """UAV body sphere radius, m."""
    ugv_radius: float = 0.25
    """UGV body cylinder radius, m."""
    platform_height: float = 0.25
    """Height of the UGV's landing platform (top of its cylinder), m."""

    # --- speeds and UGV kinematics --------------------------------------------------------------
    v_max: float = 1.0
    """UAV velocity limit per axis, m/s (admissible set U_a = [-v_max, v_max]^3)."""
    v_ugv_max: float = 0.5
    """UGV offset-point velocity limit per axis, m/s (U_g = [-v_ugv_max, v_ugv_max]^2)."""
    omega_max: float = 8.0
    """UGV yaw-rate limit, rad/s."""
    wheel_speed_max: float = 1.2
    """Wheel rim speed limit |R1|, |R2|, m/s."""
    wheelbase: float = 0.2
    """Distance between the two wheels, m; ``eq:ugv_model`` uses L = wheelbase / 2 in
    omega = (R1 - R2) / (2 L)."""
    offset: float = 0.1
    """NID offset o of ``eq:NID``, m."""
    ugv_substeps: int = 5
    """Integration sub-steps of the UGV per env step (wheel saturation is re-evaluated at each)."""

    # --- landing CBF ``eq:lcbf`` and touchdown --------------------------------------------------
    alpha: float = 4.0
    """Horizontal scale of the landing funnel, 1/m^2 (its ridge is 1/sqrt(alpha) from the
    platform centre)."""
    beta: float = 1.5
    """Vertical scale of the landing funnel, m (ridge height beta / e)."""
    gamma: float = 0.2
    """Height above the platform the funnel keeps the UAV centre at, m (turbulence offset)."""
    land_tol_xy: float = 0.12
    """Touchdown: horizontal distance to the platform centre at most this, m."""
    land_tol_z: float = 0.1
    """Touchdown: UAV centre at most gamma + land_tol_z above the platform, m."""
    land_tol_v: float = 0.3
    """Touchdown: relative speed UAV - UGV at most this, m/s."""

    # --- room and tasks -------------------------------------------------------------------------
    cell_size: float = 3.0
    """Side of the square cell each pair gets, m: the room grows with N at constant density."""
    room_size: tuple[float, float] | None = None
    """(Lx, Ly) of the room in m; None sizes it from n_pairs and cell_size."""
    room_height: float = 3.0
    """Ceiling height, m."""
    home_jitter: float = 0.25
    """Random displacement of each pair's start point inside its cell, m."""
    uav_altitude: tuple[float, float] = (1.2, 2.2)
    """Range of the UAV task waypoints' altitude, m."""
    uav_task_speed: float = 0.5
    """Peak speed along a UAV's task loop, m/s."""
    ugv_task_speed: float = 0.25
    """Peak speed along a UGV's task loop, m/s."""
    n_waypoints: int = 4
    """Waypoints of each UAV's closed task loop."""

    # --- observation, reward, physics -----------------------------------------------------------
    n_neighbors: int = 4
    """K, the nearest other agents described in each observation."""
    reward: RewardWeights = field(default_factory=RewardWeights)
    quad: QuadrotorParams = field(default_factory=QuadrotorParams)

    def __post_init__(self) -> None:
        _check_int(self, "n_pairs", 1)
        _check_int(self, "max_cycles", 1)
        _check_int(self, "ugv_substeps", 1)
        _check_int(self, "n_waypoints", 2)
        _check_int(self, "n_neighbors", 0)
        if self.uav_model not in UAV_MODELS:
            raise ValueError(f"uav_model must be one of {UAV_MODELS}, got {self.uav_model!r}")
        _check_positive(
            self,
            (
                "dt", "s_a", "s_ag", "s_g", "uav_radius", "ugv_radius", "platform_height",
                "v_max", "v_ugv_max", "omega_max", "wheel_speed_max", "wheelbase", "offset",
                "alpha", "beta", "gamma", "land_tol_xy", "land_tol_z", "land_tol_v",
                "cell_size", "room_height", "uav_task_speed", "ugv_task_speed",
            ),
        )
        for name in ("wall_margin", "home_jitter", "landing_time"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        self._check_assumptions()
        self._check_geometry()
        if self.uav_model == "dynamic":
            self._check_integrator()

    def _check_integrator(self) -> None:
        """The quadrotor's semi-implicit Euler sub-steps must resolve its loops: the attitude
        loop's frequency and the velocity loop's gain times the sub-step stay within
        :data:`SUBSTEP_LIMIT` (the scheme goes unstable near 1: dt = 0.18 s with 5 sub-steps
        diverged to NaN)."""
        q = self.quad
        h = self.dt / q.n_substeps
        for name, rate in (("quad.att_freq", q.att_freq), ("quad.k_vel", q.k_vel)):
            if rate * h > SUBSTEP_LIMIT:
                need = math.ceil(rate * self.dt / SUBSTEP_LIMIT)
                raise ValueError(
                    f"dt={self.dt} with quad.n_substeps={q.n_substeps} gives sub-steps of "
                    f"{h:.4f} s, too long for {name}={rate} ({name} x sub-step = {rate * h:.2f} "
                    f"> {SUBSTEP_LIMIT}): use quad.n_substeps >= {need} or a smaller dt"
                )

    def _check_assumptions(self) -> None:
        if not self.s_ag > self.s_a:
            raise ValueError(
                f"s_ag must exceed s_a (paper Assumption 1: s_g > s_ag > s_a), "
                f"got s_ag={self.s_ag}, s_a={self.s_a}"
            )
        if not self.s_g - 2 * self.offset > self.s_ag:
            raise ValueError(
                f"s_g - 2*offset must exceed s_ag (paper Assumption 1 in NID offset space: UGV "
                f"centres may be s_g - 2*offset apart), got s_g={self.s_g}, offset={self.offset}, "
                f"s_ag={self.s_ag}"
            )
        bound = UGV_CENTRE_SPEED_FACTOR * self.v_ugv_max
        if not bound < self.v_max:
            raise ValueError(
                f"v_ugv_max too large for v_max (paper Assumption 2: UGV slower than UAV): a UGV "
                f"centre velocity component reaches (1+sqrt2)/2 * v_ugv_max = {bound:.3f}, which "
                f"must be below v_max={self.v_max}"
            )
        collision = self.collision_distances
        for name, key in (("s_a", "AA"), ("s_ag", "AG"), ("s_g", "GG")):
            if getattr(self, name) < collision[key]:
                raise ValueError(
                    f"{name}={getattr(self, name)} is below the bodies' collision distance "
                    f"{collision[key]:.3f} in its space (a docked UAV counts as part of its "
                    f"platform, land_tol_xy={self.land_tol_xy}): the barrier could not prevent "
                    f"contact"
                )
        if self.gamma <= self.uav_radius:
            raise ValueError(
                f"gamma={self.gamma} must exceed uav_radius={self.uav_radius}: the landing funnel "
                f"must keep the UAV body above its platform"
            )

    def _check_geometry(self) -> None:
        if self.room_size is not None:
            if len(self.room_size) != 2 or min(self.room_size) <= 0:
                raise ValueError(f"room_size must be (Lx, Ly) > 0, got {self.room_size!r}")
            cols, rows = (int(s // self.cell_size) for s in self.room_size)
            if cols * rows < self.n_pairs:
                raise ValueError(
                    f"room_size {self.room_size} holds {cols * rows} cells of cell_size="
                    f"{self.cell_size}, fewer than n_pairs={self.n_pairs}"
                )
        spacing = self.cell_size - 2 * self.home_jitter
        if spacing <= 2 * self.s_g:
            raise ValueError(
                f"cell_size={self.cell_size} too small: pairs start {spacing:.2f} m apart "
                f"(cell_size - 2*home_jitter), which must exceed twice the largest safety radius "
                f"(2*s_g = {2 * self.s_g:.2f}) so that episodes start well inside the safe set"
            )
        lo, hi = self.uav_altitude
        ceiling = self.uav_box[4]
        floor = self.platform_height + self.gamma + self.beta / math.e
        if not floor < lo <= hi < ceiling:
            raise ValueError(
                f"uav_altitude {self.uav_altitude} must lie in ({floor:.2f}, {ceiling:.2f}): above "
                f"the landing funnel's ridge (platform_height + gamma + beta/e) and below the "
                f"ceiling box (room_height - uav_radius - wall_margin)"
            )
        inset = self.ugv_radius + self.offset + self.wall_margin
        if self.cell_size <= 2 * inset + 2 * self.home_jitter:
            raise ValueError(f"cell_size={self.cell_size} leaves no room inside the walls")

    # --- derived quantities ---------------------------------------------------------------------
    @property
    def grid_shape(self) -> tuple[int, int]:
        """(columns, rows) of the grid of cells the pairs start in."""
        if self.room_size is not None:
            lx, ly = self.room_size
            return int(lx // self.cell_size), int(ly // self.cell_size)
        cols = math.ceil(math.sqrt(self.n_pairs))
        return cols, math.ceil(self.n_pairs / cols)

    @property
    def room_extent(self) -> tuple[float, float]:
        """(Lx, Ly): the room is [0, Lx] x [0, Ly] x [0, room_height]."""
        if self.room_size is not None:
            return float(self.room_size[0]), float(self.room_size[1])
        cols, rows = self.grid_shape
        return cols * self.cell_size, rows * self.cell_size

    @property
    def uav_box(self) -> tuple[float, float, float, float, float]:
        """Paper box bounds for a UAV centre (x_lo, x_hi, y_lo, y_hi, z_hi) (``eq:box_uav``)."""
        inset = self.uav_radius + self.wall_margin
        lx, ly = self.room_extent
        return (inset, lx - inset, inset, ly - inset, self.room_height - inset)

    @property
    def ugv_box(self) -> tuple[float, float, float, float]:
        """Paper box bounds for a UGV offset point (x_lo, x_hi, y_lo, y_hi) (``eq:box_ugv``).

        Inset by ugv_radius + offset + wall_margin: the offset point is within ``offset`` of the
        centre, so this keeps the body's surface ``wall_margin`` from the walls.
        """
        inset = self.ugv_radius + self.offset + self.wall_margin
        lx, ly = self.room_extent
        return (inset, lx - inset, inset, ly - inset)

    @property
    def docked_reach(self) -> float:
        """Largest distance from a platform-top centre to the centre of a UAV docked on it, m:
        touchdown puts it within ``land_tol_xy`` horizontally and ``gamma + land_tol_z`` above
        the platform."""
        return math.hypot(self.land_tol_xy, self.gamma + self.land_tol_z)

    @property
    def collision_distances(self) -> dict[str, float]:
        """Smallest value of each barrier's distance at which bodies can touch. A docked UAV is
        part of its platform's body.

        AA: UAV centres; AG: UAV centre to platform-top centre (a sphere that holds the UGV
        cylinder and a UAV docked on it); GG: offset points (centres are at least this minus
        2 offset apart; a docked UAV reaches ``land_tol_xy + uav_radius`` from its UGV's axis).
        """
        return {
            "AA": 2 * self.uav_radius,
            "AG": self.uav_radius + max(math.hypot(self.ugv_radius, self.platform_height),
                                        self.docked_reach + self.uav_radius),
            "GG": 2 * (max(self.ugv_radius, self.land_tol_xy + self.uav_radius) + self.offset),
        }

    @property
    def half_track(self) -> float:
        """L of ``eq:ugv_model``."""
        return self.wheelbase / 2


def _check_positive(obj: object, names: tuple[str, ...]) -> None:
    prefix = "quad." if isinstance(obj, QuadrotorParams) else ""
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{prefix}{name} must be a finite number > 0, got {value!r}")


def _check_int(obj: object, name: str, minimum: int) -> None:
    prefix = "quad." if isinstance(obj, QuadrotorParams) else ""
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{prefix}{name} must be an integer >= {minimum}, got {value!r}")
