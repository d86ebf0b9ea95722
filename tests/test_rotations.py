"""Quaternion / Euler helpers checked against scipy.spatial.transform.Rotation.

scipy stores quaternions as (x, y, z, w); ours are (w, x, y, z). Our ZYX Euler
(roll, pitch, yaw) is scipy's intrinsic "ZYX" sequence (yaw, pitch, roll).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from swooper_rt import rotations as rot

N = 500


def to_scipy(q: np.ndarray) -> Rotation:
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def from_scipy(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def same_attitude(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return min(np.max(np.abs(a - b)), np.max(np.abs(a + b))) < tol


def angle_diff(a: float, b: float) -> float:
    return abs(rot.wrap_angle(a - b))


@pytest.fixture
def random_rotations() -> Rotation:
    return Rotation.random(N, random_state=np.random.default_rng(1))


def near_gimbal_lock_euler(n: int, seed: int = 2) -> np.ndarray:
    """(roll, pitch, yaw) rows with |pitch| within 1e-3..1e-7 rad of pi/2, roll and yaw anywhere."""
    g = np.random.default_rng(seed)
    eps = 10.0 ** g.uniform(-7, -3, n)
    pitch = np.where(g.random(n) < 0.5, 1.0, -1.0) * (math.pi / 2 - eps)
    return np.column_stack(
        [g.uniform(-math.pi, math.pi, n), pitch, g.uniform(-math.pi, math.pi, n)]
    )


def test_quat_to_euler_matches_scipy_on_random_rotations(random_rotations: Rotation) -> None:
    for r in random_rotations:
        q = from_scipy(r)
        yaw, pitch, roll = r.as_euler("ZYX")
        ours = rot.quat_to_euler_zyx(q)
        assert angle_diff(ours[0], roll) < 1e-9
        assert abs(ours[1] - pitch) < 1e-9
        assert angle_diff(ours[2], yaw) < 1e-9


def test_rotmat_to_euler_matches_scipy(random_rotations: Rotation) -> None:
    for r in random_rotations:
        yaw, pitch, roll = r.as_euler("ZYX")
        ours = rot.rotmat_to_euler_zyx(r.as_matrix())
        assert angle_diff(ours[0], roll) < 1e-9
        assert abs(ours[1] - pitch) < 1e-9
        assert angle_diff(ours[2], yaw) < 1e-9


def test_euler_to_quat_matches_scipy_including_wrapped_angles() -> None:
    g = np.random.default_rng(3)
    for roll, pitch, yaw in g.uniform(-3 * math.pi, 3 * math.pi, (N, 3)):
        ours = rot.euler_zyx_to_quat(roll, pitch, yaw)
        ref = from_scipy(Rotation.from_euler("ZYX", [yaw, pitch, roll]))
        assert abs(np.linalg.norm(ours) - 1.0) < 1e-12
        assert same_attitude(ours, ref, 1e-12)


def test_euler_round_trip_near_gimbal_lock() -> None:
    for roll, pitch, yaw in near_gimbal_lock_euler(N):
        q = rot.euler_zyx_to_quat(roll, pitch, yaw)
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll])
        assert same_attitude(q, from_scipy(ref), 1e-12)
        r2, p2, y2 = rot.quat_to_euler_zyx(q)
        # roll and yaw are individually ill-conditioned here; the attitude and pitch are not
        assert abs(p2 - pitch) < 1e-6
        back = rot.euler_zyx_to_quat(r2, p2, y2)
        assert np.allclose(to_scipy(back).as_matrix(), ref.as_matrix(), atol=1e-6)


def test_quat_to_rotmat_matches_scipy(random_rotations: Rotation) -> None:
    for r in random_rotations:
        assert np.allclose(rot.quat_to_rotmat(from_scipy(r)), r.as_matrix(), atol=1e-12)


def test_quat_multiply_composes_like_scipy(random_rotations: Rotation) -> None:
    for a, b in zip(random_rotations[:250], random_rotations[250:], strict=True):
        ours = rot.quat_multiply(from_scipy(a), from_scipy(b))
        assert same_attitude(ours, from_scipy(a * b), 1e-12)


def test_quat_normalize_gives_unit_and_positive_scalar() -> None:
    q = rot.quat_normalize(np.array([-2.0, 0.2, -0.4, 1.0]))
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12 and q[0] > 0
    with pytest.raises(ValueError):
        rot.quat_normalize(np.zeros(4))


def test_rotvec_conversions_match_scipy_from_tiny_to_pi() -> None:
    g = np.random.default_rng(4)
    axes = g.normal(size=(N, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [10.0 ** g.uniform(-12, -4, N // 2), g.uniform(0, math.pi - 1e-6, N // 2)]
    )
    for axis, angle in zip(axes, angles, strict=True):
        rv = axis * angle
        q = rot.quat_from_rotvec(rv)
        assert same_attitude(q, from_scipy(Rotation.from_rotvec(rv)), 1e-12)
        assert np.allclose(rot.quat_to_rotvec(q), Rotation.from_rotvec(rv).as_rotvec(), atol=1e-9)
        assert np.allclose(rot.quat_to_rotvec(np.negative(q)), rv, atol=1e-9)


def test_integrate_body_rates_applies_increment_in_body_frame(random_rotations: Rotation) -> None:
    g = np.random.default_rng(5)
    for r in random_rotations[:200]:
        omega = g.uniform(-10, 10, 3)
        dt = g.uniform(0.0, 0.05)
        ours = rot.quat_integrate_body_rates(from_scipy(r), omega, dt)
        ref = r * Rotation.from_rotvec(omega * dt)
        assert same_attitude(ours, from_scipy(ref), 1e-12)


def test_body_rates_from_quats_inverts_integration_and_takes_short_way(
    random_rotations: Rotation,
) -> None:
    g = np.random.default_rng(6)
    for r in random_rotations[:200]:
        omega = g.uniform(-20, 20, 3)
        dt = 1 / 150
        q0 = from_scipy(r)
        q1 = rot.quat_integrate_body_rates(q0, omega, dt)
        assert np.allclose(rot.body_rates_from_quats(q0, q1, dt), omega, atol=1e-8)
        assert np.allclose(rot.body_rates_from_quats(q0, np.negative(q1), dt), omega, atol=1e-8)
    with pytest.raises(ValueError):
        rot.body_rates_from_quats(q0, q1, 0.0)


def test_yaw_and_tilt_match_scipy(random_rotations: Rotation) -> None:
    for r in random_rotations:
        q = from_scipy(r)
        assert angle_diff(rot.yaw_of_quat(q), r.as_euler("ZYX")[0]) < 1e-9
        z_body_in_world = r.as_matrix()[:, 2]
        expected_tilt = math.acos(max(-1.0, min(1.0, z_body_in_world[2])))
        assert abs(rot.tilt_angle(q) - expected_tilt) < 1e-7


def test_wrap_angle_range_and_equivalence() -> None:
    g = np.random.default_rng(7)
    for a in g.uniform(-50, 50, N):
        w = rot.wrap_angle(a)
        assert -math.pi <= w < math.pi
        assert abs(math.sin(w) - math.sin(a)) < 1e-9 and abs(math.cos(w) - math.cos(a)) < 1e-9
    assert rot.wrap_angle(math.pi) == -math.pi
