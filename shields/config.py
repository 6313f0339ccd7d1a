"""Configuration of the safety shield (frozen; variants via ``dataclasses.replace``)."""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from aeroground_env.config import EnvConfig
from shields.barriers import ClassK, linear_class_k
from shields.link import LinkConfig
from shields.qp import BACKENDS, DEFAULT_SLACK_WEIGHT, NEEDS_NUMBA

PAIRWISE_MODES: tuple[str, ...] = ("shared", "paper")
INFO_LEVELS: tuple[str, ...] = ("full", "summary", "off", "none")
"""``ShieldConfig.infos`` (:mod:`shields.infos`)."""
MIN_CAPACITY = 11
"""A UAV's own rows (6 box, 4 funnel) and one neighbour."""
IDEAL_CAPACITY = 20
"""``ShieldConfig.capacity`` when None on the ideal link."""
LATE_CAPACITY = 40
"""``ShieldConfig.capacity`` when None on a late link, where every neighbour within reach
over the data's whole lifetime is proximal (a dropped row's speed cap holds for that long)."""
ATTITUDE_BANDWIDTH = 3.5
"""The quadrotor's attitude loop must be at least this many times faster than its velocity
loop (``quad.att_freq >= ATTITUDE_BANDWIDTH * quad.k_vel``): the second-order rows model the
velocity loop as first order and leave the attitude lag to the margins. The default (30 / 8 =
3.75) passes; at ``att_freq = 12`` an attacker made UAV-UAV, own-UGV and wall contacts."""
QUAD_MARGIN = 0.05
"""Smallest ``margin`` (m) the quadrotor may run with: its rows are exact for the first-order
velocity loop only, and the attitude lag and sampling take it into the margin (the measured
tube, docs/safety.md); ``margin = 0`` with ``wall_margin = 0`` gave ceiling
contacts."""
QUAD_FLOOR_CLEARANCE = 0.04
"""Smallest clearance (m) between a quadrotor body held at the floor row and a platform top,
``gamma - uav_radius``: the floor row sinks up to 2.4 cm under a UAV pressing down while its
attitude swings (measured on a lossy link)."""
ACCELERATION_SHARE = 0.6
"""Share of the quadrotor's acceleration limits the second-order rows may ask for at full speed
(the rest absorbs the attitude loop's lag and the rows' curvature terms)."""


