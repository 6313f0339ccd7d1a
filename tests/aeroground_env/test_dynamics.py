"""Robot models: the rigid-body UAV against Euler's equations, its low-level controller, the
kinematic model, and the NID-driven unicycle."""

from __future__ import annotations

import numpy as np
import pytest

from aeroground_env import dynamics
from aeroground_env.config import EnvConfig, QuadrotorParams

RNG = np.random.default_rng(0)


def test_lagrangian_attitude_equals_euler_equations() -> None:
    """J(q) q'' + C q' = tau is Euler's I w' + w x I w = W^-T tau in Euler-angle coordinates."""
    params = QuadrotorParams()
    inertia = np.array(params.inertia)
    att = RNG.uniform(-0.6, 0.6, (50, 3))
    rate = RNG.normal(size=(50, 3))
    tau = RNG.normal(size=(50, 3))
    state = dynamics.QuadState(np.zeros((50, 3)), np.zeros((50, 3)), att, rate)
    _, q_dd = dynamics.quadrotor_accelerations(state, np.ones(50), tau, params)
    w = dynamics.euler_rate_matrix(att)
    omega = np.einsum("nij,nj->ni", w, rate)
    tau_body = np.linalg.solve(np.transpose(w, (0, 2, 1)), tau[..., None])[..., 0]
    omega_dot = (tau_body - np.cross(omega, inertia * omega)) / inertia
    w_dot = dynamics.euler_rate_matrix_dot(att, rate)
    expected = np.linalg.solve(w, (omega_dot - np.einsum("nij,nj->ni", w_dot, rate))[..., None])
    np.testing.assert_allclose(q_dd, expected[..., 0], atol=1e-9)


def test_rate_matrix_derivative_by_finite_differences() -> None:
    att, rate, h = RNG.uniform(-0.6, 0.6, (5, 3)), RNG.normal(size=(5, 3)), 1e-6
    numeric = (dynamics.euler_rate_matrix(att + h * rate)
               - dynamics.euler_rate_matrix(att - h * rate)) / (2 * h)
    np.testing.assert_allclose(dynamics.euler_rate_matrix_dot(att, rate), numeric, atol=1e-7)


def test_vector_form_matches_matrix_form_of_controller_and_body() -> None:
    params = QuadrotorParams()
    att, rate = RNG.uniform(-0.5, 0.5, (20, 3)), RNG.normal(size=(20, 3))
    vel, cmd = RNG.normal(size=(20, 3)), RNG.normal(size=(20, 3))
    state = dynamics.QuadState(np.zeros((20, 3)), vel, att, rate)
    thrust, torque = dynamics.velocity_controller(state, cmd, params)
    acc, att_acc = dynamics.quadrotor_accelerations(state, thrust, torque, params)
    fast_acc, fast_att_acc = dynamics._substep_accelerations(att, rate, vel, cmd, params)
    np.testing.assert_allclose(fast_acc, acc, atol=1e-10)
    np.testing.assert_allclose(fast_att_acc, att_acc, atol=1e-8)


def test_gravity_pulls_down_without_thrust() -> None:
    params = QuadrotorParams()
    state = dynamics.QuadState.hover(np.array([[0.0, 0.0, 2.0]]))
    acc, _ = dynamics.quadrotor_accelerations(state, np.zeros(1), np.zeros((1, 3)), params)
    np.testing.assert_allclose(acc, [[0.0, 0.0, -params.gravity]])


def test_dynamic_uav_holds_hover() -> None:
    params = QuadrotorParams()
    start = np.array([[1.0, 2.0, 1.5], [3.0, 1.0, 2.0]])
    state = dynamics.QuadState.hover(start)
    for _ in range(200):  # 10 s
        state = dynamics.step_quadrotor(state, np.zeros((2, 3)), params, 0.05)
    np.testing.assert_allclose(state.pos, start, atol=1e-9)
    np.testing.assert_allclose(state.att, 0.0, atol=1e-9)


