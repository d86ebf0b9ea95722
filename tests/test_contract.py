"""Observation builder, action decoding/encoding and the two-finger yaw symmetry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swooper_rt.control.contract import (
    GRAVITY,
    OBS_DIM,
    ActionScaling,
    build_observation,
    choose_grasp_yaw,
    decode_action,
    encode_action,
)
from swooper_rt.rotations import euler_zyx_to_quat, wrap_angle
from swooper_rt.samples import CtbrCommand, StateEstimate


def estimate(pos, vel, euler, omega) -> StateEstimate:
    return StateEstimate(
        t=0.0,
        position=np.array(pos, float),
        velocity=np.array(vel, float),
        quaternion=euler_zyx_to_quat(*euler),
        euler=np.array(euler, float),
        omega=np.array(omega, float),
        accel=np.array([0, 0, GRAVITY]),
        mocap_age=0.0,
        imu_age=0.0,
        mocap_rate_hz=150.0,
        valid=True,
    )


def test_observation_layout_hand_computed() -> None:
    """Desired yaw 0: the desired-yaw frame is the world frame."""
    est = estimate([1.0, 2.0, 3.0], [0.1, 0.2, 0.3], [0.05, -0.1, 3.0], [0.4, 0.5, 0.6])
    prev = np.array([0.1, -0.2, 0.3, -0.4, 1.0])
    obs = build_observation(est, np.array([0.5, 2.5, 2.0]), 0.0, prev)
    assert obs.shape == (OBS_DIM,)
    np.testing.assert_allclose(obs[0:3], [0.5, -0.5, 1.0])
    np.testing.assert_allclose(obs[3:5], [0.05, -0.1])
    assert obs[5] == pytest.approx(3.0)
    np.testing.assert_allclose(obs[6:9], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(obs[9:12], [0.4, 0.5, 0.6])
    np.testing.assert_allclose(obs[12:17], prev)


def test_observation_yaw_error_wraps() -> None:
    est = estimate([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 3.0], [0.0, 0.0, 0.0])
    obs = build_observation(est, np.array([0.0, 0.0, 1.0]), -3.0, np.zeros(5))
    # 3.0 - (-3.0) = 6.0 rad wraps to 6.0 - 2 pi
    assert obs[5] == pytest.approx(6.0 - 2 * math.pi)


def test_observation_desired_yaw_frame_hand_computed() -> None:
    """Desired yaw +90 deg: world +x is the frame's -y, world +y its +x."""
    est = estimate([1.0, 0.0, 1.0], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    obs = build_observation(est, np.array([0.0, 0.0, 1.0]), math.pi / 2, np.zeros(5))
    np.testing.assert_allclose(obs[0:3], [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(obs[6:9], [2.0, 0.0, 0.5], atol=1e-12)
    assert obs[5] == pytest.approx(1.0 - math.pi / 2)


@pytest.mark.parametrize("turn", [0.3, -2.0, math.pi])
def test_observation_does_not_depend_on_the_world_heading(turn: float) -> None:
    """Turning the whole scene about world z (drone, target, desired yaw) leaves the
    policy's observation unchanged: what it sees is relative to the desired yaw."""
    rng = np.random.default_rng(4)
    p, v, pd = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    roll, pitch, yaw, yaw_d = 0.1, -0.2, 0.7, 0.4
    c, s = math.cos(turn), math.sin(turn)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    prev = rng.uniform(-1, 1, 5)
    a = build_observation(estimate(p, v, [roll, pitch, yaw], [0.1, 0.2, 0.3]), pd, yaw_d, prev)
    turned = estimate(rz @ p, rz @ v, [roll, pitch, yaw + turn], [0.1, 0.2, 0.3])
    b = build_observation(turned, rz @ pd, yaw_d + turn, prev)
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_wrap_angle_range() -> None:
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(-math.pi)
    for a in np.linspace(-20, 20, 101):
        w = wrap_angle(float(a))
        assert -math.pi <= w < math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)


def test_decode_hand_computed() -> None:
    s = ActionScaling(thrust_offset=9.8, thrust_scale=5.0, rate_scale=(6.0, 4.0, 2.0))
    cmd = decode_action(np.array([0.5, -1.0, 0.25, 1.0, -1.0]), s)
    assert cmd.thrust == pytest.approx(12.3)
    np.testing.assert_allclose(cmd.rates, [-6.0, 1.0, 2.0])
    assert cmd.gripper == -1.0


def test_encode_is_inverse_and_clips() -> None:
    s = ActionScaling()
    a = np.array([0.3, -0.2, 0.9, -0.7, 0.1])
    np.testing.assert_allclose(encode_action(decode_action(a, s), s), a)
    big = encode_action(CtbrCommand(100.0, np.array([50.0, -50.0, 0.0]), 3.0), s)
    np.testing.assert_allclose(big, [1.0, 1.0, -1.0, 0.0, 1.0])


@pytest.mark.parametrize(
    ("obj_yaw", "heading", "expected"),
    [
        (0.0, 0.0, 0.0),
        (0.0, 3.0, -math.pi),  # pi is nearer 3.0 than 0 (wrapped to -pi)
        (math.radians(100), 0.0, math.radians(-80)),
        (math.radians(-100), 0.0, math.radians(80)),
        (math.radians(40), math.radians(10), math.radians(40)),
        (math.radians(170), math.radians(-170), math.radians(170)),
    ],
)
def test_grasp_yaw_symmetry(obj_yaw: float, heading: float, expected: float) -> None:
    got = choose_grasp_yaw(obj_yaw, heading)
    assert wrap_angle(got - expected) == pytest.approx(0.0, abs=1e-9)
    # never more than 90 deg from the heading
    assert abs(wrap_angle(got - heading)) <= math.pi / 2 + 1e-9