@dataclass(frozen=True)
class ShieldConfig:
    """Parameters of the Watcher and of every agent's CBF-QP filter."""

    backend: str = "auto"
    """QP solver: 'auto' (the default: 'compiled' where numba is installed and its kernel is
    cached, else 'fast'; decided once per process, :func:`shields.qp.resolve`), 'fast' (exact,
    all agents in one vectorized call), 'compiled' (fast's algorithm compiled with numba,
    ``aeroground[speed]``), 'clarabel' or 'cvxpy'."""
    enabled: bool = True
    """False: pass the policy's actions through unchanged but still compute and report
    everything (an unshielded baseline with identical telemetry)."""
    kappa: float = 5.0
    """Gain of the linear class-K function xi(h) = kappa h, 1/s (kappa dt <= 1 is required so
    that the linear box barriers stay invariant in discrete time)."""
    class_k: Callable[[np.ndarray], np.ndarray] | None = None
    """Custom extended class-K function xi(h) (vectorized); None uses kappa h. It needs
    ``class_k_slope``: the rows hold in discrete time only while ``xi(h) <= slope h`` with
    ``slope dt <= 1`` (checked on a grid at construction)."""
    class_k_slope: float | None = None
    """The declared largest slope L of ``class_k``, 1/s: ``0 <= xi(h) <= L h`` for h >= 0 and
    ``xi(h) <= 0`` for h < 0, xi increasing (checked on a grid of h in [-100, 100]); the
    discrete-time check is then ``L dt <= 1`` as for ``kappa``."""
    pairwise: str = "shared"
    """How a pair of agents that *both* run a filter (two flying UAVs, two UGVs) share a
    barrier. "paper": each row uses the neighbour's measured velocity, b = xi(h) + dh/dt, as
    the paper prescribes; with one-step-old velocities two agents then take turns escaping
    (chatter, infeasible QPs). "shared": each takes half, b = xi(h) / 2, the reciprocal form of
    Wang et al. (2017); the two rows sum to the paper's condition and keep h >= 0 exactly in
    discrete time for first-order agents. Rows against agents that do not avoid this one (UGVs
    for a UAV's AGO rows, docked UAVs, the landing funnel) always use the paper's form."""
    margin: float = 0.1
    """Added to the env's safety radii s_a, s_ag, s_g and to the box insets, m: the shield
    enforces slightly larger sets so that discrete time and the dynamic UAV's tracking lag keep
    the env's own safe sets (and, inside them, the bodies) intact (as Robotarium does)."""
    landing_margin: float = 0.04
    """Added to the landing funnel's gamma, m (must stay below the env's land_tol_z so that a
    UAV held on the funnel can still touch down)."""
    capacity: int | None = None
    """C, constraint rows per agent (a UAV's 6 box and 4 funnel rows included, so at least 11:
    one neighbour row for a UAV); the most critical neighbours are kept when more are proximal,
    the overflow is counted, and the agent's speed box shrinks to the speed at which the
    dropped rows hold for any command (``info["shield"]["speed_cap"]``). None (the default):
    :data:`IDEAL_CAPACITY` on the ideal link, :data:`LATE_CAPACITY` on a late one (its
    neighbours are proximal over the data's whole lifetime, and a dropped row's cap must hold
    that long: at 20 an N = 10 crowd on a 0.5 s link froze; :attr:`row_capacity`)."""
    dynamic_rate: float = 2.5
    """Rate (1/s) of the quadrotor's second-order rows (``uav_model="dynamic"``): its velocity
    follows the command through the velocity loop, so each barrier gets the exponential CBF
    ``h'' + 2 rate h' + rate^2 h >= 0``. It must stay below the loop's gain ``quad.k_vel`` and
    ask for no more acceleration than the tilt and thrust limits give (checked)."""
    slack_weight: float = DEFAULT_SLACK_WEIGHT
    """rho of the relaxed QP min |u - u'|^2 + rho t^2 used only when the hard QP is infeasible."""
    intervention_penalty: float = 0.0
    """lambda: subtract lambda * |u_safe - u_nominal|^2 (velocities in m/s) from each reward;
    with ``enabled=False`` it prices what the filter would have done (same reward function for
    shielded and unshielded runs)."""
    link: LinkConfig = field(default_factory=lambda: LinkConfig())
    """The network between the Watcher and the agents (default: ideal, every step, no delay)."""
    infos: str = "full"
    """Detail of ``info["shield"]`` (:mod:`shields.infos`): "full" (the whole table), "summary"
    (intervention, status, n_active, h_min: at most 1 us per agent at N = 1000) or "off" (no
    table); these add the violations to ``cost`` and the policy-side clip to ``clipped``.
    "none": every agent's info is an empty dict, the env's keys too (the batched vector env
    then builds none; training samples so). The arrays are ``last_report`` at any level."""

    vector_env_entry_point: ClassVar[str] = "shields.vec:vector_env"
    """The builder of the shielded vector env, by name ("module:function", as gymnasium's env
    entry points): ``aeroground_env.vector_env(..., shield=config)`` loads and calls it, so
    the env package imports nothing above itself."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "compiled" and importlib.util.find_spec("numba") is None:
            raise ValueError(NEEDS_NUMBA)
        if self.infos not in INFO_LEVELS:
            raise ValueError(f"infos must be one of {INFO_LEVELS}, got {self.infos!r}")
        if self.pairwise not in PAIRWISE_MODES:
            raise ValueError(f"pairwise must be one of {PAIRWISE_MODES}, got {self.pairwise!r}")
        for name in ("kappa", "slack_weight", "dynamic_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("margin", "landing_margin", "intervention_penalty"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        for name, minimum in (("capacity", MIN_CAPACITY),):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
        if self.class_k is not None:
            _check_class_k(self.class_k, self.class_k_slope)
        elif self.class_k_slope is not None:
            raise ValueError("class_k_slope is the slope of a custom class_k: set class_k too")

    @property
    def row_capacity(self) -> int:
        """The capacity in use: ``capacity``, or its default for this link when None."""
        if self.capacity is not None:
            return self.capacity
        return IDEAL_CAPACITY if self.link.ideal else LATE_CAPACITY

    @property
    def xi(self) -> ClassK:
        """The class-K function in use."""
        return self.class_k if self.class_k is not None else linear_class_k(self.kappa)

    def check_against(self, env: EnvConfig) -> None:
        """Validate the parts that depend on the environment (ValueError naming the field)."""
        if self.class_k is None and self.kappa * env.dt > 1.0:
            raise ValueError(
                f"kappa * dt must be <= 1 (got kappa={self.kappa}, dt={env.dt}): a larger gain "
                f"overshoots the box barriers in discrete time"
            )
        if self.class_k is not None and self.class_k_slope * env.dt > 1.0:
            raise ValueError(
                f"class_k_slope * dt must be <= 1 (got class_k_slope={self.class_k_slope}, "
                f"dt={env.dt}): a steeper class_k overshoots the box barriers in discrete time"
            )
        ub, gb = env.uav_box, env.ugv_box
        if min(ub[1] - ub[0], ub[3] - ub[2], gb[1] - gb[0], gb[3] - gb[2]) <= 2 * self.margin:
            raise ValueError(
                f"margin={self.margin} leaves no room inside the walls of a "
                f"{env.room_extent[0]:g} x {env.room_extent[1]:g} m room"
            )
        if env.uav_model == "dynamic":
            self._check_quadrotor(env)
        if self.landing_margin >= env.land_tol_z:
            raise ValueError(
                f"landing_margin={self.landing_margin} must be below the env's land_tol_z="
                f"{env.land_tol_z}, or no UAV can touch down under the shield"
            )

    def _check_quadrotor(self, env: EnvConfig) -> None:
        """The second-order rows model the velocity loop as ``v' = k_vel (u - v)``: refuse a
        rate the loop cannot follow, or one whose braking at full speed needs more acceleration
        than the tilt or thrust limits give (then the quadrotor would overshoot its rows)."""
        q, rate = env.quad, self.dynamic_rate
        if q.att_freq < ATTITUDE_BANDWIDTH * q.k_vel:
            raise ValueError(
                f"quad.att_freq={q.att_freq} must be at least {ATTITUDE_BANDWIDTH} x quad.k_vel="
                f"{q.k_vel} (= {ATTITUDE_BANDWIDTH * q.k_vel:g} rad/s): the shield's rows model "
                f"the velocity loop as first order and need an attitude loop fast against it"
            )
        if self.margin < QUAD_MARGIN:
            raise ValueError(
                f"margin={self.margin} is below {QUAD_MARGIN} m, the least the quadrotor may "
                f"run with: its attitude lag takes it into the margin (measured tube)"
            )
        if env.gamma - env.uav_radius < QUAD_FLOOR_CLEARANCE:
            raise ValueError(
                f"gamma - uav_radius = {env.gamma - env.uav_radius:.3f} m is the clearance of a "
                f"quadrotor held at the floor row over a platform; it must be at least "
                f"{QUAD_FLOOR_CLEARANCE} m (raise gamma or lower uav_radius)"
            )
        if rate >= q.k_vel:
            raise ValueError(
                f"dynamic_rate={rate} must be below quad.k_vel={q.k_vel}: the shield's "
                f"second-order rows assume a velocity loop faster than the barrier's rate"
            )
        horizontal = ACCELERATION_SHARE * q.gravity * math.tan(q.max_tilt)
        vertical = ACCELERATION_SHARE * q.gravity * min(q.max_thrust - 1.0, 0.9)
        for need, have, what in ((rate * math.sqrt(2.0) * env.v_max, horizontal,
                                  "g tan(quad.max_tilt)"),
                                 (rate * env.v_max, vertical, "the thrust margin")):
            if need > have:
                raise ValueError(
                    f"v_max={env.v_max} m/s with dynamic_rate={rate}/s needs {need:.2f} m/s^2 "
                    f"to brake, more than {ACCELERATION_SHARE:.0%} of {what} ({have:.2f} m/s^2 "
                    f"allowed): lower v_max or dynamic_rate, or raise quad.max_tilt / "
                    f"quad.max_thrust"
                )


CLASS_K_GRID = np.concatenate([-np.geomspace(100.0, 1e-6, 200), [0.0],
                               np.geomspace(1e-6, 100.0, 200)])
"""The barrier values (m or m^2) a custom ``class_k`` is checked on."""


def _check_class_k(xi: Callable[[np.ndarray], np.ndarray], slope: float | None) -> None:
    """Refuse a ``class_k`` that is not callable, has no declared slope, or is not an
    increasing function through 0 within the declared slope on :data:`CLASS_K_GRID`."""
    if not callable(xi):
        raise ValueError("class_k must be a callable xi(h) or None")
    if slope is None or isinstance(slope, bool) or not (
            isinstance(slope, (int, float)) and math.isfinite(slope) and slope > 0):
        raise ValueError(
            f"class_k needs class_k_slope, a finite number > 0 bounding xi(h) / h (the "
            f"discrete-time check is class_k_slope * dt <= 1), got {slope!r}"
        )
    h = CLASS_K_GRID
    try:
        value = np.asarray(xi(h.copy()), dtype=float)
    except Exception as exc:  # a callable that cannot take an array is refused, not run later
        raise ValueError(f"class_k must map an array of h to an array: {exc}") from exc
    if value.shape != h.shape or not np.isfinite(value).all():
        raise ValueError("class_k must return a finite value per h, same shape")
    zero = int(np.flatnonzero(h == 0.0)[0])
    bad = []
    if abs(value[zero]) > 1e-12:
        bad.append(f"xi(0) = {value[zero]:.3g}, not 0")
    if np.any(np.diff(value) < -1e-12):
        bad.append("xi is not increasing")
    pos, neg = h > 0, h < 0
    if np.any(value[pos] < 0) or np.any(value[neg] > 0):
        bad.append("xi(h) does not have the sign of h")
    over = value[pos] > slope * h[pos] * (1 + 1e-9)
    if over.any():
        worst = float(np.max(value[pos] / h[pos]))
        bad.append(f"xi(h) / h reaches {worst:.3g} > class_k_slope = {slope}")
    if bad:
        raise ValueError(f"class_k is not an extended class-K function within its slope on "
                         f"h in [-100, 100]: {'; '.join(bad)}")