def test_dynamic_uav_tracks_a_constant_velocity_command() -> None:
    """Measured: from rest to (1, -1, 0.5) m/s, the speed error is below 5 % of the command after
    0.35 s and below 1 % after 0.65 s; after 3 s it is below 1e-4 m/s with no tilt left."""
    params = QuadrotorParams()
    command = np.array([[1.0, -1.0, 0.5]])
    state = dynamics.QuadState.hover(np.array([[0.0, 0.0, 1.0]]))
    errors = []
    for _ in range(60):
        state = dynamics.step_quadrotor(state, command, params, 0.05)
        errors.append(float(np.linalg.norm(state.vel - command)))
    size = float(np.linalg.norm(command))
    settle_5 = next(k for k, e in enumerate(errors) if e < 0.05 * size) + 1
    settle_1 = next(k for k, e in enumerate(errors) if e < 0.01 * size) + 1
    assert settle_5 * 0.05 <= 0.4
    assert settle_1 * 0.05 <= 0.7
    assert errors[-1] < 1e-4
    # a steady velocity needs no tilt (no drag): the attitude settles back to level
    np.testing.assert_allclose(state.att[:, :2], 0.0, atol=1e-3)


def test_kinematic_model_is_exact() -> None:
    pos, u = RNG.normal(size=(7, 3)), RNG.uniform(-1, 1, (7, 3))
    np.testing.assert_array_equal(dynamics.step_kinematic(pos, u, 0.05), pos + 0.05 * u)


UGV = dict(offset=0.1, half_track=0.1, wheel_speed_max=1.2, omega_max=8.0, dt=0.05)


def test_nid_round_trip_offset_point_moves_with_the_command() -> None:
    pose = np.column_stack([RNG.uniform(0, 5, (40, 2)), RNG.uniform(-np.pi, np.pi, 40)])
    u = RNG.uniform(-0.5, 0.5, (40, 2))
    result = dynamics.step_ugv(pose, u, n_substeps=5, **UGV)
    assert not result.saturated.any()
    moved = dynamics.offset_point(result.pose, 0.1) - dynamics.offset_point(pose, 0.1)
    np.testing.assert_allclose(moved, 0.05 * u, atol=1e-12)


def test_ugv_closed_form_matches_fine_unicycle_integration() -> None:
    pose = np.column_stack([RNG.uniform(0, 5, (10, 2)), RNG.uniform(-np.pi, np.pi, 10)])
    u = RNG.uniform(-0.5, 0.5, (10, 2))
    result = dynamics.step_ugv(pose, u, n_substeps=1, **UGV)
    x = pose.copy()
    h = 0.05 / 20000
    for _ in range(20000):  # RK-free Euler on eq:ugv_model with eq:NID_inv applied continuously
        v, w = dynamics.nid_inverse(u, x[:, 2], 0.1)
        x = x + h * np.column_stack([v * np.cos(x[:, 2]), v * np.sin(x[:, 2]), w])
    np.testing.assert_allclose(result.pose[:, :2], x[:, :2], atol=1e-5)
    np.testing.assert_allclose(np.angle(np.exp(1j * (result.pose[:, 2] - x[:, 2]))), 0, atol=1e-5)


def test_wheel_speed_relation_of_eq_ugv_model() -> None:
    v, w = RNG.normal(size=20), RNG.normal(size=20)
    r1, r2 = dynamics.wheel_speeds(v, w, 0.1)
    np.testing.assert_allclose((r1 + r2) / 2, v)
    np.testing.assert_allclose((r1 - r2) / (2 * 0.1), w)
    back = dynamics.body_velocity(r1, r2, 0.1)
    np.testing.assert_allclose(back, (v, w))
    pose = np.array([[1.0, 1.0, 0.3]])
    result = dynamics.step_ugv(pose, np.array([[0.3, -0.2]]), n_substeps=5, **UGV)
    np.testing.assert_allclose(dynamics.body_velocity(result.r1, result.r2, 0.1),
                               (result.v, result.omega))


