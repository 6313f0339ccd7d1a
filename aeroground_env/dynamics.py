"""Vectorized robot models: the paper's rigid-body UAV (``eq:uav_model``), the kinematic UAV, and
the differential-drive UGV driven through the near-identity diffeomorphism (``eq:ugv_model``,
``eq:NID``, ``eq:NID_inv``).

Every function is pure and works on all N robots at once; arrays are shaped ``(N, ...)``.

UAV attitude uses Z-Y-X Euler angles q = (phi, theta, psi) (roll, pitch, yaw). With
``W(q)`` the map from Euler rates to body rates (omega = W q'), the Lagrangian of the rotation
``1/2 q'^T J(q) q'`` gives ``J(q) = W^T I W`` and the Coriolis term
``C(q, q') q' = W^T (I W' q' + omega x I omega)``: ``J(q) q'' + C(q, q') q' = tau`` is then
exactly Euler's equation ``I omega' + omega x I omega = W^{-T} tau`` (checked in the tests).
Translation follows ``m p'' = f + m G`` with ``G = [0, 0, -g]`` and ``f = T R(q) e_z`` (the paper
prints ``m p'' + m G = f``; with its G pointing down that sign would make gravity lift, so we use
the physical one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aeroground_env import kernels
from aeroground_env.config import QuadrotorParams

Array = np.ndarray


# --------------------------------------------------------------------------------------------------
# UAV: rigid body
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class QuadState:
    """State of N quadrotors: pos, vel (N, 3) world frame; att (N, 3) Euler (phi, theta, psi);
    att_rate (N, 3) Euler-angle rates."""

    pos: Array
    vel: Array
    att: Array
    att_rate: Array

    @classmethod
    def hover(cls, pos: Array) -> QuadState:
        """Level, at rest at ``pos`` (N, 3)."""
        zeros = np.zeros_like(pos, dtype=float)
        return cls(np.array(pos, dtype=float), zeros.copy(), zeros.copy(), zeros.copy())


def rotation_matrix(att: Array) -> Array:
    """Body-to-world rotation R = Rz(psi) Ry(theta) Rx(phi). att (N, 3) -> (N, 3, 3)."""
    cf, ct, cp = np.cos(att).T
    sf, st, sp = np.sin(att).T
    return np.stack(
        [
            np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf], -1),
            np.stack([sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf], -1),
            np.stack([-st, ct * sf, ct * cf], -1),
        ],
        axis=-2,
    )


def body_z_axis(att: Array) -> Array:
    """Third column of :func:`rotation_matrix`, the thrust direction. (N, 3) -> (N, 3)."""
    cf, ct, cp = np.cos(att).T
    sf, st, sp = np.sin(att).T
    return np.stack([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf], -1)


def euler_rate_matrix(att: Array) -> Array:
    """W(q) with body rates omega = W q'. (N, 3) -> (N, 3, 3)."""
    cf, ct = np.cos(att[:, 0]), np.cos(att[:, 1])
    sf, st = np.sin(att[:, 0]), np.sin(att[:, 1])
    one, zero = np.ones_like(cf), np.zeros_like(cf)
    return np.stack(
        [
            np.stack([one, zero, -st], -1),
            np.stack([zero, cf, sf * ct], -1),
            np.stack([zero, -sf, cf * ct], -1),
        ],
        axis=-2,
    )


def euler_rate_matrix_dot(att: Array, att_rate: Array) -> Array:
    """Time derivative of W(q) along q'. (N, 3), (N, 3) -> (N, 3, 3)."""
    cf, ct = np.cos(att[:, 0]), np.cos(att[:, 1])
    sf, st = np.sin(att[:, 0]), np.sin(att[:, 1])
    df, dt_ = att_rate[:, 0], att_rate[:, 1]
    zero = np.zeros_like(cf)
    return np.stack(
        [
            np.stack([zero, zero, -ct * dt_], -1),
            np.stack([zero, -sf * df, cf * ct * df - sf * st * dt_], -1),
            np.stack([zero, -cf * df, -sf * ct * df - cf * st * dt_], -1),
        ],
        axis=-2,
    )


