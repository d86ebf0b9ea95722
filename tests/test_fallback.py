"""Fallback controller: hover thrust, sign of corrections, tilt and rate limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swooper_rt.config import FallbackConfig
from swooper_rt.control.fallback import (
    BUMPLESS_FADE_S,
    FallbackController,
    Setpoint,
    attitude_error,
    desired_axes,
    limit_tilt,
)
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import euler_zyx_to_quat, quat_to_rotmat
from swooper_rt.samples import StateEstimate


def est(pos=(0, 0, 1), vel=(0, 0, 0), euler=(0, 0, 0)) -> StateEstimate:
    def f(v):
        return tuple(float(x) for x in v)

    return StateEstimate(
        0.0, f(pos), f(vel), f(euler_zyx_to_quat(*euler)), f(euler), (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0), 0.0, 0.0, 150.0, True,
    )  # fmt: skip


def test_hover_at_setpoint_gives_g_and_zero_rates() -> None:
    c = FallbackController(FallbackConfig())
    cmd = c.compute(est(), Setpoint((0.0, 0.0, 1.0), 0.0), 0.0, 1.0)
    assert cmd.thrust == pytest.approx(GRAVITY)
    np.testing.assert_allclose(cmd.rates, 0.0, atol=1e-12)


def test_below_setpoint_more_thrust_and_forward_error_pitches_nose_down() -> None:
    c = FallbackController(FallbackConfig())
    cmd = c.compute(est(pos=(0, 0, 0.8)), Setpoint((0.0, 0.0, 1.0), 0.0), 0.0, 1.0)
    assert cmd.thrust > GRAVITY
    cmd = c.compute(est(), Setpoint(np.array([1.0, 0, 1.0]), 0.0), 0.1, 1.0)
    # to accelerate +x (forward) in FLU the body pitches nose down: positive rate about +y
    assert cmd.rates[1] > 0
    cmd = c.compute(est(), Setpoint(np.array([0, 1.0, 1.0]), 0.0), 0.2, 1.0)
    # to accelerate +y (left), roll left: negative rate about +x
    assert cmd.rates[0] < 0


def test_yaw_error_turns_the_short_way() -> None:
    c = FallbackController(FallbackConfig())
    cmd = c.compute(est(euler=(0, 0, 3.0)), Setpoint(np.array([0, 0, 1.0]), -3.0), 0.0, 1.0)
    assert cmd.rates[2] > 0  # from 3.0 to -3.0 rad: +0.28 rad through pi


def test_limits() -> None:
    acc = limit_tilt(100.0, 0.0, GRAVITY, math.tan(math.radians(30)))
    assert math.degrees(math.atan2(acc[0], acc[2])) == pytest.approx(30.0)
    assert acc[2] == GRAVITY
    cfg = FallbackConfig()
    c = FallbackController(cfg)
    cmd = c.compute(est(euler=(1.0, 0, 0)), Setpoint((0.0, 0.0, 1.0), 0.0), 0.0, 1.0)
    assert np.all(np.abs(cmd.rates) <= np.asarray(cfg.max_rate) + 1e-12)


def test_attitude_error_zero_at_target_and_desired_rotation_is_orthonormal() -> None:
    z = np.array([0.3, -0.2, 0.93])
    z /= np.linalg.norm(z)
    xx, xy, xz, yx, yy, yz = desired_axes(*z.tolist(), 0.7)
    r = np.array([[xx, yx, z[0]], [xy, yy, z[1]], [xz, yz, z[2]]])
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert abs(yx * math.cos(0.7) + yy * math.sin(0.7)) < 1e-12  # y across the heading
    rows = r.ravel().tolist()
    np.testing.assert_allclose(attitude_error(rows, rows), 0.0, atol=1e-12)
    q = euler_zyx_to_quat(0.1, 0, 0)
    e = attitude_error(quat_to_rotmat(q).ravel().tolist(), np.eye(3).ravel().tolist())
    assert e[0] == pytest.approx(math.sin(0.1), rel=1e-6)


def test_bumpless_reset_matches_last_thrust() -> None:
    c = FallbackController(FallbackConfig())
    c.reset(last_thrust=GRAVITY + 2.0, est=est())
    cmd = c.compute(est(), Setpoint((0.0, 0.0, 1.0), 0.0), 0.0, 1.0)
    assert cmd.thrust == pytest.approx(GRAVITY + 2.0)


def test_bumpless_start_fades_out_and_leaves_the_integrator_alone() -> None:
    """Hand-back from a policy at thrust 7.76 m/s^2 (climbing at 0.6 m/s, 3 cm low): the
    first command is that thrust, the difference fades out (time constant BUMPLESS_FADE_S)
    to what a fresh controller commands in the same states, and the integrator does not
    take it as a bias (seeding it with 7.76 - g held a HIL mission 20 cm low until it hit
    the table)."""
    cfg = FallbackConfig(kp_pos=(4.0, 4.0, 10.0), kd_vel=(3.0, 3.0, 5.0), ki_pos_z=3.0)
    handed, fresh = FallbackController(cfg), FallbackController(cfg)
    e = est(pos=(0.0, 0.0, 1.12), vel=(0.0, 0.0, 0.6))
    handed.reset(last_thrust=7.76, est=e)
    fresh.reset()
    sp = Setpoint(np.array([0, 0, 1.15]), 0.0)
    first = handed.compute(e, sp, 0.0, 1.0).thrust
    gap0 = first - fresh.compute(e, sp, 0.0, 1.0).thrust
    assert first == pytest.approx(7.76)
    assert abs(gap0) > 0.5
    for t in (0.1, 0.2, 0.4, 1.5):
        gap = handed.compute(e, sp, t, 1.0).thrust - fresh.compute(e, sp, t, 1.0).thrust
        want = 0.0 if t == 1.5 else gap0 * math.exp(-t / BUMPLESS_FADE_S)
        assert gap == pytest.approx(want, abs=1e-9)
        assert handed.integral_z == fresh.integral_z


def test_steady_reset_keeps_the_hover_bias() -> None:
    """From a settled hover the last thrust is the bias that held the drone: the pilot's
    controller starts with it in the integrator (no thrust step, no bias step)."""
    c = FallbackController(FallbackConfig())
    tilted = est(euler=(0.1, 0.0, 0.0))
    c.reset_steady(10.5, tilted)
    assert c.integral_z == pytest.approx(10.5 * math.cos(0.1) - GRAVITY)
    c.reset_steady(10.5, est())
    assert c.integral_z == pytest.approx(10.5 - GRAVITY)
    cmd = c.compute(est(), Setpoint((0.0, 0.0, 1.0), 0.0), 0.0, 1.0)
    assert cmd.thrust == pytest.approx(10.5)
    later = c.compute(est(), Setpoint((0.0, 0.0, 1.0), 0.0), 1.0, 1.0)
    assert later.thrust == pytest.approx(cmd.thrust)  # held, not faded out


def reference_compute(cfg: FallbackConfig, e: StateEstimate, sp: Setpoint, integral_z: float):
    """The controller's equations written out on NumPy arrays (geometric control on SO(3):
    the desired attitude from the thrust direction and yaw, e_R = 0.5 vee(R_d^T R - R^T R_d))."""
    a = lambda v: np.asarray(v, dtype=float)  # noqa: E731
    acc = a(cfg.kp_pos) * (a(sp.position) - a(e.position))
    acc = acc + a(cfg.kd_vel) * (a(sp.velocity) - a(e.velocity)) + a(sp.acceleration)
    n = float(np.linalg.norm(acc))
    if n > cfg.max_accel_mps2:
        acc = acc * (cfg.max_accel_mps2 / n)
    acc[2] += GRAVITY + integral_z
    acc[2] = max(acc[2], 0.1 * GRAVITY)
    h, max_h = float(np.hypot(acc[0], acc[1])), acc[2] * math.tan(math.radians(cfg.max_tilt_deg))
    if h > max_h:
        acc[:2] *= max_h / h
    r = quat_to_rotmat(a(e.quaternion))
    thrust = min(max(float(acc @ r[:, 2]), 0.0), cfg.max_thrust_mps2)
    z = acc / np.linalg.norm(acc)
    y = np.cross(z, [math.cos(sp.yaw), math.sin(sp.yaw), 0.0])
    y /= np.linalg.norm(y)
    rd = np.column_stack([np.cross(y, z), y, z])
    m = rd.T @ r - r.T @ rd
    e_r = 0.5 * np.array([m[2, 1], m[0, 2], m[1, 0]])
    gains = np.array([cfg.kp_att, cfg.kp_att, cfg.kp_yaw])
    rates = np.clip(-gains * e_r, -np.asarray(cfg.max_rate), np.asarray(cfg.max_rate))
    return thrust, rates


def test_float_compute_equals_the_numpy_reference_on_random_states() -> None:
    cfg = FallbackConfig()
    rng = np.random.default_rng(7)
    for _ in range(300):
        euler = rng.uniform([-0.8, -0.8, -math.pi], [0.8, 0.8, math.pi])
        e = est(pos=rng.uniform(-2, 2, 3), vel=rng.uniform(-3, 3, 3), euler=euler)
        sp = Setpoint(rng.uniform(-2, 2, 3), float(rng.uniform(-4, 4)), rng.uniform(-2, 2, 3),
                      rng.uniform(-3, 3, 3))  # fmt: skip
        c = FallbackController(cfg)
        c.integral_z = float(rng.uniform(-3, 3))
        thrust_ref, rates_ref = reference_compute(cfg, e, sp, c.integral_z)
        cmd = c.compute(e, sp, 0.0, 0.5)  # first call: no integration step
        assert cmd.thrust == pytest.approx(thrust_ref, abs=1e-12)
        np.testing.assert_allclose(cmd.rates, rates_ref, atol=1e-12)
        assert cmd.gripper == 0.5
