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


def desired_rotation(thrust_dir: np.ndarray, yaw: float) -> np.ndarray:
    """Rotation matrix whose z axis is ``thrust_dir`` (unit) and whose heading is ``yaw``."""
    zx, zy, zz = float(thrust_dir[0]), float(thrust_dir[1]), float(thrust_dir[2])
    cx, cy = math.cos(yaw), math.sin(yaw)
    # y = z x x_c with x_c = (cx, cy, 0)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    if ny < 1e-6:
        yx, yy, yz = -cy, cx, 0.0
    else:
        yx, yy, yz = yx / ny, yy / ny, yz / ny
    # x = y x z
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    return np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])


def attitude_error(r: np.ndarray, r_des: np.ndarray) -> np.ndarray:
    """Geometric attitude error e_R = 0.5 vee(R_d^T R - R^T R_d), body frame (rad)."""
    m = r_des.T @ r - r.T @ r_des
    return 0.5 * np.array([m[2, 1], m[0, 2], m[1, 0]])


class FallbackController:
    """Cascaded controller with a z integrator (anti-windup) and bumpless start."""

    def __init__(self, cfg: FallbackConfig) -> None:
        self.cfg = cfg
        self._kp = np.asarray(cfg.kp_pos, dtype=float)
        self._kd = np.asarray(cfg.kd_vel, dtype=float)
        self._max_rate = np.asarray(cfg.max_rate, dtype=float)
        self._max_tilt = math.radians(cfg.max_tilt_deg)
        self._gains = np.array([cfg.kp_att, cfg.kp_att, cfg.kp_yaw])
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
        """CTBR command flying toward ``sp`` at time ``t`` (s)."""
        dt = 0.0 if self._t_last is None else max(0.0, min(t - self._t_last, 0.1))
        self._t_last = t
        e_p = sp.position - est.position
        e_v = sp.velocity - est.velocity
        if dt > 0:
            self.integral_z = float(
                np.clip(self.integral_z + self.cfg.ki_pos_z * e_p[2] * dt, -3.0, 3.0)
            )
        acc = self._kp * e_p + self._kd * e_v + sp.acceleration
        n = math.sqrt(float(acc @ acc))
        if n > self.cfg.max_accel_mps2:
            acc *= self.cfg.max_accel_mps2 / n
        acc[2] += GRAVITY + self.integral_z
        acc = limit_tilt(acc, self._max_tilt)
        r = quat_to_rotmat(est.quaternion)
        thrust = min(max(float(acc @ r[:, 2]), 0.0), self.cfg.max_thrust_mps2)
        r_des = desired_rotation(acc / math.sqrt(float(acc @ acc)), sp.yaw)
        e_r = attitude_error(r, r_des)
        rates = np.clip(-self._gains * e_r, -self._max_rate, self._max_rate)
        return CtbrCommand(thrust=thrust, rates=rates, gripper=gripper)