def attitude_inertia(att: Array, inertia: Array) -> Array:
    """J(q) = W^T I W of ``eq:q_tau``. att (N, 3), inertia (3,) -> (N, 3, 3)."""
    w = euler_rate_matrix(att)
    return np.einsum("nji,j,njk->nik", w, inertia, w)


def attitude_coriolis(att: Array, att_rate: Array, inertia: Array) -> Array:
    """C(q, q') of ``eq:q_tau`` so that C q' = W^T (I W' q' + omega x I omega). -> (N, 3, 3)."""
    w = euler_rate_matrix(att)
    w_dot = euler_rate_matrix_dot(att, att_rate)
    omega = np.einsum("nij,nj->ni", w, att_rate)
    skew = _skew(omega)
    inner = inertia[None, :, None] * w_dot + np.einsum("nij,j,njk->nik", skew, inertia, w)
    return np.einsum("nji,njk->nik", w, inner)


def _skew(v: Array) -> Array:
    """Cross-product matrices [v]x. (N, 3) -> (N, 3, 3)."""
    x, y, z = v.T
    zero = np.zeros_like(x)
    return np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)],
        axis=-2,
    )


# The functions above spell the paper's matrices out (J, C, W); the tests check the simulation
# against them. The simulation itself uses the same algebra on vector components (no (N, 3, 3)
# matrices, few NumPy calls): W x, W^T x and their inverses are explicit for Z-Y-X Euler angles.
def _substep_accelerations(
    att: Array, rate: Array, vel: Array, u_cmd: Array, params: QuadrotorParams
) -> tuple[Array, Array]:
    """Controller + rigid body at one instant: (p'' (N, 3), q'' (N, 3)).

    Controller (see :func:`velocity_controller`): thrust T and computed torque
    tau = J a_des + C q'. Rigid body: p'' = T R e_z / m + G, q'' = J^{-1} (tau - C q') with
    J^{-1} = W^{-1} I^{-1} W^{-T}.
    """
    m, g = params.mass, params.gravity
    ix, iy, iz = params.inertia
    phi, th, _ = att.T
    (cf, ct, cp), (sf, st, sp) = np.cos(att.T), np.sin(att.T)
    bz = (cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf)
    # outer loop: desired force, tilt and thrust limits
    fx, fy, fz = (m * params.k_vel * (u_cmd - vel)).T
    fz = np.maximum(fz + m * g, 0.1 * m * g)
    horizontal = np.hypot(fx, fy)
    tilt = np.minimum(1.0, fz * np.tan(params.max_tilt) / np.maximum(horizontal, 1e-12))
    fx, fy = fx * tilt, fy * tilt
    norm = np.sqrt(fx * fx + fy * fy + fz * fz)
    cap = np.minimum(1.0, params.max_thrust * m * g / norm)
    fx, fy, fz = fx * cap, fy * cap, fz * cap
    norm = norm * cap
    # (np.clip costs ~10x a ufunc on small arrays; this runs n_substeps times per env step)
    thrust = np.minimum(np.maximum(fx * bz[0] + fy * bz[1] + fz * bz[2], 0.0),
                        params.max_thrust * m * g)
    phi_des = np.arcsin(np.minimum(np.maximum((sp * fx - cp * fy) / norm, -1.0), 1.0))
    th_des = np.arctan2(cp * fx + sp * fy, fz)
    # inner loop: a_des = w^2 (q_des - q) - 2 w q'
    w2, w1 = params.att_freq**2, 2.0 * params.att_freq
    df, dth, dp = rate.T
    a0 = w2 * (phi_des - phi) - w1 * df
    a1 = w2 * (th_des - th) - w1 * dth
    a2 = w2 * -np.arctan2(sp, cp) - w1 * dp
    # torque = W^T I W a_des + C q'; the rigid body subtracts C q' again, so the computed-torque
    # loop gives q'' = W^-1 I^-1 W^-T W^T I W a_des: evaluate both sides of that identity
    wa = (a0 - st * a2, cf * a1 + sf * ct * a2, -sf * a1 + cf * ct * a2)
    iwa = (ix * wa[0], iy * wa[1], iz * wa[2])
    tau_minus_c = (iwa[0], cf * iwa[1] - sf * iwa[2],
                   -st * iwa[0] + sf * ct * iwa[1] + cf * ct * iwa[2])
    tt = st / ct
    y0 = tau_minus_c[0]
    y1 = sf * tt * tau_minus_c[0] + cf * tau_minus_c[1] + sf / ct * tau_minus_c[2]
    y2 = cf * tt * tau_minus_c[0] - sf * tau_minus_c[1] + cf / ct * tau_minus_c[2]
    y0, y1, y2 = y0 / ix, y1 / iy, y2 / iz
    att_acc = np.empty_like(att)
    att_acc[:, 0] = y0 + sf * tt * y1 + cf * tt * y2
    att_acc[:, 1] = cf * y1 - sf * y2
    att_acc[:, 2] = (sf * y1 + cf * y2) / ct
    acc = np.empty_like(att)
    thrust = thrust / m
    acc[:, 0], acc[:, 1], acc[:, 2] = thrust * bz[0], thrust * bz[1], thrust * bz[2] - g
    return acc, att_acc


