"""Rotation helpers, on tuples of floats. Quaternions are scalar-first ``(w, x, y, z)``,
body -> world.

Euler angles are ZYX (yaw about world z, then pitch about the new y, then roll
about the new x), returned as ``(roll, pitch, yaw)`` in radians. :func:`quat_to_rotmat`
gives the matrix as an array, for tools and tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

import numpy as np

from swooper_rt.estimates import Quat, Vec3
from swooper_rt.vecmath import quat4

TWO_PI: Final = 2.0 * math.pi

QuatLike = np.ndarray | Sequence[float]
"""A quaternion ``(w, x, y, z)`` as an array or any float sequence."""


def wrap_angle(a: float) -> float:
    """Wrap an angle in radians to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


def quat_normalize(q: QuatLike) -> Quat:
    """Unit quaternion with non-negative scalar part; raises ValueError on a zero/non-finite one."""
    w, x, y, z = quat4(q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError("quaternion has zero or non-finite norm")
    s = 1.0 / n if w >= 0.0 else -1.0 / n
    return (w * s, x * s, y * s, z * s)


def rotmat_entries(
    w: float, x: float, y: float, z: float
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Entries of :func:`quat_to_rotmat`, row-major ``(r00, r01, ..., r22)``, as floats."""
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def quat_to_rotmat(q: QuatLike) -> np.ndarray:
    """Rotation matrix R (3x3) with v_world = R @ v_body for a unit quaternion (w, x, y, z)."""
    return np.array(rotmat_entries(*quat4(q))).reshape(3, 3)


def rotmat_to_euler_zyx(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of a body -> world rotation matrix, ZYX convention."""
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return roll, pitch, yaw


def quat_to_euler_zyx(q: QuatLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of a unit quaternion (w, x, y, z), ZYX convention."""
    w, x, y, z = quat4(q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def euler_zyx_to_quat(roll: float, pitch: float, yaw: float) -> Quat:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles in radians."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_multiply(a: QuatLike, b: QuatLike) -> Quat:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = quat4(a)
    bw, bx, by, bz = quat4(b)
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def tilt_angle(q: QuatLike) -> float:
    """Angle in radians between the body z axis and world z (0 when level)."""
    _, x, y, _ = quat4(q)
    cos_tilt = 1 - 2 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, cos_tilt)))


def quat_conjugate(q: QuatLike) -> Quat:
    """Conjugate (inverse for a unit quaternion) of a (w, x, y, z) quaternion."""
    w, x, y, z = quat4(q)
    return (w, -x, -y, -z)


def quat_from_rotvec(rv: Sequence[float]) -> Quat:
    """Unit quaternion (w, x, y, z) of a rotation vector (axis * angle, rad)."""
    x, y, z = (float(c) for c in rv)
    angle = math.sqrt(x * x + y * y + z * z)
    half = 0.5 * angle
    # sin(a/2)/a, with its series near zero to keep full precision for tiny rotations
    s = math.sin(half) / angle if angle > 1e-6 else 0.5 - angle * angle / 48.0
    return (math.cos(half), x * s, y * s, z * s)


def quat_to_rotvec(q: QuatLike) -> Vec3:
    """Rotation vector (axis * angle, rad, angle in [0, pi]) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = quat4(q)
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    vn = math.sqrt(x * x + y * y + z * z)
    angle = 2.0 * math.atan2(vn, w)
    s = angle / vn if vn > 1e-9 else 2.0 / max(w, 1e-12)
    return (x * s, y * s, z * s)


def quat_integrate_body_rates(q: QuatLike, omega_body: Sequence[float], dt: float) -> Quat:
    """Unit attitude (``w >= 0``) after turning ``q`` (body -> world) at the constant body
    rates ``omega_body`` (rad/s, FLU) for ``dt`` s: the increment multiplies on the right."""
    aw, ax, ay, az = quat4(q)
    bw, bx, by, bz = quat_from_rotvec([w * dt for w in omega_body])
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    return (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)


def body_rates_from_quats(q0: QuatLike, q1: QuatLike, dt: float) -> Vec3:
    """Constant body rates (rad/s, FLU) that turn attitude ``q0`` into ``q1`` in ``dt`` s.

    Takes the shorter of the two rotations (``q`` and ``-q`` are the same attitude).
    """
    if dt <= 0.0:
        raise ValueError(f"dt must be positive, got {dt}")
    x, y, z = quat_to_rotvec(quat_multiply(quat_conjugate(q0), q1))
    return (x / dt, y / dt, z / dt)


def yaw_of_quat(q: QuatLike) -> float:
    """ZYX yaw (rad, in [-pi, pi]) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = quat4(q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