def test_wheel_saturation_slows_but_keeps_the_direction() -> None:
    pose = np.array([[0.0, 0.0, np.pi / 2]])  # facing +y, commanded along +x: a sharp turn
    u = np.array([[0.5, 0.0]])
    params = dict(UGV, wheel_speed_max=0.2)
    result = dynamics.step_ugv(pose, u, n_substeps=5, **params)
    assert result.saturated.all()
    assert max(abs(result.r1[0]), abs(result.r2[0])) <= 0.2 + 1e-12
    moved = dynamics.offset_point(result.pose, 0.1) - dynamics.offset_point(pose, 0.1)
    assert 0 < moved[0, 0] < 0.05 * 0.5
    assert moved[0, 1] == pytest.approx(0.0, abs=1e-12)


def test_default_configuration_never_saturates_in_the_action_box() -> None:
    cfg = EnvConfig()
    worst = np.sqrt(2) * cfg.v_ugv_max * np.hypot(1.0, cfg.half_track / cfg.offset)
    assert worst <= cfg.wheel_speed_max
    assert np.sqrt(2) * cfg.v_ugv_max / cfg.offset <= cfg.omega_max


def test_ugv_closed_form_step_equals_its_sub_steps() -> None:
    """Commands too slow to saturate take the closed form; mixed with saturating ones, each
    row gets what the sub-steps one by one give."""
    pose = np.column_stack([RNG.uniform(0, 5, (60, 2)), RNG.uniform(-np.pi, np.pi, 60)])
    u = RNG.uniform(-0.5, 0.5, (60, 2))
    u[::3] *= 10.0  # these saturate
    result = dynamics.step_ugv(pose, u, n_substeps=5, **UGV)
    assert 0 < result.saturated.sum() < len(u)
    limits = {k: UGV[k] for k in ("offset", "half_track", "wheel_speed_max", "omega_max")}
    rho, theta, saturated = dynamics._substeps(
        dynamics.offset_point(pose, 0.1), pose[:, 2].copy(), u, np.hypot(u[:, 0], u[:, 1]),
        np.arctan2(u[:, 1], u[:, 0]), 0.05 / 5, 5, limits)
    np.testing.assert_array_equal(result.saturated, saturated)
    np.testing.assert_allclose(dynamics.offset_point(result.pose, 0.1), rho, atol=1e-13)
    np.testing.assert_allclose(result.pose[:, 2], dynamics.wrap_angle(theta), atol=1e-13)


def test_wrap_angle_range() -> None:
    angles = np.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi + 1e-3, 0.0, 7.0])
    wrapped = dynamics.wrap_angle(angles)
    assert ((wrapped > -np.pi) & (wrapped <= np.pi)).all()
    np.testing.assert_allclose(np.exp(1j * wrapped), np.exp(1j * angles), atol=1e-12)


def test_numpys_cos_and_sin_of_an_angle_do_not_depend_on_its_array() -> None:
    """The premise of computing each heading's cos and sin once (``World.ugv_heading``,
    ``dynamics.headings``) with the bits each part computed itself before: NumPy gives an
    angle's cos and sin the same bits in a contiguous array, a strided column of a pose
    array, or a short prefix (its SIMD loops' tails)."""
    rng = np.random.default_rng(0)
    for scale in (1.0, 4.0, 100.0, 1e4):
        pose = rng.uniform(-scale, scale, (50_000, 3))
        column = np.ascontiguousarray(pose[:, 2])
        for f in (np.cos, np.sin):
            whole = f(column)
            np.testing.assert_array_equal(f(pose[:, 2]).view(np.uint64), whole.view(np.uint64))
            for k in (1, 3, 7, 9, 17):
                np.testing.assert_array_equal(f(column[:k]).view(np.uint64),
                                              whole[:k].view(np.uint64))