def quadrotor_accelerations(
    state: QuadState, thrust: Array, torque: Array, params: QuadrotorParams
) -> tuple[Array, Array]:
    """Right-hand side of ``eq:uav_model`` in matrix form: p'' = T R e_z / m + G and
    q'' = J(q)^{-1} (tau - C(q, q') q'). thrust (N,), torque (N, 3) -> (N, 3), (N, 3)."""
    inertia = np.asarray(params.inertia, dtype=float)
    acc = (thrust / params.mass)[:, None] * body_z_axis(state.att)
    acc[:, 2] -= params.gravity
    j = attitude_inertia(state.att, inertia)
    c = attitude_coriolis(state.att, state.att_rate, inertia)
    rhs = torque - np.einsum("nij,nj->ni", c, state.att_rate)
    return acc, np.linalg.solve(j, rhs[..., None])[..., 0]


def velocity_controller(
    state: QuadState, u_cmd: Array, params: QuadrotorParams
) -> tuple[Array, Array]:
    """The cascaded low-level controller in matrix form: velocity command -> (thrust (N,),
    torque (N, 3)).

    Outer loop: desired acceleration ``k_vel (u_cmd - v)`` plus gravity compensation gives a
    desired force; its horizontal part is limited to ``max_tilt`` and its magnitude to
    ``max_thrust m g``. The force direction fixes roll and pitch (yaw is held at 0); the thrust is
    the force projected on the current body z-axis. Inner loop: computed torque
    ``tau = J (w^2 (q_des - q) - 2 w q') + C q'``, a critically damped attitude response.
    """
    m, g = params.mass, params.gravity
    force = m * params.k_vel * (u_cmd - state.vel)
    force[:, 2] = np.maximum(force[:, 2] + m * g, 0.1 * m * g)
    horizontal = np.hypot(force[:, 0], force[:, 1])
    limit = force[:, 2] * np.tan(params.max_tilt)
    force[:, :2] *= np.minimum(1.0, limit / np.maximum(horizontal, 1e-12))[:, None]
    norm = np.linalg.norm(force, axis=1)
    force *= np.minimum(1.0, params.max_thrust * m * g / norm)[:, None]
    n = force / np.linalg.norm(force, axis=1)[:, None]
    psi = state.att[:, 2]
    cp, sp = np.cos(psi), np.sin(psi)
    att_des = np.column_stack([
        np.arcsin(np.clip(sp * n[:, 0] - cp * n[:, 1], -1.0, 1.0)),
        np.arctan2(cp * n[:, 0] + sp * n[:, 1], n[:, 2]),
        np.zeros_like(psi),
    ])
    err = att_des - state.att
    err[:, 2] = wrap_angle(err[:, 2])
    thrust = np.clip(np.einsum("ni,ni->n", force, body_z_axis(state.att)), 0.0,
                     params.max_thrust * m * g)
    w = params.att_freq
    att_acc_des = w * w * err - 2.0 * w * state.att_rate
    inertia = np.asarray(params.inertia, dtype=float)
    j = attitude_inertia(state.att, inertia)
    c = attitude_coriolis(state.att, state.att_rate, inertia)
    torque = np.einsum("nij,nj->ni", j, att_acc_des) + np.einsum("nij,nj->ni", c, state.att_rate)
    return thrust, torque


