"""Rigid-body flight dynamics of N quadrotors (world z up, body FLU, SI), vectorised.

Per physics step (semi-implicit Euler, like pybullet's integrator)::

    F_world = R (0, 0, sum T) + R (-d * R^T v) - m g z
    v += F/m dt;  p += v dt
    w += I^-1 (tau - w x I w) dt;  q <- q (x) exp(w dt / 2), normalised

Quaternions are (w, x, y, z), body -> world.
"""

from __future__ import annotations

import numpy as np

from swooper_rt.frames import GRAVITY


def rotmat_batch(q: np.ndarray) -> np.ndarray:
    """Body -> world rotation matrices (N, 3, 3) of unit quaternions (N, 4) w, x, y, z."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def euler_zyx_batch(r: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) rad (N, 3), ZYX, of rotation matrices (N, 3, 3)."""
    roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    pitch = -np.arcsin(np.clip(r[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    return np.stack([roll, pitch, yaw], axis=1)


def yaw_quat_batch(yaw: np.ndarray) -> np.ndarray:
    """Level attitude quaternions (N, 4) with heading ``yaw`` (rad)."""
    q = np.zeros((yaw.shape[0], 4))
    q[:, 0] = np.cos(yaw / 2.0)
    q[:, 3] = np.sin(yaw / 2.0)
    return q


def integrate_quat_batch(q: np.ndarray, omega_body: np.ndarray, dt: float) -> np.ndarray:
    """q (x) exp(omega dt / 2) for body rates (N, 3) rad/s, renormalised."""
    angle = np.linalg.norm(omega_body, axis=1) * dt
    half = 0.5 * angle
    safe = np.where(angle > 1e-12, angle, 1.0)
    s = np.where(angle > 1e-12, np.sin(half) / safe * dt, 0.5 * dt)
    dw = np.cos(half)
    dx, dy, dz = (omega_body[:, i] * s for i in range(3))
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.stack(
        [
            w * dw - x * dx - y * dy - z * dz,
            w * dx + x * dw + y * dz - z * dy,
            w * dy - x * dz + y * dw + z * dx,
            w * dz + x * dy - y * dx + z * dw,
        ],
        axis=1,
    )
    return out / np.linalg.norm(out, axis=1, keepdims=True)


class RigidBodies:
    """Positions, velocities, attitudes and body rates of N drones."""

    def __init__(self, n: int, inertia: tuple[float, float, float], drag: tuple[float, ...]):
        self.n = n
        self.p = np.zeros((n, 3))
        self.v = np.zeros((n, 3))
        self.q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self.w = np.zeros((n, 3))
        self.mass = np.ones(n)
        self.inertia = np.tile(np.asarray(inertia, dtype=float), (n, 1))
        self.drag = np.asarray(drag, dtype=float)
        self.r = rotmat_batch(self.q)

    def step(self, dt: float, thrust_total: np.ndarray, torque: np.ndarray) -> None:
        """One physics step with collective thrust (N,) N and body torque (N, 3) N m."""
        r = self.r
        v_body = np.einsum("nji,nj->ni", r, self.v)
        f_body = -self.drag * v_body
        f_body[:, 2] += thrust_total
        acc = np.einsum("nij,nj->ni", r, f_body) / self.mass[:, None]
        acc[:, 2] -= GRAVITY
        self.v = self.v + acc * dt
        self.p = self.p + self.v * dt
        iw = self.inertia * self.w
        self.w = self.w + (torque - np.cross(self.w, iw)) / self.inertia * dt
        self.q = integrate_quat_batch(self.q, self.w, dt)
        self.r = rotmat_batch(self.q)


def rotmat_from_euler_batch(euler: np.ndarray) -> np.ndarray:
    """Body -> world rotation matrices (N, 3, 3) of ZYX Euler angles (N, 3) roll, pitch, yaw."""
    cr, sr = np.cos(euler[:, 0]), np.sin(euler[:, 0])
    cp, sp = np.cos(euler[:, 1]), np.sin(euler[:, 1])
    cy, sy = np.cos(euler[:, 2]), np.sin(euler[:, 2])
    r = np.empty((euler.shape[0], 3, 3))
    r[:, 0, 0] = cy * cp
    r[:, 0, 1] = cy * sp * sr - sy * cr
    r[:, 0, 2] = cy * sp * cr + sy * sr
    r[:, 1, 0] = sy * cp
    r[:, 1, 1] = sy * sp * sr + cy * cr
    r[:, 1, 2] = sy * sp * cr - cy * sr
    r[:, 2, 0] = -sp
    r[:, 2, 1] = cp * sr
    r[:, 2, 2] = cp * cr
    return r
