"""Fallback controller: cascaded position -> attitude -> body-rate control emitting CTBR.

It flies take-off, hover, landing and every failsafe, and (with a feed-forward
trajectory) the classical grasp controller. Outer loop: PD on position with an
integral on z gives a desired acceleration; the desired thrust direction and
yaw give a desired attitude; the inner loop maps the attitude error (geometric,
on SO(3)) to body rates. All in SI, world z-up, body FLU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swooper_rt.config import FallbackConfig
from swooper_rt.control.contract import GRAVITY
from swooper_rt.estimation.rotations import quat_to_rotmat
from swooper_rt.samples import CtbrCommand, StateEstimate

E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Desired position (m, world), yaw (rad) and optional feed-forward velocity/acceleration."""

    position: np.ndarray
    yaw: float
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))


def limit_tilt(acc: np.ndarray, max_tilt: float) -> np.ndarray:
    """Desired acceleration (incl. gravity compensation) with its direction limited to
    ``max_tilt`` rad from world z, keeping the vertical component."""
    ax, ay = float(acc[0]), float(acc[1])
    az = max(float(acc[2]), 0.1 * GRAVITY)
    max_h = az * math.tan(max_tilt)
    n = math.hypot(ax, ay)
    if n > max_h:
        ax, ay = ax * (max_h / n), ay * (max_h / n)
    return np.array([ax, ay, az])


def desired_axes(
    zx: float, zy: float, zz: float, yaw: float
) -> tuple[float, float, float, float, float, float]:
    """Body x and y axes (world, unit) of the attitude whose z axis is the unit vector
    ``(zx, zy, zz)`` and whose heading is ``yaw`` (rad): ``(xx, xy, xz, yx, yy, yz)``."""
    cx, cy = math.cos(yaw), math.sin(yaw)
    # y = z x x_c with x_c = (cx, cy, 0)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    if ny < 1e-6:
        yx, yy, yz = -cy, cx, 0.0
    else:
        yx, yy, yz = yx / ny, yy / ny, yz / ny
    # x = y x z
    return yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx, yx, yy, yz


def desired_rotation(thrust_dir: np.ndarray, yaw: float) -> np.ndarray:
    """Rotation matrix whose z axis is ``thrust_dir`` (unit) and whose heading is ``yaw``."""
    zx, zy, zz = float(thrust_dir[0]), float(thrust_dir[1]), float(thrust_dir[2])
    xx, xy, xz, yx, yy, yz = desired_axes(zx, zy, zz, yaw)
    return np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])


def attitude_error(r: np.ndarray, r_des: np.ndarray) -> np.ndarray:
    """Geometric attitude error e_R = 0.5 vee(R_d^T R - R^T R_d), body frame (rad)."""
    m = r_des.T @ r - r.T @ r_des
    return 0.5 * np.array([m[2, 1], m[0, 2], m[1, 0]])


class FallbackController:
    """Cascaded controller with a z integrator (anti-windup) and bumpless start."""

    def __init__(self, cfg: FallbackConfig) -> None:
        self.cfg = cfg
        self._kp_f = [float(v) for v in cfg.kp_pos]
        self._kd_f = [float(v) for v in cfg.kd_vel]
        self._max_rate_f = [float(v) for v in cfg.max_rate]
        self._max_tilt = math.radians(cfg.max_tilt_deg)
        self._gains_f = [float(cfg.kp_att), float(cfg.kp_att), float(cfg.kp_yaw)]
        self._tan_max_tilt = math.tan(self._max_tilt)
        self.integral_z = 0.0
        self._t_last: float | None = None

    def reset(self, last_thrust: float | None = None, est: StateEstimate | None = None) -> None:
        """Restart the integrator; with the last applied thrust, start without a thrust step."""
        self._t_last = None
        self.integral_z = 0.0
        if last_thrust is not None and est is not None:
            r = quat_to_rotmat(est.quaternion)
            vertical = last_thrust * float(r[2, 2]) - GRAVITY
            self.integral_z = float(np.clip(vertical, -3.0, 3.0))

    def compute(self, est: StateEstimate, sp: Setpoint, t: float, gripper: float) -> CtbrCommand:
        """CTBR command flying toward ``sp`` at time ``t`` (s).

        The same equations as :func:`limit_tilt`, :func:`desired_rotation` and
        :func:`attitude_error`, written out on Python floats (this runs every tick)."""
        cfg = self.cfg
        dt = 0.0 if self._t_last is None else max(0.0, min(t - self._t_last, 0.1))
        self._t_last = t
        px, py, pz = est.position.tolist()
        vx, vy, vz = est.velocity.tolist()
        sx, sy, sz = sp.position.tolist()
        svx, svy, svz = sp.velocity.tolist()
        sax, say, saz = sp.acceleration.tolist()
        ez = sz - pz
        if dt > 0:
            iz = self.integral_z + cfg.ki_pos_z * ez * dt
            self.integral_z = -3.0 if iz < -3.0 else 3.0 if iz > 3.0 else iz
        kp, kd = self._kp_f, self._kd_f
        ax = kp[0] * (sx - px) + kd[0] * (svx - vx) + sax
        ay = kp[1] * (sy - py) + kd[1] * (svy - vy) + say
        az = kp[2] * ez + kd[2] * (svz - vz) + saz
        n = math.sqrt(ax * ax + ay * ay + az * az)
        if n > cfg.max_accel_mps2:
            f = cfg.max_accel_mps2 / n
            ax, ay, az = ax * f, ay * f, az * f
        az += GRAVITY + self.integral_z
        # limit_tilt
        az = max(az, 0.1 * GRAVITY)
        max_h = az * self._tan_max_tilt
        h = math.hypot(ax, ay)
        if h > max_h:
            ax, ay = ax * (max_h / h), ay * (max_h / h)
        # body axes of the estimate (columns of R, body -> world)
        w, x, y, z = est.quaternion.tolist()
        r00, r10, r20 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)
        r01, r11, r21 = 2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)
        r02, r12, r22 = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
        thrust = min(max(ax * r02 + ay * r12 + az * r22, 0.0), cfg.max_thrust_mps2)
        # desired_rotation: z along the acceleration, heading sp.yaw
        inv = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
        zx, zy, zz = ax * inv, ay * inv, az * inv
        xx, xy, xz, yx, yy, yz = desired_axes(zx, zy, zz, sp.yaw)
        # attitude_error: 0.5 vee(R_d^T R - R^T R_d); (R_d^T R)[i, j] = col_i(R_d) . col_j(R)
        e0 = 0.5 * ((zx * r01 + zy * r11 + zz * r21) - (r02 * yx + r12 * yy + r22 * yz))
        e1 = 0.5 * ((xx * r02 + xy * r12 + xz * r22) - (r00 * zx + r10 * zy + r20 * zz))
        e2 = 0.5 * ((yx * r00 + yy * r10 + yz * r20) - (r01 * xx + r11 * xy + r21 * xz))
        g, m = self._gains_f, self._max_rate_f
        rates = np.array(
            [
                _clamp(-g[0] * e0, m[0]),
                _clamp(-g[1] * e1, m[1]),
                _clamp(-g[2] * e2, m[2]),
            ]
        )
        return CtbrCommand(thrust=thrust, rates=rates, gripper=gripper)


def _clamp(v: float, limit: float) -> float:
    """``v`` limited to [-limit, limit]."""
    return -limit if v < -limit else limit if v > limit else v