def step_quadrotor(state: QuadState, u_cmd: Array, params: QuadrotorParams, dt: float) -> QuadState:
    """Advance N quadrotors by one env step under the velocity command ``u_cmd`` (N, 3).

    The command is held for ``dt``; the controller and the rigid body run ``params.n_substeps``
    semi-implicit Euler sub-steps (many quadrotors: compiled where :mod:`aeroground_env.kernels`
    chose it, the same values).
    """
    h = dt / params.n_substeps
    done = kernels.call(2 * len(state.pos), "quadrotor_substeps", state, u_cmd, params, h)
    if done is not None:  # the same sub-steps, bit for bit
        return done
    pos, vel, att, rate = (np.array(a, dtype=float) for a in
                           (state.pos, state.vel, state.att, state.att_rate))
    for _ in range(params.n_substeps):
        acc, att_acc = _substep_accelerations(att, rate, vel, u_cmd, params)
        vel += h * acc
        pos += h * vel
        rate += h * att_acc
        att += h * rate
    return QuadState(pos, vel, att, rate)


def step_kinematic(pos: Array, u: Array, dt: float) -> Array:
    """The first-order model the CBF layer assumes: p' = u held for dt. (N, 3) -> (N, 3)."""
    return pos + dt * u


# --------------------------------------------------------------------------------------------------
# UGV: unicycle + near-identity diffeomorphism
# --------------------------------------------------------------------------------------------------
def wrap_angle(angle: Array) -> Array:
    """Angles (any shape) wrapped into (-pi, pi], rad."""
    return np.pi - np.remainder(np.pi - angle, 2.0 * np.pi)


def headings(theta: Array) -> Array:
    """(cos theta, sin theta) (N, 2) of headings theta (N,), rad: what :func:`offset_point`,
    :func:`nid_inverse` and :func:`step_ugv` take as ``heading`` where it is known."""
    return np.stack([np.cos(theta), np.sin(theta)], -1)


def offset_point(pose: Array, offset: float, heading: Array | None = None) -> Array:
    """``eq:NID``: rho_o = (x, y) + o (cos theta, sin theta). pose (N, 3) -> (N, 2);
    ``heading``: ``headings(pose[:, 2])`` (N, 2) if already computed (the same values)."""
    return pose[:, :2] + offset * (headings(pose[:, 2]) if heading is None else heading)


def nid_inverse(u: Array, theta: Array, offset: float,
                heading: Array | None = None) -> tuple[Array, Array]:
    """``eq:NID_inv``: offset-point velocity u (N, 2) -> body (v, omega), each (N,);
    ``heading``: ``headings(theta)`` (N, 2) if already computed (the same values)."""
    if heading is None:
        c, s = np.cos(theta), np.sin(theta)
    else:
        c, s = heading[:, 0], heading[:, 1]
    return c * u[:, 0] + s * u[:, 1], (-s * u[:, 0] + c * u[:, 1]) / offset


def wheel_speeds(v: Array, omega: Array, half_track: float) -> tuple[Array, Array]:
    """Invert ``eq:ugv_model``: v = (R1 + R2)/2, omega = (R1 - R2)/(2L) -> (R1, R2)."""
    return v + half_track * omega, v - half_track * omega


def body_velocity(r1: Array, r2: Array, half_track: float) -> tuple[Array, Array]:
    """``eq:ugv_model``: wheel speeds (R1, R2) -> (v, omega)."""
    return (r1 + r2) / 2.0, (r1 - r2) / (2.0 * half_track)


@dataclass(frozen=True)
class UgvStep:
    """Result of :func:`step_ugv`: pose (N, 3), body (v, omega) (N,) at the end of the step, wheel
    speeds (R1, R2) (N,) at the end of the step, ``saturated`` (N,) bool when any sub-step had
    to scale the wheel speeds down, and ``heading`` (N, 2) the end pose's (cos theta, sin theta)
    (:func:`headings`)."""

    pose: Array
    v: Array
    omega: Array
    r1: Array
    r2: Array
    saturated: Array
    heading: Array


@dataclass(frozen=True, eq=False)
class UgvPlan:
    """A :func:`step_ugv` result with its inputs, so that whoever steps the same poses (N, 3)
    with the same commands u (N, 2) m/s can reuse it (:meth:`World.advance
    <aeroground_env.world.World.advance>`: a shield forecasts the UGVs' step to build the UAVs'
    rows, then the env takes that very step)."""

    pose: Array
    u: Array
    step: UgvStep

    def matches(self, pose: Array, u: Array) -> bool:
        """Whether this is the step of ``pose`` under ``u`` (bit for bit)."""
        return (pose.shape == self.pose.shape and u.shape == self.u.shape
                and np.array_equal(pose, self.pose) and np.array_equal(u, self.u))


def _saturated_command(
    u: Array, theta: Array, offset: float, half_track: float, wheel_speed_max: float,
    omega_max: float, heading: Array | None = None,
) -> tuple[Array, Array, Array]:
    """``eq:NID_inv`` then the uniform scale s in (0, 1] that brings both wheels within
    ``wheel_speed_max`` and the yaw rate within ``omega_max``. -> (s v, s omega, s)."""
    v, omega = nid_inverse(u, theta, offset, heading)
    r1, r2 = wheel_speeds(v, omega, half_track)
    peak = np.maximum(np.abs(r1), np.abs(r2))
    scale = np.minimum(1.0, np.minimum(wheel_speed_max / np.maximum(peak, 1e-12),
                                       omega_max / np.maximum(np.abs(omega), 1e-12)))
    return scale * v, scale * omega, scale


def step_ugv(
    pose: Array,
    u: Array,
    *,
    offset: float,
    half_track: float,
    wheel_speed_max: float,
    omega_max: float,
    dt: float,
    n_substeps: int,
    heading: Array | None = None,
) -> UgvStep:
    """Drive N unicycles for ``dt`` with the offset-point velocity command u (N, 2), world frame.

    The onboard controller applies ``eq:NID_inv`` continuously, so the offset point moves exactly
    with the command: rho_o' = s u, where s in (0, 1] uniformly scales the wheel speeds into
    ``|R| <= wheel_speed_max`` and ``|omega| <= omega_max`` (re-evaluated at each of
    ``n_substeps`` sub-steps and at the end of the step; within a sub-step the wheels may exceed
    the limit by the heading change over it; uniform scaling keeps the offset point's direction of
    motion). Within a sub-step the heading then has a closed form: with delta = angle(u) - theta
    and sigma = s |u|, ``tan(delta/2)`` decays as ``exp(-sigma t / o)``. Without saturation (the
    default configuration never saturates inside the action box) the offset point moves exactly:
    rho_o += u dt. Commands too slow to saturate at any heading take that closed form for the
    whole step at once; the others take the sub-steps. ``heading``: ``headings(pose[:, 2])``
    (N, 2) if already computed (the same values; the result carries its end pose's).
    """
    limits = dict(offset=offset, half_track=half_track, wheel_speed_max=wheel_speed_max,
                  omega_max=omega_max)
    done = kernels.call(2 * len(pose), "unicycle_step", pose, u, **limits, dt=dt,
                        heading=heading)
    if done is not None:  # the closed form compiled, bit for bit (every command unsaturated)
        return done
    rho = offset_point(pose, offset, heading)
    theta = pose[:, 2].astype(float)
    speed = np.sqrt(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1])
    heading_u = np.arctan2(u[:, 1], u[:, 0])
    saturated = np.zeros(len(pose), dtype=bool)
    # |v| + L |omega| <= |u| sqrt(1 + (L / o)^2) and |omega| <= |u| / o at every heading: below
    # both limits (with room for rounding) no sub-step scales, and the sub-steps compose in
    # closed form: tan(delta / 2) decays by exp(-|u| dt / o), the offset point moves u dt
    free = ((speed * math.hypot(1.0, half_track / offset) <= SATURATION_ROOM * wheel_speed_max)
            & (speed <= SATURATION_ROOM * omega_max * offset))
    if free.all():
        rho, theta = _unsaturated(rho, theta, u, speed, heading_u, dt, offset)
    else:
        rho[free], theta[free] = _unsaturated(rho[free], theta[free], u[free], speed[free],
                                              heading_u[free], dt, offset)
        sub = ~free  # the sub-steps one by one, where a wheel may saturate
        rho[sub], theta[sub], saturated[sub] = _substeps(
            rho[sub], theta[sub], u[sub], speed[sub], heading_u[sub], dt / n_substeps,
            n_substeps, limits)
    theta = wrap_angle(theta)
    end = headings(theta)
    centre = rho - offset * end
    v, omega, _ = _saturated_command(u, theta, **limits, heading=end)
    r1, r2 = wheel_speeds(v, omega, half_track)
    return UgvStep(np.column_stack([centre, theta]), v, omega, r1, r2, saturated, end)


SATURATION_ROOM = 1.0 - 1e-9
"""Share of the wheel and yaw limits below which :func:`step_ugv` takes its closed form (the
bound holds at every heading; the room keeps rounding from reaching the limit)."""


def _unsaturated(rho: Array, theta: Array, u: Array, speed: Array, heading_u: Array, dt: float,
                 offset: float) -> tuple[Array, Array]:
    """:func:`step_ugv` where no wheel saturates: the sub-steps composed (M rows)."""
    half = 0.5 * wrap_angle(heading_u - theta)
    decay = np.exp(-speed * dt / offset)
    return rho + dt * u, heading_u - 2.0 * np.arctan2(np.sin(half) * decay, np.cos(half))


def _substeps(rho: Array, theta: Array, u: Array, speed: Array, heading_u: Array, h: float,
              n_substeps: int, limits: dict[str, float]) -> tuple[Array, Array, Array]:
    """:func:`step_ugv`'s sub-steps one by one, the wheel scale re-evaluated at each: offset
    points rho (M, 2), headings theta (M,) -> (rho, theta, saturated (M,))."""
    saturated = np.zeros(len(rho), dtype=bool)
    offset = limits["offset"]
    for _ in range(n_substeps):
        _, _, scale = _saturated_command(u, theta, **limits)
        saturated |= scale < 1.0
        rho = rho + (h * scale)[:, None] * u
        delta = wrap_angle(heading_u - theta)
        decay = np.exp(-scale * speed * h / offset)
        delta = 2.0 * np.arctan2(np.sin(delta / 2.0) * decay, np.cos(delta / 2.0))
        theta = heading_u - delta
    return rho, theta, saturated
